"""The daemon core's trust-over-time mechanisms on their own (docs/safety.md): receive-time
freshness, loop gaps, the reject rate, re-arming, the Enable debounce and activation limit,
bounded history and rate-limited journal lines; and the config checks that refuse or warn."""

from __future__ import annotations

import logging
import math
from pathlib import Path
from types import SimpleNamespace

import pytest

from hil_runtime.codec import TxFrame
from hil_runtime.config import load_config
from hil_runtime.core import RejectRate, RuntimeCore, State
from hil_runtime.errors import ConfigError
from hil_runtime.ratelimit import RepeatLimiter
from hil_runtime.sil import build_plugins

from .test_core import Bench, act_ticks, make_core

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / "configs" / "gearbox.yaml"
DT = 0.001


@pytest.fixture
def cfg():
    return load_config(CONFIG)


class Ticker:
    """Positions every tick, setpoints every 20 ticks; the receive time of each frame settable."""

    def __init__(self, core, bench):
        self.core, self.bench, self.k = core, bench, 0

    def tick(self, t=None, position=True, enable=True, gear=1, age_s=0.0, setpoint=None):
        t = self.k * DT if t is None else t
        frames = []
        if position:
            fid, data, ext = self.bench.position(0.0)
            frames.append((fid, data, ext, t - age_s))
        if setpoint if setpoint is not None else self.k % 20 == 0:
            fid, data, ext = self.bench.setpoint(gear, enable)
            frames.append((fid, data, ext, t))
        self.core.step(t, frames)
        self.k += 1
        return t

    def run(self, n, **kw):
        for _ in range(n):
            self.tick(**kw)


class RecordingObserver:
    """Wraps the rig's observer and records every step's dt and every reset."""

    def __init__(self, inner):
        self.inner, self.dts, self.resets = inner, [], 0

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def reset(self, position_m):
        self.resets += 1
        self.inner.reset(position_m)

    def step(self, u, z, dt_s):
        self.dts.append(dt_s)
        self.inner.step(u, z, dt_s)


def recording_core(cfg):
    obs, ctrl, _ = build_plugins(cfg)
    rec = RecordingObserver(obs)
    return RuntimeCore(cfg, rec, ctrl), rec


# ----------------------------------------------------------------------------- freshness


def test_freshness_is_the_frames_own_receive_time_not_the_tick_that_drained_it(cfg):
    core = make_core(cfg)
    tk = Ticker(core, Bench(cfg))
    tk.run(act_ticks(cfg))
    assert core.state is State.ACTIVE
    timeout = cfg.frames.position.timeout_s
    # a frame received 9 ms ago, drained now: used, but its age counts from its receive time
    t = tk.tick(age_s=0.009)
    assert core.z is not None and core.pos_last_s == pytest.approx(t - 0.009)
    tk.tick(position=False)  # 10 ms old now: still fresh
    assert core.state is State.ACTIVE
    tk.tick(position=False)  # 11 ms: stale, although the tick that drained it was 2 ms ago
    assert core.state is State.SAFE and core.state_changes[-1].reason == "position stale"
    # a frame already older than the timeout when drained is never used (counted)
    late = core.late_frames
    tk.tick(age_s=timeout + 0.002)
    assert core.late_frames == late + 1 and core.z is None


# ----------------------------------------------------------------------------- loop gaps


def test_a_gap_within_the_limit_is_stepped_over_its_real_length(cfg):
    core, rec = recording_core(cfg)
    tk = Ticker(core, Bench(cfg))
    tk.run(act_ticks(cfg))
    n = cfg.safety.stall_limit_periods
    t = tk.tick(t=(tk.k - 1 + n) * DT)  # n periods after the previous tick
    tk.k = round(t / DT) + 1
    assert rec.dts[-1] == pytest.approx(n * DT)  # the observer predicted over the real gap
    assert core.state is State.ACTIVE and core.stalls == 0 and rec.resets == 1
    tk.tick()
    assert rec.dts[-1] == pytest.approx(DT)


