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
import struct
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
# the states as module globals: looking a member up on the Enum class makes an object in CPython 3.11
_INIT, _READY, _ACTIVE, _SAFE, _FAULT = State.INIT, State.READY, State.ACTIVE, State.SAFE, State.FAULT


_F64 = struct.Struct("=d")


class TxSlot:
    """One frame the core sends: its id and its payload buffer, encoded in place each time.

    ``buf[offset:offset + length]`` is the payload. By default ``buf`` is the slot's own
    ``bytearray(length)``; a shell can :meth:`RuntimeCore.set_tx_buffer` its own (e.g. the
    data field of a SocketCAN ``can_frame`` it sends as is), so no byte is copied.
    """

    __slots__ = ("frame_id", "length", "buf", "offset", "tx")

    def __init__(self, tx: TxFrame) -> None:
        self.tx = tx
        self.frame_id = tx.frame_id
        self.length = tx.length
        self.buf = bytearray(tx.length)
        self.offset = 0

    @property
    def data(self) -> bytes:
        """A copy of the payload last encoded."""
        return bytes(self.buf[self.offset:self.offset + self.length])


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
        self._n_out = len(self.outputs)
        self.safe_command = np.array([float(config.safe_state[name]) for name in self.outputs])
        self._safe_u = tuple(float(v) for v in self.safe_command)
        #: the command of this tick (numpy, for readers); the hot path works on :attr:`u`
        self.command = self.safe_command.copy()
        #: the same command as a list of floats: what the observer is given (no numpy reads)
        self.u: list[float] = list(self._safe_u)
        # numbers cross between numpy arrays and floats through memoryviews made once (a numpy
        # buffer export, or reading an element, makes objects every time)
        self._command_mv = memoryview(self.command)
        self._offsets = tuple(8 * i for i in range(max(self._n_out, len(observer.estimate.pressures_pa))))
        self._p_struct = struct.Struct(f"={len(observer.estimate.pressures_pa)}d")
        self._watch_pressures(observer.estimate)
        # the frames each tick sends (tx_into): prebuilt tuples, so choosing them makes nothing
        self.slot_cmd = TxSlot(self.tx_cmd)
        self.slot_status = TxSlot(self.tx_status)
        self.slot_est = TxSlot(self.tx_est)
        self._sends = ((self.slot_cmd,), (self.slot_cmd, self.slot_status), (self.slot_cmd, self.slot_est),
                       (self.slot_cmd, self.slot_status, self.slot_est))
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
        self.state = _INIT
        self.state_changes: list[StateChange] = []
        self._tick_n = 0.0  # ticks so far (floats: += 1.0 makes no object, an int above 256 would)
        self._status_left = 0  # ticks until the next status frame (0: this tick)
        self._est_left = 0
        self._pl_i = 0  # the plausibility ring's slot of this tick
        self.t_s = 0.0
        self.pos_last_s = -math.inf
        self.sp_last_s = -math.inf
        self.z: float | None = None  # fresh measurement this tick
        self.position_m = math.nan  # last valid measured position
        self.sensor_fault = False
        self.setpoint = math.nan
        self.enable = False
        self.rearm_needed = bool(self.config.frames.setpoint.rearm_at_start)
        self._rx_ok_n = 0.0
        self._tx_n = 0.0
        self.stale_events = 0
        self.observer_started = False
        self._set_command(self._safe_u)
        self.pos_fresh = False
        self.sp_fresh = False
        self.supply_pa = math.nan  # last measured supply pressure (NaN: none configured / none yet)
        self.supply_low_count = 0  # consecutive position frames with the supply below supply_min
        self._restart_plausibility()

    @property
    def tick(self) -> int:
        """Ticks done (``tx`` calls)."""
        return int(self._tick_n)

    @property
    def rx_ok(self) -> int:
        """Frames accepted."""
        return int(self._rx_ok_n)

    @rx_ok.setter
    def rx_ok(self, n: int) -> None:
        self._rx_ok_n = float(n)

    @property
    def tx_count(self) -> int:
        """Frames encoded for sending."""
        return int(self._tx_n)

    @tx_count.setter
    def tx_count(self, n: int) -> None:
        self._tx_n = float(n)

    def _set_command(self, values: Any) -> None:
        """This tick's command: :attr:`u` (floats) and :attr:`command` (numpy), element by element."""
        u = self.u
        mv = self._command_mv
        off = self._offsets
        i = 0
        n = self._n_out
        while i < n:  # (while, not for: a for loop makes an iterator object)
            v = float(values[i])
            u[i] = v
            _F64.pack_into(mv, off[i], v)
            i += 1

    def _watch_pressures(self, est: Any) -> None:
        arr = est.pressures_pa
        self._p_arr = arr
        self._p_mv = memoryview(arr) if isinstance(arr, np.ndarray) and arr.dtype == np.float64 \
            and arr.flags.c_contiguous else None
        self._n_p = len(arr)

    def _pressures(self) -> Any:
        """The estimated pressures as floats (a tuple, no numpy element objects)."""
        est = self.observer.estimate
        if est.pressures_pa is not self._p_arr or self._n_p != self._p_struct.size // 8:
            self._watch_pressures(est)  # an observer replaced its array: watch the new one
            self._p_struct = struct.Struct(f"={self._n_p}d")
        if self._p_mv is None:
            return tuple(float(v) for v in est.pressures_pa)
        return self._p_struct.unpack_from(self._p_mv)

    def _goto(self, new: State, reason: str) -> None:
        if new is self.state:
            return
        self.state_changes.append(StateChange(self.t_s, self.state, new, reason))
        if new in (_SAFE, _FAULT):
            self.rearm_needed = True
        self.state = new

    # ------------------------------------------------------------------ stages
    def rx(self, t_s: float, frames: Iterable[tuple[int, bytes, bool]]) -> None:
        """Decode and check the frames received since the last tick (``(id, payload, is_extended)``)."""
        self.rx_begin(t_s)
        receive = self.router.receive
        for arbitration_id, data, is_extended in frames:
            rxf = receive(arbitration_id, data, is_extended)
            if rxf is not None:
                self._accept(rxf)

    def rx_begin(self, t_s: float) -> None:
        """Start this tick's receive stage (then :meth:`rx_frame` per frame): ``rx`` in parts,
        for a shell that checks frames in its receive buffers."""
        self.t_s = t_s
        self.z = None

    def rx_frame(self, arbitration_id: int, buf: bytes | bytearray, offset: int, length: int) -> None:
        """One standard-id frame whose payload is ``buf[offset:offset + length]``, checked in
        place (no object is made for an accepted hot frame)."""
        rxf = self.router.receive_at(arbitration_id, buf, offset, length)
        if rxf is not None:
            self._accept(rxf)

    def _accept(self, rxf: Any) -> None:
        self._rx_ok_n += 1.0
        t_s = self.t_s
        name = rxf.name
        if rxf.monitor_only:
            if self.truth_sink is not None:
                self.truth_sink(t_s, name, rxf.values)
            return
        values = rxf.values
        if name == self.pos_msg:
            if values.get("SensorStatus", 0.0) != 0.0:
                self.sensor_fault = True  # ECU says the reading is not usable
                return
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
            self.observer.step(self.u, self.z, self.dt_s)
        except Exception as exc:  # noqa: BLE001 - a plugin error must never stop the loop (DESIGN §8)
            self._observer_failed(f"observer error: {type(exc).__name__}: {exc}")
            return
        est = self.observer.estimate
        finite = math.isfinite(est.position_m) and math.isfinite(est.velocity_m_s)
        if finite:
            p = self._pressures()
            i = 0
            while i < self._n_p:
                if not math.isfinite(p[i]):
                    finite = False
                i += 1
        if not finite:
            self._observer_failed("observer estimate not finite")

    def _observer_failed(self, reason: str) -> None:
        self._goto(_FAULT, reason)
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
        if not self.observer_started or self.state not in (_READY, _ACTIVE):
            self._restart_plausibility()
            return False
        self._pl_running = True
        v = self.observer.estimate.velocity_m_s
        t = self.t_s
        if self._pl_v == self._pl_v:
            self._pl_sum += 0.5 * (self._pl_v + v) * (t - self._pl_last_t)
        self._pl_v = v
        self._pl_last_t = t
        i = self._pl_i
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
        if s is _INIT:
            if self.observer_started:
                self._goto(_READY, "first valid position")
        elif s is _READY:
            reason = self._input_fault(pos_fresh, supply_low, implausible)
            if reason is not None:
                self._goto(_SAFE, reason)
        elif s is _ACTIVE:
            reason = self._input_fault(pos_fresh, supply_low, implausible)
            if reason is not None:
                self._goto(_SAFE, reason)
            elif not sp_fresh:
                self._goto(_SAFE, "setpoint stale")
            elif not self.enable:
                self._goto(_READY, "disabled by setpoint")
        elif s in (_SAFE, _FAULT):
            if self.observer_started and pos_fresh and sp_fresh and not self.rearm_needed and not supply_low:
                self._goto(_READY, "inputs fresh, re-armed")
        if self.state is _READY and pos_fresh and sp_fresh and self.enable and not self.rearm_needed \
                and self.observer_started and not supply_low:
            try:
                self.controller.reset(self.setpoint, self.observer.estimate)
            except Exception as exc:  # noqa: BLE001 - see observe()
                self._goto(_SAFE, f"controller fault: {type(exc).__name__}: {exc}")
            else:
                self._goto(_ACTIVE, "enabled")
        if self.state is _ACTIVE:
            try:
                cmd = self.controller.step(self.setpoint, self.observer.estimate, self.dt_s)
            except ControllerFault as exc:
                self._goto(_SAFE, f"controller fault: {exc}")
            except Exception as exc:  # noqa: BLE001 - see observe()
                self._goto(_SAFE, f"controller fault: {type(exc).__name__}: {exc}")
            else:
                self._set_command(cmd)
                return
        self._set_command(self._safe_u)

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
        """Frames to send this tick: command always, status and estimate at their rates,
        as new ``(id, payload bytes)`` pairs (see :meth:`tx_into` for the in-place form)."""
        return [(s.frame_id, s.data) for s in self.tx_into()]

    def tx_into(self) -> tuple[TxSlot, ...]:
        """Encode this tick's frames in place; the slots to send, in order (a prebuilt tuple:
        command always, status and estimate at their rates). Makes no object per tick."""
        self._fill_cmd_values()
        slot = self.slot_cmd
        try:
            self.tx_cmd.encode_into(self._cmd_values, slot.buf, slot.offset)
        except CodecError as exc:  # a command the DBC cannot carry: never send it, go safe
            self._goto(_SAFE, f"command not encodable: {exc}")
            self._set_command(self._safe_u)
            self._fill_cmd_values()
            self.tx_cmd.encode_into(self._cmd_values, slot.buf, slot.offset)
        k = 0
        if self._status_left == 0:
            slot = self.slot_status
            self.tx_status.encode_into(self.status_values(), slot.buf, slot.offset)
            self._status_left = self.status_every
            k = 1
        self._status_left -= 1
        if self._est_left == 0:
            self._est_left = self.est_every
            if self.observer_started:
                slot = self.slot_est
                self.tx_est.encode_into(self.estimate_values(), slot.buf, slot.offset)
                k += 2
        self._est_left -= 1
        self._tick_n += 1.0
        self._pl_i += 1
        if self._pl_i == self._pl_n:
            self._pl_i = 0
        self._tx_n += 1.0 if k == 0 else 2.0 if k < 3 else 3.0
        return self._sends[k]

    def set_tx_buffer(self, slot: TxSlot, buf: bytearray, offset: int) -> None:
        """Encode ``slot``'s payload into ``buf[offset:offset + slot.length]`` from now on."""
        if offset < 0 or offset + slot.length > len(buf):
            raise ValueError(f"{slot.tx.name}: buffer of {len(buf)} bytes cannot hold {slot.length} at {offset}")
        slot.buf = buf
        slot.offset = offset

    def _fill_cmd_values(self) -> None:
        names = self.outputs
        u = self.u
        vals = self._cmd_values
        i = 0
        while i < self._n_out:
            vals[names[i]] = u[i]
            i += 1

    def bus_fault(self, reason: str) -> None:
        """The shell lost the bus (interface down, sends failing, bus-off): SAFE now, safe output.

        No I/O here: the shell owns the bus, re-opens it and keeps calling the stages. Leaving
        SAFE then needs fresh inputs and a re-enable, as after any SAFE. FAULT stays FAULT.
        """
        if self.state is not _FAULT:
            self._goto(_SAFE, f"bus fault: {reason}")
        self.rearm_needed = True  # also when already SAFE with Enable seen 0: a new fault, a new re-enable
        self._set_command(self._safe_u)

    def shutdown(self, reason: str) -> list[tuple[int, bytes]]:
        """Go to SAFE and return the frames that announce it: the safe command and a status frame.

        Called once on the way out (signal, duration reached, error), whatever the tick
        counters say, so the last status on the bus is always SAFE.
        """
        self._goto(_SAFE, reason)
        self._set_command(self._safe_u)
        self._fill_cmd_values()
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
        v["TargetGear"] = int(sp) if (self.state is _ACTIVE and math.isfinite(sp)) else 3
        v["PositionFresh"] = int(self.pos_fresh)
        v["SetpointFresh"] = int(self.sp_fresh)
        v["LoggingDegraded"] = int(self.logging_degraded)
        # (no min(): it makes an iterator per call)
        v["RejectedCrc"] = c.crc if c.crc < _SAT8 else _SAT8
        v["RejectedCounter"] = c.counter if c.counter < _SAT8 else _SAT8
        v["RejectedLength"] = c.length if c.length < _SAT8 else _SAT8
        v["RejectedRange"] = c.range if c.range < _SAT8 else _SAT8
        v["RejectedUnknown"] = c.unknown if c.unknown < _SAT8 else _SAT8
        v["MissedTicks"] = self.missed_ticks if self.missed_ticks < _SAT8 else _SAT8
        return v

    def estimate_values(self) -> dict[str, float]:
        est = self.observer.estimate
        v = self._est_values
        p = self._pressures()
        v["EstPressure1"] = _clip(p[0], 0.0, 1.3e6)
        v["EstPressure2"] = _clip(p[1], 0.0, 1.3e6)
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
