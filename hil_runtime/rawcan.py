"""A SocketCAN link for the daemon's hot path that makes no Python object per frame or per tick.

Why not python-can here (issue 6: "no allocation per tick in the hot path that a profile can
find"): its ``recv()`` builds a ``can.Message`` (and a ``bytearray``) per frame, and a
non-blocking ``socket.recv_into`` ends every drain by raising ``BlockingIOError``, an
exception object. This module reads frames straight out of kernel memory instead:

- **receive**: an ``AF_PACKET`` socket bound to the CAN interface (protocol ``ETH_P_CAN``) with
  a memory-mapped RX ring (``PACKET_MMAP``, ``TPACKET_V2``). The kernel copies each frame into
  the next ring slot and sets ``TP_STATUS_USER`` in the slot's header; we read the slot through
  a ``memoryview`` made once per slot at open, byte by byte (an int of 0..255 is a cached object
  in CPython, a float comes from the interpreter's free list: neither reaches the allocator),
  and hand the slot back by zeroing its status word. No system call per frame.
- **send**: a ``CAN_RAW`` socket that receives nothing (an empty ``CAN_RAW_FILTER``), with
  ``CAN_RAW_LOOPBACK`` left on so every other local socket (sim-ecu, candump) sees our frames.
  ``send()`` of a preallocated 16-byte ``struct can_frame`` returns 16, a cached int.

Per tick::

    while (view := link.next_frame()) is not None:
        ...  # link.can_id, link.dlc, view[link.data_offset + k], link.timestamp
        link.release()

Our own frames come back on the packet ring (the CAN core's loopback copy reaches packet
sockets as a received frame): pass their ids as ``skip_ids``.

Slot layout (``struct tpacket2_hdr`` and ``TPACKET_ALIGN`` of linux/if_packet.h, checked
against include/uapi/linux/if_packet.h, e.g. /usr/include/linux/if_packet.h on Debian 12)::

    struct tpacket2_hdr {              offset
        __u32 tp_status;               0   TP_STATUS_USER = bit 0: the slot is ours
        __u32 tp_len;                  4
        __u32 tp_snaplen;              8   bytes stored (16: one struct can_frame)
        __u16 tp_mac;                  12  frame offset inside the slot
        __u16 tp_net;                  14
        __u32 tp_sec;                  16  receive time, CLOCK_REALTIME
        __u32 tp_nsec;                 20
        __u16 tp_vlan_tci, tp_vlan_tpid; __u8 tp_padding[4];     (32 bytes)
    };
    struct sockaddr_ll at TPACKET_ALIGN(32) = 32: sll_pkttype at 32 + 10 = 42

and ``struct can_frame`` (linux/can.h): ``__u32 can_id`` (host order, flags in bits 29-31),
``__u8 len`` at 4, ``__u8 __pad, __res0, len8_dlc`` at 5-7, ``__u8 data[8]`` at 8.

Memory ordering: the kernel writes the frame, then (after ``smp_wmb``) the status; we read the
status, then the frame, and zero the status only after reading. Python has no fences; on x86-64
(total store order) loads are not reordered with loads nor stores with earlier loads, which is
what this relies on. Bench PCs are x86-64; the module refuses other hosts (ARM may reorder
them): ``bus.io: auto`` then takes python-can.
"""

from __future__ import annotations

import errno
import mmap
import platform
import select
import socket
import struct
import sys
import time
from pathlib import Path
from typing import Any

from .errors import BusError

