"""hil_runtime.rawcan on real SocketCAN (vcan0 in the VM): the packet-ring receive and the
CAN_RAW send against can-utils and python-can as independent peers, and the claim it exists
for: no allocation per frame in steady state (memray), with its receive cost per frame.

Frames are injected before they are read (the ring holds them), so nothing here depends on the
emulated VM's timing; costs are measured and printed (and written to ``rawcan_cost.json``),
never asserted.
"""

from __future__ import annotations

import json
import select
import subprocess
import time

import can
import pytest

from hil_runtime.rawcan import RawCanLink

from ..unit.test_rawcan import drain_ring, tracked_allocations, warm_up
from .vcanlib import CHANNEL, Candump

pytestmark = pytest.mark.vcan

ARRIVAL_TIMEOUT_S = 60.0


def _bus() -> can.BusABC:
    return can.Bus(interface="socketcan", channel=CHANNEL, receive_own_messages=False)


def _collect(link: RawCanLink, n: int, timeout: float = ARRIVAL_TIMEOUT_S) -> list[tuple]:
    """The next n returned frames as (id, extended, remote, error, dlc, data, timestamp)."""
    out: list[tuple] = []
    deadline = time.monotonic() + timeout
    while len(out) < n and time.monotonic() < deadline:
        select.select([link], [], [], 0.1)
        while (v := link.next_frame()) is not None:
            o = link.data_offset
            out.append((int(link.can_id), link.is_extended, link.is_remote, link.is_error, link.dlc,
                        bytes(v[o:o + link.dlc]), link.timestamp))
            link.release()
    return out


def _wait_packets(link: RawCanLink, n: int, timeout: float = ARRIVAL_TIMEOUT_S) -> None:
    """Wait until the kernel has put (or dropped) n frames into the ring, without reading it."""
    deadline = time.monotonic() + timeout
    while link.packets() < n:
        if time.monotonic() > deadline:
            raise AssertionError(f"only {link.packets()} of {n} frames reached the ring within {timeout:.0f} s")
        time.sleep(0.05)


def _send_burst(bus: can.BusABC, frames: list[tuple[int, bytes]]) -> None:
    for fid, data in frames:
        bus.send(can.Message(arbitration_id=fid, data=data, is_extended_id=fid > 0x7FF), timeout=5.0)


def test_cansend_frames_arrive_with_id_dlc_data_and_kernel_time():
    with RawCanLink(CHANNEL) as link:
        assert link.ignore_outgoing  # Debian 12's kernel: PACKET_IGNORE_OUTGOING (>= 4.20)
        t_before = time.time()
        for spec in ("0B0#112233445566", "1ABCDE00#AABBCCDDEEFF0011", "123#R", "7FF#"):
            subprocess.run(["cansend", CHANNEL, spec], check=True, timeout=120, capture_output=True)
        t_after = time.time()
        got = _collect(link, 4)
    assert [g[:6] for g in got] == [
        (0x0B0, False, False, False, 6, bytes.fromhex("112233445566")),
        (0x1ABCDE00, True, False, False, 8, bytes.fromhex("AABBCCDDEEFF0011")),
        (0x123, False, True, False, 0, b""),
        (0x7FF, False, False, False, 0, b""),
    ], got
    for g in got:  # kernel receive time (CLOCK_REALTIME), between the first cansend and the last's exit
        assert t_before - 0.01 <= g[6] <= t_after + 0.01, (t_before, g[6], t_after)
        assert abs(g[6] - time.time()) < 1.0 + (t_after - t_before)
    print(f"timestamps {[round(g[6] - t_before, 4) for g in got]} s after the first cansend started")


def test_burst_of_200_arrives_complete_and_in_order():
    bus = _bus()
    try:
        with RawCanLink(CHANNEL) as link:
            frames = [(0x0B0 + (j % 3), j.to_bytes(2, "little") + bytes(6)) for j in range(200)]
            _send_burst(bus, frames)  # all of it before the first read: far more than one tick's worth
            _wait_packets(link, 200)
            got = _collect(link, 200)
            assert link.next_frame() is None
            assert link.drops() == 0
            assert link.frames == 200.0
    finally:
        bus.shutdown()
    assert [(g[0], g[5]) for g in got] == frames


