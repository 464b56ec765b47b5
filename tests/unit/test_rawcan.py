"""hil_runtime.rawcan on the host: the ring reader against a fake kernel, the real packet ring on
loopback in a private network namespace, frame layout, and the errors when CAN is missing.

This machine's kernel has no AF_CAN, so the CAN side (vcan0) is tests/vcan/test_rawcan.py's.
Here the receive path (``next_frame``/``release``) runs over a bytearray laid out as the
kernel lays out a TPACKET_V2 ring, written with ``struct``/``ctypes`` from linux/if_packet.h and
linux/can.h independently of the module's byte-by-byte reader; the real kernel's slot layout
is checked on ``lo`` (AF_PACKET works in a private network namespace).
"""

from __future__ import annotations

import ctypes
import json
import os
import shutil
import socket
import struct
import subprocess
import sys
from pathlib import Path

import pytest

from hil_runtime import rawcan
from hil_runtime.errors import BusError
from hil_runtime.rawcan import FRAME_SIZE_B, RawCanLink

REPO = Path(__file__).resolve().parents[2]


# --------------------------------------------------------------------------- kernel structs (ctypes)


class TPacket2Hdr(ctypes.Structure):
    """struct tpacket2_hdr, linux/if_packet.h"""

    _fields_ = [("tp_status", ctypes.c_uint32), ("tp_len", ctypes.c_uint32), ("tp_snaplen", ctypes.c_uint32),
                ("tp_mac", ctypes.c_uint16), ("tp_net", ctypes.c_uint16), ("tp_sec", ctypes.c_uint32),
                ("tp_nsec", ctypes.c_uint32), ("tp_vlan_tci", ctypes.c_uint16), ("tp_vlan_tpid", ctypes.c_uint16),
                ("tp_padding", ctypes.c_uint8 * 4)]


class SockaddrLL(ctypes.Structure):
    """struct sockaddr_ll, linux/if_packet.h"""

    _fields_ = [("sll_family", ctypes.c_ushort), ("sll_protocol", ctypes.c_uint16), ("sll_ifindex", ctypes.c_int),
                ("sll_hatype", ctypes.c_ushort), ("sll_pkttype", ctypes.c_ubyte), ("sll_halen", ctypes.c_ubyte),
                ("sll_addr", ctypes.c_ubyte * 8)]


class CanFrame(ctypes.Structure):
    """struct can_frame, linux/can.h"""

    _fields_ = [("can_id", ctypes.c_uint32), ("len", ctypes.c_uint8), ("pad", ctypes.c_uint8),
                ("res0", ctypes.c_uint8), ("len8_dlc", ctypes.c_uint8), ("data", ctypes.c_uint8 * 8)]


def _align(x: int) -> int:
    return (x + 15) & ~15  # TPACKET_ALIGN


def test_offsets_match_the_kernel_structs():
    assert ctypes.sizeof(TPacket2Hdr) == rawcan.TPACKET2_HDR_SIZE == 32
    assert TPacket2Hdr.tp_status.offset == rawcan.TP_STATUS
    assert TPacket2Hdr.tp_snaplen.offset == rawcan.TP_SNAPLEN
    assert TPacket2Hdr.tp_mac.offset == rawcan.TP_MAC == 12
    assert TPacket2Hdr.tp_sec.offset == rawcan.TP_SEC == 16
    assert TPacket2Hdr.tp_nsec.offset == rawcan.TP_NSEC == 20
    assert _align(ctypes.sizeof(TPacket2Hdr)) + SockaddrLL.sll_pkttype.offset == rawcan.SLL_PKTTYPE == 42
    assert _align(ctypes.sizeof(TPacket2Hdr)) + ctypes.sizeof(SockaddrLL) == rawcan.TPACKET2_HDRLEN == 52
    # af_packet.c tpacket_rcv, SOCK_RAW, no link-layer header: netoff = TPACKET_ALIGN(hdrlen + 16)
    assert rawcan.CAN_FRAME_IN_SLOT == _align(52 + 16) == 80
    assert ctypes.sizeof(CanFrame) == rawcan.CAN_MTU == 16
    assert rawcan.CAN_FRAME_IN_SLOT + rawcan.CAN_MTU <= FRAME_SIZE_B < 256
    assert FRAME_SIZE_B % 16 == 0


