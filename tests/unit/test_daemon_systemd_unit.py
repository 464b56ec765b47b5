"""The shipped systemd unit: the settings issue 5 asks for, a command line the CLI accepts,
and ``systemd-analyze verify`` finds nothing to complain about."""

from __future__ import annotations

import re
import shlex
import shutil
import subprocess
from pathlib import Path

import pytest

from hil_runtime.cli import build_parser

REPO = Path(__file__).resolve().parents[2]
UNIT = REPO / "systemd" / "hil-runtime@.service"


def parse_unit(text: str) -> dict[str, list[tuple[str, str]]]:
    """section -> [(key, value)] in order (systemd allows repeated keys)."""
    out: dict[str, list[tuple[str, str]]] = {}
    section = None
    for line in text.splitlines():
        line = line.strip()
        if not line or line[0] in "#;":
            continue
        m = re.fullmatch(r"\[(\w+)\]", line)
        if m:
            section = m.group(1)
            out.setdefault(section, [])
            continue
        key, sep, value = line.partition("=")
        assert sep and section is not None, f"not a key=value line: {line!r}"
        out[section].append((key.strip(), value.strip()))
    return out


@pytest.fixture(scope="module")
def unit():
    return parse_unit(UNIT.read_text())


def _one(unit, section, key):
    values = [v for k, v in unit[section] if k == key]
    assert len(values) == 1, f"[{section}] {key}: {values}"
    return values[0]


def test_the_unit_has_the_settings_the_bench_needs(unit):
    s = "Service"
    assert _one(unit, s, "Type") == "notify"
    assert _one(unit, s, "NotifyAccess") == "main"
    assert _one(unit, s, "Restart") == "on-failure"
    assert _one(unit, s, "WatchdogSec") == "2s"
    assert _one(unit, s, "TimeoutStartSec") == "infinity"  # READY=1 waits for the first position frame
    assert _one(unit, s, "ExecReload") == "/bin/kill -HUP $MAINPID"
    assert int(_one(unit, s, "LimitRTPRIO")) >= 80  # realtime.priority's default
    assert _one(unit, s, "LimitMEMLOCK") == "infinity"
    assert _one(unit, s, "NoNewPrivileges") == "yes"
    assert _one(unit, s, "ProtectSystem") == "strict"
    assert _one(unit, s, "RestrictAddressFamilies").split() == ["AF_CAN", "AF_PACKET", "AF_UNIX", "AF_NETLINK"]
    # the raw link's AF_PACKET ring needs CAP_NET_RAW, and nothing else is granted
    assert _one(unit, s, "CapabilityBoundingSet") == _one(unit, s, "AmbientCapabilities") == "CAP_NET_RAW"
    assert _one(unit, s, "IPAddressDeny") == "any"
    keys = {k for k, _ in unit[s]}
    # these would break the daemon: no SCHED_FIFO, no can0
    assert not keys & {"RestrictRealtime", "PrivateNetwork"}
    assert _one(unit, "Install", "WantedBy") == "multi-user.target"


def test_exec_start_is_a_valid_command_line_writing_where_the_sandbox_allows(unit):
    argv = shlex.split(_one(unit, "Service", "ExecStart"))
    assert argv[0].endswith("/hil-runtime") and argv[1:3] == ["run", "/etc/hil-runtime/%i.yaml"]
    args = build_parser().parse_args(argv[1:])
    assert args.func.__name__ == "_cmd_run"
    (log_dir,) = [o.split("=", 1)[1] for o in args.overrides if o.startswith("logging.dir=")]
    writable = [p.lstrip("-") for p in _one(unit, "Service", "ReadWritePaths").split()]
    assert any(log_dir == w or log_dir.startswith(w.rstrip("/") + "/") for w in writable), (log_dir, writable)
    assert log_dir == "/var/log/" + _one(unit, "Service", "LogsDirectory")
    # a restarted service never drives on its predecessor's Enable: the overrides load on the shipped config
    assert "frames.setpoint.rearm_at_start=true" in args.overrides
    from hil_runtime.config import load_config
    cfg = load_config(Path(__file__).resolve().parents[2] / "configs" / "gearbox.yaml",
                      [o.replace("%i", "gearbox") for o in args.overrides])
    assert cfg.frames.setpoint.rearm_at_start is True
    # numba's kernel cache where the sandbox lets the service write
    env = dict(e.split("=", 1) for e in _one(unit, "Service", "Environment").split())
    assert env["NUMBA_CACHE_DIR"] == "/var/cache/" + _one(unit, "Service", "CacheDirectory")


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed")
def test_systemd_analyze_verify_is_clean(tmp_path):
    # verify also checks that ExecStart's program exists: point it at one that does
    text = UNIT.read_text().replace("/opt/hil-runtime/bin/hil-runtime", shutil.which("true") or "/bin/true")
    (tmp_path / UNIT.name).write_text(text)
    r = subprocess.run(["systemd-analyze", "verify", "--man=no", str(tmp_path / "hil-runtime@gearbox.service")],
                       capture_output=True, text=True, timeout=60)
    about_unit = [line for line in (r.stdout + r.stderr).splitlines() if "hil-runtime@" in line]
    assert r.returncode == 0 and not about_unit, r.stdout + r.stderr


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed")
def test_systemd_analyze_verify_would_catch_a_typo(tmp_path):
    # the check above can fail: a bad value is reported (as "Failed to parse ..., ignoring")
    text = UNIT.read_text().replace("/opt/hil-runtime/bin/hil-runtime", "/bin/true").replace(
        "WatchdogSec=2s", "WatchdogSec=two")
    (tmp_path / UNIT.name).write_text(text)
    r = subprocess.run(["systemd-analyze", "verify", "--man=no", str(tmp_path / "hil-runtime@gearbox.service")],
                       capture_output=True, text=True, timeout=60)
    assert "Failed to parse sec value, ignoring: two" in r.stdout + r.stderr
