"""Small stand-in plugins for config tests (the real ones are written elsewhere).

Registered temporarily by tests/unit/test_config.py (monkeypatched registry tables),
so config validation is tested without depending on the real observer/controller/plant.
"""

from __future__ import annotations

import dataclasses

from hil_runtime.controllers.base import Controller
from hil_runtime.observers.base import Observer
from hil_runtime.params import param
from sim_ecu.plants.base import Plant


@dataclasses.dataclass
class FakeObserverParams:
    supply_pressure_bar: float = param(9.5, unit="bar", min=1.0, max=20.0, doc="supply pressure")
    position_noise_mm: float = param(0.01, unit="mm", min=0.0, doc="measurement noise std")


class FakeObserver(Observer):
    Params = FakeObserverParams
    inputs = ("Solenoid1", "Solenoid2")

    def reset(self, position_m):  # pragma: no cover - never run
        pass

    def step(self, u, z, dt_s):  # pragma: no cover
        pass


class FakeObserverWrongInput(FakeObserver):
    inputs = ("Solenoid1", "ServoVoltage")


@dataclasses.dataclass
class FakeControllerParams:
    deadband_mm: float = param(0.2, unit="mm", min=0.0, doc="position deadband")
    gear_positions_mm: list[float] = param(default_factory=lambda: [-12.0, 0.0, 12.0], unit="mm", doc="Low, Neutral, High")


class FakeController(Controller):
    Params = FakeControllerParams
    outputs = ("Solenoid1", "Solenoid2")
    output_min = (0.0, 0.0)
    output_max = (1.0, 1.0)
    discrete = True

    def _step(self, reference, estimate, dt_s, out):  # pragma: no cover
        out[:] = 0.0


class FakeControllerWrongOutput(FakeController):
    outputs = ("Solenoid1", "Solenoid3")


class FakeContinuousController(FakeController):
    """Proportional outputs in [0, 0.5] (to test safe_state range checks on non-discrete outputs)."""

    output_max = (0.5, 0.5)
    discrete = False


@dataclasses.dataclass
class FakePlantParams:
    stroke_mm: float = param(12.0, unit="mm", min=1.0, doc="end stop distance from Neutral")


class FakePlant(Plant):
    Params = FakePlantParams
    inputs = ("Solenoid1", "Solenoid2")

    def reset(self, position_m=None):  # pragma: no cover
        pass

    def advance(self, dt_s, u):  # pragma: no cover
        pass

    def measure(self):  # pragma: no cover
        return 0.0


class FakePlantWrongInput(FakePlant):
    inputs = ("Solenoid9",)


class NoParams:
    """A registered class without a Params schema."""

    inputs = ("Solenoid1",)
