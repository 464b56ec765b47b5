"""DBC-driven frame codec: SI at the edge, AUTOSAR E2E profile 2, reject-and-count.

Pure: no I/O beyond reading the DBC once, no clock. The shell (daemon, sim-ecu,
SIL) owns the bus and the time; it hands frames to :class:`RxRouter` and gets
bytes from :class:`TxFrame`.

* Every signal's DBC unit maps to an SI factor (:data:`UNIT_TO_SI`); code
  sees SI only. An unknown unit is refused when the database is loaded.
* E2E-protected messages (custom message attribute ``E2EDataId``) carry a CRC8
  in byte 0 (signal ``CRC``) and a 4-bit alive counter (signal ``Counter``),
  computed and checked with ``cantools.autosar.end_to_end`` (profile 2).
* A received frame is checked in the order length -> CRC -> counter -> range;
  the first failure rejects it, is counted by reason, and leaves the last good
  values untouched (opendbc's parser does the same).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import cantools
from cantools.autosar.end_to_end import apply_profile2_crc, check_profile2_crc

from .errors import CodecError

#: DBC unit -> factor to SI (value_si = value_dbc * factor).
UNIT_TO_SI: dict[str, float] = {
    "mm": 1e-3,
    "kPa": 1e3,
    "bar": 1e5,
    "mm/s": 1e-3,
    "m/s": 1.0,
    "K": 1.0,
    "V": 1.0,
    "ms": 1e-3,
    "s": 1.0,
    "": 1.0,
}

#: Name of the custom DBC message attribute holding the E2E profile 2 data id.
E2E_ATTRIBUTE = "E2EDataId"
CRC_SIGNAL = "CRC"
COUNTER_SIGNAL = "Counter"

Database = cantools.database.can.Database
Message = cantools.database.can.Message


class RejectReason(str, enum.Enum):
    """Why a received frame was not used."""

    crc = "crc"
    counter = "counter"
    length = "length"
    range = "range"
    unknown = "unknown"


class RejectCounters:
    """Rejected-frame counts by reason (plain ints, never reset implicitly)."""

    __slots__ = ("crc", "counter", "length", "range", "unknown")

    def __init__(self) -> None:
        self.crc = 0
        self.counter = 0
        self.length = 0
        self.range = 0
        self.unknown = 0

    def add(self, reason: RejectReason) -> None:
        name = reason.value
        setattr(self, name, getattr(self, name) + 1)

    @property
    def total(self) -> int:
        return self.crc + self.counter + self.length + self.range + self.unknown

    def reset(self) -> None:
        self.crc = self.counter = self.length = self.range = self.unknown = 0

    def as_dict(self) -> dict[str, int]:
        return {name: getattr(self, name) for name in self.__slots__}

    def __repr__(self) -> str:
        inner = ", ".join(f"{k}={v}" for k, v in self.as_dict().items())
        return f"RejectCounters({inner})"


# --------------------------------------------------------------------------- loading


def signal_unit_factor(message: Message, signal: Any) -> float:
    """SI factor of one signal's DBC unit; :class:`CodecError` naming message and signal."""
    unit = signal.unit or ""
    try:
        return UNIT_TO_SI[unit]
    except KeyError:
        valid = ", ".join(repr(u) for u in UNIT_TO_SI)
        raise CodecError(
            f"{message.name}.{signal.name}: unsupported unit {unit!r}; supported: {valid}"
        ) from None


def check_units(db: Database) -> None:
    """Refuse a database with any signal whose unit has no SI factor (all problems at once)."""
    problems = []
    for message in db.messages:
        for signal in message.signals:
            try:
                signal_unit_factor(message, signal)
            except CodecError as exc:
                problems.append(str(exc))
    if problems:
        raise CodecError("; ".join(problems))


