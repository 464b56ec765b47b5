"""Controller plugin base (template method: ``step`` checks and clamps, ``_step`` decides).

Contract (checked for every registered controller by tests/unit/test_contracts.py):

* ``Params``: a schema dataclass built from the YAML's ``controller.params``,
  passed to ``__init__`` with the nominal step ``dt_s``; gains are computed there.
* ``outputs``: command channel names (DBC signal names of the valve-command
  message), ``output_min`` / ``output_max``: their limits (0/1 for solenoids,
  volts for servo valves). ``discrete``: True if outputs are on/off states.
* ``reset(reference, estimate)``: restart from the measured state so nothing jumps.
* ``step(reference, estimate, dt_s)`` returns the command array (the same
  preallocated array every call), clamped to the limits; a non-finite output
  raises :class:`ControllerFault`, which the daemon turns into its safe state.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import Any, ClassVar

import numpy as np

from ..errors import HilError
from ..observers.base import Estimate


class ControllerFault(HilError, ArithmeticError):
    """The controller produced an unusable command (NaN/inf)."""


class Controller(ABC):
    Params: ClassVar[type]
    outputs: ClassVar[tuple[str, ...]]
    output_min: ClassVar[tuple[float, ...]]
    output_max: ClassVar[tuple[float, ...]]
    discrete: ClassVar[bool] = False

    def __init__(self, params: Any, dt_s: float) -> None:
        self.params = params
        self.dt_s = float(dt_s)
        self.command = np.zeros(len(self.outputs))
        self._lo = np.asarray(self.output_min, dtype=float)
        self._hi = np.asarray(self.output_max, dtype=float)

    def reset(self, reference: float, estimate: Estimate) -> None:
        self.command[:] = 0.0
        self._reset(reference, estimate)

    def step(self, reference: float, estimate: Estimate, dt_s: float) -> np.ndarray:
        self._step(reference, estimate, dt_s, self.command)
        cmd = self.command
        for i in range(cmd.shape[0]):
            v = cmd[i]
            if not math.isfinite(v):
                raise ControllerFault(f"{type(self).__name__}: output {self.outputs[i]} is {v}")
            if v < self._lo[i]:
                cmd[i] = self._lo[i]
            elif v > self._hi[i]:
                cmd[i] = self._hi[i]
        return cmd

    def _reset(self, reference: float, estimate: Estimate) -> None:
        """Hook: restart internal states (integrators, phases) from the estimate."""

    @abstractmethod
    def _step(self, reference: float, estimate: Estimate, dt_s: float, out: np.ndarray) -> None:
        """Write the command into ``out`` (in ``outputs`` order)."""
