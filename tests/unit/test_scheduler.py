"""RateKeeper on a fake clock: absolute deadlines, skip-and-count on overrun, no burst."""

import pytest

from hil_runtime.scheduler import RateKeeper


class FakeClock:
    def __init__(self) -> None:
        self.now = 100.0
        self.sleeps: list[float] = []

    def __call__(self) -> float:
        return self.now

    def sleep(self, s: float) -> None:
        self.sleeps.append(s)
        self.now += s


class TickingClock(FakeClock):
    """Each read costs 1 us, so a busy-wait on it ends."""

    def __call__(self) -> float:
        self.now += 1e-6
        return self.now


def make(period=0.001, spin=0.0):
    clk = FakeClock()
    return clk, RateKeeper(period, clock=clk, sleep=clk.sleep, spin_s=spin)


def test_wakes_on_absolute_deadlines_despite_work_jitter():
    clk, rk = make()
    works = [0.0002, 0.0007, 0.0001, 0.0009, 0.0]
    for k, w in enumerate(works, start=1):
        rk.wait()
        assert clk.now == pytest.approx(100.0 + k * 0.001, abs=1e-12)
        clk.now += w  # the tick's work
    assert rk.missed == 0


def test_overrun_skips_and_counts_missed_deadlines_without_burst():
    clk, rk = make()
    rk.wait()  # deadline 1 at 100.001
    clk.now += 0.0035  # work overruns deadlines 2, 3 and lands past 4
    skipped = rk.wait()
    # the latest passed deadline is 4 (100.004); 2 and 3 are skipped
    assert skipped == 2
    assert rk.missed == 2
    assert rk.index == 4
    # no burst: the next wait sleeps until deadline 5 instead of returning at once
    n_sleeps = len(clk.sleeps)
    rk.wait()
    assert len(clk.sleeps) == n_sleeps + 1
    assert clk.now == pytest.approx(100.005, abs=1e-12)


def test_slight_lateness_is_not_a_miss():
    clk, rk = make()
    rk.wait()
    clk.now += 0.0015  # past deadline 2 but before deadline 3: run deadline 2 late
    assert rk.wait() == 0
    assert rk.missed == 0
    assert rk.last_lateness_s == pytest.approx(0.0005, abs=1e-12)


def test_spin_sleeps_short_of_the_deadline():
    clk = FakeClock()
    calls = {"n": 0}

    def clock():
        calls["n"] += 1
        clk.now += 1e-6  # each clock read costs a microsecond, so the spin ends
        return clk.now

    rk = RateKeeper(0.001, clock=clock, sleep=clk.sleep, spin_s=0.0002)
    rk.wait()
    assert clk.sleeps and clk.sleeps[0] == pytest.approx(0.0008, abs=5e-6)
    assert clk.now >= rk.deadline(1)


def test_rejects_bad_period():
    with pytest.raises(ValueError, match="period_s must be > 0"):
        RateKeeper(0.0)


def test_idle_hook_gets_the_time_left_and_the_sleep_accounts_for_its_cost():
    clk = TickingClock()
    seen = []

    def idle(left):
        seen.append(left)
        clk.now += 0.0003  # the housekeeping took 300 us

    rk = RateKeeper(0.001, clock=clk, sleep=clk.sleep, spin_s=0.0001, idle=idle)
    rk.wait()
    assert seen == [pytest.approx(0.0009, abs=3e-6)]  # period minus the spin
    assert clk.sleeps == [pytest.approx(0.0006, abs=3e-6)]  # what is left after the hook, minus the spin
    assert rk.deadline(1) <= clk.now <= rk.deadline(1) + 3e-6


def test_idle_hook_is_not_called_when_no_time_is_left():
    clk = FakeClock()
    seen = []
    rk = RateKeeper(0.001, clock=clk, sleep=clk.sleep, spin_s=0.0, idle=seen.append)
    rk.wait()
    clk.now += 0.0015  # overran into the next period: run at once, no housekeeping
    rk.wait()
    assert len(seen) == 1


def test_default_idle_hook_is_the_process_gc_collector(monkeypatch):
    from hil_runtime import realtime

    seen = []
    monkeypatch.setattr(realtime, "gc_idle", seen.append)
    _, rk = make()
    rk.wait()
    assert seen == [pytest.approx(0.001, abs=1e-12)]
    monkeypatch.setattr(realtime, "gc_idle", None)
    rk.wait()
    assert len(seen) == 1


def test_oversleep_is_measured_and_the_spin_stays_bounded():
    clk = TickingClock()

    def late_sleep(s):
        clk.sleeps.append(s)
        clk.now += s + 0.00008  # the OS wakes us 80 us late

    rk = RateKeeper(0.001, clock=clk, sleep=late_sleep, spin_s=0.0001)
    rk.wait()
    # woke 80 us after deadline - spin: inside the spin window, so on time
    assert rk.last_oversleep_s == pytest.approx(0.00008, abs=3e-6)
    assert 0.0 <= rk.last_lateness_s <= 2e-6 and rk.late_wakeups == 0

    def very_late_sleep(s):
        clk.sleeps.append(s)
        clk.now += s + 0.00025  # 250 us late: more than the spin can absorb

    rk2 = RateKeeper(0.001, clock=clk, sleep=very_late_sleep, spin_s=0.0001)
    rk2.wait()
    assert rk2.late_wakeups == 1
    assert rk2.last_lateness_s == pytest.approx(0.00015, abs=3e-6)  # no spin after a late wake-up


def test_align_locks_the_grid_to_a_periodic_event_without_bursts():
    clk, rk = make()
    # an ECU frame arrives 300 us after each of our deadlines; we want to run 100 us after it
    offsets = []
    prev = None
    for _ in range(400):
        rk.wait()
        woke = clk.now
        if prev is not None:
            offsets.append(woke - prev)
        prev = woke
        k = rk.index
        event = 100.0 + k * 0.001 + 0.0003  # the remote node's own fixed grid
        rk.align(event, 0.0001)
    # converged: our deadline is 100 us after the event (mod 1 period)
    last_deadline = rk.deadline(rk.index)
    phase = (last_deadline - (100.0 + 0.0003 + 0.0001)) % 0.001
    assert min(phase, 0.001 - phase) < 1e-6
    assert abs(rk.phase_error_s) < 1e-6
    # no period moved by more than the step limit, none was skipped
    assert max(abs(o - 0.001) for o in offsets) <= 5e-6 + 1e-12
    assert rk.missed == 0


def test_align_takes_the_short_way_round():
    _, rk = make()
    # event just after a deadline with a lead of 100 us: the grid should move ~150 us later, not 850 us earlier
    err = rk.align(rk.start_s + 0.00005, 0.0001)
    assert err == pytest.approx(0.00015, abs=1e-12)
    assert rk.start_s == pytest.approx(100.0 + 5e-6, abs=1e-12)  # one bounded step
    err = rk.align(rk.start_s + 0.0006, 0.0001)  # wants to be 300 us earlier
    assert err == pytest.approx(-0.0003, abs=1e-12)
