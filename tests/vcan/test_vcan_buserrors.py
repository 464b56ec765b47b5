"""Bus errors on real SocketCAN (vcan0 in the VM): the interface goes down under the running
daemon, comes back, and a bus-off error frame arrives.

The daemon must keep running, go SAFE at once, retry the bus with backoff (its log says so),
take the bus again when vcan0 is back up, stay SAFE although the inputs are fresh and Enable
is still 1, and only become ACTIVE after a re-enable (Enable 0, then 1). The bench supervisor
is the test itself (a GearRequest sender thread whose Enable it controls); sim-ecu plays the
actuator. States and log lines are asserted; times are measured and printed, never asserted.
"""

from __future__ import annotations

import re
import subprocess
import threading
import time

import can
import pytest

from .vcanlib import (
    CHANNEL,
    DAEMON_READY,
    DBC,
    ECU_READY,
    START_TIMEOUT_S,
    STATE,
    STATUS_TIMEOUT_S,
    Monitor,
    Timer,
    daemon,
    read_report,
    sim_ecu,
)

pytestmark = pytest.mark.vcan

SETS = {
    # generous input timeouts for the slow VM (the timeouts are test_vcan.py's business)
    "frames__position__timeout_periods": "50",
    "frames__setpoint__timeout_periods": "50",
    "bus__retry_initial_s": "0.2",
    "bus__retry_max_s": "2.0",
}


class ResilientMonitor(Monitor):
    """Monitor whose socket outlives the interface going down (ENETDOWN once, then quiet)."""

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                m = self.bus.recv(timeout=0.5)
            except can.CanError:
                time.sleep(0.2)
                continue
            except Exception:  # noqa: BLE001 - closed on shutdown
                return
            if m is None or m.arbitration_id != self.STATUS_ID or len(m.data) != 8:
                continue
            with self.lock:
                self._status_raw = bytes(m.data)
                self.status_frames += 1
                st = m.data[0] & 0x07
                if not self.states_seen or self.states_seen[-1] != st:
                    self.states_seen.append(st)


class Supervisor:
    """GearRequest (Neutral) every 20 ms on vcan0, E2E protected; ``enable`` switchable; survives ENETDOWN."""

    def __init__(self) -> None:
        from hil_runtime.codec import TxFrame, load_dbc

        self.tx = TxFrame(load_dbc(DBC), "GearRequest")
        self.bus = can.Bus(interface="socketcan", channel=CHANNEL, receive_own_messages=False)
        self.enable = True
        self.sent = 0
        self.send_errors = 0
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, name="supervisor", daemon=True)
        self._t.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            data = self.tx.encode({"Gear": 1, "Enable": 1 if self.enable else 0})
            try:
                self.bus.send(can.Message(arbitration_id=self.tx.frame_id, data=data, is_extended_id=False),
                              timeout=0.1)
                self.sent += 1
            except can.CanError:
                self.send_errors += 1
            time.sleep(0.02)

    def sent_after(self, n: int, k: int, timeout: float = 60.0) -> None:
        deadline = time.monotonic() + timeout
        while self.sent < n + k and time.monotonic() < deadline:
            time.sleep(0.05)
        assert self.sent >= n + k, f"the supervisor sent {self.sent - n} of {k} frames"

    def error_frame(self, can_id: int) -> None:
        self.bus.send(can.Message(is_error_frame=True, arbitration_id=can_id, data=bytes(8), is_extended_id=False))

    def close(self) -> None:
        self._stop.set()
        self._t.join(timeout=10)
        self.bus.shutdown()


def _ip_link(state: str) -> None:
    subprocess.run(["ip", "link", "set", CHANNEL, state], check=True, timeout=60, capture_output=True)


def _re_enable(sup, mon, procs, tm, what):
    n = sup.sent
    sup.enable = False
    mon.wait_status(lambda s: s["State"] == STATE["READY"], f"READY after Enable=0 ({what})", procs=procs)
    sup.sent_after(n, 3)  # the daemon has seen Enable=0 (re-armed)
    sup.enable = True
    mon.wait_status(lambda s: s["State"] == STATE["ACTIVE"], f"ACTIVE after Enable=1 ({what})", procs=procs)
    tm.mark(f"re-enabled: ACTIVE ({what})")


