"""The daemon's bus link on a fake clock and a fake bus: what counts as lost, backoff, re-open, error frames."""

import errno
import logging
import types

import can
import pytest

from hil_runtime.config import load_config
from hil_runtime.errors import BusError, ConfigError
from hil_runtime.rt import Backoff, BusLink, describe_error_frame, interface_problem, is_down_error

from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / "configs" / "gearbox.yaml"

DOWN = can.CanOperationError("Failed to transmit: Network is down", errno.ENETDOWN)
NOBUFS = can.CanOperationError("Failed to transmit: No buffer space available", errno.ENOBUFS)


class FakeBus:
    def __init__(self):
        self.send_error = None
        self.recv_error = None
        self.incoming = []
        self.sent = []
        self.closed = False

    def send(self, msg, timeout=None):
        if self.send_error is not None:
            raise self.send_error
        self.sent.append(msg)

    def recv(self, timeout=None):
        if self.recv_error is not None:
            raise self.recv_error
        return self.incoming.pop(0) if self.incoming else None

    def shutdown(self):
        self.closed = True


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def _config(**bus):
    b = dict(interface="virtual", channel="fake", retry_initial_s=0.1, retry_max_s=1.0, fail_ticks=3)
    b.update(bus)
    return types.SimpleNamespace(bus=types.SimpleNamespace(**b))


class Opener:
    def __init__(self):
        self.buses = []
        self.error = None

    def __call__(self, config, consumed):
        if self.error is not None:
            raise self.error
        self.buses.append(FakeBus())
        return self.buses[-1]


def _link(**bus):
    clock, opener = Clock(), Opener()
    link = BusLink(_config(**bus), ["ActuatorPosition"], opener=opener, clock=clock)
    link.open()
    return link, clock, opener


def _tick(link, sends=1):
    link.receive([], [], frozenset(), None)
    for _ in range(sends):
        link.send(can.Message(arbitration_id=0x0A0, data=b"\x00\x00", is_extended_id=False))
    link.end_tick()
    return link.take_lost()


def test_interface_down_on_send_is_lost_at_once_closed_and_reopened_after_backoff(caplog):
    link, clock, opener = _link()
    assert _tick(link) is None and link.up
    opener.buses[0].send_error = DOWN
    with caplog.at_level(logging.WARNING, logger="hil_runtime.rt"):
        lost = _tick(link)
    assert lost == "send failed: Failed to transmit: Network is down [Error Code 100]"
    assert not link.up and opener.buses[0].closed and link.bus is None
    assert "bus virtual:fake lost: send failed: Failed to transmit: Network is down [Error Code 100]; " \
           "re-opening in 0.1 s" in caplog.text
    assert _tick(link) is None  # down: nothing is sent, nothing is lost again
    assert not link.maintain(clock.t + 0.05)  # not due yet
    assert len(opener.buses) == 1
    clock.t += 0.1
    assert link.maintain(clock.t)
    assert link.up and len(opener.buses) == 2 and link.reopens == 1 and link.faults == 1
    assert _tick(link) is None and opener.buses[1].sent


def test_interface_down_on_receive_is_lost_at_once():
    link, _clock, opener = _link()
    opener.buses[0].recv_error = can.CanOperationError("Error receiving: Network is down", errno.ENETDOWN)
    assert _tick(link) == "receive failed: Error receiving: Network is down [Error Code 100]"
    assert link.rx_errors == 1


@pytest.mark.parametrize("exc", [NOBUFS, can.CanOperationError("Transmit buffer full")],
                         ids=["ENOBUFS", "python-can buffer full"])
def test_transmit_buffer_full_is_lost_only_after_fail_ticks_in_a_row(exc):
    link, _clock, opener = _link(fail_ticks=3)
    bus = opener.buses[0]
    bus.send_error = exc
    assert _tick(link) is None and _tick(link) is None
    bus.send_error = None
    assert _tick(link) is None  # a good tick resets the count
    bus.send_error = exc
    assert _tick(link) is None and _tick(link) is None and link.up
    assert _tick(link) == f"send failed: {exc} (3 ticks in a row)"
    assert not link.up and link.tx_errors == 5


def test_other_receive_errors_count_per_tick():
    link, _clock, opener = _link(fail_ticks=2)
    opener.buses[0].recv_error = can.CanOperationError("Timestamp nanoseconds field was out of range")
    assert _tick(link) is None
    assert _tick(link) == "receive failed: Timestamp nanoseconds field was out of range (2 ticks in a row)"


def test_bus_off_error_frame_is_lost_other_error_frames_are_counted(caplog):
    link, _clock, opener = _link()
    bus = opener.buses[0]
    passive = can.Message(is_error_frame=True, arbitration_id=0x004, data=bytes([0, 0x20, 0, 0, 0, 0, 0, 0]))
    ok = can.Message(arbitration_id=0x0B0, data=b"\x01\x02\x03\x04", is_extended_id=False)
    bus.incoming = [passive, ok]
    frames = []
    with caplog.at_level(logging.WARNING, logger="hil_runtime.rt"):
        link.receive(frames, [], frozenset(), None)
    assert [f[0] for f in frames] == [0x0B0]  # error frames never reach the core
    assert link.up and link.error_frame_kinds == {"controller: tx-passive": 1}
    assert "error frame on virtual:fake: controller: tx-passive (1 so far)" in caplog.text
    bus.incoming = [can.Message(is_error_frame=True, arbitration_id=0x040, data=bytes(8))]
    assert _tick(link) == "error frame: bus-off"
    assert link.error_frames == 2


