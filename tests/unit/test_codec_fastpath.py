"""hil_runtime.codec fast path: table CRC8 and compiled layouts equal the cantools path bit for bit.

Every frame is run twice in lockstep, once compiled (``fast=True``, the default)
and once through cantools (``fast=False``); bytes, errors (type and text),
reject reasons, decoded values and the counter state must be identical.
Besides dbc/gearbox.dbc the tests use a DBC written here with the odd cases:
integer scale with offset, negative scale, signed offset signal, value-table
entries outside the range and outside the bits, an unbounded signal, 31/29-bit
signals, and messages the fast path must refuse (big-endian, float, multiplexed,
12 bytes, scaled counter).
"""

from __future__ import annotations

import math
from pathlib import Path

import crccheck
import pytest
from cantools.autosar.end_to_end import apply_profile2_crc, check_profile2_crc, compute_profile2_crc
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hil_runtime import codec
from hil_runtime.codec import RejectReason, RxFrame, RxRouter, TxFrame
from hil_runtime.errors import CodecError

ROOT = Path(__file__).resolve().parents[2]
GEARBOX = codec.load_dbc(ROOT / "dbc" / "gearbox.dbc")

ODD_DBC = """VERSION ""

NS_ :

BS_:

BU_: A B

BO_ 16 Odd: 7 A
 SG_ CRC : 0|8@1+ (1,0) [0|255] "" B
 SG_ Counter : 8|4@1+ (1,0) [0|15] "" B
 SG_ Flag : 12|1@1+ (1,0) [0|1] "" B
 SG_ Mode : 13|3@1+ (1,0) [0|5] "" B
 SG_ IntScaled : 16|8@1+ (2,10) [10|300] "ms" B
 SG_ Offset : 24|10@1- (0.5,-20) [-200|200] "kPa" B
 SG_ Neg : 34|6@1+ (-0.25,0) [-15|0] "V" B
 SG_ Free : 40|8@1+ (1,0) [0|0] "" B
 SG_ Big : 48|8@1+ (1,0) [0|100] "" B

BO_ 17 Wide: 8 A
 SG_ Lo : 0|1@1+ (1,0) [0|1] "" B
 SG_ Mid : 1|31@1- (0.001,5) [-1000|1000] "mm" B
 SG_ AliveCounter : 32|3@1+ (1,0) [0|7] "" B
 SG_ Hi : 35|29@1+ (1,0) [0|536870911] "" B

BO_ 32 BigEndian: 2 A
 SG_ Value : 7|16@0+ (1,0) [0|65535] "" B

BO_ 33 FloatSig: 4 A
 SG_ F : 0|32@1- (1,0) [-1000|1000] "" B

BO_ 34 Muxed: 3 A
 SG_ Mux M : 0|8@1+ (1,0) [0|1] "" B
 SG_ A m0 : 8|16@1+ (1,0) [0|100] "" B
 SG_ Bm m1 : 8|16@1+ (1,0) [0|100] "" B

BO_ 35 Long: 12 A
 SG_ X : 0|16@1+ (1,0) [0|100] "" B
 SG_ Y : 80|16@1+ (1,0) [0|100] "" B

BO_ 36 ScaledCounter: 2 A
 SG_ Counter : 0|4@1+ (2,0) [0|30] "" B
 SG_ V : 8|8@1+ (1,0) [0|255] "" B

BA_DEF_ BO_  "E2EDataId" INT 0 255;
BA_DEF_DEF_  "E2EDataId" 0;
BA_ "E2EDataId" BO_ 16 200;
VAL_ 16 Mode 7 "SNA" 0 "Off" ;
VAL_ 16 Big 300 "Over" 0 "Zero" ;
SIG_VALTYPE_ 33 F : 1;
"""


def _load_odd():
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "odd.dbc"
        p.write_text(ODD_DBC)
        return codec.load_dbc(p)