def test_a_gap_beyond_the_limit_while_active_goes_safe_and_restarts_the_observer(cfg):
    core, rec = recording_core(cfg)
    tk = Ticker(core, Bench(cfg))
    tk.run(act_ticks(cfg))
    n = cfg.safety.stall_limit_periods
    tk.k += n  # n + 1 periods after the previous tick: n missed deadlines in a row
    tk.tick()
    assert core.state is State.SAFE
    assert core.state_changes[-1].reason == f"loop stalled: no tick for {(n + 1):.1f} ms ({n + 1} periods)"
    assert rec.resets == 2 and rec.dts[-1] == pytest.approx(DT)  # restarted from this tick's sample
    assert core.rearm_needed
    tk.run(100)  # Enable still 1: stays SAFE
    assert core.state is State.SAFE


def test_a_gap_while_ready_restarts_the_observer_and_activation_waits_for_it(cfg):
    core, rec = recording_core(cfg)
    tk = Ticker(core, Bench(cfg))
    tk.run(30, enable=False)
    assert core.state is State.READY
    tk.k += 200
    t_back = tk.tick(enable=False)
    assert core.state is State.READY and rec.resets == 2 and core.observer_since_s == pytest.approx(t_back)
    tk.run(act_ticks(cfg) + 20)  # Enable 1 from the next setpoint frame on (at most 20 ticks away)
    assert core.state is State.ACTIVE


# ----------------------------------------------------------------------------- reject rate


def test_reject_rate_trips_on_n_rejects_within_the_window_exactly():
    r = RejectRate("position", 3, 0.010)
    for t in (0.0, 0.004):
        r.reject(t)
    assert not r.tripped(0.004)
    r.reject(0.011)  # 3 rejects in 11 ms > 10 ms: not yet
    assert not r.tripped(0.011)
    r.reject(0.012)  # 0.004, 0.011, 0.012: 3 in 8 ms
    assert r.tripped(0.012) and r.span_s == pytest.approx(0.008)
    assert r.reason() == ("position stream inconsistent: 3 rejects in 8 ms (limit 3 in 10 ms: a second sender "
                          "on its id, or a failing link)")
    assert r.tripped(0.022) and not r.tripped(0.0221)  # clears a window after the last trip
    assert r.rejects == 4


def test_rejects_of_unknown_ids_and_of_truth_frames_do_not_count(cfg):
    core = make_core(cfg)
    tk = Ticker(core, Bench(cfg))
    tk.run(act_ticks(cfg))
    truth = TxFrame(cfg.db, "SimTruthPressure")
    bad_truth = truth.encode({"TruePressure1": 1e5, "TruePressure2": 1e5, "TrueTemperature1": 300.0,
                              "TrueTemperature2": 300.0})[:-1]
    for _ in range(50):
        core.step(tk.k * DT, [(0x7AB, b"\0" * 8, False), (truth.frame_id, bad_truth, False),
                              tk.bench.position(0.0)] + ([tk.bench.setpoint(1)] if tk.k % 20 == 0 else []))
        tk.k += 1
    assert core.state is State.ACTIVE
    assert core.counters.unknown == 50 and core.counters.length == 50
    assert core.summary()["rejected_by_message"] == {"ActuatorPosition": 0, "GearRequest": 0}


def test_setpoint_rejects_trip_their_own_limit(cfg):
    core = make_core(cfg)
    tk = Ticker(core, Bench(cfg))
    tk.run(act_ticks(cfg))
    sp = cfg.frames.setpoint
    for i in range(sp.reject_limit):
        fid, data, ext = tk.bench.setpoint(1)
        core.step(tk.k * DT, [tk.bench.position(0.0), (fid, data[:1], ext)])  # wrong length
        tk.k += 1
    assert core.state is State.SAFE
    assert core.state_changes[-1].reason.startswith(f"setpoint stream inconsistent: {sp.reject_limit} rejects in ")