def test_ring_geometry_whole_pages_of_slots():
    assert rawcan.ring_geometry(1024, 4096) == (4096, 32, 128, 1024)
    assert rawcan.ring_geometry(100, 4096) == (4096, 4, 128, 128)  # rounded up to whole blocks
    assert rawcan.ring_geometry(1, 4096) == (4096, 1, 128, 32)
    assert rawcan.ring_geometry(1000, 16384) == (16384, 8, 128, 1024)


# --------------------------------------------------------------------------- make_frame


def test_make_frame_layout_is_struct_can_frame():
    f = RawCanLink.make_frame(0x0B0, 6)
    assert isinstance(f, bytearray) and len(f) == 16
    cf = CanFrame.from_buffer_copy(bytes(f))
    assert (cf.can_id, cf.len, cf.pad, cf.res0, cf.len8_dlc, list(cf.data)) == (0x0B0, 6, 0, 0, 0, [0] * 8)
    f[8:14] = b"\x01\x02\x03\x04\x05\x06"  # payload at offset 8
    assert list(CanFrame.from_buffer_copy(bytes(f)).data) == [1, 2, 3, 4, 5, 6, 0, 0]

    e = CanFrame.from_buffer_copy(bytes(RawCanLink.make_frame(0x1ABCDE, 8, extended=True)))
    assert e.can_id == 0x1ABCDE | socket.CAN_EFF_FLAG and e.len == 8
    e2 = CanFrame.from_buffer_copy(bytes(RawCanLink.make_frame(0x1ABCDE | socket.CAN_EFF_FLAG, 0)))
    assert e2.can_id == 0x1ABCDE | socket.CAN_EFF_FLAG
    err = CanFrame.from_buffer_copy(bytes(RawCanLink.make_frame(socket.CAN_ERR_FLAG | 0x040, 8)))
    assert err.can_id == socket.CAN_ERR_FLAG | 0x040


@pytest.mark.parametrize("can_id, dlc, why", [(0x800, 8, "11 bits"), (0x0B0, 9, "dlc"), (-1, 0, "range")])
def test_make_frame_refuses_bad_input(can_id, dlc, why):
    with pytest.raises(ValueError, match=why):
        RawCanLink.make_frame(can_id, dlc)


# --------------------------------------------------------------------------- a fake kernel


class FakeKernel:
    """Writes frames into a TPACKET_V2 ring in a bytearray the way af_packet.c's tpacket_rcv does
    (in order, at its head; a slot the reader still owns means a drop)."""

    TS_SOFTWARE = 1 << 29  # TP_STATUS_TS_SOFTWARE: the kernel sets it beside TP_STATUS_USER

    def __init__(self, n_slots: int) -> None:
        self.n = n_slots
        self.buf = bytearray(n_slots * FRAME_SIZE_B)
        self.head = 0
        self.drops = 0

    def slot(self, k: int) -> TPacket2Hdr:
        return TPacket2Hdr.from_buffer(self.buf, k * FRAME_SIZE_B)

    def put(self, can_id: int, data: bytes = b"", *, flags: int = 0, dlc: int | None = None, t: float = 1.7e9,
            pkttype: int = 1, snaplen: int = 16) -> bool:
        h = self.slot(self.head)
        if h.tp_status != 0:
            self.drops += 1
            return False
        base = self.head * FRAME_SIZE_B
        mac = rawcan.CAN_FRAME_IN_SLOT
        struct.pack_into("=IB3x8s", self.buf, base + mac, can_id | flags, len(data) if dlc is None else dlc, data)
        sll = SockaddrLL.from_buffer(self.buf, base + _align(ctypes.sizeof(TPacket2Hdr)))
        sll.sll_family, sll.sll_protocol, sll.sll_hatype, sll.sll_pkttype = socket.AF_PACKET, socket.htons(0x000C), 280, pkttype
        sec = int(t)
        h.tp_len, h.tp_snaplen, h.tp_mac, h.tp_net = 16, snaplen, mac, mac
        h.tp_sec, h.tp_nsec = sec, round((t - sec) * 1e9)
        h.tp_status = 1 | self.TS_SOFTWARE  # last, as the kernel does (after smp_wmb)
        self.head = (self.head + 1) % self.n
        return True

    def owned_by_reader(self, k: int) -> bool:
        return self.slot(k).tp_status != 0