def test_backoff_doubles_up_to_the_cap_while_reopening_fails(caplog):
    link, clock, opener = _link(retry_initial_s=0.1, retry_max_s=1.0)
    opener.buses[0].send_error = DOWN
    _tick(link)
    opener.error = BusError("cannot open bus virtual:fake: [Errno 19] No such device")
    waits = [round(link.next_try_s - clock.t, 9)]
    with caplog.at_level(logging.WARNING, logger="hil_runtime.rt"):
        for _ in range(6):
            clock.t = link.next_try_s
            assert not link.maintain(clock.t)
            waits.append(round(link.next_try_s - clock.t, 9))
    assert waits == [0.1, 0.2, 0.4, 0.8, 1.0, 1.0, 1.0]
    assert link.attempts == 6 and link.reason == "cannot open bus virtual:fake: [Errno 19] No such device"
    assert "bus virtual:fake still down (attempt 6): cannot open bus virtual:fake: [Errno 19] No such device; " \
           "next try in 1 s" in caplog.text
    opener.error = None
    clock.t = link.next_try_s
    assert link.maintain(clock.t) and link.up and link.attempts == 0


def test_backoff_starts_over_once_the_bus_stayed_up_for_retry_max():
    link, clock, opener = _link(retry_initial_s=0.1, retry_max_s=1.0)
    for _ in range(3):  # flapping: lost again right after each re-open, waits grow
        link.bus.send_error = DOWN
        _tick(link)
        wait = link.next_try_s - clock.t
        clock.t = link.next_try_s
        assert link.maintain(clock.t)
    assert wait == pytest.approx(0.4)
    clock.t += 1.0  # up for retry_max_s
    link.bus.send_error = DOWN
    _tick(link)
    assert link.next_try_s - clock.t == pytest.approx(0.1)


def test_first_open_failure_is_raised():
    opener = Opener()
    opener.error = BusError("cannot open bus socketcan:can9: [Errno 19] No such device")
    link = BusLink(_config(), [], opener=opener, clock=Clock())
    with pytest.raises(BusError, match="cannot open bus socketcan:can9"):
        link.open()


def test_reconfigure_reopens_with_the_new_settings():
    link, clock, opener = _link()
    assert link.reconfigure(_config(channel="other", fail_ticks=7), ["GearRequest"])
    assert opener.buses[0].closed and link.up and len(opener.buses) == 2
    assert link.where == "virtual:other" and link.fail_ticks == 7 and link.consumed == ["GearRequest"]


def test_interface_problem_reads_sysfs(tmp_path):
    (tmp_path / "can7").mkdir()
    (tmp_path / "can7" / "flags").write_text("0x80\n")  # IFF_NOARP, not IFF_UP
    assert interface_problem("socketcan", "can7", tmp_path) == "can7 is down"
    (tmp_path / "can7" / "flags").write_text("0x81\n")
    assert interface_problem("socketcan", "can7", tmp_path) is None
    assert interface_problem("socketcan", "can8", tmp_path) == "no interface can8"
    assert interface_problem("virtual", "can8", tmp_path) is None
    assert interface_problem("socketcan", "can8", tmp_path / "absent") is None


def test_socketcan_reopen_waits_for_the_interface(tmp_path, monkeypatch):
    import hil_runtime.rt as rt

    (tmp_path / "can0").mkdir()
    (tmp_path / "can0" / "flags").write_text("0x80\n")
    monkeypatch.setattr(rt, "interface_problem",
                        lambda i, c: interface_problem(i, c, tmp_path))
    link, clock, opener = _link(interface="socketcan", channel="can0")
    link.bus.send_error = DOWN
    _tick(link)
    clock.t = link.next_try_s
    assert not link.maintain(clock.t) and link.reason == "can0 is down" and len(opener.buses) == 1
    (tmp_path / "can0" / "flags").write_text("0x81\n")
    clock.t = link.next_try_s
    assert link.maintain(clock.t) and len(opener.buses) == 2


def test_error_classification_and_descriptions():
    assert is_down_error(DOWN)
    assert is_down_error(OSError(errno.ENODEV, "No such device"))
    assert not is_down_error(NOBUFS)
    assert not is_down_error(can.CanOperationError("Transmit buffer full"))
    assert describe_error_frame(can.Message(is_error_frame=True, arbitration_id=0x040)) == ("bus-off", True)
    assert describe_error_frame(can.Message(is_error_frame=True, arbitration_id=0x024, data=bytes([0, 0x10]))) \
        == ("controller: rx-passive, no-ack", False)
    assert describe_error_frame(can.Message(is_error_frame=True, arbitration_id=0x100)) == ("restarted", False)


def test_backoff_rejects_bad_limits():
    with pytest.raises(ValueError, match="need 0 < initial_s <= max_s, got 2.0, 1.0"):
        Backoff(2.0, 1.0)


@pytest.mark.parametrize("override,message", [
    ("bus.retry_initial_s=0", "bus.retry_initial_s: 0.0 out of range, must be > 0.0 s"),
    ("bus.retry_max_s=1000", "bus.retry_max_s: 1000.0 out of range, must be <= 600.0 s"),
    ("bus.fail_ticks=0", "bus.fail_ticks: 0 out of range, must be >= 1"),
    ("bus.fail_ticks=2.5", "bus.fail_ticks: expected an integer, got 2.5"),
])
def test_bus_retry_settings_are_checked(override, message):
    with pytest.raises(ConfigError) as ei:
        load_config(CONFIG, [override])
    assert f"{CONFIG}: {message}" in ei.value.problems


def test_retry_max_below_initial_is_refused():
    with pytest.raises(ConfigError) as ei:
        load_config(CONFIG, ["bus.retry_initial_s=2", "bus.retry_max_s=1"])
    assert ei.value.problems == [f"{CONFIG}: bus: retry_max_s (1 s) must be >= retry_initial_s (2 s)"]