# linux/if_packet.h
SOL_PACKET = 263
PACKET_RX_RING = 5
PACKET_STATISTICS = 6
PACKET_VERSION = 10
PACKET_IGNORE_OUTGOING = 23  # Linux >= 4.20
TPACKET_V2 = 1
TPACKET_ALIGNMENT = 16
TP_STATUS_USER = 1
PACKET_OUTGOING = 4
# linux/if_ether.h, linux/if_arp.h
ETH_P_CAN = 0x000C
ARPHRD_CAN = 280
# linux/can.h
CAN_EFF_FLAG = 0x80000000
CAN_RTR_FLAG = 0x40000000
CAN_ERR_FLAG = 0x20000000
CAN_SFF_MASK = 0x000007FF
CAN_EFF_MASK = 0x1FFFFFFF
CAN_MTU = 16  # sizeof(struct can_frame)
CAN_MAX_DLEN = 8

# offsets inside one ring slot (see the module docstring)
TP_STATUS = 0
TP_SNAPLEN = 8
TP_MAC = 12
TP_SEC = 16
TP_NSEC = 20
TPACKET2_HDR_SIZE = 32
SLL_PKTTYPE = TPACKET2_HDR_SIZE + 10
TPACKET2_HDRLEN = TPACKET2_HDR_SIZE + 20  # + sizeof(struct sockaddr_ll)
#: the kernel puts a SOCK_RAW frame with no link-layer header at TPACKET_ALIGN(TPACKET2_HDRLEN + 16)
CAN_FRAME_IN_SLOT = (TPACKET2_HDRLEN + 16 + TPACKET_ALIGNMENT - 1) & ~(TPACKET_ALIGNMENT - 1)  # 80
#: one slot: header + address + the 16-byte can_frame (80 + 16 = 96) rounded up. Below 256, so
#: tp_mac fits its low byte and every offset into a slot is a cached small int.
FRAME_SIZE_B = 128
MAX_RING_FRAMES = 1 << 20
#: frames :meth:`RawCanLink.next_frame` skips (own ids, unwanted ids) in one call at most
_SKIP_BUDGET = 512.0


def x86_host() -> bool:
    """An x86 host (little-endian, and loads/stores ordered as the ring reader needs)."""
    return sys.byteorder == "little" and platform.machine().lower() in ("x86_64", "amd64", "i386", "i686", "x86")

_CAN_FRAME = struct.Struct("=IB3x8s")  # struct can_frame, host byte order