def test_full_ring_drops_in_the_kernel_and_counts_them():
    bus = _bus()
    try:
        with RawCanLink(CHANNEL, ring_frames=32) as link:  # one block: 32 slots
            assert link.ring_frames == 32
            frames = [(0x100, j.to_bytes(2, "little")) for j in range(50)]
            _send_burst(bus, frames)
            _wait_packets(link, 50)
            got = _collect(link, 32, timeout=5.0)
            assert link.next_frame() is None
            assert link.drops() == 18
    finally:
        bus.shutdown()
    assert [g[5] for g in got] == [f[1] for f in frames[:32]]  # the oldest kept, in order


def test_skip_ids_and_accept_ids_are_released_and_counted():
    bus = _bus()
    try:
        with RawCanLink(CHANNEL, skip_ids=frozenset({0x111}), accept_ids=frozenset({0x222, 0x333, 0x111})) as link:
            _send_burst(bus, [(0x111, b"\x01"), (0x222, b"\x02"), (0x444, b"\x04"), (0x333, b"\x03"), (0x111, b"\x05")])
            _wait_packets(link, 5)
            got = _collect(link, 2)
            assert link.next_frame() is None
            assert (link.frames, link.skipped, link.unknown) == (2.0, 2.0, 1.0)
    finally:
        bus.shutdown()
    assert [(g[0], g[5]) for g in got] == [(0x222, b"\x02"), (0x333, b"\x03")]


def test_own_send_is_seen_by_candump_and_python_can_and_skipped_on_our_ring(out_dir, procs):
    dump = Candump(procs, out_dir)
    bus = _bus()
    try:
        with RawCanLink(CHANNEL, skip_ids=frozenset({0x2A5})) as link:
            f = RawCanLink.make_frame(0x2A5, 4)
            f[8:12] = b"\xDE\xAD\xBE\xEF"
            link.send(f)
            ext = RawCanLink.make_frame(0x1ABCDE, 2, extended=True)
            ext[8:10] = b"\x01\x02"
            link.send(ext)
            link.send_message(can.Message(arbitration_id=0x2A5, data=b"\x07", is_extended_id=False))
            m1, m2, m3 = (bus.recv(timeout=ARRIVAL_TIMEOUT_S) for _ in range(3))
            # the CAN core's loopback copy reaches our own packet ring: skip_ids drops it
            _wait_packets(link, 3)
            own = _collect(link, 1, timeout=2.0)
            assert link.skipped == 2.0
    finally:
        bus.shutdown()
    log = dump.stop()
    assert (m1.arbitration_id, bytes(m1.data), m1.is_extended_id) == (0x2A5, b"\xDE\xAD\xBE\xEF", False)
    assert (m2.arbitration_id, bytes(m2.data), m2.is_extended_id) == (0x1ABCDE, b"\x01\x02", True)
    assert (m3.arbitration_id, bytes(m3.data)) == (0x2A5, b"\x07")
    assert [g[:2] for g in own] == [(0x1ABCDE, True)]  # not in skip_ids: returned
    assert f"{CHANNEL} 2A5#DEADBEEF" in log and f"{CHANNEL} 001ABCDE#0102" in log, log
    assert f"{CHANNEL} 2A5#07" in log, log


def test_error_frames_are_returned_with_the_flag_whatever_accept_ids_say():
    bus = _bus()
    try:
        with RawCanLink(CHANNEL, accept_ids=frozenset({0x0B0})) as link:
            bus.send(can.Message(is_error_frame=True, arbitration_id=0x040, data=bytes(8), is_extended_id=False))
            bus.send(can.Message(arbitration_id=0x0B0, data=b"\x01", is_extended_id=False))
            _wait_packets(link, 2)
            v = link.next_frame()
            assert v is not None and link.is_error and link.can_id == 0x040 and not link.is_extended
            msg = link.message()
            link.release()
            got = _collect(link, 1)
    finally:
        bus.shutdown()
    assert msg.is_error_frame and msg.arbitration_id == 0x040 and msg.dlc == 8
    assert [g[:4] for g in got] == [(0x0B0, False, False, False)]