def load_dbc(path: str | Path) -> Database:
    """Load a DBC strictly and check its units.

    :raises CodecError: ``"<path>: <reason>"`` for a missing, unreadable or invalid file.
    """
    p = Path(path)
    if not p.is_file():
        raise CodecError(f"{p}: DBC file not found")
    try:
        db = cantools.database.load_file(str(p), database_format="dbc", strict=True)
    except Exception as exc:  # cantools raises many types (ParseError, UnsupportedDatabaseFormatError, ...)
        reason = " ".join(str(exc).split()) or type(exc).__name__
        raise CodecError(f"{p}: invalid DBC: {reason}") from exc
    try:
        check_units(db)
    except CodecError as exc:
        raise CodecError(f"{p}: {exc}") from None
    return db


def get_message(db: Database, name: str) -> Message:
    try:
        return db.get_message_by_name(name)
    except KeyError:
        raise CodecError(f"message {name!r} not in the DBC; messages: {', '.join(sorted(m.name for m in db.messages))}") from None


def e2e_data_id(message: Message) -> int | None:
    """The profile 2 data id of an E2E-protected message, else None."""
    attrs = message.dbc.attributes if message.dbc is not None else {}
    attr = attrs.get(E2E_ATTRIBUTE)
    if attr is None:
        return None
    names = {s.name for s in message.signals}
    missing = [n for n in (CRC_SIGNAL, COUNTER_SIGNAL) if n not in names]
    if missing:
        raise CodecError(f"{message.name}: has {E2E_ATTRIBUTE} but no signal {', '.join(missing)}")
    crc = message.get_signal_by_name(CRC_SIGNAL)
    ctr = message.get_signal_by_name(COUNTER_SIGNAL)
    if (crc.start, crc.length) != (0, 8) or (ctr.start, ctr.length) != (8, 4) or message.length < 2:
        raise CodecError(f"{message.name}: E2E profile 2 needs CRC at bits 0-7 and Counter at bits 8-11")
    return int(attr.value)


def counter_signal(message: Message) -> Any | None:
    """The alive-counter signal of a message: ``Counter``, else a <=4-bit signal ending in ``Counter``."""
    for s in message.signals:
        if s.name == COUNTER_SIGNAL:
            return s
    for s in message.signals:
        if s.name.endswith(COUNTER_SIGNAL) and s.length <= 4 and not s.is_signed:
            return s
    return None


def period_s(message: Message) -> float | None:
    """Cycle time from ``GenMsgCycleTime`` (ms) in seconds, None if the DBC gives none."""
    ct = message.cycle_time
    return ct * 1e-3 if ct else None


class _FrameBase:
    """What TxFrame and RxFrame share: message lookup, E2E and counter layout, SI factors."""

    def __init__(self, db: Database, message_name: str) -> None:
        self.message = get_message(db, message_name)
        self.name = self.message.name
        self.frame_id: int = self.message.frame_id
        self.length: int = self.message.length
        self.period_s: float | None = period_s(self.message)
        self.data_id: int | None = e2e_data_id(self.message)
        self.e2e = self.data_id is not None
        ctr = counter_signal(self.message)
        self.counter_name: str | None = ctr.name if ctr is not None else None
        self._counter_mod = 1 << ctr.length if ctr is not None else 0
        handled = {self.counter_name}
        if self.e2e:
            handled.add(CRC_SIGNAL)
        #: signal names the caller deals with (SI values), in DBC order.
        self.signals: tuple[str, ...] = tuple(s.name for s in self.message.signals if s.name not in handled)
        self._factors: tuple[tuple[str, float], ...] = tuple(
            (s.name, signal_unit_factor(self.message, s)) for s in self.message.signals if s.name not in handled
        )


# --------------------------------------------------------------------------- transmit


