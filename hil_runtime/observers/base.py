"""Observer plugin base: estimates the actuator state from valve commands and position.

Contract (checked for every registered observer by tests/unit/test_contracts.py):

* ``Params``: a schema dataclass (:mod:`hil_runtime.params`), built from the YAML's
  ``observer.params`` and passed to ``__init__`` with the nominal step ``dt_s``.
  Gains, matrices and buffers are made in ``__init__``, never in ``step``.
* ``inputs``: the command channels it reads, in order (DBC signal names of the
  valve-command message), e.g. ``("Solenoid1", "Solenoid2")``.
* ``reset(position_m)`` starts from rest at a measured position.
* ``step(u, z, dt_s)`` predicts over ``dt_s`` with command ``u`` (a float
  sequence in ``inputs`` order: 0/1 for solenoids, volts for servo valves) and
  then, unless ``z is None`` (no fresh measurement this tick), updates with the
  measured position ``z`` (m).
* ``estimate``: a preallocated :class:`Estimate`, updated in place by ``step``.
* ``set_supply_pa(p)``: the measured supply pressure (Pa, absolute), given before
  ``reset``/``step`` with each fresh position frame when the rig measures it
  (``frames.position.supply_signal``); the default ignores it.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np


class Estimate:
    """What every observer publishes. SI units. Updated in place (no per-tick allocation)."""

    __slots__ = ("position_m", "velocity_m_s", "pressures_pa", "supply_pa", "valid")

    def __init__(self, n_chambers: int = 2) -> None:
        self.position_m = 0.0
        self.velocity_m_s = 0.0
        self.pressures_pa = np.zeros(n_chambers)
        self.supply_pa = float("nan")  # measured supply pressure the estimate is based on (NaN: none)
        self.valid = False


class Observer(ABC):
    Params: ClassVar[type]
    inputs: ClassVar[tuple[str, ...]]

    def __init__(self, params: Any, dt_s: float) -> None:
        self.params = params
        self.dt_s = float(dt_s)
        self.estimate = Estimate()

    @abstractmethod
    def reset(self, position_m: float) -> None: ...

    @abstractmethod
    def step(self, u: Sequence[float], z: float | None, dt_s: float) -> None: ...

    def set_supply_pa(self, pressure_pa: float) -> None:
        """A fresh supply-pressure measurement (Pa, absolute); ignored unless overridden."""
