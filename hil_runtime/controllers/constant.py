"""Open-loop controller: a fixed command, for valve tests and bring-up on a bench."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..observers.base import Estimate
from ..params import param
from .base import Controller


@dataclass
class ConstantParams:
    solenoid1: float = param(0.0, min=0.0, max=1.0, doc="command of Solenoid1 (0 vent, 1 supply)")
    solenoid2: float = param(0.0, min=0.0, max=1.0, doc="command of Solenoid2 (0 vent, 1 supply)")


class ConstantOutput(Controller):
    Params = ConstantParams
    outputs = ("Solenoid1", "Solenoid2")
    output_min = (0.0, 0.0)
    output_max = (1.0, 1.0)
    discrete = True

    def _step(self, reference: float, estimate: Estimate, dt_s: float, out: np.ndarray) -> None:
        out[0] = self.params.solenoid1
        out[1] = self.params.solenoid2
