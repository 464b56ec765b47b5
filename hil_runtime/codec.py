"""DBC-driven frame codec: SI at the edge, AUTOSAR E2E profile 2, reject-and-count.

Pure: no I/O beyond reading the DBC once, no clock. The shell (daemon, sim-ecu,
SIL) owns the bus and the time; it hands frames to :class:`RxRouter` and gets
bytes from :class:`TxFrame`.

* Every signal's DBC unit maps to an SI factor (:data:`UNIT_TO_SI`); code
  sees SI only. An unknown unit is refused when the database is loaded.
* E2E-protected messages carry a CRC8 in byte 0 (signal ``CRC``) and a 4-bit
  alive counter (signal ``Counter``), computed and checked as AUTOSAR E2E
  profile 2 with ``cantools.autosar.end_to_end``: the CRC covers bytes 1.. and
  the data id of the frame's counter value, ``DataIDList[counter]``. The list is
  the custom message attribute ``E2EDataIDList`` (16 byte values, one per counter
  value, as a profile-2 ECU configures it), or ``E2EDataId`` (one value used for
  every counter: a list of 16 equal entries); docs/can-protocol.md.
* A received frame is checked in the order length -> CRC -> counter -> range;
  the first failure rejects it, is counted by reason, and leaves the last good
  values untouched (opendbc's parser does the same).

Fast path: at construction each frame compiles its message layout (bit
positions, scaling, limits, SI factors, counter and CRC) into one generated
Python function for :meth:`TxFrame.encode` and one for :meth:`RxFrame.check`
(bytes read and written one at a time and combined as floats, table-driven
CRC8: no Python object is made per frame, :meth:`TxFrame.encode_into` and
:meth:`RxFrame.check_at` work in place on the caller's buffers). It reproduces the cantools path bit for bit, including
cantools' rounding and range tolerance; any call it does not handle the normal
way (a missing, non-finite or out-of-range value, an unusual argument type, a
forced counter that is not an int) is handed to the cantools path, so errors
and corner cases are the cantools path's own. Messages the fast path cannot
represent (big-endian, multiplexed, float signals, > 8 bytes, ...; see
:func:`fast_path_problem`) always use the cantools path. ``fast`` on a frame
says which path it uses; ``fast=False`` at construction forces the cantools path.
"""

from __future__ import annotations

import enum
import functools
import math
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any

import cantools
from cantools.autosar.end_to_end import apply_profile2_crc, check_profile2_crc
from cantools.database.conversion import IdentityConversion, LinearConversion

from .errors import CodecError

#: DBC unit -> factor to SI (value_si = value_dbc * factor).
UNIT_TO_SI: dict[str, float] = {
    "mm": 1e-3,
    "kPa": 1e3,
    "bar": 1e5,
    "mm/s": 1e-3,
    "m/s": 1.0,
    "mm/s^2": 1e-3,
    "m/s^2": 1.0,
    "N": 1.0,
    "K": 1.0,
    "V": 1.0,
    "ms": 1e-3,
    "s": 1.0,
    "": 1.0,
}

#: Name of the custom DBC message attribute holding one E2E profile 2 data id for every counter value.
E2E_ATTRIBUTE = "E2EDataId"
#: Name of the custom DBC message attribute holding profile 2's DataIDList: 16 data ids, one per counter value.
E2E_LIST_ATTRIBUTE = "E2EDataIDList"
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