ODD = _load_odd()
GEARBOX_NAMES = sorted(m.name for m in GEARBOX.messages)
ODD_FAST = ["Odd", "Wide"]
ODD_SLOW = {
    "BigEndian": "big-endian",
    "FloatSig": "float",
    "Muxed": "multiplexed",
    "Long": "12 bytes",
    "ScaledCounter": "counter Counter",
}
#: (db, message) pairs with a fast path, for the equivalence tests.
FESTO = codec.load_dbc(ROOT / "dbc" / "festo.dbc")  # its control messages carry 16-entry E2EDataIDLists
FESTO_NAMES = sorted(m.name for m in FESTO.messages)
FAST_CASES = [(GEARBOX, n) for n in GEARBOX_NAMES] + [(ODD, n) for n in ODD_FAST] + [(FESTO, n) for n in FESTO_NAMES]
CASE_IDS = [n for _, n in FAST_CASES]

SETTINGS = settings(max_examples=150, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])


def outcome(fn, *args, **kwargs):
    """('ok', result) or ('err', exception type, message), for comparing the two paths."""
    try:
        return ("ok", fn(*args, **kwargs))
    except Exception as exc:  # noqa: BLE001 - the comparison is the test
        return ("err", type(exc), str(exc))


# ----------------------------------------------------------------------------- CRC


def test_crc_table_is_autosar_crc8():
    ref = crccheck.crc.Crc8Autosar()
    assert ref.calc(b"123456789") == 0xDF  # the catalogue check value
    t = codec.CRC8_AUTOSAR_TABLE
    assert len(t) == 256 and t[0] == 0 and t[1] == 0x2F  # one byte through the polynomial 0x2F
    for b in range(256):  # one-byte messages pin every table entry
        assert t[0xFF ^ b] ^ 0xFF == crccheck.crc.Crc8Autosar().calc(bytes([b]))


@settings(max_examples=500, deadline=None, derandomize=True)
@given(payload=st.binary(min_size=2, max_size=8), data_id=st.integers(0, 255))
def test_profile2_crc_equals_cantools(payload, data_id):
    assert codec.profile2_crc(payload, data_id) == compute_profile2_crc(payload, data_id)
    assert codec.profile2_crc(bytearray(payload), data_id) == compute_profile2_crc(payload, data_id)


@pytest.mark.parametrize(
    "db,name",
    [(GEARBOX, "ValveCommand"), (GEARBOX, "ActuatorPosition"), (GEARBOX, "GearRequest"), (ODD, "Odd")],
    ids=["ValveCommand", "ActuatorPosition", "GearRequest", "Odd"],
)
def test_every_counter_value_crc_and_bytes(db, name):
    fast, slow = TxFrame(db, name), TxFrame(db, name, fast=False)
    assert fast.fast and not slow.fast
    values = {s: 0.0 for s in fast.signals}
    if name == "Odd":
        values["IntScaled"] = 0.1  # 100 ms (range 10..300 ms)
    for c in range(16):
        for corrupt in (False, True):
            a = fast.encode(values, counter=c, corrupt_crc=corrupt)
            assert a == slow.encode(values, counter=c, corrupt_crc=corrupt)
            assert a[1] & 0xF == c
            assert check_profile2_crc(a, fast.data_id) is (not corrupt)
            assert (a[0] == codec.profile2_crc(a, fast.data_id)) is (not corrupt)


# ----------------------------------------------------------------------------- which path


def test_gearbox_frames_all_use_the_fast_path():
    for name in GEARBOX_NAMES:
        for frame in (TxFrame(GEARBOX, name), RxFrame(GEARBOX, name)):
            assert frame.fast is True and frame.fast_problem is None, name
        for frame in (TxFrame(GEARBOX, name, fast=False), RxFrame(GEARBOX, name, fast=False)):
            assert frame.fast is False and frame.fast_problem == "fast=False"
    r = RxRouter(GEARBOX, ["ActuatorPosition"], ["SimTruthMotion"], fast=False)
    assert not any(rx.fast for rx in r.frames.values())
    assert all(rx.fast for rx in RxRouter(GEARBOX, ["ActuatorPosition"], ["SimTruthMotion"]).frames.values())


