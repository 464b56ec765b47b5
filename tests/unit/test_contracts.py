"""One contract, run over every registered observer, controller and plant (STYLE habit 7)."""

import dataclasses
import math

import numpy as np
import pytest

from hil_runtime import registry
from hil_runtime.observers.base import Estimate
from hil_runtime.params import build, describe


def _classes(kind):
    return [pytest.param(registry.resolve(kind, name), id=name) for name in registry.valid_names(kind)]


def _every_field_documented(cls):
    for name, _type, _default, _unit, doc in describe(cls.Params):
        assert doc, f"{cls.__name__}.Params.{name} has no doc"


@pytest.mark.parametrize("cls", _classes("observer"))
def test_observer_contract(cls):
    assert dataclasses.is_dataclass(cls.Params)
    _every_field_documented(cls)
    obs = cls(build(cls.Params, {}, "observer.params"), 0.001)
    assert isinstance(cls.inputs, tuple) and cls.inputs
    obs.reset(0.0)
    est = obs.estimate
    assert isinstance(est, Estimate)
    u = [1.0] * len(cls.inputs)
    for k in range(50):
        obs.step(u, 0.0 if k % 2 else None, 0.001)
    assert obs.estimate is est  # updated in place, never replaced
    assert math.isfinite(est.position_m) and math.isfinite(est.velocity_m_s)
    assert np.all(np.isfinite(est.pressures_pa))


@pytest.mark.parametrize("cls", _classes("controller"))
def test_controller_contract(cls):
    assert dataclasses.is_dataclass(cls.Params)
    _every_field_documented(cls)
    ctrl = cls(build(cls.Params, {}, "controller.params"), 0.001)
    assert len(cls.outputs) == len(cls.output_min) == len(cls.output_max)
    est = Estimate()
    est.pressures_pa[:] = 101325.0
    ctrl.reset(1.0, est)
    out = ctrl.step(1.0, est, 0.001)
    assert out is ctrl.step(2.0, est, 0.001)  # the same preallocated array
    assert np.all(out >= np.asarray(cls.output_min)) and np.all(out <= np.asarray(cls.output_max))


@pytest.mark.parametrize("cls", _classes("plant"))
def test_plant_contract(cls):
    assert dataclasses.is_dataclass(cls.Params)
    _every_field_documented(cls)
    plant = cls(build(cls.Params, {}, "plant.params"), np.random.default_rng(0))
    assert isinstance(cls.inputs, tuple) and cls.inputs
    plant.reset(0.0)
    truth = plant.truth
    for _ in range(20):
        plant.advance(0.001, [1.0] * len(cls.inputs))
    assert plant.time_s == pytest.approx(0.02)
    assert plant.truth is truth
    assert math.isfinite(plant.measure())
    assert np.all(np.isfinite(truth.pressures_pa)) and np.all(truth.pressures_pa > 0)


@pytest.mark.parametrize("kind", ["observer", "controller", "plant"])
def test_unknown_plugin_name_lists_valid_ones(kind):
    from hil_runtime.errors import PluginError

    with pytest.raises(PluginError) as ei:
        registry.resolve(kind, "no_such_plugin")
    for name in registry.valid_names(kind):
        assert name in str(ei.value)