def _data(link: RawCanLink, view: memoryview) -> bytes:
    o = link.data_offset
    return bytes(view[o:o + link.dlc])


def test_next_frame_reads_each_kind_of_frame():
    k = FakeKernel(8)
    link = RawCanLink._over_buffer(k.buf, 8)
    assert link.next_frame() is None
    k.put(0x0B0, b"\x11\x22\x33\x44\x55\x66", t=1_765_000_000.123456789)
    k.put(0x1ABCDE, b"\xAA" * 8, flags=socket.CAN_EFF_FLAG)
    k.put(0x123, b"", flags=socket.CAN_RTR_FLAG, dlc=4)
    k.put(0x040, b"\x00\x10" + bytes(6), flags=socket.CAN_ERR_FLAG)
    k.put(0x7FF, b"\x01", dlc=15)  # a DLC above 8 (len8_dlc style): payload length 8
    seen = []
    while (v := link.next_frame()) is not None:
        seen.append((link.can_id, link.is_extended, link.is_remote, link.is_error, link.dlc, _data(link, v),
                     link.timestamp))
        assert isinstance(link.can_id, float) and link.data_offset == 88
        link.release()
    assert [s[:6] for s in seen] == [
        (0x0B0, False, False, False, 6, b"\x11\x22\x33\x44\x55\x66"),
        (0x1ABCDE, True, False, False, 8, b"\xAA" * 8),
        (0x123, False, True, False, 4, bytes(4)),
        (0x040, False, False, True, 8, b"\x00\x10" + bytes(6)),
        (0x7FF, False, False, False, 8, b"\x01" + bytes(7)),
    ]
    assert seen[0][6] == pytest.approx(1_765_000_000.123456789, abs=1e-6)
    assert link.frames == 5.0 and link.skipped == link.unknown == 0.0
    assert not any(k.owned_by_reader(i) for i in range(8))


def test_release_zeroes_the_whole_status_word_and_next_frame_holds_until_then():
    k = FakeKernel(4)
    link = RawCanLink._over_buffer(k.buf, 4)
    k.put(0x100, b"\x01")
    k.put(0x101, b"\x02")
    v1 = link.next_frame()
    assert link.next_frame() is v1 and link.can_id == 0x100  # held: the same frame again
    assert k.slot(0).tp_status == 1 | FakeKernel.TS_SOFTWARE
    link.release()
    assert k.slot(0).tp_status == 0  # TP_STATUS_KERNEL, including bit 29
    link.release()  # no frame held: must not hand back slot 1 unseen
    assert k.slot(1).tp_status != 0
    assert link.next_frame() is not None and link.can_id == 0x101
    link.release()
    assert link.next_frame() is None


def test_ring_wraps_past_256_slots_in_order():
    n = 300  # more slots than CPython's small-int cache: the index comes from the successor tuple
    k = FakeKernel(n)
    link = RawCanLink._over_buffer(k.buf, n)
    got = []
    for rnd in range(4):
        for j in range(250):
            assert k.put(0x200 + (j % 8), struct.pack("<HH", rnd, j))
        while (v := link.next_frame()) is not None:
            got.append(struct.unpack_from("<HH", v, link.data_offset))
            link.release()
    assert got == [(r, j) for r in range(4) for j in range(250)]
    assert k.drops == 0


def test_full_ring_drops_new_frames_and_keeps_the_old():
    k = FakeKernel(32)
    link = RawCanLink._over_buffer(k.buf, 32)
    for j in range(40):
        k.put(0x300, struct.pack("<H", j))
    assert k.drops == 8
    got = []
    while (v := link.next_frame()) is not None:
        got.append(struct.unpack_from("<H", v, link.data_offset)[0])
        link.release()
    assert got == list(range(32))


