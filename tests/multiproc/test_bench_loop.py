"""hil-runtime bench loop, 3 s per run: both runs (without and with the real-time set-up) are reported
with every field, sane types and values. The bench makes its own private network namespace.

No timing threshold is asserted (shared noisy machine); counts, types and structure are.
"""

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from .netns import netns_unavailable_reason

REPO = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.multiproc
DIST_KEYS = ("n", "p50", "p99", "p99.9", "max")


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    if not Path("/sys/class/net/vcan0").exists():
        reason = netns_unavailable_reason()
        if reason is not None:
            print(f"SKIP bench loop: {reason}")
            pytest.skip(reason)
    out = tmp_path_factory.mktemp("bench")
    js = out / "loop.json"
    r = subprocess.run([sys.executable, "-m", "hil_runtime", "bench", "loop", str(REPO / "configs" / "gearbox.yaml"),
                        "--seconds", "3", "--warmup", "0.5", "--json", str(js), "--keep", str(out / "runs")],
                       capture_output=True, text=True, timeout=300, cwd=str(REPO))
    print(r.stdout[-3000:], r.stderr[-3000:])
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(js.read_text()), r, out


def _is_num(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def test_both_runs_are_reported(result):
    res, r, _ = result
    assert list(res["runs"]) == ["without_rt", "with_rt"]
    assert res["bench"] == "loop" and res["seconds"] == 3.0 and res["rate_hz"] == 1000.0
    assert res["machine"]["cpus"] >= 1 and len(res["machine"]["loadavg_start"]) == 3
    assert "without_rt:" in r.stdout and "with_rt:" in r.stdout


@pytest.mark.parametrize("mode", ["without_rt", "with_rt"])
def test_each_run_has_every_field_with_sane_values(result, mode):
    res, _, _ = result
    run = res["runs"][mode]
    assert run["errors"] == []
    # up to 3 s of 1 kHz ticks in the window (how many are skipped depends on the machine's load)
    assert 10 <= run["ticks"] <= 3001
    assert run["deadlines"] >= run["ticks"]
    assert isinstance(run["missed"], int) and run["missed"] == run["deadlines"] - run["ticks"]
    assert 0.0 <= run["missed_ratio"] <= 1.0
    for key in ("period_error_us", "lateness_us", "rx_to_tx_us"):
        d = run[key]
        assert set(DIST_KEYS) <= set(d), key
        assert d["n"] >= 5, key
        assert all(_is_num(d[k]) and d[k] >= 0 for k in DIST_KEYS[1:]), (key, d)
        assert d["p50"] <= d["p99"] <= d["p99.9"] <= d["max"], (key, d)
    assert isinstance(run["rx_to_tx_us"]["ticks_without_new_position"], int)
    for stage in ("rx", "observer", "controller", "tx"):
        assert _is_num(run["stage_us"][stage]["p50"]) and run["stage_us"][stage]["p50"] > 0
    assert set(run["cpu_percent"]) >= {"hil-runtime", "sim-ecu", "supervise"}
    assert set(run["machine_cpu"]) == {"busy_percent", "idle_percent", "steal_percent"}
    assert sum(run["machine_cpu"].values()) == pytest.approx(100.0, abs=0.5)
    assert all(_is_num(v) and 0 <= v <= 100 * res["machine"]["cpus"] for v in run["cpu_percent"].values())
    for name in ("hil-runtime", "sim-ecu", "supervise"):
        assert run["processes"][name]["exit"] == 0, (name, run["processes"][name])
    assert run["daemon_report"]["frames_rx"] > 10 and run["daemon_report"]["frames_tx"] > 10
    assert "ACTIVE" in run["daemon_report"]["states"]
    assert set(run["targets"]) == {"ratio_p99_lateness_to_cyclictest_p99", "period_error_p99_us", "missed_ratio",
                                   "rx_to_tx_p99_us"}
    for t in run["targets"].values():
        assert t["met"] in (True, False, None)


def test_realtime_set_up_is_off_then_on_and_reported_by_both_programs(result):
    res, _, _ = result
    off, on = res["runs"]["without_rt"]["realtime"], res["runs"]["with_rt"]["realtime"]
    assert off["daemon"]["enabled"] is False and off["sim-ecu"]["enabled"] is False
    for who, role in (("daemon", "daemon"), ("sim-ecu", "ecu")):
        rt = on[who]
        assert rt["enabled"] is True and rt["role"] == role
        for name in ("sched_fifo", "mlockall", "gc_freeze", "timer_slack"):
            assert rt["settings"][name]["status"] in ("applied", "refused"), (who, name)
            assert rt["settings"][name]["detail"]
        assert set(rt["applied"]) | set(rt["refused"]) | set(rt["off"]) == set(rt["settings"])


def test_cyclictest_side_by_side_where_installed(result):
    res, _, _ = result
    for mode in ("without_rt", "with_rt"):
        run = res["runs"][mode]
        if shutil.which("cyclictest") is None:
            assert run["cyclictest"] is None and run["ratio_p99_lateness_to_cyclictest_p99"] is None
            assert "rt-tests" in res["cyclictest"]["reason"]
            continue
        ct = run["cyclictest"]
        assert ct["n"] >= 100  # cycles at 1 kHz over the window
        assert all(_is_num(ct[k]) and ct[k] >= 0 for k in ("p50", "p99", "p99.9", "max"))
        assert ("--policy=fifo" in ct["command"]) == (mode == "with_rt")
        assert "-i 1000" in ct["command"]
        ratio = run["ratio_p99_lateness_to_cyclictest_p99"]
        if ct["p99"] > 0:
            assert ratio == pytest.approx(run["lateness_us"]["p99"] / ct["p99"], rel=1e-2, abs=1e-3)


def test_no_process_is_left_running(result):
    _, _, out = result
    for mode in ("without_rt", "with_rt"):
        win = json.loads((out / "runs" / mode / "window.json").read_text())
        assert all(p["exit"] != "killed" for p in win["processes"].values()), win["processes"]
    ps = subprocess.run(["ps", "-eo", "args"], capture_output=True, text=True).stdout
    assert str(out / "runs") not in ps