class RawCanLink:
    """A CAN interface for the 1 kHz loop: packet-ring receive, CAN_RAW send, no per-frame objects.

    :param channel: SocketCAN interface (``can0``, ``vcan0``).
    :param ring_frames: slots of the receive ring: frames that may wait between two ticks
        (rounded up to whole 4 kB blocks of 32 slots). A full ring drops new frames in the
        kernel; :meth:`drops` counts them.
    :param skip_ids: ids released and counted in :attr:`skipped` without being returned (our
        own frames: the CAN core loops them back to the packet ring).
    :param accept_ids: if given, data and remote frames with other ids are released and counted
        in :attr:`unknown`. Error frames are always returned.
    :raises BusError: (an ``OSError``; ``errno`` set where the kernel gave one) the interface is
        missing, down or not CAN, the kernel has no SocketCAN, or the packet ring is refused.
    :raises ValueError: ``ring_frames`` out of range.

    After :meth:`next_frame` returned a view, the plain attributes :attr:`can_id` (float, no
    flags), :attr:`is_extended`, :attr:`is_error`, :attr:`is_remote`, :attr:`dlc`,
    :attr:`data_offset` and :attr:`timestamp` (kernel receive time, s since the epoch) describe
    that frame until :meth:`release`. Counters are floats (a float never reaches the allocator).
    """

    __slots__ = ("_accept", "_base", "_closed", "_drops", "_held", "_i", "_mm", "_nxt", "_packets", "_rx",
                 "_skip", "_slots", "_status", "_tx", "_view", "can_id", "channel", "data_offset", "dlc",
                 "frames", "ignore_outgoing", "is_error", "is_extended", "is_remote", "ring_frames", "skipped",
                 "timestamp", "unknown")

    def __init__(self, channel: str, *, ring_frames: int = 1024, skip_ids: frozenset[int] = frozenset(),
                 accept_ids: frozenset[int] | None = None) -> None:
        self._init_state(channel, ring_frames, skip_ids, accept_ids)
        if not x86_host():
            raise BusError(f"rawcan: the ring reader relies on x86's memory order (Python has no fences) and a "
                           f"little-endian struct can_frame; this host is {platform.machine() or '?'}: use bus.io: "
                           f"python-can")
        check_interface(channel)
        self._tx = open_tx_socket(channel)
        try:
            self._rx, self._mm, self.ring_frames, self.ignore_outgoing = open_rx_ring(channel, ring_frames)
        except BaseException:
            self._tx.close()
            raise
        self._attach(self._mm, self.ring_frames)

    # ------------------------------------------------------------------ set-up (allocates; once)
    def _init_state(self, channel: str, ring_frames: int, skip_ids: Any, accept_ids: Any) -> None:
        if isinstance(ring_frames, bool) or not isinstance(ring_frames, int) or not 1 <= ring_frames <= MAX_RING_FRAMES:
            raise ValueError(f"ring_frames must be an int in 1..{MAX_RING_FRAMES}, got {ring_frames!r}")
        self.channel = channel
        self.ring_frames = ring_frames
        self.ignore_outgoing = False
        self._skip = frozenset(int(i) for i in skip_ids)
        self._accept = None if accept_ids is None else frozenset(int(i) for i in accept_ids)
        self.can_id = 0.0
        self.is_extended = self.is_error = self.is_remote = False
        self.dlc = 0
        self.data_offset = CAN_FRAME_IN_SLOT + 8
        self.timestamp = 0.0
        self.frames = self.skipped = self.unknown = 0.0
        self._i = 0
        self._held = False
        self._view: memoryview | None = None
        self._rx = self._tx = self._mm = self._base = None
        self._packets = self._drops = 0
        self._closed = False
        self._slots: tuple[memoryview, ...] = ()
        self._status: tuple[memoryview, ...] = ()
        self._nxt: tuple[int, ...] = ()

    def _attach(self, buffer: Any, n_frames: int) -> None:
        """One memoryview per slot (and a u32 view of its status word), and the successor table.

        Made once, so the hot path neither slices nor computes ``i + 1`` (an int above 256 is a
        new object each time it is computed; one fetched from a tuple is not).
        """
        base = memoryview(buffer)
        if base.nbytes < n_frames * FRAME_SIZE_B:
            raise ValueError(f"ring buffer of {base.nbytes} B is too small for {n_frames} slots")
        self._base = base
        self._slots = tuple(base[k * FRAME_SIZE_B:(k + 1) * FRAME_SIZE_B] for k in range(n_frames))
        self._status = tuple(s.cast("I") for s in self._slots)
        self._nxt = tuple(range(1, n_frames)) + (0,)
        self._i = 0
        self.ring_frames = n_frames

    @classmethod
    def _over_buffer(cls, buffer: Any, n_frames: int, *, skip_ids: frozenset[int] = frozenset(),
                     accept_ids: frozenset[int] | None = None) -> RawCanLink:
        """A link reading a ring laid out in ``buffer`` (no sockets): the unit tests' fake kernel."""
        self = cls.__new__(cls)
        self._init_state("fake", n_frames, skip_ids, accept_ids)
        self._attach(buffer, n_frames)
        return self

    # ------------------------------------------------------------------ receive (hot path)
    def next_frame(self) -> memoryview | None:
        """The next received frame's slot, or None when the ring has nothing new.

        Allocates nothing. The view is the whole ring slot (``data[k]`` is at
        ``view[link.data_offset + k]``) and stays valid until :meth:`release`; until then this
        returns the same slot again. Skipped and unknown frames are released here.
        """
        if self._held:
            return self._view
        slots = self._slots
        status = self._status
        nxt = self._nxt
        i = self._i
        budget = _SKIP_BUDGET  # frames skipped in one call at most: a flood of unwanted ids cannot hold the tick
        while True:
            # literal offsets (TP_STATUS, TP_SNAPLEN, SLL_PKTTYPE, TP_MAC, TP_SEC, TP_NSEC):
            # a constant costs nothing, a global lookup does, and this runs per frame
            v = slots[i]
            if not v[0] & 1:  # tp_status & TP_STATUS_USER: still the kernel's
                self._i = i
                return None
            if v[8] != 16:  # tp_snaplen is not one can_frame (cannot happen on an ETH_P_CAN binding)
                self.unknown += 1.0
            elif v[42] == 4:  # sll_pkttype PACKET_OUTGOING (a kernel without PACKET_IGNORE_OUTGOING)
                self.skipped += 1.0
            else:
                o = v[12]  # tp_mac < FRAME_SIZE_B < 256: its low byte is all of it
                b3 = v[o + 3]  # can_id's top byte (little-endian host): EFF 0x80, RTR 0x40, ERR 0x20
                if b3 & 0xA0:  # EFF or ERR: 29 bits
                    cid = (b3 & 0x1F) * 16777216.0 + v[o + 2] * 65536.0 + v[o + 1] * 256.0 + v[o]
                else:
                    cid = (v[o + 1] & 0x07) * 256.0 + v[o]
                acc = self._accept
                keep = False
                if b3 & 0x20:  # error frames are always returned
                    keep = True
                elif cid in self._skip:  # float key, int set: hash(176.0) == hash(176)
                    self.skipped += 1.0
                elif acc is not None and cid not in acc:
                    self.unknown += 1.0
                else:
                    keep = True
                if keep:
                    dlc = v[o + 4]
                    self.dlc = dlc if dlc <= 8 else 8  # noqa: FURB136 - a compare is cheaper than a call
                    self.can_id = cid
                    self.is_extended = b3 >= 0x80
                    self.is_remote = (b3 & 0x40) != 0
                    self.is_error = (b3 & 0x20) != 0
                    self.data_offset = o + 8
                    # tp_sec (16..19) + tp_nsec (20..23), combined as floats: a u32 int is a new object
                    self.timestamp = (v[16] + v[17] * 256.0 + v[18] * 65536.0 + v[19] * 16777216.0
                                      + (v[20] + v[21] * 256.0 + v[22] * 65536.0 + v[23] * 16777216.0) * 1e-9)
                    self.frames += 1.0
                    self._i = i
                    self._view = v
                    self._held = True
                    return v
            # not returned: hand the slot back, look at the next one (at most _SKIP_BUDGET per call)
            status[i][0] = 0
            i = nxt[i]
            budget -= 1.0
            if budget <= 0.0:
                self._i = i
                return None

    def release(self) -> None:
        """Hand the current slot back to the kernel and move on (no-op without a current frame).

        One aligned 32-bit store of TP_STATUS_KERNEL (0), as the kernel's own ring examples do:
        the kernel sees the slot free only once the whole word is zero.
        """
        if self._held:
            i = self._i
            self._status[i][0] = 0
            self._i = self._nxt[i]
            self._held = False

    def fileno(self) -> int:
        """The packet socket, for ``poll``/``select`` (readable when the ring has a frame)."""
        return self._rx.fileno() if self._rx is not None else -1

    # ------------------------------------------------------------------ send
    def send(self, frame: bytearray) -> None:
        """Send a 16-byte ``struct can_frame`` (from :meth:`make_frame`); no object made.

        :raises OSError: ``BlockingIOError``/``ENOBUFS`` when the transmit queue is full,
            ``ENETDOWN``/``ENODEV`` when the interface went away, ``EBADF`` after shutdown.
        """
        if self._tx.send(frame) != CAN_MTU:
            raise OSError(errno.EIO, f"short CAN frame write on {self.channel}")

    @staticmethod
    def make_frame(can_id: int, dlc: int, *, extended: bool = False) -> bytearray:
        """A ``bytearray(16)`` laid out as ``struct can_frame``: id (with CAN_EFF_FLAG if
        ``extended`` or given in ``can_id``) at 0, dlc at 4, payload at offset 8.

        Built once per transmitted message at configure time; the loop rewrites the payload.
        """
        if not 0 <= dlc <= CAN_MAX_DLEN:
            raise ValueError(f"dlc must be 0..8, got {dlc!r}")
        if can_id < 0 or can_id > 0xFFFFFFFF:
            raise ValueError(f"can_id out of range: {can_id!r}")
        if extended:
            can_id |= CAN_EFF_FLAG
        if not can_id & (CAN_EFF_FLAG | CAN_ERR_FLAG) and can_id & ~CAN_RTR_FLAG > CAN_SFF_MASK:
            raise ValueError(f"standard id 0x{can_id:X} does not fit 11 bits (pass extended=True)")
        frame = bytearray(CAN_MTU)
        _CAN_FRAME.pack_into(frame, 0, can_id, dlc, b"")
        return frame

    def send_message(self, msg: Any, timeout: float | None = None) -> None:
        """Send a ``can.Message`` like python-can's ``bus.send`` (shutdown path; allocates).

        A full transmit queue is retried every millisecond until ``timeout`` (None: 1 s).
        """
        can_id = msg.arbitration_id & (CAN_EFF_MASK if msg.is_extended_id else CAN_SFF_MASK)
        if msg.is_extended_id:
            can_id |= CAN_EFF_FLAG
        if msg.is_remote_frame:
            can_id |= CAN_RTR_FLAG
        if msg.is_error_frame:
            can_id |= CAN_ERR_FLAG
        data = bytes(msg.data)
        dlc = msg.dlc if msg.is_remote_frame else len(data)
        if dlc > CAN_MAX_DLEN:
            raise ValueError(f"classic CAN carries at most 8 bytes, got {dlc}")
        frame = _CAN_FRAME.pack(can_id, dlc, data)
        deadline = time.monotonic() + (1.0 if timeout is None else timeout)
        while True:
            try:
                self._tx.send(frame)
                return
            except OSError as exc:
                if not isinstance(exc, BlockingIOError) and exc.errno != errno.ENOBUFS:
                    raise
                if time.monotonic() >= deadline:
                    raise
                select.select([], [self._tx], [], 0.001)
                time.sleep(0.001)

    # ------------------------------------------------------------------ off the hot path
    def message(self) -> Any:
        """The current frame as a ``can.Message`` (error frames, logging; allocates).

        :raises ValueError: no frame is held (call after :meth:`next_frame`, before :meth:`release`).
        """
        import can

        if not self._held:
            raise ValueError("no current frame: call next_frame() first")
        v = self._view
        o = self.data_offset
        n = 0 if self.is_remote else self.dlc
        return can.Message(timestamp=self.timestamp, arbitration_id=int(self.can_id),
                           is_extended_id=self.is_extended, is_remote_frame=self.is_remote,
                           is_error_frame=self.is_error, dlc=self.dlc, data=bytes(v[o:o + n]),
                           channel=self.channel, is_rx=True)

    def drops(self) -> int:
        """Frames the kernel dropped because the ring was full, since open (PACKET_STATISTICS).

        The kernel resets its counters on every read, so they are summed here. Allocates.
        """
        self._read_stats()
        return self._drops

    def packets(self) -> int:
        """Frames the kernel put into (or dropped from) the ring since open. Allocates."""
        self._read_stats()
        return self._packets

    def _read_stats(self) -> None:
        if self._rx is None or self._closed:
            return
        # struct tpacket_stats { __u32 tp_packets; __u32 tp_drops; }: tp_packets counts drops too
        packets, drops = struct.unpack("=II", self._rx.getsockopt(SOL_PACKET, PACKET_STATISTICS, 8))
        self._packets += packets
        self._drops += drops

    def shutdown(self) -> None:
        """Close both sockets and unmap the ring (idempotent).

        Afterwards :meth:`next_frame` returns None and :meth:`send` raises ``OSError`` (EBADF),
        so a loop that still runs one more tick does nothing harmful.
        """
        if self._closed:
            return
        self._read_stats()
        self._closed = True
        self._held = False
        self._view = None
        for views in (self._status, self._slots):
            for mv in views:
                mv.release()
        if self._base is not None:
            self._base.release()
            self._base = None
        # an empty, kernel-owned slot: next_frame() finds nothing
        self._slots = (memoryview(bytearray(FRAME_SIZE_B)),)
        self._status = (self._slots[0].cast("I"),)
        self._nxt = (0,)
        self._i = 0
        if self._mm is not None:
            try:
                self._mm.close()
            except BufferError:
                pass  # a caller still holds a view derived from a slot: unmapped when it is gone
            self._mm = None
        for s in (self._rx, self._tx):
            if s is not None:
                s.close()

    def __enter__(self) -> RawCanLink:  # noqa: PYI034 - typing.Self needs Python 3.11
        return self

    def __exit__(self, *exc: object) -> None:
        self.shutdown()

    def __repr__(self) -> str:
        return f"RawCanLink({self.channel!r}, ring_frames={self.ring_frames})"