def test_skip_ids_accept_ids_outgoing_and_short_snaplen():
    k = FakeKernel(16)
    link = RawCanLink._over_buffer(k.buf, 16, skip_ids=frozenset({0x200}), accept_ids=frozenset({0x0B0, 0x1ABCDE}))
    k.put(0x200, b"own")  # our own frame, looped back
    k.put(0x0B0, b"pos")
    k.put(0x555, b"x")  # not accepted: unknown
    k.put(0x1ABCDE, b"ext", flags=socket.CAN_EFF_FLAG)
    k.put(0x040, bytes(8), flags=socket.CAN_ERR_FLAG)  # error frame: returned although 0x040 is not accepted
    k.put(0x0B0, b"out", pkttype=4)  # PACKET_OUTGOING (kernel < 4.20 without PACKET_IGNORE_OUTGOING)
    k.put(0x0B0, b"cut", snaplen=8)  # not a whole can_frame
    k.put(0x0B0, b"end")
    got = []
    while (v := link.next_frame()) is not None:
        got.append((int(link.can_id), link.is_error, _data(link, v)))
        link.release()
    assert got == [(0x0B0, False, b"pos"), (0x1ABCDE, False, b"ext"), (0x040, True, bytes(8)), (0x0B0, False, b"end")]
    assert (link.frames, link.skipped, link.unknown) == (4.0, 2.0, 2.0)
    assert not any(k.owned_by_reader(i) for i in range(16))


def test_message_is_the_current_frame_as_python_can_message():
    k = FakeKernel(4)
    link = RawCanLink._over_buffer(k.buf, 4)
    with pytest.raises(ValueError, match="next_frame"):
        link.message()
    k.put(0x1ABCDE, b"\x01\x02\x03", flags=socket.CAN_EFF_FLAG, t=1_765_000_000.5)
    link.next_frame()
    m = link.message()
    assert (m.arbitration_id, m.is_extended_id, m.is_error_frame, m.dlc, bytes(m.data)) == (0x1ABCDE, True, False, 3,
                                                                                           b"\x01\x02\x03")
    assert m.timestamp == pytest.approx(1_765_000_000.5)


def test_shutdown_then_next_frame_is_none():
    k = FakeKernel(4)
    link = RawCanLink._over_buffer(k.buf, 4)
    k.put(0x100, b"\x01")
    link.shutdown()
    link.shutdown()  # idempotent
    assert link.next_frame() is None
    k.buf.extend(b"x")  # resizable again: every view on the ring was released


# --------------------------------------------------------------------------- allocations


IGNORED_FRAMES = ("call_trace", "trace_function_entry", "call_trace_protected", "trace_call_function")
TRACKER_BOUNDARY = "memray_7Tracker"  # memray's Tracker.__exit__ (Cython) looks up its own methods
FREES = ("PYMALLOC_FREE", "FREE", "MUNMAP")


def tracked_allocations(path: Path, warm_up: str = "warm_up") -> tuple[int, list[str]]:
    """Allocations in a memray capture, without frees and without memray's own objects: those
    its profile hook makes (frame objects for its Python stack: native frames named in
    IGNORED_FRAMES within the first 12 entries) and those of leaving the ``with Tracker``
    block. Also without allocations made under a Python function named ``warm_up``: the
    tracked block starts with one, because entering the block itself takes objects (floats
    among them) off the interpreter's free lists. Returns (count, a description of each site)."""
    import memray

    n = 0
    sites = []
    for rec in memray.FileReader(str(path)).get_allocation_records():
        if memray.AllocatorType(rec.allocator).name in FREES:
            continue
        native = [f for f, _, _ in rec.native_stack_trace()][:12]
        if any(name in IGNORED_FRAMES or TRACKER_BOUNDARY in name for name in native):
            continue
        py_stack = rec.stack_trace()
        if any(f == warm_up for f, _, _ in py_stack):
            continue
        n += rec.n_allocations
        py = [f"{f}:{line}" for f, _, line in py_stack][:4]
        sites.append(f"{memray.AllocatorType(rec.allocator).name} x{rec.n_allocations} {rec.size} B py={py} "
                     f"native={native[:6]}")
    return n, sites


def drain_ring(link: RawCanLink) -> float:
    """What a tick's receive does with each frame: read the id and a payload byte, release.
    Counts as a float (a range() past 256 would itself make ints)."""
    n = 0.0
    while (v := link.next_frame()) is not None:
        if link.can_id == 176.0:
            _ = v[link.data_offset]
        n += 1.0
        link.release()
    return n


def drain_ring_copying(link: RawCanLink) -> float:
    n = 0.0
    while (v := link.next_frame()) is not None:
        _ = bytes(v[link.data_offset:link.data_offset + link.dlc])
        n += 1.0
        link.release()
    return n