class TxFrame(_FrameBase):
    """Encoder for one message: SI values in, payload bytes out, counter and CRC applied.

    :param saturate: clamp values to the DBC [min, max] instead of raising
        (for monitoring frames, whose estimates may leave the nominal range).
    """

    def __init__(self, db: Database, message_name: str, *, saturate: bool = False) -> None:
        super().__init__(db, message_name)
        self.saturate = saturate
        sigs = {s.name: s for s in self.message.signals}
        self._limits = tuple(
            (
                sigs[n].minimum if sigs[n].minimum is not None else -math.inf,
                sigs[n].maximum if sigs[n].maximum is not None else math.inf,
            )
            for n, _ in self._factors
        )
        self._buf: dict[str, float] = {s.name: 0 for s in self.message.signals}  # reused per call
        self._expected = frozenset(self.signals)
        #: counter value of the last encoded frame (None before the first).
        self.counter: int | None = None

    @property
    def next_counter(self) -> int:
        return 0 if self.counter is None else (self.counter + 1) % (self._counter_mod or 1)

    def reset(self) -> None:
        self.counter = None

    def encode(
        self, values_si: Mapping[str, float], counter: int | None = None, corrupt_crc: bool = False
    ) -> bytes:
        """Encode one frame.

        :param values_si: every signal in :attr:`signals`, SI units.
        :param counter: force this alive counter (fault injection); the sequence continues from it.
        :param corrupt_crc: send a wrong CRC (fault injection; E2E messages only).
        :raises CodecError: missing/unknown signal, non-finite or out-of-range value.
        """
        buf = self._buf
        limits = self._limits
        try:
            for i, (name, factor) in enumerate(self._factors):
                v = values_si[name] / factor
                if not math.isfinite(v):
                    raise CodecError(f"{self.name}.{name}: value {values_si[name]!r} is not finite")
                if self.saturate:
                    lo, hi = limits[i]
                    if v < lo:
                        v = lo
                    elif v > hi:
                        v = hi
                buf[name] = v
        except KeyError as exc:
            raise CodecError(f"{self.name}: missing value for signal {exc.args[0]}") from None
        except TypeError:
            raise CodecError(f"{self.name}: values must be numbers, got {dict(values_si)!r}") from None
        if len(values_si) != len(self._factors):
            extra = sorted(set(values_si) - self._expected)
            raise CodecError(f"{self.name}: unknown signal(s) {', '.join(extra)}; signals: {', '.join(self.signals)}")
        if self.counter_name is not None:
            if counter is None:
                counter = self.next_counter
            elif not 0 <= counter < self._counter_mod:
                raise CodecError(f"{self.name}: counter {counter} out of range 0..{self._counter_mod - 1}")
            buf[self.counter_name] = counter
            self.counter = counter
        elif counter is not None:
            raise CodecError(f"{self.name}: message has no alive counter")
        if self.e2e:
            buf[CRC_SIGNAL] = 0
        try:
            data = self.message.encode(buf, scaling=True, strict=True)
        except Exception as exc:  # cantools EncodeError: out of range etc.
            raise CodecError(f"{self.name}: {exc}") from None
        if self.e2e:
            out = apply_profile2_crc(data, self.data_id)
            assert out is not None  # length >= 2 is checked at construction
            if corrupt_crc:
                out[0] ^= 0xFF
            return bytes(out)
        if corrupt_crc:
            raise CodecError(f"{self.name}: message has no CRC to corrupt")
        return bytes(data)


# --------------------------------------------------------------------------- receive