# ----------------------------------------------------------------------------- re-arm, debounce


def test_an_enable_0_counts_only_when_seen_with_every_input_good(cfg):
    core = make_core(cfg)
    tk = Ticker(core, Bench(cfg))
    tk.run(act_ticks(cfg))
    tk.run(15, position=False)  # stale: SAFE
    assert core.state is State.SAFE
    tk.tick(position=False, enable=False, setpoint=True)  # Enable 0 during the outage: not yet
    assert core.rearm_needed
    tk.tick(position=False, enable=True, setpoint=True)  # ... and 1, still during it
    tk.run(30, enable=True)  # positions back with Enable at 1: the 0 -> 1 of the outage never counted
    assert core.state is State.SAFE and core.rearm_needed
    tk.tick(enable=False, setpoint=True)  # now Enable 0 with every input fresh: re-armed
    assert not core.rearm_needed and core.state is State.READY
    tk.run(act_ticks(cfg) + 20, enable=True)
    assert core.state is State.ACTIVE


def test_enable_held_at_0_through_an_outage_re_arms_when_the_inputs_are_back(cfg):
    core = make_core(cfg)
    tk = Ticker(core, Bench(cfg))
    tk.run(act_ticks(cfg))
    tk.run(15, position=False)
    tk.run(30, position=False, enable=False)  # the operator at 0 during the outage
    assert core.state is State.SAFE and core.rearm_needed
    tk.run(5, enable=False)  # positions back, Enable still 0: that is a re-enable's first half
    assert core.state is State.READY and not core.rearm_needed