def warm_up(link: RawCanLink, frames: float) -> None:
    """Steady state before the measured drain: frames returned and released (floats count)."""
    n = 0.0
    while n < frames and link.next_frame() is not None:
        n += 1.0
        link.release()


def test_receive_path_allocates_nothing_per_frame(tmp_path):
    """next_frame/release over 1500 frames (skipped, unknown and returned ones) under memray."""
    memray = pytest.importorskip("memray", reason="memray not installed (pip install memray)")
    n = 2048
    k = FakeKernel(n)
    link = RawCanLink._over_buffer(k.buf, n, skip_ids=frozenset({0x200}), accept_ids=frozenset({0x0B0, 0x0C0}))
    ids = (0x0B0, 0x200, 0x0C0, 0x555)
    for j in range(n):
        k.put(ids[j % 4], bytes([j & 0xFF]) * 6, t=1.7e9 + j * 1e-3)
    warm_up(link, 300.0)  # the methods' code, the interpreter's specialisation, the float free list
    path = tmp_path / "rawcan.bin"
    with memray.Tracker(str(path), trace_python_allocators=True, native_traces=True):
        warm_up(link, 24.0)
        got = drain_ring(link)
    assert got == (n - 648) / 2  # the warm-ups took 648 slots; of the rest half are returned
    count, sites = tracked_allocations(path)
    print(f"rawcan fake ring: {count} allocations over {got:.0f} returned frames "
          f"(+{link.skipped:.0f} skipped, {link.unknown:.0f} unknown)")
    assert count == 0, "\n".join(sites[:20])

    # the harness is not blind: the same drain copying each payload (what python-can does) counts
    k2 = FakeKernel(512)
    link2 = RawCanLink._over_buffer(k2.buf, 512)
    for j in range(512):
        k2.put(0x0B0, bytes([j & 0xFF]) * 6)
    warm_up(link2, 100.0)
    path2 = tmp_path / "copying.bin"
    with memray.Tracker(str(path2), trace_python_allocators=True, native_traces=True):
        warm_up(link2, 12.0)
        copies = drain_ring_copying(link2)
    assert tracked_allocations(path2)[0] >= copies == 400.0


# --------------------------------------------------------------------------- errors


def test_missing_interface_is_a_clear_bus_error():
    with pytest.raises(BusError, match=r"no interface nosuchcan0") as ei:
        RawCanLink("nosuchcan0")
    assert isinstance(ei.value, OSError) and ei.value.errno == 19  # ENODEV: rt.is_down_error() says lost


def test_non_can_interface_is_a_clear_bus_error():
    if not Path("/sys/class/net/lo/type").exists():
        pytest.skip("no /sys/class/net/lo")
    with pytest.raises(BusError, match=r"lo is not a CAN interface \(link type 772, CAN is 280\)"):
        RawCanLink("lo")


def test_missing_af_can_is_a_clear_bus_error():
    try:
        socket.socket(socket.PF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
    except OSError:
        pass
    else:
        pytest.skip("this kernel has AF_CAN (the vcan tier covers opening)")
    with pytest.raises(BusError, match=r"cannot open a CAN_RAW socket for vcan0: this kernel has no SocketCAN \(AF_CAN"):
        rawcan.open_tx_socket("vcan0")


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, rawcan.MAX_RING_FRAMES + 1])
def test_ring_frames_out_of_range(bad):
    with pytest.raises(ValueError, match="ring_frames"):
        RawCanLink("vcan0", ring_frames=bad)


# --------------------------------------------------------------------------- the real ring, on lo


_LO_CHILD = r"""
import json, socket, struct, sys, time
from hil_runtime import rawcan
ETH_P_IP = 0x0800
s, mm, n, ignored = rawcan.open_rx_ring("lo", 32, protocol=ETH_P_IP)
status = [memoryview(mm)[k * 128:k * 128 + 4].cast("I") for k in range(n)]
tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
rxu = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); rxu.bind(("127.0.0.1", 0))
dst = rxu.getsockname()
t0 = time.time()
for j in range(40):  # 8 more than the ring holds
    tx.sendto(struct.pack("<Q", 1000 + j), dst)
time.sleep(0.2)
def slot(k):
    h = rawcan.slot_header(mm[k * 128:(k + 1) * 128])
    v = mm[k * 128 + h["net"] + 28:k * 128 + h["net"] + 36]  # past the IPv4 + UDP headers
    h["payload"] = struct.unpack("<Q", v)[0] if len(v) == 8 else None
    return h
first = [slot(k) for k in range(n)]
stats1 = struct.unpack("=II", s.getsockopt(rawcan.SOL_PACKET, rawcan.PACKET_STATISTICS, 8))
for k in range(n):
    status[k][0] = 0  # release every slot
for j in range(3):
    tx.sendto(struct.pack("<Q", 2000 + j), dst)
time.sleep(0.2)
second = [slot(k) for k in range(4)]
print(json.dumps({"n": n, "ignored": ignored, "t0": t0, "first": first, "stats1": stats1, "second": second}))
for v in status:
    v.release()
mm.close()
"""