@pytest.mark.parametrize("name", sorted(ODD_SLOW))
def test_unrepresentable_messages_use_cantools(name):
    problem = codec.fast_path_problem(ODD.get_message_by_name(name))
    assert problem is not None and ODD_SLOW[name] in problem
    tx, rx = TxFrame(ODD, name), RxFrame(ODD, name)
    assert tx.fast is False and rx.fast is False and tx.fast_problem == problem
    if name == "Muxed":
        return  # TxFrame passes every signal; cantools refuses that for a multiplexed message
    values = {s: 1.0 for s in tx.signals}
    data = tx.encode(values)
    assert len(data) == tx.length
    assert rx.check(data) is None and rx.values == pytest.approx(values)


def test_fast_frame_reuses_values_dict_and_keeps_types():
    tx, rx = TxFrame(GEARBOX, "ActuatorPosition"), RxFrame(GEARBOX, "ActuatorPosition")
    values = rx.values
    for k in range(5):
        assert rx.check(tx.encode({"SensorStatus": k % 2, "Position": 0.001 * k, "SupplyPressure": 9.5e5})) is None
        assert rx.values is values
        assert all(type(v) is float for v in values.values())
    assert rx.rx_count == 5


# ----------------------------------------------------------------------------- value strategies


def _raw_bounds(sig):
    return (-(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1) if sig.is_signed else (0, (1 << sig.length) - 1)


def _dbc_bounds(sig):
    """[min, max] in DBC units; the bits' range where the DBC gives none."""
    a, b = (r * sig.scale + sig.offset for r in _raw_bounds(sig))
    lo, hi = min(a, b), max(a, b)
    return (sig.minimum if sig.minimum is not None else lo, sig.maximum if sig.maximum is not None else hi)


def in_range_value(sig):
    """DBC-unit values inside [min, max]: grid points, half steps (rounding ties), limits, anything between."""
    lo, hi = _dbc_bounds(sig)
    step = abs(sig.scale)
    n_lo, n_hi = math.ceil((lo - sig.offset) / sig.scale - 1e-9), math.floor((hi - sig.offset) / sig.scale + 1e-9)
    n_lo, n_hi = min(n_lo, n_hi), max(n_lo, n_hi)
    grid = st.integers(n_lo, n_hi).map(lambda n: n * sig.scale + sig.offset)
    half = st.integers(n_lo, n_hi).map(lambda n: (n + 0.5) * sig.scale + sig.offset)
    edge = st.sampled_from([lo, hi, lo + step * 0.4e-6, hi - step * 0.4e-6])
    return st.one_of(grid, half.filter(lambda v: lo <= v <= hi), edge, st.floats(lo, hi))


def any_value(sig):
    """Also out of range: just outside the tolerance, far away, non-finite, value-table entries."""
    lo, hi = _dbc_bounds(sig)
    tol = abs(sig.scale) * 1e-6
    step = abs(sig.scale)
    near = st.sampled_from([lo - tol * 0.5, lo - tol * 2, hi + tol * 0.5, hi + tol * 2, lo - step, hi + step])
    extra = [float(k) for k in (sig.conversion.choices or {})]
    return st.one_of(
        in_range_value(sig), near, st.floats(allow_nan=True, allow_infinity=True),
        st.integers(-(1 << 70), 1 << 70), *([st.sampled_from(extra)] if extra else []),
    )


def si_values(db, name, value_strategy):
    tx = TxFrame(db, name)
    sigs = {s.name: s for s in db.get_message_by_name(name).signals}
    factors = dict(tx._factors)
    return st.fixed_dictionaries({n: value_strategy(sigs[n]).map(lambda v, f=factors[n]: v * f) for n in tx.signals})


def encode_case(value_strategy):
    return st.sampled_from(FAST_CASES).flatmap(
        lambda case: st.tuples(st.just(case), st.lists(si_values(*case, value_strategy), min_size=1, max_size=20))
    )


def _assert_same_encode(case, frames, saturate, counter=None, corrupt=False):
    db, name = case
    fast, slow = TxFrame(db, name, saturate=saturate), TxFrame(db, name, saturate=saturate, fast=False)
    assert fast.fast and not slow.fast
    results = []
    for values in frames:
        kw = {}
        if counter is not None and fast.counter_name is not None:
            kw["counter"] = counter
        if corrupt and fast.e2e:
            kw["corrupt_crc"] = True
        a, b = outcome(fast.encode, values, **kw), outcome(slow.encode, values, **kw)
        assert a == b, (name, values)
        assert fast.counter == slow.counter
        results.append(a)
    return results


# ----------------------------------------------------------------------------- encode equivalence


@SETTINGS
@given(case_frames=encode_case(in_range_value))
def test_encode_in_range_equals_cantools(case_frames):
    case, frames = case_frames
    for res in _assert_same_encode(case, frames, saturate=False):
        assert res[0] == "ok", res  # in range always encodes
    _assert_same_encode(case, frames, saturate=True)


@SETTINGS
@given(case_frames=encode_case(any_value), counter=st.integers(0, 15), corrupt=st.booleans())
def test_encode_any_value_same_bytes_or_same_error(case_frames, counter, corrupt):
    case, frames = case_frames
    _assert_same_encode(case, frames, saturate=False)
    _assert_same_encode(case, frames, saturate=False, counter=counter, corrupt=corrupt)


@SETTINGS
@given(case_frames=encode_case(any_value))
def test_encode_saturate_equals_cantools(case_frames):
    case, frames = case_frames
    for res in _assert_same_encode(case, frames, saturate=True):
        if res[0] == "err":  # saturation leaves only non-finite values (and unbounded overflows) as errors
            # (an unbounded signal has nothing to saturate to: cantools' own overflow error)
            assert ("not finite" in res[2] or "Free" in res[2] or "out of range" in res[2]
                    or "can't convert negative int to unsigned" in res[2]), res


def test_encode_rounding_ties_and_tolerance():
    """cantools rounds (value - offset) / scale half to even; the fast path does the same."""
    fast, slow = TxFrame(GEARBOX, "ActuatorPosition"), TxFrame(GEARBOX, "ActuatorPosition", fast=False)
    m = GEARBOX.get_message_by_name("ActuatorPosition")
    for k in range(-40, 41):
        pos = (k + 0.5) * 1e-6  # half a count of 0.001 mm
        a = fast.encode({"SensorStatus": 0, "Position": pos, "SupplyPressure": 9.5e5}, counter=0)
        assert a == slow.encode({"SensorStatus": 0, "Position": pos, "SupplyPressure": 9.5e5}, counter=0)
        assert m.decode(a, scaling=False)["Position"] == round((pos / 1e-3 - 0) / 0.001)
    for pos in (0.030 + 0.9e-12, -0.030 - 0.9e-12):  # inside cantools' tolerance of 1e-6 counts
        assert fast.encode({"SensorStatus": 1, "Position": pos, "SupplyPressure": 9.5e5}) == slow.encode({"SensorStatus": 1, "Position": pos, "SupplyPressure": 9.5e5})
    for pos in (0.030 + 2e-12, -0.030 - 2e-12):  # just outside: both raise the same error
        assert outcome(fast.encode, {"SensorStatus": 1, "Position": pos, "SupplyPressure": 9.5e5}) == outcome(
            slow.encode, {"SensorStatus": 1, "Position": pos, "SupplyPressure": 9.5e5}
        )
        assert outcome(fast.encode, {"SensorStatus": 1, "Position": pos, "SupplyPressure": 9.5e5})[0] == "err"


def test_value_table_entries_bypass_the_range_like_cantools():
    fast, slow = TxFrame(ODD, "Odd"), TxFrame(ODD, "Odd", fast=False)
    base = {s: 0.0 for s in fast.signals} | {"IntScaled": 0.1}
    for extra in ({"Mode": 7.0}, {"Mode": 6.0}, {"Big": 300.0}, {"Big": 101.0}, {"Free": 255.0}, {"Free": 256.0}):
        a, b = outcome(fast.encode, base | extra), outcome(slow.encode, base | extra)
        assert a == b
        assert fast.counter == slow.counter
    assert outcome(fast.encode, base | {"Mode": 7.0})[0] == "ok"  # SNA is in the value table, outside [0, 5]
    assert outcome(fast.encode, base | {"Big": 300.0})[0] == "err"  # in the table but does not fit 8 bits


@pytest.mark.parametrize("db,name", FAST_CASES, ids=CASE_IDS)
def test_encode_bad_calls_same_errors_and_counter(db, name):
    fast, slow = TxFrame(db, name), TxFrame(db, name, fast=False)
    sig0 = fast.signals[0]
    good = {s: 0.0 for s in fast.signals}
    if name == "Odd":
        good["IntScaled"] = 0.1
    calls = [
        ((good,), {}),
        (({k: v for k, v in good.items() if k != sig0},), {}),  # missing
        ((good | {"Nope": 1.0},), {}),  # unknown
        ((good | {sig0: "1"},), {}),  # not a number
        ((good | {sig0: None},), {}),
        ((good | {sig0: float("nan")},), {}),
        ((good | {sig0: float("-inf")},), {}),
        ((good | {sig0: 1e300},), {}),
        ((good,), {"counter": 16}),
        ((good,), {"counter": -1}),
        ((good,), {"counter": 3.0}),  # accepted by the cantools path: the fast one hands it over
        ((good,), {"counter": True}),
        ((good,), {}),  # continues from the float counter
        ((good,), {"corrupt_crc": True}),
        ((good,), {}),
    ]
    for args, kw in calls:
        assert outcome(fast.encode, *args, **kw) == outcome(slow.encode, *args, **kw), (args, kw)
        assert fast.counter == slow.counter and type(fast.counter) is type(slow.counter)
    for sat in (True, False):
        fast.saturate = slow.saturate = sat  # the attribute is read per call
        for v in (1e300, -1e300, float("inf"), float("nan")):
            assert outcome(fast.encode, good | {sig0: v}) == outcome(slow.encode, good | {sig0: v})


# ----------------------------------------------------------------------------- check equivalence


def _frame_strategy(db, name):
    """Payloads: random bytes of any/right length, and right-length frames with a valid CRC and a counter step."""
    m = db.get_message_by_name(name)
    n = m.length
    data_id = codec.e2e_data_ids(m)  # the 16-entry list (None: not E2E-protected)
    right = st.binary(min_size=n, max_size=n)
    step = st.sampled_from([0, 1, 1, 1, 2, 3, 15]) | st.integers(0, 15)
    return st.one_of(
        st.binary(max_size=12).map(lambda p: ("raw", p, 0)),
        right.map(lambda p: ("raw", p, 0)),
        st.tuples(right, step).map(lambda ps: ("step", ps[0], ps[1])),
    ), data_id


def _materialize(kind, payload, step, rx, data_id):
    """Apply the counter step from the receiver's last counter and the CRC to an 'authentic' payload."""
    if kind == "raw":
        return payload
    b = bytearray(payload)
    if rx.counter_name is not None:
        sig = rx.message.get_signal_by_name(rx.counter_name)
        last = rx.last_counter if rx.last_counter is not None else 0
        c = (last + step) % rx._counter_mod
        mask = (rx._counter_mod - 1) << sig.start
        w = (int.from_bytes(b, "little") & ~mask) | (c << sig.start)
        b = bytearray(w.to_bytes(len(b), "little"))
    if data_id is not None:  # the data id of the frame's counter value
        b[0] = codec.profile2_crc(b, data_id[b[1] & 0x0F])
    return bytes(b)


def _state(rx):
    return (dict(rx.values), rx.last_counter, rx.rx_count, rx.rejected.as_dict())


def check_case():
    def for_case(case):
        db, name = case
        frames, data_id = _frame_strategy(db, name)
        payloads = st.lists(st.tuples(frames, st.sampled_from([bytes, bytearray])), max_size=40)
        return st.tuples(st.just(case), st.just(data_id), st.integers(1, 3), payloads)

    return st.sampled_from(FAST_CASES).flatmap(for_case)


@settings(max_examples=300, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(case=check_case())
def test_check_equals_cantools(case):
    (db, name), data_id, max_delta, frames = case
    fast, slow = RxFrame(db, name, max_delta), RxFrame(db, name, max_delta, fast=False)
    assert fast.fast and not slow.fast
    for (kind, payload, step), typ in frames:
        data = typ(_materialize(kind, payload, step, slow, data_id))
        assert fast.check(data) is slow.check(data), (name, data.hex())
        assert _state(fast) == _state(slow)
        assert all(type(v) is float for v in fast.values.values())


def test_check_unusual_payload_types_go_to_cantools():
    tx = TxFrame(GEARBOX, "ActuatorPosition")
    data = tx.encode({"SensorStatus": 1, "Position": -0.004, "SupplyPressure": 9.5e5})
    for payload in (memoryview(data), list(data), None, 42, "abcd"):
        fast, slow = RxFrame(GEARBOX, "ActuatorPosition"), RxFrame(GEARBOX, "ActuatorPosition", fast=False)
        assert outcome(fast.check, payload) == outcome(slow.check, payload)
        assert _state(fast) == _state(slow)


def test_check_every_raw_value_of_small_frames():
    """Exhaustive over the 16 payload bits of ValveCommand and GearRequest (CRC fixed up)."""
    for name in ("ValveCommand", "GearRequest"):
        fast, slow = RxFrame(GEARBOX, name), RxFrame(GEARBOX, name, fast=False)
        data_id = fast.data_id
        for b1 in range(256):
            for crc_ok in (True, False):
                data = bytearray([0, b1])
                data[0] = codec.profile2_crc(data, data_id) ^ (0 if crc_ok else 0x5A)
                fast.reset(), slow.reset()
                assert fast.check(bytes(data)) is slow.check(bytes(data))
                assert _state(fast) == _state(slow)


@SETTINGS
@given(case_frames=encode_case(in_range_value))
def test_roundtrip_fast_tx_to_fast_rx(case_frames):
    (db, name), frames = case_frames
    tx, rx, ref = TxFrame(db, name), RxFrame(db, name), RxFrame(db, name, fast=False)
    for values in frames:
        data = tx.encode(values)
        assert rx.check(data) is None and ref.check(data) is None
        assert rx.values == ref.values
        for k, v in values.items():
            sig = db.get_message_by_name(name).get_signal_by_name(k)
            factor = dict(tx._factors)[k]
            assert rx.values[k] == pytest.approx(v, abs=abs(sig.scale) * factor * 0.5000001 + 1e-12)


# ----------------------------------------------------------------------------- profile 2's DataIDList


def _autosar_message(db, name):
    """The same message as cantools holds it when its ARXML gives profile 2 with a DataIDList:
    cantools' message-based helpers then use data_ids[counter]."""
    from cantools.database.can.formats.arxml.end_to_end_properties import AutosarEnd2EndProperties
    from cantools.database.can.formats.arxml.message_specifics import AutosarMessageSpecifics

    m = db.get_message_by_name(name)
    e2e = AutosarEnd2EndProperties()
    e2e.category = "Profile2"
    e2e.data_ids = list(codec.e2e_data_ids(m))
    e2e.payload_length = m.length
    spec = AutosarMessageSpecifics()
    spec._e2e = e2e
    m.autosar = spec
    return m


@pytest.mark.parametrize("name", ["ValveCommand", "ActuatorPosition", "PositionRequest"])
def test_data_id_list_frames_equal_cantools_bit_for_bit(name):
    """festo's control messages use a 16-entry DataIDList: every counter value's frame, on both
    paths, carries the CRC cantools' profile-2 helpers compute with data_ids[counter], and a
    receiver accepts exactly those (a CRC made with another counter's id is rejected)."""
    m = _autosar_message(FESTO, name)
    ids = codec.e2e_data_ids(m)
    assert len(set(ids)) == 16  # a real list, not one id
    fast, slow = TxFrame(FESTO, name), TxFrame(FESTO, name, fast=False)
    assert fast.fast and not fast.single_data_id
    values = {s: 0.0 for s in fast.signals}
    if "ValveVoltage" in values:
        values["ValveVoltage"] = 5.0
    if "Position" in values:
        values["Position"] = 0.1
    rx_fast, rx_slow = RxFrame(FESTO, name), RxFrame(FESTO, name, fast=False)
    for c in range(16):
        a = fast.encode(values, counter=c)
        assert a == slow.encode(values, counter=c)
        assert a[0] == compute_profile2_crc(a, m) == codec.profile2_crc(a, ids[c])
        assert check_profile2_crc(a, m) is True
        assert rx_fast.check(a) is None and rx_slow.check(a) is None
        wrong = bytearray(a)
        wrong[0] = codec.profile2_crc(wrong, ids[(c + 1) % 16])  # the next counter value's id
        rx_fast.reset(), rx_slow.reset()
        assert rx_fast.check(bytes(wrong)) is RejectReason.crc and rx_slow.check(bytes(wrong)) is RejectReason.crc
        rx_fast.reset(), rx_slow.reset()
    # frames made by cantools' helper are accepted
    b = bytearray(a)
    b[1] = (b[1] & 0xF0) | 7
    out = apply_profile2_crc(bytes(b), m)
    assert RxFrame(FESTO, name).check(bytes(out)) is None


def _dbc_with(attrs: str) -> str:
    return ('VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_: A B\n\n'
            'BO_ 16 P: 2 A\n SG_ CRC : 0|8@1+ (1,0) [0|255] "" B\n SG_ Counter : 8|4@1+ (1,0) [0|15] "" B\n\n'
            'BA_DEF_ BO_  "E2EDataId" INT 0 255;\nBA_DEF_ BO_  "E2EDataIDList" STRING ;\n'
            'BA_DEF_DEF_  "E2EDataId" 0;\nBA_DEF_DEF_  "E2EDataIDList" "";\n' + attrs)


@pytest.mark.parametrize("attrs,msg", [
    ('BA_ "E2EDataIDList" BO_ 16 "1,2,3";\n', "P: E2EDataIDList has 3 data ids; profile 2 needs 16, one per counter value 0..15"),
    ('BA_ "E2EDataIDList" BO_ 16 "1,2,3,4,5,6,7,8,9,10,11,12,13,14,15,x";\n',
     "P: E2EDataIDList '1,2,3,4,5,6,7,8,9,10,11,12,13,14,15,x' is not a list of integers"),
    ('BA_ "E2EDataIDList" BO_ 16 "1 2 3 4 5 6 7 8 9 10 11 12 13 14 15 300";\n',
     "P: E2EDataIDList: data id 300 is not a byte (0..255)"),
    ('BA_ "E2EDataId" BO_ 16 5;\nBA_ "E2EDataIDList" BO_ 16 "0,1,2,3,4,5,6,7,8,9,10,11,12,13,14,15";\n',
     "P: has both E2EDataId and E2EDataIDList; give one"),
])
def test_bad_data_id_lists_are_refused(tmp_path, attrs, msg):
    path = tmp_path / "bad.dbc"
    path.write_text(_dbc_with(attrs))
    db = codec.load_dbc(path)
    with pytest.raises(CodecError) as ei:
        TxFrame(db, "P")
    assert str(ei.value) == msg


def test_a_big_endian_counter_is_refused_for_e2e(tmp_path):
    """The data id is picked by the counter nibble of byte 1: a Motorola-order Counter at 8|4 is not
    there, so profile 2 on it is refused (it would sign every frame with DataIDList[0])."""
    path = tmp_path / "be.dbc"
    path.write_text(_dbc_with('BA_ "E2EDataId" BO_ 16 9;\n').replace("SG_ Counter : 8|4@1+", "SG_ Counter : 8|4@0+")
                    .replace("BO_ 16 P: 2 A", "BO_ 16 P: 3 A"))
    with pytest.raises(CodecError) as ei:
        TxFrame(codec.load_dbc(path), "P")
    assert str(ei.value) == ("P: E2E profile 2 needs CRC at bits 0-7 and Counter at bits 8-11 (Intel byte order: the "
                             "counter is the low nibble of byte 1)")


def test_a_list_in_blanks_or_hex_and_one_id_for_all_are_the_same_profile(tmp_path):
    ids = [0x10 + k for k in range(16)]
    path = tmp_path / "ok.dbc"
    path.write_text(_dbc_with('BA_ "E2EDataIDList" BO_ 16 "' + " ".join(hex(i) for i in ids) + '";\n'))
    assert codec.e2e_data_ids(codec.load_dbc(path).get_message_by_name("P")) == tuple(ids)
    path.write_text(_dbc_with('BA_ "E2EDataId" BO_ 16 9;\n'))
    tx = TxFrame(codec.load_dbc(path), "P")
    assert tx.data_ids == (9,) * 16 and tx.single_data_id and tx.data_id == 9