def test_enable_must_stay_1_for_the_debounce_each_frame_agreeing(cfg):
    core = make_core(cfg)
    tk = Ticker(core, Bench(cfg))
    tk.run(act_ticks(cfg), enable=False)
    assert core.state is State.READY
    period = round(cfg.frames.setpoint.period_s / DT)
    debounce = round(cfg.frames.setpoint.enable_debounce_ms * 1e-3 / DT)
    tk.k = (tk.k // period + 1) * period
    t_rise = tk.tick(enable=True)
    for _ in range(debounce - 1):
        tk.tick(enable=True)
    assert core.state is State.READY
    tk.tick(enable=True)
    assert core.state is State.ACTIVE and core.state_changes[-1].t_s == pytest.approx(t_rise + debounce * DT)


def test_the_activation_limit_locks_out_for_its_window(cfg):
    c2 = load_config(CONFIG, ["frames.setpoint.max_activations=2", "frames.setpoint.activation_window_s=1.0"])
    core = make_core(c2)
    tk = Ticker(core, Bench(c2))
    tk.run(act_ticks(c2))
    t_first = core.state_changes[-1].t_s
    for _ in range(2):
        tk.run(40, enable=False)
        tk.run(act_ticks(c2) + 20, enable=True)
    assert core.state is State.SAFE
    reason = core.state_changes[-1].reason
    assert reason.startswith("enable toggled too often: 3 activations in ") and "limit 2 in 1 s" in reason
    assert core.lockout_until_s == pytest.approx(t_first + 1.0)
    while tk.k * DT < core.lockout_until_s - 0.05:  # Enable 0 and 1 during the lockout: nothing counts
        tk.run(20, enable=tk.k % 40 < 20)
        assert core.state is State.SAFE
    while tk.k * DT < core.lockout_until_s + 0.05:
        tk.tick(enable=True)
    assert core.state is State.SAFE and core.rearm_needed  # the lockout is over: a re-enable is needed
    tk.run(40, enable=False)
    tk.run(act_ticks(c2) + 20, enable=True)
    assert core.state is State.ACTIVE


# ----------------------------------------------------------------------------- history, journal


def test_state_history_is_bounded_and_counted_per_reason(cfg):
    c2 = load_config(CONFIG, ["safety.state_history=4", "frames.setpoint.max_activations=null"])
    core = make_core(c2)
    tk = Ticker(core, Bench(c2))
    for _ in range(10):
        tk.run(act_ticks(c2) + 20, enable=True)
        tk.run(40, enable=False)
    h = core.history_report()
    assert len(h["state_changes"]) == 4 and h["state_changes_total"] == 21  # INIT->READY + 10 x 2
    assert h["state_change_counts"] == {"disabled by setpoint": 10, "enabled": 10, "first valid position": 1}
    assert h["state_changes_dropped"] == 17


def test_repeated_state_change_lines_are_rate_limited_with_a_count(cfg, caplog):
    from hil_runtime.daemon import _Lifecycle

    c2 = load_config(CONFIG, ["frames.setpoint.max_activations=null"])
    core = make_core(c2)
    tk = Ticker(core, Bench(c2))
    life = SimpleNamespace(_logged=0, limiter=RepeatLimiter(3, 10.0), _flushed_t=-math.inf)
    with caplog.at_level(logging.INFO, logger="hil_runtime.daemon"):
        for _ in range(8):
            tk.run(act_ticks(c2) + 20, enable=True)
            tk.run(40, enable=False)
            _Lifecycle.log_changes(life, core)
        lines = [r.getMessage() for r in caplog.records]
        assert sum("READY -> ACTIVE: enabled" in m for m in lines) == 3
        assert sum("ACTIVE -> READY: disabled by setpoint" in m for m in lines) == 3
        caplog.clear()
        _Lifecycle.flush_suppressed(life, core.t_s + 10.0)
    summary = sorted(r.getMessage() for r in caplog.records)
    assert len(summary) == 2
    assert summary[0].startswith("state ACTIVE -> READY: disabled by setpoint: 5 more in the last ")
    assert summary[1].startswith("state READY -> ACTIVE: enabled: 5 more in the last ")
    assert all(m.endswith(" s, not logged (logging.repeat_limit)") for m in summary)


def test_repeat_limiter_windows():
    lim = RepeatLimiter(2, 1.0)
    assert [lim.allow("k", t)[0] for t in (0.0, 0.1, 0.2, 0.3)] == [True, True, False, False]
    assert lim.allow("k", 1.0) == (True, 2)  # a new window: and 2 were held back in the last one
    assert lim.flush(5.0) == []
    with pytest.raises(ValueError):
        RepeatLimiter(0, 1.0)


# ----------------------------------------------------------------------------- config checks


@pytest.mark.parametrize("overrides,line", [
    (["frames.position.reject_limit=60"],
     "frames.position.reject_limit: 60 rejects in 50 ms can never happen at ActuatorPosition's 1 ms period (one "
     "sender sends at most 50 frames in the window): the check would never trip; lower reject_limit or widen "
     "reject_window_ms"),
    (["frames.setpoint.reject_limit=5", "frames.setpoint.reject_window_ms=60"],
     "frames.setpoint.reject_limit: 5 rejects in 60 ms can never happen at GearRequest's 20 ms period (one sender "
     "sends at most 3 frames in the window): the check would never trip; lower reject_limit or widen "
     "reject_window_ms"),
    (["frames.setpoint.enable_debounce_ms=10"],
     "frames.setpoint.enable_debounce_ms: 10 ms is shorter than GearRequest's 20 ms period: a single frame would "
     "activate (no debounce at all); at least 20 ms, or 0 to switch it off"),
    (["safety.stall_limit_periods=0"], "safety.stall_limit_periods: 0 out of range, must be >= 1"),
    (["safety.observer_settle_ms=-1"], "safety.observer_settle_ms: -1.0 out of range, must be >= 0.0 ms"),
    (["safety.bogus=1"], "safety.bogus: unknown key; valid keys: observer_settle_ms, stall_limit_periods, "
                         "state_history"),
    (["frames.setpoint.activation_window_s=0"],
     "frames.setpoint.activation_window_s: 0.0 out of range, must be > 0.0 s"),
    (["logging.repeat_limit=0"], "logging.repeat_limit: 0 out of range, must be >= 1"),
])
def test_safety_settings_that_could_never_act_are_refused(overrides, line):
    with pytest.raises(ConfigError) as ei:
        load_config(CONFIG, overrides)
    assert f"{CONFIG}: {line}" in ei.value.problems


@pytest.mark.parametrize("overrides,start", [
    (["frames.position.reject_limit=null"], "frames.position.reject_limit: null: the reject-rate check is off"),
    (["frames.setpoint.enable_debounce_ms=0"], "frames.setpoint.enable_debounce_ms: 0: Enable is not debounced"),
    (["frames.setpoint.max_activations=null"], "frames.setpoint.max_activations: null: no limit on activations"),
    (["loop.rate_hz=100"], "safety.stall_limit_periods: 5 periods (50 ms at 100 Hz) is longer than the position "
                           "timeout (10 ms)"),
])
def test_a_check_switched_off_is_a_warning_not_silence(overrides, start):
    cfg = load_config(CONFIG, overrides)
    assert [w for w in cfg.warnings if w.startswith(f"{CONFIG}: {start}")], cfg.warnings
    assert load_config(CONFIG).warnings == []


# ----------------------------------------------------------------------------- review fixes


def test_a_single_enable_frame_does_not_activate_and_a_stale_enable_is_forgotten(cfg):
    core = make_core(cfg)
    tk = Ticker(core, Bench(cfg))
    tk.run(act_ticks(cfg), enable=False)
    assert core.state is State.READY
    tk.tick(enable=True, setpoint=True)  # one Enable=1 frame, then silence
    tk.run(150, setpoint=False)  # the debounce has long passed on the clock, but no frame confirmed it
    assert core.state is State.READY
    tk.run(100, setpoint=False)  # stale now: the latched Enable is gone (READY stays READY)
    assert core.enable is False and core.enable_since_s == math.inf and core.state is State.READY
    # a fresh Enable after the outage starts the debounce from its own frame (re-arm first)
    tk.run(25, enable=False)
    k = tk.k
    tk.run(act_ticks(cfg) + 20, enable=True)
    assert core.state is State.ACTIVE and core.state_changes[-1].t_s >= (k + 20) * DT - 1e-9


def test_max_delta_counter_that_lets_two_senders_through_is_refused():
    with pytest.raises(ConfigError) as ei:
        load_config(CONFIG, ["frames.max_delta_counter=9"])
    assert (f"{CONFIG}: frames.max_delta_counter: 9 lets two interleaved senders both pass the alive-counter check "
            f"(counter modulo 16): a second node on a control id would never be rejected; at most 8") in ei.value.problems
    assert load_config(CONFIG, ["frames.max_delta_counter=8"]).frames.max_delta_counter == 8


def test_frame_rate_trips_on_more_frames_than_one_sender_sends():
    from hil_runtime.core import FrameRate

    r = FrameRate("position", 0.001, 0.050)
    assert r.limit == 77  # 1.5 x 50 frames + 2
    for k in range(200):  # one sender at its period: never
        r.seen(k * 0.001)
    assert not r.tripped(0.2)
    for k in range(200):  # two senders at the same period
        r.seen(0.3 + k * 0.001)
        r.seen(0.3 + k * 0.001 + 0.0004)
    assert r.tripped(0.5)
    assert r.reason().startswith("position stream inconsistent: 77 valid frames in ")


def test_frames_that_arrive_while_a_preempted_tick_drains_count_at_their_arrival():
    """A tick preempted in the middle of its drain takes the frames that arrived meanwhile, each after
    the tick's wake-up. Their age counts from the tick (never negative), but the frame-rate check must
    see them at their arrival: counted at the tick's time, 40 frames of one sender at 1 ms looked like
    a burst, and with the 50 preceding ones in the window tripped a false "a second sender" SAFE (it
    did in the multi-process systemd test, stall limit 200 periods)."""
    c = load_config(CONFIG, ["safety.stall_limit_periods=200", "frames.position.timeout_periods=200"])
    core = make_core(c)
    tk = Ticker(core, Bench(c))
    tk.run(act_ticks(c))
    assert core.state is State.ACTIVE
    t = tk.k * DT
    frames = []
    for j in range(40):  # arrived 0..39 ms after the tick's wake-up, drained by that tick
        fid, data, ext = tk.bench.position(0.0)
        frames.append((fid, data, ext, t + j * DT))
    core.step(t, frames)
    tk.k += 40
    tk.run(20)
    assert core.state is State.ACTIVE, core.state_changes[-1]
    assert core.z is not None and core.future_frames == 0
    # a real second sender (two frames a period) still trips it
    for _ in range(60):
        tt = tk.k * DT
        f1 = tk.bench.position(0.0)
        f2 = tk.bench.position(0.0)
        core.step(tt, [(*f1, tt - 0.0005), (*f2, tt)])
        tk.k += 1
    assert core.state is State.SAFE
    assert core.state_changes[-1].reason.startswith("position stream inconsistent: 77 valid frames in ")


def test_the_tick_clock_going_back_is_a_stall(cfg):
    core = make_core(cfg)
    tk = Ticker(core, Bench(cfg))
    tk.run(act_ticks(cfg))
    assert core.state is State.ACTIVE
    tk.tick(t=(tk.k - 5) * DT)  # 4 periods before the last tick
    assert core.state is State.SAFE and core.state_changes[-1].reason == "loop clock went back by 4.000 ms (or stood still)"


def test_frames_from_the_future_are_counted_and_not_used(cfg):
    core = make_core(cfg)
    tk = Ticker(core, Bench(cfg))
    tk.run(act_ticks(cfg))
    tk.tick(age_s=-0.002)  # 2 ms after the tick's wake-up: drained late (a preempted tick), used
    assert core.future_frames == 0 and core.z is not None
    tk.tick(age_s=-0.5)  # received "0.5 s after" the tick that drains it: another clock
    assert core.future_frames == 1 and core.z is None
    tk.run(12, age_s=-0.5)
    assert core.state is State.SAFE and core.state_changes[-1].reason == "position stale"


def test_a_stall_restarts_the_plausibility_window(cfg):
    core = make_core(cfg)
    tk = Ticker(core, Bench(cfg))
    tk.run(act_ticks(cfg), enable=False)
    judged = core.plausibility_judged
    assert judged > 0
    tk.k += 200  # 200 ms without a tick while READY
    tk.tick(enable=False)
    assert core.plausibility_judged == 0.0  # the ring starts again: no span across the gap


def test_a_reload_keeps_the_lockout_and_the_reject_trips(cfg):
    from hil_runtime.daemon import _carry_over

    c2 = load_config(CONFIG, ["frames.setpoint.max_activations=1", "frames.setpoint.activation_window_s=5.0"])
    core = make_core(c2)
    tk = Ticker(core, Bench(c2))
    tk.run(act_ticks(c2))
    tk.run(40, enable=False)
    tk.run(act_ticks(c2) + 20, enable=True)
    assert core.state is State.SAFE and core.lockout_until_s > tk.k * DT
    new = make_core(c2)
    _carry_over(core, new, tk.k * DT)
    assert new.lockout_until_s == core.lockout_until_s and new._act_t == core._act_t
    tk2 = Ticker(new, tk.bench)
    tk2.k = tk.k
    tk2.run(40, enable=False)
    tk2.run(act_ticks(c2) + 20, enable=True)
    assert new.state is not State.ACTIVE  # still locked out after the reload


def test_observer_settle_0_is_a_warning():
    cfg = load_config(CONFIG, ["safety.observer_settle_ms=0"])
    assert any("safety.observer_settle_ms: 0: activation does not wait" in w for w in cfg.warnings)
