"""Shell helpers shared by the real-time programs: opening the bus, draining it, stopping on signals."""

from __future__ import annotations

import logging
import signal
import threading
from collections.abc import Iterable
from typing import Any

import can

from .errors import BusError

log = logging.getLogger(__name__)


KERNEL_FILTER_INTERFACES = ("socketcan",)


def open_bus(config: Any, consumed: Iterable[str] = ()) -> can.BusABC:
    """Open the configured python-can bus, with receive filters for the consumed messages.

    With ``bus.can_filters: true`` on SocketCAN the filters are installed in the
    kernel: frames with other IDs never reach Python. Other interfaces get no
    python-can filters (python-can's software filter makes a non-blocking
    ``recv()`` return None at the first non-matching frame, which would leave the
    rest queued); :func:`drain` filters them instead, by :func:`accepted_ids`.
    """
    b = config.bus
    kwargs: dict[str, Any] = {
        "interface": b.interface,
        "channel": b.channel,
        "receive_own_messages": b.receive_own_messages,
    }
    if b.interface not in ("virtual", "udp_multicast"):
        kwargs["bitrate"] = b.bitrate
    names = list(consumed)
    if b.can_filters and names and b.interface in KERNEL_FILTER_INTERFACES:
        kwargs["can_filters"] = [
            {"can_id": config.db.get_message_by_name(n).frame_id, "can_mask": 0x7FF, "extended": False}
            for n in names
        ]
    try:
        return can.Bus(**kwargs)
    except (can.CanError, OSError, ValueError, ImportError) as exc:
        raise BusError(f"cannot open bus {b.interface}:{b.channel}: {exc}") from exc


def accepted_ids(config: Any, consumed: Iterable[str]) -> frozenset[int] | None:
    """IDs :func:`drain` keeps when the kernel does not filter (None: keep everything).

    Mirrors the kernel filters of SocketCAN on interfaces that have none, so a
    node counts as *unknown* only what its filters would have let through.
    """
    if not config.bus.can_filters or config.bus.interface in KERNEL_FILTER_INTERFACES:
        return None
    return frozenset(config.db.get_message_by_name(n).frame_id for n in consumed)


def own_echo_ids(config: Any, sent: Iterable[str]) -> frozenset[int]:
    """IDs to drop on receive because they are our own frames echoed back.

    python-can's ``udp_multicast`` loops a node's own datagrams back to it
    (IP multicast loopback), unlike SocketCAN, which does not echo to the sending
    socket unless asked. Only there do we drop our own IDs before counting.
    """
    if config.bus.interface != "udp_multicast" or config.bus.receive_own_messages:
        return frozenset()
    return frozenset(config.db.get_message_by_name(n).frame_id for n in sent)


MAX_FRAMES_PER_TICK = 512  # a flood cannot stretch one tick without bound; the rest waits


def drain(bus: can.BusABC, out: list, msgs: list | None = None, skip_ids: frozenset[int] = frozenset(),
          accept_ids: frozenset[int] | None = None, max_frames: int = MAX_FRAMES_PER_TICK) -> list:
    """The frames waiting on the bus now (non-blocking), as (id, data, is_extended).

    At most ``max_frames`` are read per call; what is left stays queued for the next tick.
    """
    out.clear()
    if msgs is not None:
        msgs.clear()
    for _ in range(max_frames):
        try:
            msg = bus.recv(timeout=0)
        except can.CanError as exc:
            log.warning("receive error: %s", exc)
            return out
        if msg is None:
            return out
        fid = msg.arbitration_id
        if msg.is_error_frame or msg.is_remote_frame or fid in skip_ids:
            continue
        if accept_ids is not None and fid not in accept_ids:
            continue
        out.append((fid, bytes(msg.data), msg.is_extended_id))
        if msgs is not None:
            msgs.append(msg)
    return out


class StopFlag:
    """Set by SIGINT/SIGTERM; the loop checks it once per tick."""

    def __init__(self) -> None:
        self.event = threading.Event()
        self.signum: int | None = None

    def install(self) -> None:
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._handler)

    def _handler(self, signum: int, frame: Any) -> None:
        self.signum = signum
        self.event.set()

    def __bool__(self) -> bool:
        return self.event.is_set()