def e2e_data_ids(message: Message) -> tuple[int, ...] | None:
    """Profile 2's DataIDList of an E2E-protected message (16 data ids, the one of counter value
    ``c`` at index ``c``), else None. From ``E2EDataIDList`` (16 integers 0..255, separated by
    commas or blanks) or ``E2EDataId`` (one id for every counter value)."""
    attrs = message.dbc.attributes if message.dbc is not None else {}
    one = attrs.get(E2E_ATTRIBUTE)
    many = attrs.get(E2E_LIST_ATTRIBUTE)
    if one is None and many is None:
        return None
    if one is not None and many is not None:
        raise CodecError(f"{message.name}: has both {E2E_ATTRIBUTE} and {E2E_LIST_ATTRIBUTE}; give one")
    names = {s.name for s in message.signals}
    attr_name = E2E_ATTRIBUTE if one is not None else E2E_LIST_ATTRIBUTE
    missing = [n for n in (CRC_SIGNAL, COUNTER_SIGNAL) if n not in names]
    if missing:
        raise CodecError(f"{message.name}: has {attr_name} but no signal {', '.join(missing)}")
    crc = message.get_signal_by_name(CRC_SIGNAL)
    ctr = message.get_signal_by_name(COUNTER_SIGNAL)
    if (crc.start, crc.length) != (0, 8) or (ctr.start, ctr.length) != (8, 4) or message.length < 2 \
            or crc.byte_order != "little_endian" or ctr.byte_order != "little_endian":
        raise CodecError(f"{message.name}: E2E profile 2 needs CRC at bits 0-7 and Counter at bits 8-11 "
                         "(Intel byte order: the counter is the low nibble of byte 1)")
    if one is not None:
        return (int(one.value),) * 16
    text = str(many.value)
    parts = [t for t in text.replace(",", " ").split() if t]
    try:
        ids = tuple(int(t, 0) for t in parts)
    except ValueError:
        raise CodecError(f"{message.name}: {E2E_LIST_ATTRIBUTE} {text!r} is not a list of integers") from None
    if len(ids) != 16:
        raise CodecError(f"{message.name}: {E2E_LIST_ATTRIBUTE} has {len(ids)} data ids; profile 2 needs 16, one per "
                         "counter value 0..15")
    bad = [i for i in ids if not 0 <= i <= 255]
    if bad:
        raise CodecError(f"{message.name}: {E2E_LIST_ATTRIBUTE}: data id {bad[0]} is not a byte (0..255)")
    return ids


def e2e_data_id(message: Message) -> int | None:
    """The data id of counter value 0 of an E2E-protected message (all of them: :func:`e2e_data_ids`),
    else None."""
    ids = e2e_data_ids(message)
    return None if ids is None else ids[0]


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


# --------------------------------------------------------------------------- E2E CRC


def _crc8_table(poly: int) -> tuple[int, ...]:
    """Table of a non-reflected CRC8: entry i is i shifted through the polynomial 8 times."""
    table = []
    for i in range(256):
        c = i
        for _ in range(8):
            c = ((c << 1) ^ poly) & 0xFF if c & 0x80 else (c << 1) & 0xFF
        table.append(c)
    return tuple(table)


#: AUTOSAR CRC8 (polynomial 0x2F, init 0xFF, xor-out 0xFF, not reflected), as ``crccheck.crc.Crc8Autosar``.
CRC8_AUTOSAR_TABLE: tuple[int, ...] = _crc8_table(0x2F)


def profile2_crc(payload: bytes | bytearray, data_id: int) -> int:
    """AUTOSAR E2E profile 2 CRC8 of ``payload[1:]`` followed by the data id byte.

    Equals ``cantools.autosar.end_to_end.compute_profile2_crc(payload, data_id)``
    for ``len(payload) >= 2`` and ``0 <= data_id <= 255``.
    """
    t = CRC8_AUTOSAR_TABLE
    crc = 0xFF
    for b in payload[1:]:
        crc = t[crc ^ b]
    return t[crc ^ data_id] ^ 0xFF


def _crc_expr(data: str, length: int, data_id: int | str, off: str = "") -> str:
    """Unrolled source of :func:`profile2_crc` over ``data[off + 1:off + length]`` (``_T`` = the table)."""
    e = "0xFF"
    for i in range(1, length):
        e = f"_T[{e} ^ {data}[{off + ' + ' if off else ''}{i}]]"
    return f"_T[{e} ^ {data_id}] ^ 0xFF"


# --------------------------------------------------------------------------- fast path layout


class _Fallback(Exception):
    """Raised inside a generated encoder: hand this call to the cantools path."""


def _is_num(x: Any) -> bool:
    return type(x) in (int, float) and math.isfinite(x)


