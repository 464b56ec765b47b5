"""dbc/gearbox.dbc: strict load, stated layout, round trips, and the cantools CLI."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cantools
import pytest

ROOT = Path(__file__).resolve().parents[2]
DBC = ROOT / "dbc" / "gearbox.dbc"
FILES = ROOT / "tests" / "files"


@pytest.fixture(scope="module")
def db():
    return cantools.database.load_file(str(DBC), strict=True)


# name: (id, dlc, sender, receiver, cycle ms, E2E data id or None)
MESSAGES = {
    "ValveCommand": (0x0A0, 2, "HIL", "ECU", 1, 0x0A),
    "ActuatorPosition": (0x0B0, 6, "ECU", "HIL", 1, 0x0B),
    "GearRequest": (0x100, 2, "BENCH", "HIL", 20, 0x10),
    "RuntimeStatus": (0x300, 8, "HIL", "BENCH", 10, None),
    "ObserverEstimate": (0x310, 8, "HIL", "BENCH", 10, None),
    "SimTruthPressure": (0x400, 8, "ECU", "BENCH", 10, None),
    "SimTruthMotion": (0x401, 8, "ECU", "BENCH", 10, None),
}

E2E = [("CRC", 0, 8, False, 1, 0, 255, None), ("Counter", 8, 4, False, 1, 0, 15, None)]
# message: [(signal, start, length, signed, scale, min, max, unit)]
SIGNALS = {
    "ValveCommand": E2E + [("Solenoid1", 12, 1, False, 1, 0, 1, None), ("Solenoid2", 13, 1, False, 1, 0, 1, None)],
    "ActuatorPosition": E2E
    + [("SensorStatus", 12, 2, False, 1, 0, 1, None), ("Position", 16, 16, True, 0.001, -30, 30, "mm"),
       ("SupplyPressure", 32, 16, False, 0.1, 0, 2000, "kPa")],
    "GearRequest": E2E + [("Gear", 12, 2, False, 1, 0, 2, None), ("Enable", 14, 1, False, 1, 0, 1, None)],
    "RuntimeStatus": [
        ("State", 0, 3, False, 1, 0, 4, None),
        ("StatusCounter", 4, 4, False, 1, 0, 15, None),
        ("TargetGear", 8, 2, False, 1, 0, 3, None),
        ("PositionFresh", 10, 1, False, 1, 0, 1, None),
        ("SetpointFresh", 11, 1, False, 1, 0, 1, None),
        ("LoggingDegraded", 12, 1, False, 1, 0, 1, None),
    ]
    + [
        (name, 16 + 8 * i, 8, False, 1, 0, 255, None)
        for i, name in enumerate(
            ["RejectedCrc", "RejectedCounter", "RejectedLength", "RejectedRange", "RejectedUnknown", "MissedTicks"]
        )
    ],
    "ObserverEstimate": [
        ("EstPressure1", 0, 16, False, 0.02, 0, 1300, "kPa"),
        ("EstPressure2", 16, 16, False, 0.02, 0, 1300, "kPa"),
        ("EstVelocity", 32, 16, True, 0.0001, None, None, "m/s"),
        ("EstPosition", 48, 16, True, 0.001, None, None, "mm"),
    ],
    "SimTruthPressure": [
        ("TruePressure1", 0, 16, False, 0.02, 0, 1300, "kPa"),
        ("TruePressure2", 16, 16, False, 0.02, 0, 1300, "kPa"),
        ("TrueTemperature1", 32, 16, False, 0.01, None, None, "K"),
        ("TrueTemperature2", 48, 16, False, 0.01, None, None, "K"),
    ],
    "SimTruthMotion": [
        ("TruePosition", 0, 16, True, 0.001, None, None, "mm"),
        ("TrueVelocity", 16, 16, True, 0.0001, None, None, "m/s"),
        ("FloatingPistonPosition", 32, 16, True, 0.001, None, None, "mm"),
        ("ControlPressure", 48, 16, False, 0.02, 0, 1300, "kPa"),
    ],
}

CHOICES = {
    ("ValveCommand", "Solenoid1"): {0: "Vent", 1: "Supply"},
    ("ValveCommand", "Solenoid2"): {0: "Vent", 1: "Supply"},
    ("ActuatorPosition", "SensorStatus"): {0: "Ok", 1: "Fault"},
    ("GearRequest", "Gear"): {0: "Low", 1: "Neutral", 2: "High"},
    ("RuntimeStatus", "State"): {0: "INIT", 1: "READY", 2: "ACTIVE", 3: "SAFE", 4: "FAULT"},
    ("RuntimeStatus", "TargetGear"): {0: "Low", 1: "Neutral", 2: "High", 3: "None"},
}


def test_nodes_and_message_set(db):
    assert {n.name for n in db.nodes} == {"HIL", "ECU", "BENCH"}
    assert {m.name for m in db.messages} == set(MESSAGES)
    assert "E2EDataId" in db.dbc.attribute_definitions
    assert db.dbc.attribute_definitions["E2EDataId"].type_name == "INT"
    assert (db.dbc.attribute_definitions["E2EDataId"].minimum, db.dbc.attribute_definitions["E2EDataId"].maximum) == (0, 255)


@pytest.mark.parametrize("name", list(MESSAGES))
def test_message_layout(db, name):
    frame_id, dlc, sender, receiver, cycle_ms, data_id = MESSAGES[name]
    m = db.get_message_by_name(name)
    assert m.frame_id == frame_id and not m.is_extended_frame and not m.is_fd
    assert m.length == dlc
    assert m.senders == [sender]
    assert m.cycle_time == cycle_ms
    assert m.dbc.attributes["GenMsgCycleTime"].value == cycle_ms
    if data_id is None:
        assert "E2EDataId" not in m.dbc.attributes
    else:
        assert m.dbc.attributes["E2EDataId"].value == data_id
    assert m.comment
    if name.startswith("SimTruth"):
        assert "validation only" in m.comment.lower() and "never reads" in m.comment
    assert [s.name for s in m.signals] == [row[0] for row in SIGNALS[name]]
    for sname, start, length, signed, scale, lo, hi, unit in SIGNALS[name]:
        s = m.get_signal_by_name(sname)
        assert s.byte_order == "little_endian"
        assert (s.start, s.length, s.is_signed) == (start, length, signed), sname
        assert s.scale == pytest.approx(scale) and s.offset == 0
        if lo is not None:
            assert (s.minimum, s.maximum) == (lo, hi), sname
        assert s.unit == unit, sname
        assert receiver in s.receivers
        assert s.comment, f"{name}.{sname} has no comment"
        if name.startswith("SimTruth"):
            assert "validation only" in s.comment
        choices = CHOICES.get((name, sname))
        if choices is not None:
            assert {int(k): str(v) for k, v in s.choices.items()} == choices
        # the range must be representable in the raw bits
        raw_lo = -(1 << (length - 1)) if signed else 0
        raw_hi = (1 << (length - 1)) - 1 if signed else (1 << length) - 1
        assert raw_lo * s.scale <= s.minimum + 1e-9 and s.maximum <= raw_hi * s.scale + 1e-9, sname


def _extremes(s):
    """Minimum, maximum and a middle value of a signal, on its quantization grid."""
    mid = round(((s.minimum + s.maximum) / 2) / s.scale) * s.scale
    return [s.minimum, mid, s.maximum]


@pytest.mark.parametrize("name", list(MESSAGES))
def test_round_trip_every_message(db, name):
    m = db.get_message_by_name(name)
    for k in range(3):
        values = {s.name: _extremes(s)[(k + i) % 3] for i, s in enumerate(m.signals)}
        data = m.encode(values, scaling=True, strict=True)
        assert len(data) == m.length
        back = m.decode(data, decode_choices=False)
        for s in m.signals:
            assert back[s.name] == pytest.approx(values[s.name], abs=s.scale / 2), s.name


def test_gear_raw_3_is_out_of_range(db):
    m = db.get_message_by_name("GearRequest")
    with pytest.raises(cantools.database.EncodeError):
        m.encode({"CRC": 0, "Counter": 0, "Gear": 3, "Enable": 1}, strict=True)


def test_cantools_cli_decodes_candump_log():
    log = (FILES / "gearbox_candump.log").read_text()
    out = subprocess.run(
        [sys.executable, "-m", "cantools", "decode", str(DBC)],
        input=log,
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    ).stdout
    for needle in ("ActuatorPosition(", "Position: 12.3 mm", "SensorStatus: Ok", "SupplyPressure: 950.0 kPa", "ValveCommand(",
                   "Solenoid1: Supply", "Solenoid2: Vent", "RuntimeStatus(", "State: ACTIVE"):
        assert needle in out, needle
