"""Gearbox truth plant (sim_ecu.plants.gearbox): physics invariants, positions, valves,
friction, end stops, sensor and parameter validation."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from hil_runtime import physics
from hil_runtime.errors import ConfigError
from hil_runtime.params import build
from sim_ecu.plants.gearbox import GearboxPlant, GearboxPlantParams

DT = 1e-3
LOCKED = {"mp_f_static": 1e7, "mp_f_coulomb": 1e7, "fp_f_coulomb": 1e7}  # pistons cannot move
ISOLATED = {"c_in": 0.0, "c_ex": 0.0, "c_feed": 0.0}  # no orifice flows at all
QUIET_SENSOR = {"sensor_noise_m": 0.0, "sensor_resolution_m": 0.0}


def make(seed: int = 0, position: float | None = None, **over) -> GearboxPlant:
    params = build(GearboxPlantParams, over, "plant.params")
    plant = GearboxPlant(params, np.random.default_rng(seed))
    plant.reset(position)
    return plant


def run(plant: GearboxPlant, u, seconds: float, dt: float = DT) -> None:
    for _ in range(int(round(seconds / dt))):
        plant.advance(dt, u)


def ideal_gas_residuals(plant: GearboxPlant) -> list[float]:
    """|p V - m R T| / (p V) for the three chambers, from the published truth."""
    tr = plant.truth
    vols = plant.chamber_volumes()
    masses = plant.chamber_masses()
    ps = (tr.pressures_pa[0], tr.pressures_pa[1], tr.extra["control_pressure_pa"])
    ts = (tr.temperatures_k[0], tr.temperatures_k[1], tr.extra["control_temperature_k"])
    return [abs(p * v - m * physics.R_AIR * t) / (p * v) for p, v, m, t in zip(ps, vols, masses, ts)]


# ---------------------------------------------------------------- contract and rest state


def test_contract_and_reset_state():
    plant = make(position=-0.005)
    p = plant.params
    assert GearboxPlant.inputs == ("Solenoid1", "Solenoid2")
    tr = plant.truth
    assert tr.position_m == -0.005 and tr.velocity_m_s == 0.0 and plant.time_s == 0.0
    assert tr.extra["fp_position_m"] == 0.0
    assert tr.pressures_pa[0] == pytest.approx(p.p_atm) and tr.pressures_pa[1] == pytest.approx(p.p_atm)
    assert tr.extra["control_pressure_pa"] == pytest.approx(p.p_sup)
    assert tr.temperatures_k[0] == pytest.approx(p.t_amb)
    assert tr.extra["valve_opening_1"] == 0.0 and tr.extra["valve_opening_2"] == 0.0
    run(plant, (1.0, 0.0), 0.05)
    assert plant.time_s == pytest.approx(0.05)
    plant.reset()
    assert plant.truth.position_m == 0.0 and plant.time_s == 0.0
    assert plant.truth.pressures_pa[0] == pytest.approx(p.p_atm)
    with pytest.raises(ValueError):
        plant.reset(0.02)


def test_rest_is_an_exact_equilibrium():
    plant = make()
    x0 = plant.truth.position_m
    run(plant, (0.0, 0.0), 0.2)
    assert plant.truth.position_m == x0
    assert plant.truth.pressures_pa[0] == pytest.approx(plant.params.p_atm, rel=1e-9)
    assert plant.truth.extra["control_pressure_pa"] == pytest.approx(plant.params.p_sup, rel=1e-9)


# ---------------------------------------------------------------- conservation and thermodynamics


def test_air_mass_conserved_with_isolated_chambers_while_pistons_move():
    plant = make(position=-0.012, **ISOLATED)
    plant.set_chamber_state(0, plant.params.p_sup)  # chamber 1 charged, 2 vented, control at supply
    m0 = plant.chamber_masses()
    p0 = plant.chamber_pressures()
    x_path = []
    for _ in range(150):
        plant.advance(DT, (1.0, 1.0))  # commands have no effect: conductances are 0
        x_path.append(plant.truth.position_m)
        for m, mref in zip(plant.chamber_masses(), m0):
            assert abs(m - mref) <= 1e-9 * mref
    # the piston really moved (it pushes the FP into the control chamber) and pressures changed
    assert max(x_path) - (-0.012) > 0.01
    p1 = plant.chamber_pressures()
    assert abs(p1[0] - p0[0]) > 0.1 * p0[0]


def test_ideal_gas_law_holds_in_every_chamber_at_all_times():
    plant = make()
    rng = np.random.default_rng(7)
    for _ in range(40):
        u = (float(rng.integers(0, 2)), float(rng.integers(0, 2)))
        for _ in range(int(rng.integers(2, 30))):
            plant.advance(DT, u)
            assert max(ideal_gas_residuals(plant)) < 1e-12


def test_isolated_adiabatic_expansion_is_isentropic():
    """Energy equation with no flow and no wall heat: p V^kappa stays constant."""
    plant = make(position=-0.012, ha_1=0.0, ha_2=0.0, ha_c=0.0, **ISOLATED)
    plant.set_chamber_state(0, 6e5)
    pv0 = plant.chamber_pressures()[0] * plant.chamber_volumes()[0] ** physics.KAPPA_AIR
    t0 = plant.truth.temperatures_k[0]
    run(plant, (0.0, 0.0), 0.05)
    v1 = plant.chamber_volumes()[0]
    assert v1 > 1.5 * (plant.params.v1_dead)  # it expanded
    pv1 = plant.chamber_pressures()[0] * v1 ** physics.KAPPA_AIR
    assert pv1 == pytest.approx(pv0, rel=2e-4)
    assert plant.truth.temperatures_k[0] < t0 - 20.0  # expansion cooled it


def test_wall_heat_transfer_relaxes_temperature_exponentially():
    plant = make(**ISOLATED, **LOCKED)
    p = plant.params
    plant.set_chamber_state(0, 5e5, 360.0)
    m = plant.chamber_masses()[0]
    tau = m * physics.CV_AIR / p.ha_1
    run(plant, (0.0, 0.0), 0.5)
    expected = p.t_amb + (360.0 - p.t_amb) * math.exp(-0.5 / tau)
    assert plant.truth.temperatures_k[0] == pytest.approx(expected, abs=0.05 * (360.0 - expected))
    assert plant.truth.temperatures_k[0] < 359.0


def _random_commands(plant: GearboxPlant, seed: int, seconds: float):
    rng = np.random.default_rng(seed)
    t = 0.0
    while t < seconds:
        if rng.random() < 0.8:
            u = (float(rng.integers(0, 2)), float(rng.integers(0, 2)))
        else:  # proportional openings and out-of-range values (clamped)
            u = (float(rng.uniform(-0.5, 1.5)), float(rng.uniform(-0.5, 1.5)))
        for _ in range(int(rng.integers(1, 60))):
            plant.advance(DT, u)
            t += DT
            yield


def test_pressures_bounded_when_pistons_cannot_move():
    """No piston work: only flows between supply and exhaust, so no numerical overshoot."""
    plant = make(**LOCKED)
    p = plant.params
    lo, hi = p.p_atm * (1 - 1e-9), p.p_sup * (1 + 1e-9)
    for _ in _random_commands(plant, 11, 2.0):
        p1, p2, pc = plant.chamber_pressures()
        assert lo <= p1 <= hi and lo <= p2 <= hi and lo <= pc <= hi
        t1, t2, _tc = plant.chamber_temperatures()
        assert 140.0 < t1 < 450.0 and 140.0 < t2 < 450.0


@pytest.mark.parametrize("seed", [1, 2])
def test_pressures_temperatures_and_positions_sane_under_random_commands(seed):
    """With moving pistons a chamber can be compressed above supply or expanded below
    atmosphere for a moment (piston work outruns the valve), so the band is physical:
    within 20 % of [p_atm, p_sup]. Near-adiabatic exhaust from 9.5 bar cools the air
    towards 293 K * (1/9.4)^(0.4/1.4) = 154 K, so temperatures are checked in 140-450 K."""
    plant = make(seed)
    p = plant.params
    tol = 1e-12
    moved = 0.0
    for _ in _random_commands(plant, 100 + seed, 3.0):
        tr = plant.truth
        for pr in (tr.pressures_pa[0], tr.pressures_pa[1]):
            assert 0.8 * p.p_atm <= pr <= 1.2 * p.p_sup
        assert p.p_atm < tr.extra["control_pressure_pa"] < 2.5 * p.p_sup
        for t in (tr.temperatures_k[0], tr.temperatures_k[1], tr.extra["control_temperature_k"]):
            assert 140.0 < t < 450.0
        x, xf = tr.position_m, tr.extra["fp_position_m"]
        assert p.x_low - tol <= x <= p.x_high + tol
        assert -tol <= xf <= p.x_high + tol
        assert x <= xf + tol
        assert math.isfinite(tr.velocity_m_s)
        assert 0.0 <= tr.extra["valve_opening_1"] <= 1.0
        moved = max(moved, abs(x))
    assert moved > 0.01  # the sequence did shift gears


# ---------------------------------------------------------------- the three positions


def test_neutral_to_high():
    plant = make()
    run(plant, (1.0, 0.0), 0.4)
    p = plant.params
    assert abs(plant.truth.position_m - p.x_high) < 0.3e-3
    assert abs(plant.truth.extra["fp_position_m"] - p.x_high) < 0.3e-3
    assert abs(plant.truth.velocity_m_s) < 1e-3


def test_neutral_to_low_fp_stays_on_shoulder():
    plant = make()
    run(plant, (0.0, 1.0), 0.4)
    assert abs(plant.truth.position_m - plant.params.x_low) < 0.3e-3
    assert plant.truth.extra["fp_position_m"] == pytest.approx(0.0, abs=1e-9)


def test_low_to_neutral():
    plant = make()
    run(plant, (0.0, 1.0), 0.3)
    assert plant.truth.position_m < plant.params.x_low + 0.3e-3
    run(plant, (1.0, 1.0), 0.4)
    assert abs(plant.truth.position_m) < 0.5e-3
    assert abs(plant.truth.velocity_m_s) < 1e-3


def test_high_to_neutral():
    plant = make()
    run(plant, (1.0, 0.0), 0.4)
    assert plant.truth.position_m > plant.params.x_high - 0.3e-3
    run(plant, (1.0, 1.0), 0.4)
    assert abs(plant.truth.position_m) < 0.5e-3
    assert abs(plant.truth.extra["fp_position_m"]) < 0.5e-3


def test_both_vented_fp_returns_mp_from_high_side():
    """Both vented: only the FP's force acts; it pushes the MP back from x > 0, then the MP
    coasts to wherever friction and the trapped air stop it on the x <= 0 side."""
    plant = make(position=0.006)
    run(plant, (0.0, 0.0), 0.3)
    assert plant.params.x_low <= plant.truth.position_m <= 1e-9
    assert plant.truth.extra["fp_position_m"] == pytest.approx(0.0, abs=1e-9)
    x = plant.truth.position_m
    run(plant, (0.0, 0.0), 0.1)
    assert plant.truth.position_m == x  # held by friction


# ---------------------------------------------------------------- valves


def test_energise_dead_time_then_ramp():
    plant = make(**LOCKED)
    p = plant.params
    dt = 0.25e-3
    t = 0.0
    seen_rise = False
    while t < p.valve_dead_on_s + p.valve_ramp_s + 3e-3:
        plant.advance(dt, (1.0, 0.0))
        t += dt
        p1 = plant.truth.pressures_pa[0]
        if t < p.valve_dead_on_s - 1e-9:
            assert p1 == pytest.approx(p.p_atm, rel=1e-12)
            assert plant.truth.extra["valve_opening_1"] == 0.0
        elif t > p.valve_dead_on_s + 0.5e-3:
            assert p1 > p.p_atm * 1.005
            seen_rise = True
        if abs(t - (p.valve_dead_on_s + 0.5 * p.valve_ramp_s)) < 1e-9:
            assert plant.truth.extra["valve_opening_1"] == pytest.approx(0.5, abs=0.05)
    assert seen_rise
    assert plant.truth.pressures_pa[0] > 2.0 * p.p_atm
    assert plant.truth.extra["valve_opening_1"] == 1.0
    assert plant.truth.pressures_pa[1] == pytest.approx(p.p_atm)  # valve 2 untouched


def test_de_energise_dead_time():
    plant = make(**LOCKED)
    p = plant.params
    run(plant, (1.0, 0.0), 0.2)
    p_full = plant.truth.pressures_pa[0]
    assert p_full > 0.99 * p.p_sup
    dt = 0.25e-3
    t = 0.0
    while t < p.valve_dead_off_s + 3e-3:
        plant.advance(dt, (0.0, 0.0))
        t += dt
        if t < p.valve_dead_off_s - 1e-9:
            assert plant.truth.pressures_pa[0] == pytest.approx(p_full, rel=1e-6)
    assert plant.truth.pressures_pa[0] < 0.95 * p_full


def test_short_pulse_shorter_than_dead_time_difference_never_opens():
    """Energise then de-energise 0.5 ms later: the later-issued release (3 ms) takes effect
    before the pull-in (4 ms), so the valve never opens."""
    plant = make(**LOCKED)
    plant.advance(0.5e-3, (1.0, 0.0))
    for _ in range(40):
        plant.advance(0.5e-3, (0.0, 0.0))
        assert plant.truth.extra["valve_opening_1"] == 0.0
    assert plant.truth.pressures_pa[0] == pytest.approx(plant.params.p_atm, rel=1e-12)


def test_commands_are_clamped():
    a = make(**LOCKED)
    b = make(**LOCKED)
    for _ in range(30):
        a.advance(DT, (3.0, -2.0))
        b.advance(DT, (1.0, 0.0))
    assert a.truth.pressures_pa[0] == b.truth.pressures_pa[0]
    assert a.truth.extra["valve_opening_1"] == 1.0 and a.truth.extra["valve_opening_2"] == 0.0
    a.advance(DT, (float("nan"), 1.0))  # NaN counts as de-energised (vent)
    run(a, (float("nan"), 1.0), 0.01)
    assert a.truth.extra["valve_opening_1"] == 0.0 and a.truth.extra["valve_opening_2"] == 1.0


# ---------------------------------------------------------------- friction and end stops


def _stiction_plant(force_n: float) -> GearboxPlant:
    plant = make(position=-0.006, **ISOLATED)
    p = plant.params
    plant.set_chamber_state(0, p.p_atm + force_n / p.area_1)  # chamber 2 at p_atm: F = (p1 - p_atm) A1
    return plant


def test_stiction_holds_below_breakaway():
    f_s = GearboxPlantParams().mp_f_static
    plant = _stiction_plant(0.8 * f_s)
    x0 = plant.truth.position_m
    run(plant, (0.0, 0.0), 0.1)
    assert plant.truth.position_m == x0
    assert plant.truth.velocity_m_s == 0.0


def test_stiction_breaks_away_above_breakaway():
    f_s = GearboxPlantParams().mp_f_static
    plant = _stiction_plant(1.3 * f_s)
    x0 = plant.truth.position_m
    run(plant, (0.0, 0.0), 0.1)
    assert plant.truth.position_m > x0 + 1e-5


def test_coulomb_below_static_gives_stick_slip_capable_friction():
    """Once sliding, the piston keeps moving with a force between Coulomb and static that
    would not have broken it away (Stribeck drop)."""
    p0 = GearboxPlantParams()
    force = 0.5 * (p0.mp_f_static + p0.mp_f_coulomb)
    held = _stiction_plant(force)
    run(held, (0.0, 0.0), 0.05)
    assert held.truth.velocity_m_s == 0.0
    sliding = _stiction_plant(force)
    sliding._v = 0.05  # give it a push: start sliding at 5 cm/s
    run(sliding, (0.0, 0.0), 0.005)
    assert sliding.truth.position_m > -0.006 + 1e-4


def test_end_stops_are_never_passed_on_hard_slams():
    for start, charged, u in ((-0.012, 0, (1.0, 0.0)), (0.012, 1, (0.0, 1.0))):
        plant = make(position=start, restitution_stop=0.8)
        p = plant.params
        plant.set_chamber_state(charged, p.p_sup)
        vmax = 0.0
        for _ in range(int(0.3 / 0.2e-3)):
            plant.advance(0.2e-3, u)
            x = plant.truth.position_m
            assert p.x_low - 1e-12 <= x <= p.x_high + 1e-12
            assert plant.truth.extra["fp_position_m"] <= p.x_high + 1e-12
            vmax = max(vmax, abs(plant.truth.velocity_m_s))
        assert vmax > 0.3  # it really slammed


# ---------------------------------------------------------------- sensor


def test_sensor_without_noise_is_the_delayed_truth():
    plant = make(**QUIET_SENSOR, sensor_delay_s=2e-3)
    history = [plant.truth.position_m]
    moved = False
    for k in range(200):
        plant.advance(DT, (1.0, 0.0) if k < 100 else (0.0, 1.0))
        history.append(plant.truth.position_m)
        expected = history[max(0, len(history) - 3)]
        assert plant.measure() == pytest.approx(expected, abs=1e-15)
        moved = moved or abs(history[-1] - expected) > 1e-4
    assert moved


def test_sensor_default_half_millisecond_delay():
    plant = make(**QUIET_SENSOR)
    assert plant.params.sensor_delay_s == pytest.approx(0.5e-3)
    dt = 0.25e-3
    history = [plant.truth.position_m]
    for k in range(800):
        plant.advance(dt, (0.0, 1.0))
        history.append(plant.truth.position_m)
        assert plant.measure() == pytest.approx(history[max(0, len(history) - 3)], abs=1e-15)
    assert history[-1] < -0.01


def test_sensor_without_delay_equals_truth():
    plant = make(**QUIET_SENSOR, sensor_delay_s=0.0)
    for _ in range(60):
        plant.advance(DT, (0.0, 1.0))
        assert plant.measure() == plant.truth.position_m


def test_sensor_quantization():
    plant = make(sensor_noise_m=0.0)
    res = plant.params.sensor_resolution_m
    assert res > 0.0
    distinct = set()
    for _ in range(60):
        plant.advance(DT, (0.0, 1.0))
        y = plant.measure()
        q = y / res
        assert abs(q - round(q)) < 1e-6
        assert abs(y - plant.delayed_position()) <= 0.5 * res + 1e-12
        distinct.add(round(q))
    assert len(distinct) > 10


def test_sensor_noise_statistics():
    plant = make(seed=3, sensor_resolution_m=0.0, position=-0.004)
    sigma = plant.params.sensor_noise_m
    n = 20000
    ys = np.array([plant.measure() for _ in range(n)])
    assert np.std(ys) == pytest.approx(sigma, rel=0.03)
    assert abs(np.mean(ys) - (-0.004)) < 4 * sigma / math.sqrt(n)


def test_same_seed_same_sequence_different_seed_different():
    def sequence(seed):
        plant = make(seed=seed)
        out = []
        for k in range(300):
            plant.advance(DT, (1.0, 0.0) if k < 150 else (1.0, 1.0))
            out.append(plant.measure())
        return out

    a, b, c = sequence(5), sequence(5), sequence(6)
    assert a == b
    assert a != c


# ---------------------------------------------------------------- integration step handling


def test_advance_with_odd_dt_matches_whole_steps_closely():
    a = make(**QUIET_SENSOR)
    b = make(**QUIET_SENSOR)
    run(a, (0.0, 1.0), 0.06, dt=1e-3)
    run(b, (0.0, 1.0), 0.06, dt=0.6e-3)  # 12 substeps of 50 us
    assert a.truth.position_m == pytest.approx(b.truth.position_m, abs=0.1e-3)
    c = make(**QUIET_SENSOR)
    for _ in range(162):
        c.advance(0.37e-3, (0.0, 1.0))  # not a multiple of the step: 8 substeps of 46.25 us
    assert c.time_s == pytest.approx(162 * 0.37e-3)
    assert c.truth.position_m == pytest.approx(a.truth.position_m, abs=0.1e-3)


# ---------------------------------------------------------------- parameters


def test_defaults_are_self_consistent_and_documented():
    params = build(GearboxPlantParams, {}, "plant.params")
    for f in dataclasses.fields(GearboxPlantParams):
        if f.metadata["choices"] is None:  # every quantity has a unit; a keyword switch (jit) has its choices
            assert f.metadata["unit"], f.name
        else:
            assert f.default in f.metadata["choices"], f.name
        assert len(f.metadata["doc"]) > 10, f.name
    assert params.area_1 - params.area_2 < params.area_c < params.area_1


@pytest.mark.parametrize("key,value", [("area_1", -2.4e-3), ("mass_mp", 0.0), ("c_in", -1e-9),
                                       ("restitution_stop", 1.5), ("sensor_noise_m", -1.0)])
def test_out_of_range_param_names_the_key(key, value):
    with pytest.raises(ConfigError) as err:
        build(GearboxPlantParams, {key: value}, "plant.params")
    assert f"plant.params.{key}" in str(err.value)


def test_unknown_param_key_rejected():
    with pytest.raises(ConfigError) as err:
        build(GearboxPlantParams, {"area1": 1e-3}, "plant.params")
    assert "plant.params.area1" in str(err.value)


@pytest.mark.parametrize("over,word", [
    ({"area_2": 2.4e-3}, "area_2"),
    ({"area_2": 3.0e-3}, "area_2"),
    ({"area_c": 0.7e-3}, "area_c"),
    ({"area_c": 2.5e-3}, "area_c"),
    ({"x_low": 0.0}, "x_low"),
    ({"mp_f_coulomb": 70.0}, "mp_f_coulomb"),
    ({"p_sup": 0.9e5}, "p_sup"),
])
def test_cross_field_checks(over, word):
    with pytest.raises(ValueError) as err:
        GearboxPlantParams(**over)
    assert word in str(err.value)
    with pytest.raises(ConfigError) as err2:
        build(GearboxPlantParams, over, "plant.params")
    assert word in str(err2.value) and "plant.params" in str(err2.value)


def test_config_snippet_lists_every_param_and_matches_defaults():
    yaml = pytest.importorskip("yaml")
    path = Path(__file__).resolve().parents[2] / "configs" / "snippets" / "plant_gearbox.yaml"
    if not path.exists():
        pytest.skip("snippet already merged into configs/gearbox.yaml")
    section = yaml.safe_load(path.read_text())["plant"]
    assert section["type"] == "gearbox"
    assert set(section["params"]) == {f.name for f in dataclasses.fields(GearboxPlantParams)}
    assert build(GearboxPlantParams, section["params"], "plant.params") == GearboxPlantParams()
