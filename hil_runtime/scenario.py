"""Scenario files (the bench supervisor's script) and the supervisor core that plays them.

A scenario is YAML::

    steps:
      - {at_s: 0.0, request: Neutral}
      - {at_s: 0.3, request: High}
    end_s: 1.0

``request`` is a name from the setpoint signal's value table in the rig's DBC
(for the gearbox: Low / Neutral / High); ``enable`` (default true) may be given
per step to exercise the daemon's enable logic.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from .codec import TxFrame
from .errors import ConfigError


@dataclass(frozen=True)
class Step:
    at_s: float
    request: str
    value: float
    enable: bool = True


@dataclass(frozen=True)
class Scenario:
    name: str
    steps: tuple[Step, ...]
    end_s: float
    path: str | None = None


def setpoint_choices(db: Any, message: str, signal: str) -> dict[str, int]:
    sig = db.get_message_by_name(message).get_signal_by_name(signal)
    if not sig.choices:
        return {}
    return {str(name): int(value) for value, name in sorted(sig.choices.items())}


def parse_scenario(data: Any, choices: Mapping[str, int], where: str, name: str) -> Scenario:
    problems: list[str] = []
    if not isinstance(data, Mapping):
        raise ConfigError(f"{where}: expected a mapping with steps: and end_s:, got {type(data).__name__}")
    for key in data:
        if key not in ("steps", "end_s", "name"):
            problems.append(f"{where}: {key}: unknown key; valid keys: end_s, name, steps")
    steps_raw = data.get("steps")
    end_s = data.get("end_s")
    steps: list[Step] = []
    if not isinstance(steps_raw, list) or not steps_raw:
        problems.append(f"{where}: steps: required, a non-empty list of {{at_s, request}}")
        steps_raw = []
    last = -math.inf
    for i, st in enumerate(steps_raw):
        w = f"{where}: steps[{i}]"
        if not isinstance(st, Mapping):
            problems.append(f"{w}: expected a mapping {{at_s, request}}, got {st!r}")
            continue
        for key in st:
            if key not in ("at_s", "request", "enable"):
                problems.append(f"{w}.{key}: unknown key; valid keys: at_s, enable, request")
        at = st.get("at_s")
        req = st.get("request")
        en = st.get("enable", True)
        ok = True
        if isinstance(at, bool) or not isinstance(at, (int, float)) or not math.isfinite(at) or at < 0:
            problems.append(f"{w}.at_s: expected a number of seconds >= 0, got {at!r}")
            ok = False
        elif at < last:
            problems.append(f"{w}.at_s: {at} is before the previous step ({last}); steps must be in time order")
            ok = False
        if not isinstance(req, str) or req not in choices:
            problems.append(f"{w}.request: {req!r} is not a valid request; valid: {', '.join(choices)}")
            ok = False
        if not isinstance(en, bool):
            problems.append(f"{w}.enable: expected true or false, got {en!r}")
            ok = False
        if ok:
            last = float(at)
            steps.append(Step(float(at), req, float(choices[req]), en))
    if isinstance(end_s, bool) or not isinstance(end_s, (int, float)) or not math.isfinite(end_s) or end_s <= 0:
        problems.append(f"{where}: end_s: required, a number of seconds > 0, got {end_s!r}")
    elif steps and end_s <= steps[-1].at_s:
        problems.append(f"{where}: end_s: {end_s} must be after the last step ({steps[-1].at_s})")
    if problems:
        raise ConfigError(problems)
    return Scenario(str(data.get("name", name)), tuple(steps), float(end_s))


def load_scenario(path: str | Path, choices: Mapping[str, int]) -> Scenario:
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read scenario: {exc.strerror or exc}") from exc
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{p}: not valid YAML: {exc}") from exc
    sc = parse_scenario(data, choices, str(p), p.stem)
    return Scenario(sc.name, sc.steps, sc.end_s, str(p))


class Supervisor:
    """The bench supervisor node: sends the setpoint frame at its period, as the scenario says."""

    def __init__(self, config: Any, scenario: Scenario) -> None:
        sp = config.frames.setpoint
        self.tx = TxFrame(config.db, sp.message)
        self.signal = sp.signal
        self.enable_signal = sp.enable_signal
        self.period_s = sp.period_s
        self.scenario = scenario
        self._values: dict[str, float] = {self.signal: 0.0}
        if self.enable_signal:
            self._values[self.enable_signal] = 0.0
        self._next_s = 0.0
        self._i = -1

    def current(self, t_s: float) -> Step | None:
        steps = self.scenario.steps
        while self._i + 1 < len(steps) and steps[self._i + 1].at_s <= t_s + 1e-12:
            self._i += 1
        return steps[self._i] if self._i >= 0 else None

    def step(self, t_s: float) -> list[tuple[int, bytes]]:
        """Frames due at ``t_s``: the setpoint at its period, and at once when a step starts."""
        before = self._i
        st = self.current(t_s)
        if st is None:
            return []
        if t_s + 1e-12 < self._next_s and self._i == before:
            return []
        self._next_s = t_s + self.period_s
        self._values[self.signal] = st.value
        if self.enable_signal:
            self._values[self.enable_signal] = 1.0 if st.enable else 0.0
        return [(self.tx.frame_id, self.tx.encode(self._values))]
