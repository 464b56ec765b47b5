"""Controller plugin base (template method: ``step`` checks and clamps, ``_step`` decides).

Contract (checked for every registered controller by tests/unit/test_contracts.py):

* ``Params``: a schema dataclass built from the YAML's ``controller.params``,
  passed to ``__init__`` with the nominal step ``dt_s``; gains are computed there.
* ``outputs``: command channel names (DBC signal names of the valve-command
  message), ``output_min`` / ``output_max``: their limits (0/1 for solenoids,
  volts for servo valves). ``discrete``: True if outputs are on/off states.
* ``reset(reference, estimate)``: restart from the measured state so nothing jumps.
* ``step(reference, estimate, dt_s)`` returns the command (the same preallocated
  list of floats every call, in ``outputs`` order), clamped to the limits; a
  non-finite output raises :class:`ControllerFault`, which the daemon turns into its
  safe state. ``_step`` writes floats into that list; it runs every tick of the hot
  path, so it should make no objects (no numpy element reads, no new containers).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import Any, ClassVar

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
        self._n = len(self.outputs)
        self.command: list[float] = [0.0] * self._n
        self._lo = tuple(float(v) for v in self.output_min)
        self._hi = tuple(float(v) for v in self.output_max)

    def reset(self, reference: float, estimate: Estimate) -> None:
        cmd = self.command
        for i in range(self._n):
            cmd[i] = 0.0
        self._reset(reference, estimate)

    def step(self, reference: float, estimate: Estimate, dt_s: float) -> list[float]:
        cmd = self.command
        self._step(reference, estimate, dt_s, cmd)
        i = 0
        n = self._n
        while i < n:  # (a while loop: a for loop would make an iterator object per call)
            v = float(cmd[i])
            if not math.isfinite(v):
                raise ControllerFault(f"{type(self).__name__}: output {self.outputs[i]} is {v}")
            lo = self._lo[i]
            hi = self._hi[i]
            cmd[i] = lo if v < lo else hi if v > hi else v
            i += 1
        return cmd

    def _reset(self, reference: float, estimate: Estimate) -> None:
        """Hook: restart internal states (integrators, phases) from the estimate."""

    @abstractmethod
    def _step(self, reference: float, estimate: Estimate, dt_s: float, out: list[float]) -> None:
        """Write the command into ``out`` (in ``outputs`` order)."""
