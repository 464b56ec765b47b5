"""The daemon core: rx -> observer -> controller -> safety -> tx, one tick at a time.

No I/O, no clock: the shell (real-time daemon or SIL runner) passes the tick time
and the raw frames received since the last tick, and sends what ``tx()`` returns.
The same object therefore runs on a wall clock over SocketCAN and in virtual time
over python-can's ``virtual`` bus.

States (reported in the status frame):

* INIT: no valid position frame yet; safe output.
* READY: position fresh, observer running; safe output; waiting for an enabled,
  fresh setpoint.
* ACTIVE: the controller drives the valves.
* SAFE: stale or invalid input while ACTIVE (or before), or a controller fault;
  safe output. Leaving SAFE needs fresh inputs *and* a re-enable: the setpoint's
  enable bit seen at 0 after entering SAFE, then at 1 (DESIGN §8).
* FAULT: the observer failed (non-finite estimate); safe output until reset.

With ``frames.position.supply_signal`` the measured supply pressure goes to the
observer (``set_supply_pa``) with every valid position frame; with
``supply_min_kpa``, ``supply_low_periods`` frames in a row below it send READY or
ACTIVE to SAFE ("supply low"), and leaving SAFE waits for the supply as well.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Iterable
from typing import Any

import numpy as np

from .codec import RejectCounters, RxRouter, TxFrame
from .controllers.base import Controller, ControllerFault
from .errors import CodecError
from .observers.base import Observer


class State(enum.IntEnum):
    INIT = 0
    READY = 1
    ACTIVE = 2
    SAFE = 3
    FAULT = 4


class StateChange:
    __slots__ = ("t_s", "from_state", "to_state", "reason")

    def __init__(self, t_s: float, from_state: State, to_state: State, reason: str) -> None:
        self.t_s = t_s
        self.from_state = from_state
        self.to_state = to_state
        self.reason = reason

    def as_dict(self) -> dict[str, Any]:
        return {"t_s": round(self.t_s, 6), "from": self.from_state.name, "to": self.to_state.name, "reason": self.reason}


_SAT8 = 255


class RuntimeCore:
    """One control daemon, minus the I/O.

    :param config: a loaded :class:`hil_runtime.config.Config`.
    :param observer: the observer plugin instance.
    :param controller: the controller plugin instance.
    """

    def __init__(self, config: Any, observer: Observer, controller: Controller) -> None:
        self.config = config
        self.observer = observer
        self.controller = controller
        frames = config.frames
        db = config.db
        self.dt_s = 1.0 / config.loop.rate_hz

        self.pos_msg = frames.position.message
        self.pos_signal = frames.position.signal
        self.sp_msg = frames.setpoint.message
        self.sp_signal = frames.setpoint.signal
        self.en_signal = frames.setpoint.enable_signal
        truth_names = tuple(frames.truth.messages) if frames.truth is not None else ()
        self.router = RxRouter(db, [self.pos_msg, self.sp_msg], monitor_names=truth_names,
                               max_delta_counter=frames.max_delta_counter)
        self.counters: RejectCounters = self.router.counters
        self.pos_timeout_s = frames.position.timeout_periods * frames.position.period_s
        self.supply_signal = frames.position.supply_signal
        kpa = frames.position.supply_min_kpa
        self.supply_min_pa = -math.inf if kpa is None else kpa * 1e3
        self.supply_low_periods = frames.position.supply_low_periods
        self.sp_timeout_s = frames.setpoint.timeout_periods * frames.setpoint.period_s

        self.tx_cmd = TxFrame(db, frames.command.message)
        self.tx_status = TxFrame(db, frames.status.message)
        # monitoring only: an estimate outside the DBC range is clamped, never fatal
        self.tx_est = TxFrame(db, frames.estimate.message, saturate=True)
        self.status_every = max(1, round(frames.status.period_s / self.dt_s))
        self.est_every = max(1, round(frames.estimate.period_s / self.dt_s))

        self.outputs = controller.outputs
        self.safe_command = np.array([float(config.safe_state[name]) for name in self.outputs])
        self.command = self.safe_command.copy()
        self._cmd_values = {name: 0.0 for name in self.outputs}
        self._status_values: dict[str, float] = {}
        self._est_values: dict[str, float] = {}
        self.truth_sink = None  # callable(t_s, message_name, values) for validation recording
        pos = frames.position
        self.plausibility_window_s = pos.plausibility_window_ms * 1e-3
        self.plausibility_limit_m = None if pos.plausibility_limit_mm is None else pos.plausibility_limit_mm * 1e-3
        self.plausibility_persist_s = pos.plausibility_persist_ms * 1e-3
        self._init_plausibility()
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        self.state = State.INIT
        self.state_changes: list[StateChange] = []
        self.tick = 0
        self.t_s = 0.0
        self.pos_last_s = -math.inf
        self.sp_last_s = -math.inf
        self.z: float | None = None  # fresh measurement this tick
        self.position_m = math.nan  # last valid measured position
        self.sensor_fault = False
        self.setpoint = math.nan
        self.enable = False
        self.rearm_needed = bool(self.config.frames.setpoint.rearm_at_start)
        self.rx_ok = 0
        self.tx_count = 0
        self.stale_events = 0
        self.observer_started = False
        self.command[:] = self.safe_command
        self.pos_fresh = False
        self.sp_fresh = False
        self.supply_pa = math.nan  # last measured supply pressure (NaN: none configured / none yet)
        self.supply_low_count = 0  # consecutive position frames with the supply below supply_min
        self._restart_plausibility()

    def _goto(self, new: State, reason: str) -> None:
        if new is self.state:
            return
        self.state_changes.append(StateChange(self.t_s, self.state, new, reason))
        if new in (State.SAFE, State.FAULT):
            self.rearm_needed = True
        self.state = new

    # ------------------------------------------------------------------ stages
    def rx(self, t_s: float, frames: Iterable[tuple[int, bytes, bool]]) -> None:
        """Decode and check the frames received since the last tick."""
        self.t_s = t_s
        self.z = None
        for arbitration_id, data, is_extended in frames:
            rxf = self.router.receive(arbitration_id, data, is_extended)
            if rxf is None:
                continue
            self.rx_ok += 1
            name = rxf.name
            if rxf.monitor_only:
                if self.truth_sink is not None:
                    self.truth_sink(t_s, name, rxf.values)
                continue
            values = rxf.values
            if name == self.pos_msg:
                if values.get("SensorStatus", 0.0) != 0.0:
                    self.sensor_fault = True  # ECU says the reading is not usable
                    continue
                self.sensor_fault = False
                self.z = values[self.pos_signal]
                self.position_m = self.z
                self.pos_last_s = t_s
                if self.supply_signal is not None:
                    ps = values[self.supply_signal]
                    self.supply_pa = ps
                    self.supply_low_count = self.supply_low_count + 1 if ps < self.supply_min_pa else 0
            elif name == self.sp_msg:
                self.setpoint = values[self.sp_signal]
                self.enable = values[self.en_signal] >= 0.5
                self.sp_last_s = t_s
                if self.rearm_needed and not self.enable:
                    self.rearm_needed = False

    def observe(self) -> None:
        """Run the observer (predict every tick, update on a fresh measurement)."""
        if not self.observer_started:
            if self.z is None:
                return
        try:
            if self.z is not None and self.supply_signal is not None:
                self.observer.set_supply_pa(self.supply_pa)  # before a reset: it starts at this supply
            if not self.observer_started:
                self.observer.reset(self.z)
                self.observer_started = True
            self.observer.step(self.command, self.z, self.dt_s)
        except Exception as exc:  # noqa: BLE001 - a plugin error must never stop the loop (DESIGN §8)
            self._observer_failed(f"observer error: {type(exc).__name__}: {exc}")
            return
        est = self.observer.estimate
        if not (math.isfinite(est.position_m) and math.isfinite(est.velocity_m_s)
                and np.isfinite(est.pressures_pa).all()):
            self._observer_failed("observer estimate not finite")

    def _observer_failed(self, reason: str) -> None:
        self._goto(State.FAULT, reason)
        self.observer_started = False  # restart from the next valid measurement

    # ------------------------------------------------------------------ plausibility
    #: Position plausibility (a stuck sensor or valve: the observer expects motion the
    #: position does not show, or the reverse), from ``frames.position.plausibility_*``
    #: (the class values are the defaults). Over each window of ``plausibility_window_s``
    #: the measured displacement must match the observer's estimated velocity integrated
    #: (trapezoid) over the same window to within ``plausibility_limit_m``. Judged on the
    #: ticks with a measurement whose window has measurements on at least half its ticks;
    #: a mismatch on every judged tick for ``plausibility_persist_s`` sends READY / ACTIVE
    #: to SAFE ("position implausible: ..."). ``plausibility_limit_m = None`` switches it off.
    #: The window is counted in executed ticks and the velocity integrated over the elapsed
    #: time, so skipped (overrun) ticks widen the window instead of biasing the comparison.
    #: Gearbox, closed-loop shifts, seeds 1-6: mismatch sustained for 0.1 s <= 0.6 mm at a
    #: 1 kHz loop, <= 1.1 mm at 100 Hz; a stuck sensor or valve gives 10-250 mm.
    plausibility_window_s = 0.05
    plausibility_limit_m: float | None = 5e-3
    plausibility_persist_s = 0.1

    def _init_plausibility(self) -> None:
        n = max(2, round(self.plausibility_window_s / self.dt_s))  # 1 tick could never be judged
        self._pl_n = n
        self._pl_z = [math.nan] * n  # ring by tick: measured position n ticks ago (NaN: none)
        self._pl_int = [0.0] * n  # ... and the integrated estimated velocity then
        self._pl_has = [0] * n  # ... and whether that tick had a measurement
        self._pl_t = [0.0] * n  # ... and its time
        self._pl_running = True
        self._restart_plausibility()

    def _restart_plausibility(self) -> None:
        if not self._pl_running:
            return
        self._pl_running = False
        for i in range(self._pl_n):
            self._pl_z[i] = math.nan
            self._pl_int[i] = 0.0
            self._pl_has[i] = 0
        self._pl_count = 0  # ticks with a measurement in the window
        self._pl_sum = 0.0  # estimated velocity integrated since the restart, m
        self._pl_v = math.nan  # last estimated velocity
        self._pl_last_t = math.nan  # time of the last tick (the integration uses elapsed time: overruns)
        self._pl_since = math.nan  # when the present mismatch began (NaN: none)
        self.position_mismatch_m = 0.0  # last judged (measured - integrated) displacement
        self._pl_moved = 0.0
        self._pl_span = 0.0

    def _position_implausible(self) -> bool:
        """One tick of the plausibility check (see the class attributes); True: go SAFE."""
        if self.plausibility_limit_m is None:
            return False
        if not self.observer_started or self.state not in (State.READY, State.ACTIVE):
            self._restart_plausibility()
            return False
        self._pl_running = True
        v = self.observer.estimate.velocity_m_s
        t = self.t_s
        if self._pl_v == self._pl_v:
            self._pl_sum += 0.5 * (self._pl_v + v) * (t - self._pl_last_t)
        self._pl_v = v
        self._pl_last_t = t
        i = self.tick % self._pl_n
        self._pl_count -= self._pl_has[i]
        z = self.z
        if z is None:
            self._pl_z[i] = math.nan
            self._pl_has[i] = 0
            return False
        z0 = self._pl_z[i]
        judged = z0 == z0 and 2 * self._pl_count >= self._pl_n
        if judged:
            self._pl_moved = z - z0
            self._pl_span = t - self._pl_t[i]
            self.position_mismatch_m = self._pl_moved - (self._pl_sum - self._pl_int[i])
        self._pl_z[i] = z
        self._pl_int[i] = self._pl_sum
        self._pl_t[i] = t
        self._pl_has[i] = 1
        self._pl_count += 1
        if not judged:
            return False
        if abs(self.position_mismatch_m) <= self.plausibility_limit_m:
            self._pl_since = math.nan
            return False
        if self._pl_since != self._pl_since:
            self._pl_since = t
        return t - self._pl_since >= self.plausibility_persist_s - 1e-9

    def _implausible_reason(self) -> str:
        moved = self._pl_moved
        return (f"position implausible: moved {moved * 1e3:+.1f} mm in {self._pl_span * 1e3:.0f} ms, "
                f"the observer's velocity gives {(moved - self.position_mismatch_m) * 1e3:+.1f} mm")

    def control(self) -> None:
        """Freshness and state machine, then the controller or the safe output."""
        t = self.t_s
        pos_fresh = (t - self.pos_last_s) <= self.pos_timeout_s + 1e-9
        sp_fresh = (t - self.sp_last_s) <= self.sp_timeout_s + 1e-9
        if self.pos_fresh and not pos_fresh:
            self.stale_events += 1
            # the estimate has run open loop for a whole timeout: restart it from the next sample
            self.observer_started = False
        if self.sp_fresh and not sp_fresh:
            self.stale_events += 1
        self.pos_fresh, self.sp_fresh = pos_fresh, sp_fresh
        supply_low = self.supply_low_count >= self.supply_low_periods
        implausible = self._position_implausible()
        s = self.state
        if s is State.INIT:
            if self.observer_started:
                self._goto(State.READY, "first valid position")
        elif s is State.READY:
            reason = self._input_fault(pos_fresh, supply_low, implausible)
            if reason is not None:
                self._goto(State.SAFE, reason)
        elif s is State.ACTIVE:
            reason = self._input_fault(pos_fresh, supply_low, implausible)
            if reason is not None:
                self._goto(State.SAFE, reason)
            elif not sp_fresh:
                self._goto(State.SAFE, "setpoint stale")
            elif not self.enable:
                self._goto(State.READY, "disabled by setpoint")
        elif s in (State.SAFE, State.FAULT):
            if self.observer_started and pos_fresh and sp_fresh and not self.rearm_needed and not supply_low:
                self._goto(State.READY, "inputs fresh, re-armed")
        if self.state is State.READY and pos_fresh and sp_fresh and self.enable and not self.rearm_needed \
                and self.observer_started and not supply_low:
            try:
                self.controller.reset(self.setpoint, self.observer.estimate)
            except Exception as exc:  # noqa: BLE001 - see observe()
                self._goto(State.SAFE, f"controller fault: {type(exc).__name__}: {exc}")
            else:
                self._goto(State.ACTIVE, "enabled")
        if self.state is State.ACTIVE:
            try:
                cmd = self.controller.step(self.setpoint, self.observer.estimate, self.dt_s)
            except ControllerFault as exc:
                self._goto(State.SAFE, f"controller fault: {exc}")
            except Exception as exc:  # noqa: BLE001 - see observe()
                self._goto(State.SAFE, f"controller fault: {type(exc).__name__}: {exc}")
            else:
                self.command[:] = cmd
                return
        self.command[:] = self.safe_command

    def _input_fault(self, pos_fresh: bool, supply_low: bool, implausible: bool) -> str | None:
        """Why READY / ACTIVE must go SAFE on the measurement side this tick (None: it need not)."""
        if not pos_fresh:
            return "sensor fault" if self.sensor_fault else "position stale"
        if supply_low:
            return "supply low"
        if implausible:
            return self._implausible_reason()
        return None

    def tx(self) -> list[tuple[int, bytes]]:
        """Frames to send this tick: command always, status and estimate at their rates."""
        out = []
        for i, name in enumerate(self.outputs):
            self._cmd_values[name] = float(self.command[i])
        try:
            data = self.tx_cmd.encode(self._cmd_values)
        except CodecError as exc:  # a command the DBC cannot carry: never send it, go safe
            self._goto(State.SAFE, f"command not encodable: {exc}")
            self.command[:] = self.safe_command
            for i, name in enumerate(self.outputs):
                self._cmd_values[name] = float(self.command[i])
            data = self.tx_cmd.encode(self._cmd_values)
        out.append((self.tx_cmd.frame_id, data))
        if self.tick % self.status_every == 0:
            out.append((self.tx_status.frame_id, self.tx_status.encode(self.status_values())))
        if self.tick % self.est_every == 0 and self.observer_started:
            out.append((self.tx_est.frame_id, self.tx_est.encode(self.estimate_values())))
        self.tick += 1
        self.tx_count += len(out)
        return out

    def bus_fault(self, reason: str) -> None:
        """The shell lost the bus (interface down, sends failing, bus-off): SAFE now, safe output.

        No I/O here: the shell owns the bus, re-opens it and keeps calling the stages. Leaving
        SAFE then needs fresh inputs and a re-enable, as after any SAFE. FAULT stays FAULT.
        """
        if self.state is not State.FAULT:
            self._goto(State.SAFE, f"bus fault: {reason}")
        self.rearm_needed = True  # also when already SAFE with Enable seen 0: a new fault, a new re-enable
        self.command[:] = self.safe_command

    def shutdown(self, reason: str) -> list[tuple[int, bytes]]:
        """Go to SAFE and return the frames that announce it: the safe command and a status frame.

        Called once on the way out (signal, duration reached, error), whatever the tick
        counters say, so the last status on the bus is always SAFE.
        """
        self._goto(State.SAFE, reason)
        self.command[:] = self.safe_command
        for i, name in enumerate(self.outputs):
            self._cmd_values[name] = float(self.command[i])
        out = [(self.tx_cmd.frame_id, self.tx_cmd.encode(self._cmd_values)),
               (self.tx_status.frame_id, self.tx_status.encode(self.status_values()))]
        self.tx_count += len(out)
        return out

    def step(self, t_s: float, frames: Iterable[tuple[int, bytes, bool]]) -> list[tuple[int, bytes]]:
        self.rx(t_s, frames)
        self.observe()
        self.control()
        return self.tx()

    # ------------------------------------------------------------------ frames
    missed_ticks = 0  # set by the shell (the core has no clock)
    logging_degraded = False

    def status_values(self) -> dict[str, float]:
        c = self.counters
        v = self._status_values
        v["State"] = int(self.state)
        sp = self.setpoint
        v["TargetGear"] = int(sp) if (self.state is State.ACTIVE and math.isfinite(sp)) else 3
        v["PositionFresh"] = int(self.pos_fresh)
        v["SetpointFresh"] = int(self.sp_fresh)
        v["LoggingDegraded"] = int(self.logging_degraded)
        v["RejectedCrc"] = min(c.crc, _SAT8)
        v["RejectedCounter"] = min(c.counter, _SAT8)
        v["RejectedLength"] = min(c.length, _SAT8)
        v["RejectedRange"] = min(c.range, _SAT8)
        v["RejectedUnknown"] = min(c.unknown, _SAT8)
        v["MissedTicks"] = min(self.missed_ticks, _SAT8)
        return v

    def estimate_values(self) -> dict[str, float]:
        est = self.observer.estimate
        v = self._est_values
        v["EstPressure1"] = _clip(float(est.pressures_pa[0]), 0.0, 1.3e6)
        v["EstPressure2"] = _clip(float(est.pressures_pa[1]), 0.0, 1.3e6)
        v["EstVelocity"] = _clip(est.velocity_m_s, -3.2, 3.2)
        v["EstPosition"] = _clip(est.position_m, -0.03, 0.03)
        return v

    def summary(self) -> dict[str, Any]:
        return {
            "rx": self.rx_ok + self.counters.total,
            "tx": self.tx_count,
            "rejected": self.counters.as_dict(),
            "stale_events": self.stale_events,
        }


def _clip(v: float, lo: float, hi: float) -> float:
    if v != v:  # NaN
        return 0.0
    return lo if v < lo else hi if v > hi else v