# --------------------------------------------------------------------------- slot helpers


def slot_header(slot: Any) -> dict[str, int]:
    """The ``tpacket2_hdr`` fields of one ring slot and its ``sll_pkttype``, via ``struct``.

    For tests and debugging (allocates); :meth:`RawCanLink.next_frame` reads the same fields
    byte by byte.
    """
    status, length, snaplen, mac, net, sec, nsec = struct.unpack_from("=IIIHHII", slot, TP_STATUS)
    return {"status": status, "len": length, "snaplen": snaplen, "mac": mac, "net": net, "sec": sec,
            "nsec": nsec, "pkttype": slot[SLL_PKTTYPE]}


# --------------------------------------------------------------------------- opening


def _bus_error(message: str, code: int | None) -> BusError:
    err = BusError(message)
    err.errno = code  # rt.is_down_error() reads it (ENODEV, ENETDOWN: lost at once)
    return err


def check_interface(channel: str, sys_net: Path = Path("/sys/class/net")) -> None:
    """Raise :class:`BusError` if ``channel`` is missing, not a CAN interface or down.

    Checked before any socket, so the message names the real problem rather than the first
    system call that failed on it.
    """
    try:
        socket.if_nametoindex(channel)
    except OSError as exc:
        raise _bus_error(f"no interface {channel} (ip link add dev {channel} type vcan, or bring up the CAN adapter)",
                         errno.ENODEV) from exc
    base = sys_net / channel
    try:
        hatype = int((base / "type").read_text().strip())
        flags = int((base / "flags").read_text().strip(), 16)
    except (OSError, ValueError):
        return  # no sysfs here: binding the CAN_RAW socket checks the type instead
    if hatype != ARPHRD_CAN:
        raise _bus_error(f"{channel} is not a CAN interface (link type {hatype}, CAN is {ARPHRD_CAN})", errno.ENODEV)
    if not flags & 0x1:  # IFF_UP
        raise _bus_error(f"{channel} is down (ip link set up {channel})", errno.ENETDOWN)


