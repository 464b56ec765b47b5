"""Run a command inside a private network namespace with only loopback (DESIGN §6.3)."""

from __future__ import annotations

import shlex
import shutil
import subprocess

SETUP = "ip link set lo up && ip route add 224.0.0.0/4 dev lo"


def netns_unavailable_reason() -> str | None:
    """None if a private namespace with multicast on lo can be made here, else why not."""
    if shutil.which("unshare") is None:
        return "unshare(1) not found (util-linux)"
    if shutil.which("ip") is None:
        return "ip(8) not found (iproute2)"
    try:
        r = subprocess.run(["unshare", "-n", "sh", "-c", SETUP], capture_output=True, text=True, timeout=20)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"unshare -n failed: {exc}"
    if r.returncode != 0:
        return f"cannot create a private network namespace: {r.stderr.strip() or r.returncode}"
    return None


def run_in_netns(argv: list[str], timeout: float, cwd: str | None = None) -> subprocess.CompletedProcess:
    cmd = f"{SETUP} && exec {shlex.join(argv)}"
    return subprocess.run(["unshare", "-n", "sh", "-c", cmd], capture_output=True, text=True, timeout=timeout, cwd=cwd)
