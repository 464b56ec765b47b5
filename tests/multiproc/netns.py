"""Run a command inside a private network namespace with only loopback (docs/testing.md, multi-process tier)."""

from __future__ import annotations

import shlex
import subprocess

from hil_runtime.bench import NETNS_SETUP as SETUP  # one definition for the bench and the tests
from hil_runtime.bench import netns_unavailable_reason  # noqa: F401 - re-exported for the tests


def run_in_netns(argv: list[str], timeout: float, cwd: str | None = None) -> subprocess.CompletedProcess:
    cmd = f"{SETUP} && exec {shlex.join(argv)}"
    return subprocess.run(["unshare", "-n", "sh", "-c", cmd], capture_output=True, text=True, timeout=timeout, cwd=cwd)