def open_tx_socket(channel: str) -> socket.socket:
    """The sending socket: CAN_RAW, non-blocking, receives nothing, loopback on (the default)."""
    if not hasattr(socket, "PF_CAN") or not hasattr(socket, "CAN_RAW"):
        raise _bus_error("rawcan needs Linux SocketCAN (this Python has no AF_CAN)", errno.EAFNOSUPPORT)
    try:
        s = socket.socket(socket.PF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError as exc:
        raise _bus_error(f"cannot open a CAN_RAW socket for {channel}: this kernel has no SocketCAN (AF_CAN: "
                         f"modprobe can-raw; systemd: RestrictAddressFamilies= must list AF_CAN): {exc}",
                         exc.errno) from exc
    try:
        s.setsockopt(socket.SOL_CAN_RAW, socket.CAN_RAW_FILTER, b"")  # no filter entries: receive nothing
        s.bind((channel,))
        s.setblocking(False)
    except OSError as exc:
        s.close()
        raise _bus_error(f"cannot bind a CAN_RAW socket to {channel}: {exc}", exc.errno) from exc
    return s


def ring_geometry(ring_frames: int, page_size_b: int = mmap.PAGESIZE) -> tuple[int, int, int, int]:
    """``struct tpacket_req`` for at least ``ring_frames`` slots: (block size, blocks, frame size, frames).

    Blocks are one page (the kernel wants page multiples), slots 128 B, so a block holds
    page/128 slots and the slots are contiguous: slot k is at k * 128 in the mapping.
    """
    per_block = page_size_b // FRAME_SIZE_B
    blocks = -(-ring_frames // per_block)
    return page_size_b, blocks, FRAME_SIZE_B, blocks * per_block


def open_rx_ring(channel: str, ring_frames: int, protocol: int = ETH_P_CAN,
                 ignore_outgoing: bool = True) -> tuple[socket.socket, mmap.mmap, int, bool]:
    """An AF_PACKET socket with a TPACKET_V2 RX ring, bound to ``channel`` and ``protocol``.

    Returns (socket, mapping, slots, whether PACKET_IGNORE_OUTGOING was accepted). The socket
    is created with protocol 0 (it receives nothing) and bound with the real protocol only once
    the ring exists, so no frame of another interface slips in between.
    """
    try:
        s = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, 0)
    except OSError as exc:
        hint = ("needs CAP_NET_RAW (systemd: AmbientCapabilities=CAP_NET_RAW and RestrictAddressFamilies= "
                "with AF_PACKET)" if exc.errno in (errno.EPERM, errno.EACCES, errno.EAFNOSUPPORT) else "")
        raise _bus_error(f"cannot open the AF_PACKET receive socket for {channel}: {exc}"
                         + (f"; {hint}" if hint else ""), exc.errno) from exc
    try:
        block_b, blocks, frame_b, frames = ring_geometry(ring_frames)
        try:
            s.setsockopt(SOL_PACKET, PACKET_VERSION, TPACKET_V2)
            s.setsockopt(SOL_PACKET, PACKET_RX_RING, struct.pack("=IIII", block_b, blocks, frame_b, frames))
        except OSError as exc:
            raise _bus_error(f"{channel}: the kernel refused a TPACKET_V2 receive ring of {frames} slots: {exc}",
                             exc.errno) from exc
        ignored = False
        if ignore_outgoing:
            try:
                s.setsockopt(SOL_PACKET, PACKET_IGNORE_OUTGOING, 1)
                ignored = True
            except OSError:
                pass  # Linux < 4.20: next_frame() skips PACKET_OUTGOING slots by sll_pkttype
        try:
            mm = mmap.mmap(s.fileno(), block_b * blocks, flags=mmap.MAP_SHARED, prot=mmap.PROT_READ | mmap.PROT_WRITE)
        except OSError as exc:
            raise _bus_error(f"{channel}: cannot map the receive ring ({block_b * blocks} B): {exc}", exc.errno) from exc
        try:
            s.bind((channel, protocol))
            s.setblocking(False)
        except OSError as exc:
            mm.close()
            raise _bus_error(f"cannot bind the AF_PACKET receive socket to {channel}: {exc}", exc.errno) from exc
    except BaseException:
        s.close()
        raise
    return s, mm, frames, ignored