def test_shutdown_is_idempotent_and_leaves_a_harmless_link():
    link = RawCanLink(CHANNEL)
    link.shutdown()
    link.shutdown()
    assert link.next_frame() is None
    with pytest.raises(OSError):
        link.send(RawCanLink.make_frame(0x100, 0))


def _drain_and_echo(link: RawCanLink, tx: bytearray) -> float:
    """A tick's work per frame: read id and a payload byte, send one frame, release. Our own
    frames (tx's id is in skip_ids) come back on the ring and are skipped in the same drain."""
    n = 0.0
    while (v := link.next_frame()) is not None:
        if link.can_id == 176.0:
            tx[8] = v[link.data_offset]
        link.send(tx)
        n += 1.0
        link.release()
    return n


def test_no_allocation_per_frame_in_steady_state_and_receive_cost(out_dir, tmp_path):
    """memray over a drain of ~1000 frames that also sends one frame per received frame; then the
    receive cost per frame without the profiler (this VM's CPU is emulated: µs are TCG µs)."""
    memray = pytest.importorskip("memray", reason="memray not installed in the venv (pip install memray)")
    skip, accept = frozenset({0x3F0}), frozenset({0x0B0, 0x0C0})
    ids = (0x0B0, 0x0C0, 0x555)  # 0x555: unknown
    bus = _bus()
    try:
        with RawCanLink(CHANNEL, ring_frames=4096, skip_ids=skip, accept_ids=accept) as link:
            tx = RawCanLink.make_frame(0x3F0, 8)
            frames = [(ids[j % 3], j.to_bytes(2, "little") + bytes(6)) for j in range(1500)]
            _send_burst(bus, frames)
            _wait_packets(link, 1500)
            warm_up(link, 150.0)
            path = tmp_path / "rawcan-memray.bin"  # memray maps its file: not on the VM's 9p share
            with memray.Tracker(str(path), trace_python_allocators=True, native_traces=True):
                warm_up(link, 24.0)
                got = _drain_and_echo(link, tx)
            count, sites = tracked_allocations(path)
            # every received frame triggered a send; its loopback copy came back and was skipped
            _wait_packets(link, 1500 + int(got))
            while link.next_frame() is not None:
                link.release()
            assert link.drops() == 0

            # receive cost: 1000 frames waiting in the ring, drained with perf_counter around
            n_cost = 1200
            _send_burst(bus, [(0x0B0, j.to_bytes(2, "little") + bytes(6)) for j in range(n_cost)])
            _wait_packets(link, 1500 + int(got) + n_cost)
            t0 = time.perf_counter()
            n_rx = drain_ring(link)
            rx_s = time.perf_counter() - t0
            t0 = time.perf_counter()
            for _ in range(200):
                link.send(tx)
            tx_s = time.perf_counter() - t0
            _wait_packets(link, 1500 + int(got) + n_cost + 200)
            while link.next_frame() is not None:
                link.release()
    finally:
        bus.shutdown()
    # python-can on the same VM, for scale: recv(timeout=0) of 100 frames waiting in its socket
    pc, sender = _bus(), _bus()
    try:
        with RawCanLink(CHANNEL) as probe:  # only to know when they have all arrived
            _send_burst(sender, [(0x0B0, bytes(8))] * 100)
            _wait_packets(probe, 100)
        t0 = time.perf_counter()
        n_pc = 0
        while pc.recv(timeout=0) is not None:
            n_pc += 1
        pc_s = time.perf_counter() - t0
    finally:
        pc.shutdown()
        sender.shutdown()
    cost = {"allocations": count, "frames_returned_tracked": got, "allocations_per_frame": count / got,
            "rx_frames": n_rx, "rx_us_per_frame": rx_s / n_rx * 1e6, "tx_us_per_frame": tx_s / 200 * 1e6,
            "python_can_recv_us_per_frame": pc_s / max(n_pc, 1) * 1e6, "python_can_frames": n_pc,
            "cpu": "QEMU TCG (software-emulated), 2 vCPUs"}
    (out_dir / "rawcan_cost.json").write_text(json.dumps(cost, indent=2) + "\n")
    print("rawcan cost:", json.dumps(cost))
    assert got == 1000.0 - 174.0  # two thirds of the 1500 are accepted; the warm-ups took 174
    assert count == 0, "\n".join(sites[:20])
