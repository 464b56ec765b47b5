"""SIGKILL mid-run: the frame log up to the last flush reads back with can.LogReader.

Also, end to end through the real daemon: a full disk under the log directory sets
the LoggingDegraded bit of the RuntimeStatus frames on the bus, control goes on, and
the bit clears when space returns.

Three set-ups:

* a small subprocess that logs real frames with FrameLog (BLF, ASC, rotating BLF);
* ``hil-runtime run`` with sim-ecu over udp_multicast in a private network namespace
  (only loopback, tests/multiproc/netns.py), killed with SIGKILL;
* the same in a private network + mount namespace whose log directory is an 8 MiB
  tmpfs filled up but for 32 KiB (mounted inside that namespace only, gone with it).

Timing is asserted loosely: the last logged frame must be no older than the flush
interval plus a generous margin at the moment of the kill.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import pytest

from .orchestrate import stop_all as _stop  # SIGTERM what still runs, collect the exit statuses

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / "configs" / "gearbox.yaml"
BUS = ["--set", "bus.interface=udp_multicast", "--set", "bus.channel=239.74.163.2"]
MARGIN_S = 1.5  # scheduling slack on a loaded 2-core machine (the bound itself is flush_interval_s)

pytestmark = pytest.mark.multiproc

# --------------------------------------------------------------------------- FrameLog in a subprocess

WRITER = r"""
import sys, time, can
from hil_runtime.framelog import FrameLog
out, fmt, flush_s, max_bytes = sys.argv[1], sys.argv[2], float(sys.argv[3]), int(sys.argv[4])
flog = FrameLog(out, fmt, threaded=True, flush_interval_s=flush_s, signal_columns=("t_s", "i"), max_bytes=max_bytes)
print("ready", flush=True)
i = 0
while True:
    now = time.time()
    flog.frame(can.Message(arbitration_id=0x0B0, data=i.to_bytes(4, "little") + b"\x00\x00", timestamp=now,
                           is_extended_id=False, is_rx=True))
    flog.frame(can.Message(arbitration_id=0x0A0, data=bytes([i & 0xFF, 1]), timestamp=now, is_extended_id=False,
                           is_rx=False))
    flog.signals((round(now, 6), i))
    i += 1
    time.sleep(0.0005)