def test_real_packet_ring_on_loopback_matches_the_layout(tmp_path):
    """The kernel's own TPACKET_V2 ring (AF_PACKET on lo, private network namespace): the offsets
    the reader uses, TP_STATUS_USER, hand-back, drops in PACKET_STATISTICS, in-order refill."""
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        pytest.skip("unshare(1) or ip(8) missing")
    env = dict(os.environ, PYTHONPATH=str(REPO))
    try:
        child = tmp_path / "lo_ring.py"
        child.write_text(_LO_CHILD)
        r = subprocess.run(["unshare", "-n", "sh", "-c", f"ip link set lo up && exec {sys.executable} {child}"],
                           check=False, capture_output=True, text=True, timeout=60, env=env)
    except subprocess.TimeoutExpired:
        pytest.fail("the loopback ring child hung")
    if r.returncode != 0 and ("Operation not permitted" in r.stderr or "unshare failed" in r.stderr):
        pytest.skip(f"no private network namespace here: {r.stderr.strip()[:200]}")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["n"] == 32 and out["ignored"] is True
    first = out["first"]
    for h in first:
        assert h["status"] & 1, h  # TP_STATUS_USER
        assert h["snaplen"] == h["len"] == 14 + 20 + 8 + 8  # Ethernet + IPv4 + UDP + payload
        # tpacket_rcv: netoff = TPACKET_ALIGN(hdrlen + max(maclen, 16)), mac = netoff - maclen;
        # for CAN (maclen 0) that is the same 80 as here
        assert h["net"] == h["mac"] + 14 == rawcan.CAN_FRAME_IN_SLOT
        assert h["pkttype"] == 0  # PACKET_HOST: the outgoing copy is ignored
        assert abs(h["sec"] + h["nsec"] * 1e-9 - out["t0"]) < 5.0
    assert [h["payload"] for h in first] == list(range(1000, 1032))  # in order, the first 32
    assert out["stats1"] == [40, 8]  # tp_packets counts the drops too
    assert [h["payload"] for h in out["second"][:3]] == [2000, 2001, 2002]  # the head wrapped to slot 0
    assert out["second"][3]["status"] == 0


def test_a_flood_of_skipped_ids_ends_the_drain_after_the_skip_budget():
    # 600 frames nobody wants, then one wanted: one call skips at most 512 and returns None
    # (the tick goes on); the next call skips the rest and returns the wanted frame
    k = FakeKernel(1024)
    link = RawCanLink._over_buffer(k.buf, 1024, skip_ids=frozenset({0x200}), accept_ids=frozenset({0x0B0}))
    for n in range(600):
        k.put(0x200 if n % 2 else 0x555, b"x")
    k.put(0x0B0, b"pos")
    assert link.next_frame() is None
    assert link.skipped + link.unknown == rawcan._SKIP_BUDGET
    v = link.next_frame()
    assert v is not None and int(link.can_id) == 0x0B0 and _data(link, v) == b"pos"
    link.release()
    assert (link.skipped, link.unknown, link.frames) == (300.0, 300.0, 1.0)
    assert link.next_frame() is None


def test_only_an_x86_host_gets_the_raw_link(monkeypatch):
    monkeypatch.setattr(rawcan.platform, "machine", lambda: "aarch64")
    assert not rawcan.x86_host()
    with pytest.raises(rawcan.BusError, match="relies on x86's memory order .* this host is aarch64: use bus.io: "
                                              "python-can"):
        RawCanLink("vcan0")
    monkeypatch.setattr(rawcan.platform, "machine", lambda: "x86_64")
    assert rawcan.x86_host() == (sys.byteorder == "little")
