"""Move metrics and pressure RMSE computed from recorded arrays (synthetic, known answers)."""

import math

import numpy as np
import pytest

from hil_runtime.core import State
from hil_runtime.recorder import moves, pressure_rmse_kpa

TARGETS = {0: -0.012, 1: 0.0, 2: 0.012}
NAMES = {0: "Low", 1: "Neutral", 2: "High"}


def arrays(n=400, dt=0.001):
    t = np.arange(n) * dt
    a = {k: np.full(n, np.nan) for k in ("z_m", "setpoint", "state", "cmd0", "cmd1", "est_p1_pa", "est_p2_pa")}
    a["t_s"] = t
    a["state"][:] = int(State.ACTIVE)
    a["setpoint"][:] = 1
    a["z_m"][:] = 0.0
    a["cmd0"][:] = 1
    a["cmd1"][:] = 1
    return a


def metrics(a):
    return moves(a, lambda v: TARGETS[int(v)], lambda v: NAMES[int(v)])


def test_settle_overshoot_final_error_and_switches():
    a = arrays()
    # request High at 100 ms; piston ramps 0 -> 12.3 mm by 150 ms (0.3 mm overshoot), then sits at 12.1 mm
    a["setpoint"][100:] = 2
    ramp = np.linspace(0.0, 0.0123, 50)
    a["z_m"][100:150] = ramp
    a["z_m"][150:] = 0.0121
    a["cmd1"][100:] = 0  # one valve change at the request
    a["cmd1"][140:145] = 1  # a brake pulse: two more changes
    m = metrics(a)
    assert [(x["from"], x["to"]) for x in m] == [("Neutral", "Neutral"), ("Neutral", "High")]
    hi = m[1]
    first_inside = 100 + int(np.argmax(np.abs(ramp - 0.012) <= 0.5e-3))
    assert hi["settle_time_s"] == pytest.approx(a["t_s"][first_inside] - 0.1, abs=1e-9)
    assert hi["overshoot_mm"] == pytest.approx(0.3, abs=1e-6)
    assert hi["final_error_mm"] == pytest.approx(0.1, abs=1e-6)
    assert hi["valve_switches"] == 3
    assert "superseded" not in hi


def test_never_settling_move_has_null_settle_time():
    a = arrays()
    a["setpoint"][100:] = 0
    a["z_m"][100:] = -0.005  # stuck half way
    m = metrics(a)
    assert m[1]["settle_time_s"] is None
    assert m[1]["final_error_mm"] == pytest.approx(7.0, abs=1e-6)


def test_superseded_move_is_flagged():
    a = arrays()
    a["setpoint"][100:] = 2
    a["setpoint"][120:] = 0  # new request before High was reached
    a["z_m"][100:120] = np.linspace(0, 0.003, 20)
    a["z_m"][120:] = -0.012
    m = metrics(a)
    assert m[1]["to"] == "High" and m[1]["superseded"] is True
    assert m[2]["to"] == "Low" and m[2]["from"] == "High" and m[2]["settle_time_s"] == 0.0


def test_moves_only_count_while_active():
    a = arrays()
    a["state"][:200] = int(State.READY)
    a["setpoint"][100:] = 2  # request seen while READY: the move starts when ACTIVE
    a["z_m"][200:] = 0.012
    m = metrics(a)
    assert len(m) == 1 and m[0]["t_start_s"] == pytest.approx(0.2)


def test_pressure_rmse_pairs_truth_with_the_receiving_tick():
    a = arrays(100)
    # a ramping estimate: pairing a truth sample with any other tick would show an error
    a["est_p1_pa"][:] = 5e5 + 1e3 * np.arange(100)
    a["est_p2_pa"][:] = 2e5
    tt = a["t_s"][::10]
    a["truth_t_s"] = tt
    a["truth_p1_pa"] = a["est_p1_pa"][::10] + 10e3  # exactly 10 kPa error at the paired tick
    a["truth_p2_pa"] = 2e5 + np.where(np.arange(tt.size) % 2, 3e3, -3e3)  # +-3 kPa
    r = pressure_rmse_kpa(a)
    assert r["ch1"] == pytest.approx(10.0)
    assert r["ch2"] == pytest.approx(3.0)


def test_pressure_rmse_ignores_truth_outside_the_recorded_window():
    """After the daemon's ring buffer dropped old ticks, older truth must not pair with tick 0."""
    a = arrays(100)
    a["t_s"] = a["t_s"] + 5.0  # ticks 5.000 .. 5.099 s kept
    a["est_p1_pa"][:] = 5e5 + 1e3 * np.arange(100)
    a["est_p2_pa"][:] = 2e5
    tt = np.concatenate([np.arange(0.0, 5.0, 0.01), a["t_s"][::10]])
    a["truth_t_s"] = tt
    a["truth_p1_pa"] = np.concatenate([np.full(500, 9e5), a["est_p1_pa"][::10]])
    a["truth_p2_pa"] = np.full(tt.size, 2e5)
    r = pressure_rmse_kpa(a)
    assert r == {"ch1": 0.0, "ch2": 0.0}


def test_reactivation_starts_a_new_move_and_a_move_ends_when_active_ends():
    a = arrays()
    a["setpoint"][:] = 2
    a["z_m"][:] = 0.012
    a["state"][150:200] = int(State.SAFE)
    a["z_m"][150:200] = 0.005  # pushed away while SAFE: not part of any move
    m = metrics(a)
    assert len(m) == 2
    assert m[0]["final_error_mm"] == pytest.approx(0.0)  # ended at tick 150, before SAFE
    assert m[1]["t_start_s"] == pytest.approx(0.2)


def test_activation_switch_is_counted_against_the_safe_command():
    a = arrays()
    a["setpoint"][:] = 2
    a["cmd0"][:] = 1
    a["cmd1"][:] = 0
    m = moves(a, lambda v: TARGETS[int(v)], lambda v: NAMES[int(v)], safe_command=(0.0, 0.0))
    assert m[0]["valve_switches"] == 1


def test_pressure_rmse_without_truth_is_null():
    a = arrays(10)
    a["truth_t_s"] = np.zeros(0)
    assert pressure_rmse_kpa(a) == {"ch1": None, "ch2": None}
    assert math.isnan(a["est_p1_pa"][0])