def _fresh_but_safe(mon, procs, what, frames=10):
    """Wait for a status frame after the fault that says SAFE with fresh inputs; the next frames say SAFE too.

    Only frames counted from now on: while the daemon's bus was down the monitor's latest
    frame is the last one from before the fault (ACTIVE, fresh).
    """
    n0 = mon.status_frames
    deadline = time.monotonic() + STATUS_TIMEOUT_S
    s = None
    while time.monotonic() < deadline:
        s = mon.snapshot()
        if mon.status_frames > n0 and s["PositionFresh"] == 1 and s["SetpointFresh"] == 1 \
                and s["State"] == STATE["SAFE"]:
            break
        time.sleep(0.05)
    else:
        raise AssertionError(f"no SAFE status frame with fresh inputs ({what}); last: {s}\n{procs.tails()}")
    n = mon.status_frames
    while mon.status_frames < n + frames and time.monotonic() < deadline:
        s = mon.snapshot()
        assert s["State"] == STATE["SAFE"], (what, s)
        time.sleep(0.05)
    assert mon.snapshot()["State"] == STATE["SAFE"]


def test_interface_down_up_and_bus_off_go_safe_retry_and_need_re_enable(out_dir, procs):
    tm = Timer(out_dir)
    mon = ResilientMonitor()
    sup = None
    try:
        ecu = sim_ecu(procs, out_dir, **SETS)
        hil = daemon(procs, out_dir, **SETS)
        ecu.wait_log(ECU_READY)
        hil.wait_log(DAEMON_READY)
        sup = Supervisor()
        mon.wait_status(lambda s: s["State"] == STATE["ACTIVE"], "ACTIVE", timeout=START_TIMEOUT_S, procs=procs)
        tm.mark("daemon ACTIVE")

        # --- 1. vcan0 down: SAFE at once, retries with backoff, the daemon keeps running
        _ip_link("down")
        tm.mark("vcan0 down")
        hil.wait_log(r"state ACTIVE -> SAFE: bus fault: (receive|send) failed: .*Network is down",
                     timeout=STATUS_TIMEOUT_S)
        tm.mark("daemon: bus fault, SAFE")
        hil.wait_log(rf"bus socketcan:{CHANNEL} still down \(attempt 2\): {CHANNEL} is down; next try in",
                     timeout=STATUS_TIMEOUT_S)
        tm.mark("daemon: second re-open attempt")
        assert hil.alive(), hil.tail()
        _ip_link("up")
        tm.mark("vcan0 up")
        hil.wait_log(rf"bus socketcan:{CHANNEL} re-opened after", timeout=STATUS_TIMEOUT_S)
        tm.mark("daemon: bus re-opened")
        # fresh inputs, Enable still 1: SAFE (the safety rule), until a re-enable
        _fresh_but_safe(mon, procs, "after vcan0 up")
        tm.mark("fresh inputs, still SAFE")
        _re_enable(sup, mon, procs, tm, "after vcan0 up")

        # --- 2. a bus-off error frame (vcan carries an injected one to sockets that ask for errors)
        sup.error_frame(0x040)  # CAN_ERR_BUSOFF
        tm.mark("bus-off error frame sent")
        hil.wait_log(r"state ACTIVE -> SAFE: bus fault: error frame: bus-off", timeout=STATUS_TIMEOUT_S)
        tm.mark("daemon: bus-off, SAFE")
        _fresh_but_safe(mon, procs, "after bus-off")
        _re_enable(sup, mon, procs, tm, "after bus-off")

        assert hil.stop() == 0, hil.tail()  # SIGTERM: exit 0
        assert ecu.stop() == 0, ecu.tail()
        tm.mark("stopped")
    finally:
        if sup is not None:
            sup.close()
        mon.close()

    report = read_report(out_dir)
    changes = [(c["from"], c["to"], c["reason"]) for c in report["state_changes"]]
    print("state changes:", changes)
    print("bus:", report["bus"])
    faults = [c for c in changes if c[2].startswith("bus fault")]
    assert [c[:2] for c in faults] == [("ACTIVE", "SAFE"), ("ACTIVE", "SAFE")], changes
    assert "Network is down" in faults[0][2] and faults[1][2] == "bus fault: error frame: bus-off"
    for f in faults:  # each followed by the re-arm and the re-enable, nothing in between
        i = changes.index(f)
        assert changes[i + 1:i + 3] == [("SAFE", "READY", "inputs fresh, re-armed"), ("READY", "ACTIVE", "enabled")]
    bus = report["bus"]
    assert bus["faults"] == 2 and bus["reopens"] == 2 and bus["up"] is True, bus
    assert bus["error_frame_kinds"] == {"bus-off": 1}, bus
    log = hil.log()
    attempts = [float(x) for x in re.findall(r"still down \(attempt \d+\): .*; next try in ([0-9.]+) s", log)]
    print("re-open waits while vcan0 was down:", attempts)
    assert attempts[:2] == [0.4, 0.8], attempts  # 0.2 s before the first attempt, then doubling
