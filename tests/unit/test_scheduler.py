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