def _limit_ok(signal: Any, lo: int, hi: int) -> bool:
    """cantools' strict range check passes for every raw value lo..hi of an identity signal."""
    tol = abs(signal.conversion.scale) * 1e-6
    return (signal.minimum is None or signal.minimum - tol <= lo) and (
        signal.maximum is None or signal.maximum + tol >= hi
    )


def fast_path_problem(message: Message) -> str | None:
    """Why a message cannot use the compiled fast path; None if it can.

    The fast path covers classic little-endian frames of at most 8 bytes with
    integer (scaled) signals: no multiplexing, containers, float signals or
    big-endian signals, and an identity-scaled unsigned alive counter and CRC.
    """
    if message.is_container:
        return "container message"
    if message.is_multiplexed():
        return "multiplexed message"
    if message.length > 8:
        return f"{message.length} bytes > 8"
    for s in message.signals:
        where = f"signal {s.name}"
        if s.byte_order != "little_endian":
            return f"{where} is big-endian"
        if s.is_float or s.conversion.is_float:
            return f"{where} is a float"
        if s.length < 1 or s.start < 0 or s.start + s.length > 8 * message.length:
            return f"{where} lies outside the payload"
        if not (_is_num(s.conversion.scale) and _is_num(s.conversion.offset)) or s.conversion.scale == 0:
            return f"{where} has an unusual scale/offset"
        if any(x is not None and not _is_num(x) for x in (s.minimum, s.maximum)):
            return f"{where} has an unusual minimum/maximum"
        if s.length > 52:  # raw values are combined as floats, exact to 2**53
            return f"{where} is longer than 52 bits"
    used = 0
    for s in message.signals:  # the fast encoder adds the fields of a byte: they must not overlap
        bits = ((1 << s.length) - 1) << s.start
        if used & bits:
            return f"signal {s.name} overlaps another signal"
        used |= bits
    data_ids = e2e_data_ids(message)
    if data_ids is not None:
        bad = [i for i in data_ids if not 0 <= i <= 255]
        if bad:
            return f"E2E data id {bad[0]} is not a byte"
        crc = message.get_signal_by_name(CRC_SIGNAL)
        if type(crc.conversion) is not IdentityConversion or crc.is_signed or not _limit_ok(crc, 0, 0):
            return f"signal {CRC_SIGNAL} is not a plain unsigned byte that may be 0"
        if crc.start != 0 or crc.length != 8:
            return f"signal {CRC_SIGNAL} is not byte 0"
    ctr = counter_signal(message)
    if ctr is not None:
        if type(ctr.conversion) is not IdentityConversion or ctr.is_signed:
            return f"counter {ctr.name} is not a plain unsigned integer"
        if not _limit_ok(ctr, 0, (1 << ctr.length) - 1):
            return f"counter {ctr.name} range is narrower than its bits"
    return None


def _encode_kind(signal: Any) -> tuple[str, Any]:
    """Source of cantools' ``numeric_scaled_to_raw(v)`` for this signal, or a callable to call.

    Decided by the function cantools will actually run (a NamedSignalConversion
    binds its inner conversion's method), so the result is bit for bit the same.
    """
    fn = signal.conversion.numeric_scaled_to_raw
    impl = getattr(fn, "__func__", None)
    owner = getattr(fn, "__self__", None)
    if impl is IdentityConversion.numeric_scaled_to_raw and not owner.is_float:
        return "round(v)", None
    if (
        impl is LinearConversion.numeric_scaled_to_raw
        and not owner.is_float
        and _is_num(owner.scale)
        and _is_num(owner.offset)
    ):
        return f"round((v - {owner.offset!r}) / {owner.scale!r})", None
    return "", fn


def _decode_kind(signal: Any, raw: str) -> tuple[str, Any]:
    """Source of cantools' ``raw_to_scaled(raw, decode_choices=False)``, or a callable to call."""
    conv = signal.conversion
    inner = getattr(conv, "_conversion", None) if conv.choices else conv
    if type(inner) is IdentityConversion:
        return raw, None
    if type(inner) in (LinearConversion, cantools.database.conversion.LinearIntegerConversion) and (
        _is_num(inner.scale) and _is_num(inner.offset)
    ):
        return f"{raw} * {inner.scale!r} + {inner.offset!r}", None
    return "", conv.raw_to_scaled


