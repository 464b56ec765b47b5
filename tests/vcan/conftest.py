"""The vcan tier: real SocketCAN on vcan0 (in the VM of run_in_vm.sh, or a host that has vcan0).

Without vcan0 every test here skips (the host run of tools/test.sh also deselects them
with ``-m "not vcan"``); with ``VCAN_REQUIRED=1`` (set by run_in_vm.sh) a missing vcan0,
can-utils or a non-Linux host is a failure instead.
Results go to ``$VCAN_OUT/<test>/`` when VCAN_OUT is set (the VM's writable directory),
else to pytest's tmp_path; per-test times to ``$VCAN_OUT/durations.json``.
"""

from __future__ import annotations

import json
import os
import re
import shutil
from pathlib import Path

import pytest

from .vcanlib import CHANNEL, Procs, vcan_present

_DURATIONS: dict[str, float] = {}


def _missing() -> str | None:
    if not vcan_present():
        return f"{CHANNEL} not present (run tests/vcan/run_in_vm.sh, or: modprobe vcan && ip link add dev {CHANNEL} type vcan && ip link set up {CHANNEL})"
    for tool in ("candump", "cansend", "cangen"):
        if shutil.which(tool) is None:
            return f"{tool} not found (can-utils)"
    return None


@pytest.fixture(autouse=True)
def _need_vcan():
    reason = _missing()
    if reason is not None:
        if os.environ.get("VCAN_REQUIRED") == "1":
            pytest.fail(f"vcan tier required but {reason}")
        pytest.skip(reason)


@pytest.fixture
def out_dir(request, tmp_path) -> Path:
    base = os.environ.get("VCAN_OUT")
    if not base:
        return tmp_path
    name = re.sub(r"[^A-Za-z0-9_.-]+", "_", request.node.name)
    d = Path(base) / name
    shutil.rmtree(d, ignore_errors=True)
    d.mkdir(parents=True)
    return d


@pytest.fixture
def procs(out_dir):
    p = Procs(out_dir)
    yield p
    p.kill_all()  # whatever a failing test left running


def pytest_runtest_logreport(report):
    # setup + call + teardown of each test, seconds
    _DURATIONS[report.nodeid] = round(_DURATIONS.get(report.nodeid, 0.0) + report.duration, 2)


def pytest_sessionfinish(session, exitstatus):
    base = os.environ.get("VCAN_OUT")
    if base and _DURATIONS:
        Path(base, "durations.json").write_text(json.dumps(_DURATIONS, indent=2) + "\n")
