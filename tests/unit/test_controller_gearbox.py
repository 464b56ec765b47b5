"""Shift-controller logic on hand-made estimates (no plant): patterns, braking, re-targeting, faults."""

import math

import numpy as np
import pytest

from hil_runtime.controllers.base import Controller, ControllerFault
from hil_runtime.controllers.gearbox_shift import HIGH, LOW, NEUTRAL, GearboxShiftController, GearboxShiftParams
from hil_runtime.errors import ConfigError
from hil_runtime.observers.base import Estimate
from hil_runtime.params import build

P_SUP = 9.5e5
P_ATM = 101325.0


def est(x_mm, v=0.0, p1=P_SUP, p2=P_SUP):
    e = Estimate()
    e.position_m = x_mm * 1e-3
    e.velocity_m_s = v
    e.pressures_pa[:] = (p1, p2)
    e.valid = True
    return e


def ctrl(**kw):
    c = GearboxShiftController(GearboxShiftParams(**kw), 0.001)
    return c


@pytest.mark.parametrize("gear,x_mm,pattern", [(LOW, -12.0, (0, 1)), (HIGH, 12.0, (1, 0)), (NEUTRAL, 0.0, (1, 1))])
def test_hold_pattern_at_each_gear(gear, x_mm, pattern):
    c = ctrl()
    e = est(x_mm)
    c.reset(gear, e)
    out = c.step(gear, e, 0.001)
    assert tuple(out) == pattern
    assert c.mode == "hold"


def test_drives_towards_a_far_target_from_rest():
    c = ctrl()
    e = est(0.0)
    c.reset(NEUTRAL, e)
    assert tuple(c.step(HIGH, e, 0.001)) == (1, 0)
    assert c.mode == "drive"
    c2 = ctrl()
    c2.reset(NEUTRAL, e)
    assert tuple(c2.step(LOW, e, 0.001)) == (0, 1)


def test_brakes_when_too_fast_for_the_remaining_distance_to_high():
    c = ctrl(min_dwell_s=0.0)
    c.reset(HIGH, est(5.0))
    # 1.5 m/s with 2 mm to go: far above the braking profile
    out = c.step(HIGH, est(10.0, v=1.5, p1=P_SUP, p2=P_ATM), 0.001)
    assert c.mode == "brake"
    # at x > 0 towards High, both supplied opposes the motion (FP force > (A1-A2) p)
    assert tuple(out) == (1, 1)


def test_brake_pattern_towards_neutral_from_low_is_the_reverse_push():
    c = ctrl(min_dwell_s=0.0)
    c.reset(NEUTRAL, est(-12.0))
    out = c.step(NEUTRAL, est(-2.0, v=1.2, p1=P_SUP, p2=P_ATM), 0.001)
    assert c.mode == "brake"
    assert tuple(out) == (0, 1)


def test_brake_pattern_towards_neutral_from_high_is_the_reverse_push():
    c = ctrl(min_dwell_s=0.0)
    c.reset(NEUTRAL, est(12.0))
    out = c.step(NEUTRAL, est(2.0, v=-1.2, p1=P_ATM, p2=P_SUP), 0.001)
    assert c.mode == "brake"
    assert tuple(out) == (1, 0)


def test_a_new_request_mid_move_retargets_at_once():
    c = ctrl(min_dwell_s=0.0)
    c.reset(HIGH, est(0.0))
    e = est(3.0, v=0.3, p1=P_SUP, p2=6.0e5)  # moderate net force
    assert tuple(c.step(HIGH, e, 0.001)) == (1, 0)
    # request Low while moving up: drive down
    assert tuple(c.step(LOW, e, 0.001)) == (0, 1)
    assert math.isclose(c.target_position(LOW), -0.012)


def test_prediction_uses_the_estimated_pressures():
    """Same position and speed; only the pressure estimate differs, and so does the decision."""
    kw = dict(min_dwell_s=0.0, brake_decel_m_s2=60.0, max_speed_m_s=0.6)
    # towards Low from Neutral at 0.45 m/s, 6 mm to go: near the profile edge
    a = ctrl(**kw)
    a.reset(LOW, est(-6.0))
    a.step(LOW, est(-6.0, v=-0.45, p1=P_ATM, p2=P_ATM), 0.001)  # no force: coasts
    b = ctrl(**kw)
    b.reset(LOW, est(-6.0))
    b.step(LOW, est(-6.0, v=-0.45, p1=P_ATM, p2=P_SUP), 0.001)  # full push: accelerating hard
    assert a.mode == "drive"
    assert b.mode == "brake"


def test_dwell_time_limits_switching_rate():
    c = ctrl(min_dwell_s=0.005, switch_margin_m_s=0.0)
    c.reset(HIGH, est(0.0))
    c.step(HIGH, est(0.0), 0.001)  # drive
    assert c.mode == "drive"
    # immediately too fast: wants to brake, but the dwell holds the drive pattern
    c.step(HIGH, est(10.0, v=1.5, p2=P_ATM), 0.001)
    assert c.mode == "drive"
    for _ in range(5):
        c.step(HIGH, est(10.0, v=1.5, p2=P_ATM), 0.001)
    assert c.mode == "brake"


def test_unknown_reference_falls_back_to_neutral():
    c = ctrl()
    assert c.target_position(7.0) == 0.0
    assert c.target_position(float("nan")) == 0.0


def test_non_finite_output_raises_controller_fault():
    class Broken(Controller):
        Params = GearboxShiftParams
        outputs = ("Solenoid1", "Solenoid2")
        output_min = (0.0, 0.0)
        output_max = (1.0, 1.0)

        def _step(self, reference, estimate, dt_s, out):
            out[0] = float("nan")

    with pytest.raises(ControllerFault, match="Solenoid1"):
        Broken(GearboxShiftParams(), 0.001).step(0, est(0.0), 0.001)


def test_outputs_are_clamped_to_limits():
    class Wild(Controller):
        Params = GearboxShiftParams
        outputs = ("Solenoid1", "Solenoid2")
        output_min = (0.0, 0.0)
        output_max = (1.0, 1.0)

        def _step(self, reference, estimate, dt_s, out):
            out[:] = (3.0, -2.0)

    out = Wild(GearboxShiftParams(), 0.001).step(0, est(0.0), 0.001)
    assert np.array_equal(out, [1.0, 0.0])


def test_params_validation_names_the_key():
    with pytest.raises(ConfigError, match=r"controller\.params\.hold_window_m: .*out of range"):
        build(GearboxShiftParams, {"hold_window_m": -1.0}, "controller.params")
    with pytest.raises(ConfigError, match=r"controller\.params\.brake_decel: unknown key"):
        build(GearboxShiftParams, {"brake_decel": 3.0}, "controller.params")
    with pytest.raises(ConfigError, match="low_position_m < neutral_position_m < high_position_m"):
        build(GearboxShiftParams, {"neutral_position_m": 0.02}, "controller.params")
