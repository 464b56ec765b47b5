"""The simulated ECU core: E2E-checked commands, venting on command timeout, position and truth frames."""

from pathlib import Path

import numpy as np
import pytest

from hil_runtime.codec import TxFrame
from hil_runtime.config import load_config
from sim_ecu.ecu import EcuCore

REPO = Path(__file__).resolve().parents[2]
DT = 0.001


@pytest.fixture
def cfg():
    return load_config(REPO / "configs" / "gearbox.yaml")


def make(cfg):
    plant = cfg.plant.cls(cfg.plant.params, np.random.default_rng(0))
    return EcuCore(cfg, plant)


def command(tx, s1, s2, **kw):
    return (tx.frame_id, tx.encode({"Solenoid1": s1, "Solenoid2": s2}, **kw), False)


def test_valid_commands_are_applied_and_positions_sent_every_period(cfg):
    ecu = make(cfg)
    tx = TxFrame(cfg.db, "ValveCommand")
    pos_id = cfg.db.get_message_by_name("ActuatorPosition").frame_id
    counters = []
    for k in range(50):
        out = ecu.step(k * DT, [command(tx, 1, 0)])
        pos = [d for fid, d in out if fid == pos_id]
        assert len(pos) == 1
        counters.append(pos[0][1] & 0x0F)
    assert list(ecu.u) == [1.0, 0.0]
    assert ecu.commands_ok == 50
    assert counters[:17] == [k % 16 for k in range(17)]
    # chamber 1 is being filled (after the solenoid dead time)
    assert ecu.plant.truth.pressures_pa[0] > 2e5


def test_truth_frames_at_their_period(cfg):
    ecu = make(cfg)
    ids = {cfg.db.get_message_by_name(n).frame_id for n in ("SimTruthPressure", "SimTruthMotion")}
    n = sum(1 for k in range(100) for fid, _ in ecu.step(k * DT, []) if fid in ids)
    assert n == 2 * 10  # two truth messages at 10 ms


def test_bad_commands_are_rejected_counted_and_not_applied(cfg):
    ecu = make(cfg)
    tx = TxFrame(cfg.db, "ValveCommand")
    ecu.step(0.0, [command(tx, 0, 1)])
    ecu.step(DT, [command(tx, 1, 1, corrupt_crc=True)])
    assert ecu.counters.crc == 1
    assert list(ecu.u) == [0.0, 1.0]
    good = command(tx, 1, 0, counter=1)  # the corrupted frame's counter, resent intact
    ecu.step(2 * DT, [good])
    assert list(ecu.u) == [1.0, 0.0]
    ecu.step(3 * DT, [good])  # same counter again
    assert ecu.counters.counter == 1
    ecu.step(4 * DT, [(tx.frame_id, b"\x00", False)])
    assert ecu.counters.length == 1
    assert ecu.commands_ok == 2


def test_vents_when_commands_stop(cfg):
    ecu = make(cfg)
    tx = TxFrame(cfg.db, "ValveCommand")
    for k in range(100):
        ecu.step(k * DT, [command(tx, 1, 1)])
    assert not ecu.vented
    timeout_ticks = round(cfg.ecu.command_timeout_ms)
    t = 100 * DT
    for k in range(timeout_ticks):
        ecu.step(t + k * DT, [])
    assert not ecu.vented  # within the timeout the last command holds
    for k in range(timeout_ticks, timeout_ticks + 2):
        ecu.step(t + k * DT, [])
    assert ecu.vented and ecu.timeouts == 1
    for k in range(200):  # both chambers exhaust
        ecu.step(t + (timeout_ticks + 2 + k) * DT, [])
    assert ecu.plant.truth.pressures_pa[0] < 1.5e5 and ecu.plant.truth.pressures_pa[1] < 1.5e5