def _num(x: float) -> str:
    """A float/int as source (infinities via the ``_INF`` global)."""
    if x == math.inf:
        return "_INF"
    if x == -math.inf:
        return "(-_INF)"
    return repr(x)


@functools.lru_cache(maxsize=256)
def _compile(src: str) -> Any:
    return compile(src, "<hil_runtime.codec fast path>", "exec")


def _make(src: str, name: str, ns: dict[str, Any]) -> Callable[..., Any]:
    ns = {"_T": CRC8_AUTOSAR_TABLE, "_INF": math.inf, "_isfinite": math.isfinite, **ns}
    exec(_compile(src), ns)  # noqa: S102 - source generated here from the DBC's numbers only
    return ns[name]


def _byte_terms(start: int, length: int) -> list[tuple[int, int, int, int]]:
    """(byte, bits of the value below this byte, bits in this byte, shift in the byte) of a field."""
    out = []
    for k in range(start // 8, (start + length - 1) // 8 + 1):
        lo = max(start, 8 * k)
        hi = min(start + length, 8 * k + 8)
        out.append((k, lo - start, hi - lo, lo - 8 * k))
    return out


def _raw_expr(d: str, start: int, length: int) -> str:
    """Source of a field's unsigned raw value read byte by byte from ``d[o + k]``.

    Within a byte only small ints occur (0..255: CPython's cached ints); bytes are
    combined as floats (exact: fields of at most 52 bits), so no int object is made.
    """
    terms = []
    for k, below, nbits, shift in _byte_terms(start, length):
        e = f"{d}[o + {k}]" if k else f"{d}[o]"
        if shift:
            e = f"({e} >> {shift})"
        if shift + nbits < 8:
            e = f"({e} & {(1 << nbits) - 1})"
        if below:
            e = f"{e} * {float(1 << below)!r}"
        terms.append(e)
    return " + ".join(terms)


def _build_encoder(tx: TxFrame) -> tuple[Callable[..., None], str]:
    """Generate ``encode_into(self, values_si, counter, corrupt_crc, buf, o)`` for one message.

    It writes the payload into ``buf[o:o + length]``. Raw values are computed as floats
    (``x - remainder(x, 1)`` is Python's ``round``: nearest, ties to even, exact) and the
    bytes as float sums of non-overlapping bit fields, so no int object beyond the cached
    0..255 is made: no allocation per call (CPython's float and tuple free lists).
    """
    m = tx.message
    sigs = {s.name: s for s in m.signals}
    ns: dict[str, Any] = {"_rem": math.remainder}
    slow = "return self._encode_slow_into(values_si, counter, corrupt_crc, buf, o)"
    # inside the try: leave it by raising, so the cantools path runs once, outside any handler
    bail = "raise _Fallback"
    ns["_Fallback"] = _Fallback
    n = tx.length
    out = ["def encode_into(self, values_si, counter, corrupt_crc, buf, o):"]
    if not tx.e2e:
        out.append(f"    if corrupt_crc: {slow}")
    if tx.counter_name is None:
        out.append(f"    if counter is not None: {slow}")
    out += ["    sat = self.saturate"] + [f"    b{k} = 0.0" for k in range(n)] + ["    try:"]
    if not tx._factors:  # a message of only CRC and counter: nothing to scale
        out.append("        pass")
    for i, ((name, factor), (sat_lo, sat_hi)) in enumerate(zip(tx._factors, tx._limits)):
        s = sigs[name]
        conv = s.conversion
        expr, fn = _encode_kind(s)
        out.append(f"        v = values_si[{name!r}] / {factor!r}")
        # non-finite: remainder() raises or gives NaN (-> cantools path, which names the
        # error); only a clamp (saturate) or a conversion cantools runs itself could hide it
        if fn is not None:
            out.append(f"        if not _isfinite(v): {bail}")
        if s.minimum is not None or s.maximum is not None:
            out.append("        if sat:")
            if fn is None:
                out.append(f"            if not _isfinite(v): {bail}")
            out.append(f"            if v < {_num(sat_lo)}: v = {_num(sat_lo)}\n"
                       f"            elif v > {_num(sat_hi)}: v = {_num(sat_hi)}")
        if fn is not None:
            ns[f"_s2r{i}"] = fn
            out.append(f"        r = float(_s2r{i}(v))")
        elif expr == "round(v)":
            out.append("        r = v - _rem(v, 1.0)")
        else:  # round((v - offset) / scale)
            out.append(f"        r = {expr[6:-1]}\n        r = r - _rem(r, 1.0)")
        # cantools' strict range check (skipped when the raw value is in the value table)
        lo = s.minimum - abs(conv.scale) * 1e-6 if s.minimum is not None else -math.inf
        hi = s.maximum + abs(conv.scale) * 1e-6 if s.maximum is not None else math.inf
        choices = conv.choices
        rng = f"{_num(lo)} <= v <= {_num(hi)}"
        if choices:
            ns[f"_ch{i}"] = choices
            out.append(f"        if not ({rng}) and r not in _ch{i}: {bail}")
        elif s.minimum is not None or s.maximum is not None:
            out.append(f"        if not ({rng}): {bail}")
        # the raw value must fit its bits (else bitstruct raises); provably so for a finite
        # range, a monotonic conversion and value-table entries inside the bits
        rmin, rmax = (-(1 << (s.length - 1)), (1 << (s.length - 1)) - 1) if s.is_signed else (0, (1 << s.length) - 1)
        fits = False
        if fn is None and math.isfinite(lo) and math.isfinite(hi):
            ends = [eval(expr, {}, {"v": x}) for x in (lo, hi)]  # noqa: S307 - same source, our numbers
            fits = rmin <= min(ends) and max(ends) <= rmax and all(rmin <= k <= rmax for k in (choices or ()))
        if not fits:
            out.append(f"        if not {rmin} <= r <= {rmax}: {bail}")
        if s.is_signed:
            out.append(f"        if r < 0.0: r += {float(1 << s.length)!r}")
        for k, below, nbits, shift in _byte_terms(s.start, s.length):
            e = f"(r // {float(1 << below)!r})" if below else "r"
            e = f"{e} % {float(1 << nbits)!r}" if (below or nbits < s.length) else e
            out.append(f"        b{k} += {e} * {float(1 << shift)!r}" if shift else f"        b{k} += {e}")
    out += ["    except Exception:  # _Fallback or anything odd about the values", f"        {slow}",
            f"    if len(values_si) != {len(tx._factors)}: {slow}"]
    if tx.counter_name is not None:
        ctr = sigs[tx.counter_name]
        mod = tx._counter_mod
        out += [
            "    if counter is None:",
            "        c = self.counter",
            "        if c is None: counter = 0",
            f"        elif type(c) is int: counter = (c + 1) % {mod}",
            f"        else: {slow}",
            f"    elif type(counter) is not int or not 0 <= counter < {mod}: {slow}",
            "    self.counter = counter",
        ]
        for k, below, nbits, shift in _byte_terms(ctr.start, ctr.length):
            e = f"(counter >> {below})" if below else "counter"
            e = f"({e} & {(1 << nbits) - 1})" if (below or nbits < ctr.length) else e
            out.append(f"    b{k} += {e} * {float(1 << shift)!r}" if shift else f"    b{k} += {e}")
    for k in range(n):
        out.append(f"    buf[o + {k}] = int(b{k})" if k else "    buf[o] = int(b0)")
    if tx.e2e:  # CRC in byte 0 (fast_path_problem), computed over the bytes just written, with the data id of
        # the counter value written into byte 1 (a tuple index by a small int: no object)
        did = tx.data_id if tx.single_data_id else "_DID[buf[o + 1] & 15]"
        ns["_DID"] = tx.data_ids
        out += [f"    crc = {_crc_expr('buf', n, did, 'o')}",
                "    buf[o] = crc ^ 0xFF if corrupt_crc else crc"]
    src = "\n".join(out) + "\n"
    return _make(src, "encode_into", ns), src


def _build_checker(rx: RxFrame) -> tuple[Callable[..., RejectReason | None], str]:
    """Generate ``check_at(self, d, o, n)`` (the part before counting) for one message.

    It checks the ``n``-byte payload at ``d[o:o + n]`` (bytes, bytearray: a receive buffer
    is checked in place). Bytes are read one at a time and combined as floats (see
    :func:`_raw_expr`): no allocation per call.
    """
    m = rx.message
    sigs = {s.name: s for s in m.signals}
    ns: dict[str, Any] = {"_LENGTH": RejectReason.length, "_CRC": RejectReason.crc,
                          "_COUNTER": RejectReason.counter, "_RANGE": RejectReason.range}
    n = rx.length
    out = ["def check_at(self, d, o, n):", f"    if n != {n}: return _LENGTH"]
    if rx.e2e:
        did = rx.data_id if rx.single_data_id else "_DID[d[o + 1] & 15]"
        ns["_DID"] = rx.data_ids
        out.append(f"    if d[o] != {_crc_expr('d', n, did, 'o')}: return _CRC")
    # decode every value first (as cantools does, before the counter check) ...
    values, checks, generic = [], [], False
    for i, (name, lo, hi, factor) in enumerate(rx._limits):
        s = sigs[name]
        raw = _raw_expr("d", s.start, s.length)
        expr, fn = _decode_kind(s, f"r{i}")
        if fn is not None:
            ns[f"_r2s{i}"] = fn
            expr, generic = f"_r2s{i}(int(r{i}), False)", True
        values.append(f"    r{i} = {raw}")
        if s.is_signed:
            sign = 1 << (s.length - 1)
            values.append(f"    if r{i} >= {sign}: r{i} -= {2 * sign}")
        values.append(f"    v{i} = {expr}")
        # ... range: skipped when every raw value of the bits is provably inside (monotonic conversion)
        rmin, rmax = (-(1 << (s.length - 1)), (1 << (s.length - 1)) - 1) if s.is_signed else (0, (1 << s.length) - 1)
        inside = fn is None and all(lo <= eval(expr, {}, {f"r{i}": r}) <= hi for r in (rmin, rmax))  # noqa: S307
        if not inside:
            checks.append(f"    if not {_num(lo)} <= v{i} <= {_num(hi)}: return _RANGE")
    if generic:  # a conversion cantools runs itself may raise: undecodable = out of range, counter untouched
        out.append("    try:")
        out += ["    " + line for line in values]
        out += ["    except Exception:", "        return _RANGE"]
    else:
        out += values
    if rx.counter_name is not None:
        ctr = sigs[rx.counter_name]
        mod = rx._counter_mod
        raw = _raw_expr("d", ctr.start, ctr.length)
        out += [
            f"    new = {raw}" if ctr.start // 8 == (ctr.start + ctr.length - 1) // 8 else f"    new = int({raw})",
            "    last = self.last_counter",
            "    if last is not None:",
            f"        delta = (new + {mod} - last) % {mod}",  # (never negative: ints below -5 are objects)
            "        if delta == 0: return _COUNTER",
            "        if delta > self.max_delta_counter:",
            "            self.last_counter = new",
            "            return _COUNTER",
            "    self.last_counter = new",
        ]
    out += checks
    out.append("    values = self.values")
    for i, (name, _, _, factor) in enumerate(rx._limits):
        out.append(f"    values[{name!r}] = v{i} * {factor!r}")
    out += ["    self._rx_n += 1.0", "    return None"]
    src = "\n".join(out) + "\n"
    return _make(src, "check_at", ns), src


class _FrameBase:
    """What TxFrame and RxFrame share: message lookup, E2E and counter layout, SI factors."""

    def __init__(self, db: Database, message_name: str, fast: bool) -> None:
        self.message = get_message(db, message_name)
        self.name = self.message.name
        self.frame_id: int = self.message.frame_id
        self.length: int = self.message.length
        self.period_s: float | None = period_s(self.message)
        #: profile 2's DataIDList (16 ids, index = counter value), None: not E2E-protected
        self.data_ids: tuple[int, ...] | None = e2e_data_ids(self.message)
        self.e2e = self.data_ids is not None
        self.data_id: int | None = self.data_ids[0] if self.data_ids is not None else None
        self.single_data_id = self.data_ids is not None and len(set(self.data_ids)) == 1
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
        #: why this frame uses the cantools path (None: it uses the fast path).
        self.fast_problem: str | None = fast_path_problem(self.message) if fast else "fast=False"
        self._fast_fn: Callable[..., Any] | None = None  # generated by the subclass
        self._fast_src = ""

    @property
    def fast(self) -> bool:
        """True if this frame uses the compiled fast path, False for the cantools path."""
        return self._fast_fn is not None


# --------------------------------------------------------------------------- transmit


class TxFrame(_FrameBase):
    """Encoder for one message: SI values in, payload bytes out, counter and CRC applied.

    :param saturate: clamp values to the DBC [min, max] instead of raising
        (for monitoring frames, whose estimates may leave the nominal range).
    :param fast: use the compiled fast path where the message allows it
        (:attr:`fast` tells); False forces the cantools path (same bytes, slower).
    """

    def __init__(self, db: Database, message_name: str, *, saturate: bool = False, fast: bool = True) -> None:
        super().__init__(db, message_name, fast)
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
        if self.fast_problem is None:
            self._fast_fn, self._fast_src = _build_encoder(self)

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
        fn = self._fast_fn
        if fn is None:
            return self._encode_slow(values_si, counter, corrupt_crc)
        buf = bytearray(self.length)
        fn(self, values_si, counter, corrupt_crc, buf, 0)  # hands unusual calls to _encode_slow
        return bytes(buf)

    def encode_into(self, values_si: Mapping[str, float], buf: bytearray, offset: int = 0,
                    counter: int | None = None, corrupt_crc: bool = False) -> None:
        """:meth:`encode` into ``buf[offset:offset + length]``, in place.

        On the fast path a normal call makes no Python object (the daemon's hot path); the
        same errors as :meth:`encode`, raised before ``buf`` is touched.
        """
        fn = self._fast_fn
        if fn is not None:
            fn(self, values_si, counter, corrupt_crc, buf, offset)
        else:
            self._encode_slow_into(values_si, counter, corrupt_crc, buf, offset)

    def _encode_slow_into(self, values_si: Mapping[str, float], counter: int | None, corrupt_crc: bool,
                          buf: bytearray, o: int) -> None:
        buf[o:o + self.length] = self._encode_slow(values_si, counter, corrupt_crc)

    def _encode_slow(self, values_si: Mapping[str, float], counter: int | None, corrupt_crc: bool) -> bytes:
        """The cantools path: the reference behaviour of :meth:`encode`."""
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
            out = apply_profile2_crc(data, self.data_ids[data[1] & 0x0F])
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
    :param fast: use the compiled fast path where the message allows it
        (:attr:`fast` tells); False forces the cantools path (same results, slower).
    """

    def __init__(
        self,
        db: Database,
        message_name: str,
        max_delta_counter: int = 1,
        *,
        monitor_only: bool = False,
        fast: bool = True,
    ) -> None:
        super().__init__(db, message_name, fast)
        if self._counter_mod and not 1 <= max_delta_counter < self._counter_mod:
            raise CodecError(f"{self.name}: max_delta_counter {max_delta_counter} out of range 1..{self._counter_mod - 1}")
        self.max_delta_counter = max_delta_counter
        self.monitor_only = monitor_only
        self.values: dict[str, float] = {name: 0.0 for name in self.signals}
        #: counter of the last frame that passed the counter check (None: resync on next frame).
        self.last_counter: int | None = None
        self._rx_n = 0.0  # frames accepted (a float: += 1.0 makes no object, an int above 256 would)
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
        if self.fast_problem is None:
            self._fast_fn, self._fast_src = _build_checker(self)

    @property
    def rx_count(self) -> int:
        """Frames accepted so far."""
        return int(self._rx_n)

    @rx_count.setter
    def rx_count(self, n: int) -> None:
        self._rx_n = float(n)

    def reset(self) -> None:
        """Forget the counter sequence: the next frame is accepted whatever its counter."""
        self.last_counter = None

    def check(self, data: bytes | bytearray) -> RejectReason | None:
        """Check and decode one payload; None on success, else the reason (also counted here)."""
        fn = self._fast_fn
        t = type(data)
        if fn is not None and (t is bytes or t is bytearray):
            reason = fn(self, data, 0, len(data))
        else:  # unusual types go the cantools way
            reason = self._check_slow(data)
        if reason is not None:
            self.rejected.add(reason)
        return reason

    def check_at(self, buf: bytes | bytearray, offset: int, length: int) -> RejectReason | None:
        """:meth:`check` of the payload ``buf[offset:offset + length]``, read in place (no copy,
        and on the fast path no object made for an accepted frame)."""
        fn = self._fast_fn
        if fn is not None:
            reason = fn(self, buf, offset, length)
        else:
            reason = self._check_slow(bytes(buf[offset:offset + length]))
        if reason is not None:
            self.rejected.add(reason)
        return reason

    def _check_slow(self, data: Any) -> RejectReason | None:
        """The cantools path: the reference behaviour of :meth:`check` (without the counting)."""
        try:
            if len(data) != self.length:
                return RejectReason.length
            if self.e2e and not check_profile2_crc(data, self.data_ids[data[1] & 0x0F]):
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
        self._rx_n += 1.0
        return None


class RxRouter:
    """Routes received frames by id to their :class:`RxFrame`; counts every rejection.

    :param names: messages this node consumes (fed to control).
    :param monitor_names: messages recorded for validation only (``monitor_only``).
    :param fast: passed to every :class:`RxFrame`.
    """

    def __init__(
        self,
        db: Database,
        names: Iterable[str],
        monitor_names: Iterable[str] = (),
        max_delta_counter: int = 1,
        *,
        fast: bool = True,
    ) -> None:
        self.counters = RejectCounters()
        self._accepted_n = 0.0  # float: see RxFrame._rx_n
        #: the frame whose check rejected the last frame :meth:`receive` returned None for (None: an
        #: unknown id); the caller attributes the reject to its message (reject-rate checks)
        self.last_rejected: RxFrame | None = None
        self.frames: dict[str, RxFrame] = {}
        self._by_id: dict[int, RxFrame] = {}
        for name, monitor in [(n, False) for n in names] + [(n, True) for n in monitor_names]:
            if name in self.frames:
                raise CodecError(f"message {name!r} listed twice")
            rx = RxFrame(db, name, max_delta_counter, monitor_only=monitor, fast=fast)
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

    @property
    def accepted(self) -> int:
        return int(self._accepted_n)

    def receive(self, arbitration_id: int, data: bytes | bytearray, is_extended: bool = False) -> RxFrame | None:
        """Check one frame; the RxFrame on success, None if rejected or unknown. Never raises."""
        rx = None if is_extended else self._by_id.get(arbitration_id)
        self.last_rejected = rx
        if rx is None:
            self.counters.unknown += 1
            return None
        reason = rx.check(data)
        if reason is not None:
            self.counters.add(reason)
            return None
        self._accepted_n += 1.0
        return rx

    def receive_at(self, arbitration_id: int, buf: bytes | bytearray, offset: int, length: int) -> RxFrame | None:
        """:meth:`receive` of a standard-id frame whose payload is ``buf[offset:offset + length]``
        (a receive buffer, checked in place: no allocation for an accepted frame)."""
        rx = self._by_id.get(arbitration_id)
        self.last_rejected = rx
        if rx is None:
            self.counters.unknown += 1
            return None
        reason = rx.check_at(buf, offset, length)
        if reason is not None:
            self.counters.add(reason)
            return None
        self._accepted_n += 1.0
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
    "e2e_data_ids",
    "counter_signal",
    "period_s",
    "get_message",
    "fast_path_problem",
    "profile2_crc",
    "CRC8_AUTOSAR_TABLE",
]