"""


@pytest.mark.parametrize("fmt,max_bytes", [("blf", 0), ("asc", 0), ("blf", 65536)])
def test_framelog_process_killed_reads_back_up_to_the_last_flush(tmp_path, fmt, max_bytes):
    from hil_runtime.framelog import log_files

    flush_s = 1.0
    p = subprocess.Popen([sys.executable, "-c", WRITER, str(tmp_path), fmt, str(flush_s), str(max_bytes)],
                         stdout=subprocess.PIPE, text=True, cwd=str(REPO))
    try:
        assert p.stdout.readline().strip() == "ready"
        time.sleep(2.5)
        t_kill = time.time()
        p.send_signal(signal.SIGKILL)
        assert p.wait(timeout=30) == -signal.SIGKILL
    finally:
        if p.poll() is None:
            p.kill()
    # every file decodes with python-can's reader (ASC: absolute times from the file's date line)
    kw = {"relative_timestamp": False} if fmt == "asc" else {}
    msgs = [m for f in log_files(tmp_path, f"frames.{fmt}") for m in can.LogReader(str(f), **kw)]
    pos = [m for m in msgs if m.arbitration_id == 0x0B0]
    assert len(pos) > 500, len(pos)
    seq = [int.from_bytes(bytes(m.data[:4]), "little") for m in pos]
    assert seq == list(range(len(seq)))  # nothing missing up to the last flush
    last = max(m.timestamp for m in msgs)
    # ASC keeps times relative to a date line that python-can writes and reads back to the ms and
    # rebuilds only approximately (seen: 27 ms late); BLF keeps them to the ns
    late = 0.5 if fmt == "asc" else 0.01
    assert t_kill - flush_s - MARGIN_S <= last <= t_kill + late, (t_kill, last)
    if max_bytes:
        assert len(log_files(tmp_path, f"frames.{fmt}")) >= 2
    rows = [line.split(",") for p_ in log_files(tmp_path, "signals.csv") for line in p_.read_text().splitlines()]
    assert rows[0] == ["t_s", "i"] and all(len(r) == 2 for r in rows)
    assert float(rows[-1][0]) >= t_kill - flush_s - MARGIN_S


# --------------------------------------------------------------------------- the real daemon


def _netns_or_skip(mount: bool = False) -> None:
    from .netns import netns_unavailable_reason

    reason = netns_unavailable_reason()
    if reason is None and mount:
        r = subprocess.run(["unshare", "-m", "true"], capture_output=True, text=True, timeout=20)
        if r.returncode != 0:
            reason = f"cannot create a private mount namespace: {r.stderr.strip()}"
    if reason is not None:
        pytest.skip(reason)


def _run_driver(mode: str, out: Path, *, mount: bool = False, timeout: float = 180) -> dict:
    from .netns import SETUP

    argv = [sys.executable, "-m", "tests.multiproc.test_sigkill_log", mode, str(out)]
    cmd = f"{SETUP} && exec " + " ".join(f"'{a}'" for a in argv)
    ns = ["unshare", "-n", "-m", "--propagation", "private"] if mount else ["unshare", "-n"]
    r = subprocess.run([*ns, "sh", "-c", cmd], capture_output=True, text=True, timeout=timeout, cwd=str(REPO))
    print(r.stdout[-3000:], r.stderr[-3000:])
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads((out / "driver.json").read_text())


def test_daemon_killed_with_sigkill_leaves_a_readable_frame_log(tmp_path):
    _netns_or_skip()
    res = _run_driver("kill", tmp_path)
    assert res["hil-runtime"] == -signal.SIGKILL, res["logs"]
    run = tmp_path / "run"
    assert not (run / "report.json").exists()  # it really died without cleaning up
    msgs = list(can.LogReader(str(run / "frames.blf")))
    ids = {m.arbitration_id for m in msgs}
    assert {0x0A0, 0x0B0, 0x300} <= ids, ids  # commands sent, positions received, status sent
    assert len(msgs) > 1000, len(msgs)
    last = max(m.timestamp for m in msgs)
    t_kill = res["t_kill"]
    assert t_kill - 1.0 - MARGIN_S <= last <= t_kill + 0.05, (t_kill, last)  # flush_interval_s: 1.0 (default)
    import cantools

    db = cantools.database.load_file(str(REPO / "dbc" / "gearbox.dbc"))
    for m in msgs[-200:]:
        db.decode_message(m.arbitration_id, m.data)  # the last frames before the kill decode
    lines = (run / "signals.csv").read_text().splitlines()
    assert lines[0].startswith("t_s,state") and len(lines) > 500


def test_full_disk_sets_the_status_bit_on_the_bus_and_clears_when_space_returns(tmp_path):
    _netns_or_skip(mount=True)
    if os.geteuid() != 0:
        pytest.skip("needs root to mount a tmpfs in a private mount namespace")
    res = _run_driver("fill", tmp_path, mount=True, timeout=240)
    assert res["hil-runtime"] == 0, res["logs"]  # SIGTERM -> clean exit even after a full disk
    bits = [b for _, b in res["status"]]
    assert bits, res["logs"]
    # 0 while logging works, 1 once the disk is full (control goes on: status keeps coming), 0 after space returns
    runs = [b for i, b in enumerate(bits) if i == 0 or b != bits[i - 1]]
    assert runs == [0, 1, 0], runs
    t_full = [t for t, b in res["status"] if b == 1]
    assert t_full[-1] - t_full[0] >= 1.0  # status frames kept flowing while degraded
    assert res["freed_at"] is not None
    report = json.loads((tmp_path / "run-copy" / "report.json").read_text())
    assert report["logging_degraded"] is True
    lg = report["logging"]
    assert lg["degraded"] is False and lg["frames"]["lost"] > 0 and lg["frames"]["failures"] >= 1
    assert len(lg["frames"]["files"]) >= 2
    states = [c["to"] for c in report["state_changes"]]
    assert "FAULT" not in states  # the control loop never noticed
    frames_back = 0
    for f in lg["frames"]["files"]:
        frames_back += sum(1 for _ in can.LogReader(str(tmp_path / "run-copy" / Path(f).name)))
    assert frames_back == lg["frames"]["written"]
    assert "logging degraded" in res["logs"]["hil-runtime"] and "logging resumed" in res["logs"]["hil-runtime"]
    assert res["logs"]["hil-runtime"].count("logging degraded: frame log") == 1


# --------------------------------------------------------------------------- driver (runs inside the namespaces)


def _start(out: Path, name: str, args: list[str], logs: dict) -> subprocess.Popen:
    fh = open(out / f"{name}.log", "w")  # noqa: SIM115
    logs[name] = fh
    return subprocess.Popen([sys.executable, *args], stdout=fh, stderr=subprocess.STDOUT)


def _wait_for(pred, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.05)
    return False


def _drive_kill(out: Path) -> dict:
    logs: dict = {}
    result: dict = {}
    procs = {"sim-ecu": _start(out, "sim-ecu", ["-m", "sim_ecu", str(CONFIG), *BUS], logs)}
    blf = out / "run" / "frames.blf"
    try:
        time.sleep(1.0)
        hil = _start(out, "hil-runtime", ["-m", "hil_runtime", "run", str(CONFIG), *BUS, "--out", str(out / "run")], logs)
        procs["hil-runtime"] = hil
        # the first flush that carries frames: the log is running (imports take a while on a loaded VM)
        result["started"] = _wait_for(lambda: blf.exists() and blf.stat().st_size > 4096, 90)
        time.sleep(2.5)
        result["t_kill"] = time.time()
        hil.send_signal(signal.SIGKILL)
        result["hil-runtime"] = hil.wait(timeout=30)
    finally:
        _stop(procs, result)
        for fh in logs.values():
            fh.close()
    result["logs"] = {n: (out / f"{n}.log").read_text()[-4000:] for n in logs}
    return result


def _drive_fill(out: Path) -> dict:
    import cantools

    mnt = out / "mnt"
    mnt.mkdir()
    subprocess.run(["mount", "-t", "tmpfs", "-o", "size=8m", "hil-test", str(mnt)], check=True)
    filler = mnt / "filler"
    with filler.open("wb") as fh:  # leave 32 KiB: the log opens, then fills up within a second or so;
        fh.write(os.urandom(8 * 2**20 - 32 * 1024))  # freed, the 8 MiB last the rest of the run
    db = cantools.database.load_file(str(REPO / "dbc" / "gearbox.dbc"))
    status = db.get_message_by_name("RuntimeStatus")
    seen: list = []
    done = threading.Event()
    bus = can.Bus(interface="udp_multicast", channel="239.74.163.2", receive_own_messages=False)

    def listen():
        while not done.is_set():
            m = bus.recv(0.1)
            if m is not None and m.arbitration_id == status.frame_id:
                v = db.decode_message(m.arbitration_id, m.data, decode_choices=False)
                seen.append((time.time(), int(v["LoggingDegraded"])))

    th = threading.Thread(target=listen, daemon=True)
    th.start()
    logs: dict = {}
    result: dict = {"freed_at": None}
    procs = {"sim-ecu": _start(out, "sim-ecu", ["-m", "sim_ecu", str(CONFIG), *BUS], logs)}
    try:
        time.sleep(1.0)
        procs["hil-runtime"] = _start(out, "hil-runtime", [
            "-m", "hil_runtime", "run", str(CONFIG), *BUS, "--out", str(mnt / "run"),
            "--set", "logging.retry_interval_s=0.5", "--set", "logging.flush_interval_s=0.2"], logs)
        degraded_since = None
        end = time.monotonic() + 120
        while time.monotonic() < end:  # degraded for 1.5 s, then free the space
            if seen and seen[-1][1] == 1:
                degraded_since = degraded_since or time.monotonic()
                if time.monotonic() - degraded_since > 1.5:
                    break
            time.sleep(0.05)
        if degraded_since is not None:
            filler.unlink()
            result["freed_at"] = time.time()
            _wait_for(lambda: seen and seen[-1][1] == 0, 30)
            time.sleep(1.0)
    finally:
        hil = procs.pop("hil-runtime", None)
        if hil is not None:
            _stop({"hil-runtime": hil}, result)  # daemon first: its last status frames
        _stop(procs, result)
        done.set()
        th.join(5)
        bus.shutdown()
        for fh in logs.values():
            fh.close()
        subprocess.run(["cp", "-r", str(mnt / "run"), str(out / "run-copy")])
        subprocess.run(["umount", str(mnt)])
    result["status"] = seen
    result["logs"] = {n: (out / f"{n}.log").read_text()[-6000:] for n in logs}
    return result


def main() -> int:
    mode, out = sys.argv[1], Path(sys.argv[2])
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    res = _drive_kill(out) if mode == "kill" else _drive_fill(out)
    (out / "driver.json").write_text(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