class RxFrame(_FrameBase):
    """Checker/decoder for one received message.

    After a successful :meth:`check`, :attr:`values` (signal -> SI float, the
    same dict object every time) holds the frame's values and :attr:`rx_count`
    has been incremented; a rejected frame leaves both untouched.

    :param max_delta_counter: largest accepted counter step (1 = no frame may be lost).
    :param monitor_only: a frame recorded for validation but never fed to control.
    """

    def __init__(
        self, db: Database, message_name: str, max_delta_counter: int = 1, *, monitor_only: bool = False
    ) -> None:
        super().__init__(db, message_name)
        if self._counter_mod and not 1 <= max_delta_counter < self._counter_mod:
            raise CodecError(f"{self.name}: max_delta_counter {max_delta_counter} out of range 1..{self._counter_mod - 1}")
        self.max_delta_counter = max_delta_counter
        self.monitor_only = monitor_only
        self.values: dict[str, float] = {name: 0.0 for name in self.signals}
        #: counter of the last frame that passed the counter check (None: resync on next frame).
        self.last_counter: int | None = None
        self.rx_count = 0
        self.rejected = RejectCounters()
        # range limits with a tolerance of a millionth of a quantization step (float scaling noise)
        limits = []
        for s in self.message.signals:
            if s.name not in self.values:
                continue
            tol = abs(s.scale) * 1e-6
            lo = s.minimum - tol if s.minimum is not None else -math.inf
            hi = s.maximum + tol if s.maximum is not None else math.inf
            limits.append((s.name, lo, hi, signal_unit_factor(self.message, s)))
        self._limits = tuple(limits)

    def reset(self) -> None:
        """Forget the counter sequence: the next frame is accepted whatever its counter."""
        self.last_counter = None

    def check(self, data: bytes | bytearray) -> RejectReason | None:
        """Check and decode one payload; None on success, else the reason (also counted here)."""
        reason = self._check(data)
        if reason is not None:
            self.rejected.add(reason)
        return reason

    def _check(self, data: Any) -> RejectReason | None:
        try:
            if len(data) != self.length:
                return RejectReason.length
            if self.e2e and not check_profile2_crc(data, self.data_id):
                return RejectReason.crc
            decoded = self.message.decode(data, decode_choices=False, scaling=True)
        except Exception:  # noqa: BLE001 - never raise on bus input; undecodable = out of range
            return RejectReason.range
        if self.counter_name is not None:
            new = decoded[self.counter_name]
            last = self.last_counter
            if last is not None:
                delta = (new - last) % self._counter_mod
                if delta == 0:  # repeated
                    return RejectReason.counter
                if delta > self.max_delta_counter:  # skipped: resync so the next in-sequence frame counts
                    self.last_counter = new
                    return RejectReason.counter
            # the frame is authentic and in sequence: advance even if its values are rejected below
            self.last_counter = new
        for name, lo, hi, _ in self._limits:
            v = decoded[name]
            if not lo <= v <= hi:
                return RejectReason.range
        values = self.values
        for name, _, _, factor in self._limits:
            values[name] = decoded[name] * factor
        self.rx_count += 1
        return None


class RxRouter:
    """Routes received frames by id to their :class:`RxFrame`; counts every rejection.

    :param names: messages this node consumes (fed to control).
    :param monitor_names: messages recorded for validation only (``monitor_only``).
    """

    def __init__(
        self,
        db: Database,
        names: Iterable[str],
        monitor_names: Iterable[str] = (),
        max_delta_counter: int = 1,
    ) -> None:
        self.counters = RejectCounters()
        self.accepted = 0
        self.frames: dict[str, RxFrame] = {}
        self._by_id: dict[int, RxFrame] = {}
        for name, monitor in [(n, False) for n in names] + [(n, True) for n in monitor_names]:
            if name in self.frames:
                raise CodecError(f"message {name!r} listed twice")
            rx = RxFrame(db, name, max_delta_counter, monitor_only=monitor)
            self.frames[name] = rx
            self._by_id[rx.frame_id] = rx

    @property
    def frame_ids(self) -> list[int]:
        """Ids to install as receive filters."""
        return sorted(self._by_id)

    def __getitem__(self, name: str) -> RxFrame:
        return self.frames[name]

    def reset(self) -> None:
        for rx in self.frames.values():
            rx.reset()

    def receive(self, arbitration_id: int, data: bytes | bytearray, is_extended: bool = False) -> RxFrame | None:
        """Check one frame; the RxFrame on success, None if rejected or unknown. Never raises."""
        rx = None if is_extended else self._by_id.get(arbitration_id)
        if rx is None:
            self.counters.unknown += 1
            return None
        reason = rx.check(data)
        if reason is not None:
            self.counters.add(reason)
            return None
        self.accepted += 1
        return rx


__all__ = [
    "UNIT_TO_SI",
    "RejectReason",
    "RejectCounters",
    "TxFrame",
    "RxFrame",
    "RxRouter",
    "load_dbc",
    "check_units",
    "e2e_data_id",
    "counter_signal",
    "period_s",
    "get_message",
]
