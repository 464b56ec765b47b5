"""Closed loop in virtual time: the shipped gearbox scenario with sensor noise on and a
control model whose parameters are off from the plant's by at least 10 %."""

import json
import subprocess
import sys
from pathlib import Path

import can
import numpy as np
import pytest

from hil_runtime.config import load_config
from hil_runtime.scenario import load_scenario, setpoint_choices
from hil_runtime.sil import run_sil

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / "configs" / "gearbox.yaml"
SCENARIO = REPO / "scenarios" / "gearbox_shifts.yaml"
SETTLE_LIMIT_S = 0.25
TOL_MM = 0.5
RMSE_LIMIT_KPA = 20.0


def _scenario(cfg, path):
    sp = cfg.frames.setpoint
    return load_scenario(path, setpoint_choices(cfg.db, sp.message, sp.signal))


@pytest.fixture(scope="module")
def cfg():
    return load_config(CONFIG)


@pytest.fixture(scope="module")
def shipped(cfg, tmp_path_factory):
    out = tmp_path_factory.mktemp("sil")
    report = run_sil(cfg, _scenario(cfg, SCENARIO), out)
    return report, out


def test_premise_noise_on_and_control_model_off_by_ten_percent(cfg):
    plant = cfg.plant.params
    assert plant.sensor_noise_m > 0.0
    assert plant.sensor_resolution_m > 0.0
    model = cfg.observer.params
    pairs = _model_vs_plant_pairs(model, plant)
    assert len(pairs) >= 4
    for name, m, p in pairs:
        assert abs(m - p) / abs(p) >= 0.10 - 1e-12, f"{name}: control model {m} vs plant {p} differ by < 10 %"


def _model_vs_plant_pairs(model, plant):
    """(name, control-model value, plant value) of the parameters the two models share."""
    from tests.sil.param_pairs import shared_parameter_pairs

    return shared_parameter_pairs(model, plant)


def test_report_has_the_documented_keys(shipped):
    report, out = shipped
    on_disk = json.loads((out / "report.json").read_text())
    for key in ("rig", "scenario", "duration_s", "loop", "observer", "moves", "frames", "state_changes"):
        assert key in on_disk
    for key in ("rate_hz", "ticks", "missed", "period_error_us", "step_us"):
        assert key in on_disk["loop"]
    assert set(on_disk["loop"]["period_error_us"]) == {"p50", "p99", "max"}
    assert set(on_disk["frames"]["rejected"]) == {"crc", "counter", "length", "range", "unknown"}
    for m in on_disk["moves"]:
        for key in ("from", "to", "t_start_s", "settle_time_s", "overshoot_mm", "final_error_mm", "valve_switches"):
            assert key in m
    assert on_disk["scenario"] == "gearbox_shifts"


def test_every_shift_settles_fast_and_accurately(shipped):
    report, _ = shipped
    moves = [m for m in report["moves"] if m["from"] != m["to"]]
    assert [(m["from"], m["to"]) for m in moves] == [
        ("Neutral", "High"), ("High", "Neutral"), ("Neutral", "Low"), ("Low", "Neutral")]
    for m in moves:
        assert m["settle_time_s"] is not None, m
        assert m["settle_time_s"] <= SETTLE_LIMIT_S, m
        assert m["final_error_mm"] <= TOL_MM, m
    # Neutral is reached without overshooting past the detent's window
    for m in moves:
        if m["to"] == "Neutral":
            assert m["overshoot_mm"] <= TOL_MM, m


def test_ekf_pressure_rmse_within_limit(shipped):
    report, _ = shipped
    rmse = report["observer"]["pressure_rmse_kpa"]
    assert report["observer"]["type"] == "ekf"
    assert rmse["ch1"] <= RMSE_LIMIT_KPA, rmse
    assert rmse["ch2"] <= RMSE_LIMIT_KPA, rmse


def test_no_frame_rejected_and_no_safe_state_on_a_clean_bus(shipped):
    report, _ = shipped
    assert sum(report["frames"]["rejected"].values()) == 0
    assert report["frames"]["stale_events"] == 0
    assert [c["to"] for c in report["state_changes"]] == ["READY", "ACTIVE"]
    assert report["ecu"]["command_timeouts"] == 0


def test_frame_log_reads_back_and_decodes_with_cantools(shipped, tmp_path):
    report, out = shipped
    frames = list(can.LogReader(str(out / "frames.blf")))
    ids = {m.arbitration_id for m in frames}
    assert {0x0A0, 0x0B0, 0x100, 0x300, 0x310, 0x400, 0x401} <= ids
    # ~1 position + 1 command per tick
    assert len(frames) >= 2 * report["loop"]["ticks"]
    # re-export as a candump -L log and decode it with the cantools CLI
    log = tmp_path / "capture.log"
    with can.CanutilsLogWriter(str(log), channel="vcan0") as w:
        for m in frames[:3000]:
            w.on_message_received(m)
    r = subprocess.run([sys.executable, "-m", "cantools", "decode", str(REPO / "dbc" / "gearbox.dbc")],
                       stdin=log.open(), capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "Unknown frame id" not in r.stdout
    assert r.stdout.count(" ::") == 3000  # every line decoded
    for name in ("ActuatorPosition(", "ValveCommand(", "GearRequest(", "RuntimeStatus("):
        assert name in r.stdout


def test_plots_are_written(shipped):
    report, out = shipped
    pngs = sorted(out.glob("*.png"))
    assert (out / "overview.png") in pngs
    assert len(pngs) >= 1 + 4  # overview + one per gear change
    for p in pngs:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_deterministic_for_a_seed_and_different_for_another(cfg):
    sc = _scenario(cfg, SCENARIO)
    a = run_sil(cfg, sc, None, seed=7)
    b = run_sil(cfg, sc, None, seed=7)
    c = run_sil(cfg, sc, None, seed=8)
    for col in ("z_m", "est_p1_pa", "est_p2_pa", "cmd0", "cmd1"):
        assert np.array_equal(a["_arrays"][col], b["_arrays"][col], equal_nan=True), col
    assert not np.array_equal(a["_arrays"]["z_m"], c["_arrays"]["z_m"], equal_nan=True)
    assert a["moves"] == b["moves"]


def test_request_during_a_shift_supersedes_it(cfg):
    sc = _scenario(cfg, REPO / "tests" / "files" / "scenarios" / "superseded.yaml")
    report = run_sil(cfg, sc, None)
    moves = report["moves"]
    high = [m for m in moves if m["to"] == "High"]
    low = [m for m in moves if m["to"] == "Low"]
    assert high and high[0].get("superseded") is True
    assert low and low[0]["settle_time_s"] is not None and low[0]["settle_time_s"] <= SETTLE_LIMIT_S
    assert low[0]["final_error_mm"] <= TOL_MM
