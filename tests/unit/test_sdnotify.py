"""sd_notify by hand: addresses, datagrams, a no-op without NOTIFY_SOCKET, never blocking; the watchdog gate."""

import logging
import os
import socket
import uuid

import pytest

from hil_runtime.sdnotify import Notifier, WatchdogGate, notify_address, watchdog_interval_s


@pytest.fixture
def listener(tmp_path):
    path = str(tmp_path / "notify.sock")
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(path)
    s.settimeout(2.0)
    yield path, s
    s.close()


def _recv_all(s):
    out = []
    s.settimeout(0.2)
    try:
        while True:
            out.append(s.recv(4096).decode())
    except (TimeoutError, socket.timeout):
        return out


@pytest.mark.parametrize("value,expected", [
    ("/run/systemd/notify", "/run/systemd/notify"),
    ("@hil/notify", "\0hil/notify"),
    ("", None),
    ("@", None),
    ("vsock:2:1234", None),
    ("relative/path", None),
])
def test_notify_address(value, expected):
    assert notify_address(value) == expected


def test_no_notify_socket_is_a_no_op():
    n = Notifier(environ={})
    assert not n.enabled
    assert n.ready("x") is False and n.watchdog() is False and n.stopping() is False
    assert (n.sent, n.dropped) == (0, 0)


def test_messages_arrive_as_one_datagram_each_with_newline_separated_fields(listener):
    path, s = listener
    n = Notifier(environ={"NOTIFY_SOCKET": path})
    assert n.enabled
    assert n.ready("READY (first valid position)")
    assert n.status("SAFE\n(bus fault)")  # one line: a newline would start a new field
    assert n.watchdog()
    assert n.reloading("reloading")
    assert n.stopping("stopping: signal 15")
    got = _recv_all(s)
    assert got[0] == "READY=1\nSTATUS=READY (first valid position)"
    assert got[1] == "STATUS=SAFE (bus fault)"
    assert got[2] == "WATCHDOG=1"
    fields = got[3].split("\n")
    assert fields[0] == "RELOADING=1" and fields[1].startswith("MONOTONIC_USEC=") and int(fields[1].split("=")[1]) > 0
    assert fields[2] == "STATUS=reloading"
    assert got[4] == "STOPPING=1\nSTATUS=stopping: signal 15"
    assert len(got) == 5 and n.sent == 5
    n.close()
    assert not n.enabled and n.watchdog() is False


def test_abstract_namespace_address():
    name = f"hil-runtime-test-{uuid.uuid4().hex}"
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind("\0" + name)
    try:
        n = Notifier(environ={"NOTIFY_SOCKET": "@" + name})
        assert n.ready()
        s.settimeout(2.0)
        assert s.recv(4096) == b"READY=1"
    finally:
        s.close()


def test_missing_listener_drops_and_logs_once_never_raises(tmp_path, caplog):
    n = Notifier(environ={"NOTIFY_SOCKET": str(tmp_path / "nobody.sock")})
    with caplog.at_level(logging.WARNING, logger="hil_runtime.sdnotify"):
        assert n.watchdog() is False
        assert n.watchdog() is False
    assert n.dropped == 2 and n.sent == 0
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 1 and "sd_notify to" in lines[0] and "failed (1 dropped so far)" in lines[0]


def test_full_queue_never_blocks(listener):
    # nobody reads: the receive queue fills (net.unix.max_dgram_qlen), sends then fail with EAGAIN
    path, _s = listener
    n = Notifier(environ={"NOTIFY_SOCKET": path})
    for _ in range(2000):
        n.watchdog()
    assert n.dropped > 0 and n.sent + n.dropped == 2000


def test_unusable_notify_socket_value_is_reported(caplog):
    with caplog.at_level(logging.WARNING, logger="hil_runtime.sdnotify"):
        n = Notifier(environ={"NOTIFY_SOCKET": "relative/notify"})
    assert not n.enabled
    assert "NOTIFY_SOCKET='relative/notify' is neither a path nor an @abstract name" in caplog.text


@pytest.mark.parametrize("env,expected", [
    ({}, None),
    ({"WATCHDOG_USEC": "2000000"}, 2.0),
    ({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": str(os.getpid())}, 2.0),
    ({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": "1"}, None),  # meant for another process
    ({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": "x"}, None),
    ({"WATCHDOG_USEC": "0"}, None),
])
def test_watchdog_interval(env, expected):
    assert watchdog_interval_s(env) == expected


def test_bad_watchdog_usec_is_reported(caplog):
    with caplog.at_level(logging.WARNING, logger="hil_runtime.sdnotify"):
        assert watchdog_interval_s({"WATCHDOG_USEC": "2s"}) is None
    assert "WATCHDOG_USEC='2s' is not an integer: watchdog notifications off" in caplog.text


def test_watchdog_gate_pings_per_interval_only_while_deadlines_are_kept():
    g = WatchdogGate(0.5)
    assert g.poll(10.0, deadlines=0, missed=0) is True  # at once, then once per interval
    assert g.poll(10.2, deadlines=200, missed=0) is None
    assert g.poll(10.5, deadlines=500, missed=3) is True  # a few missed: healthy
    # persistently overrunning: 400 of the 500 deadlines of the next window skipped
    assert g.poll(11.0, deadlines=1000, missed=403) is False
    assert g.withheld == 1 and g.last_reason == "400 of 500 deadlines missed in the last 0.5 s"
    assert g.poll(11.2, deadlines=1200, missed=403) is None
    assert g.poll(11.5, deadlines=1500, missed=403) is True  # recovered
    assert g.last_reason is None
    # exactly half missed is still healthy; more is not
    assert g.poll(12.0, deadlines=2000, missed=653) is True
    assert g.poll(12.5, deadlines=2500, missed=904) is False


def test_watchdog_gate_rejects_a_bad_interval():
    with pytest.raises(ValueError, match="interval_s must be > 0, got 0"):
        WatchdogGate(0)
