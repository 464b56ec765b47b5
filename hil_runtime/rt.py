"""Shell helpers shared by the real-time programs: opening the bus, draining it, keeping it
alive (:class:`BusLink`: a lost bus is re-opened with exponential backoff), stopping and
reloading on signals."""

from __future__ import annotations

import errno
import logging
import math
import signal
import threading
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import can

from .errors import BusError
from .framelog import REC_RX as _REC_RX

log = logging.getLogger(__name__)


KERNEL_FILTER_INTERFACES = ("socketcan",)
#: python-can interfaces that need a package python-can does not install: interface -> (module, pip name)
INTERFACE_PACKAGES = {"udp_multicast": ("msgpack", "msgpack")}


def missing_interface_package(interface: str) -> str | None:
    """One line saying which package the python-can ``interface`` needs and how to install it, when it
    is not importable; None when nothing is missing. Checked before anything starts."""
    need = INTERFACE_PACKAGES.get(interface)
    if need is None:
        return None
    try:
        __import__(need[0])
    except ImportError:
        return f"bus.interface {interface} needs the {need[0]} package: pip install {need[1]}"
    return None


def open_bus(config: Any, consumed: Iterable[str] = ()) -> can.BusABC:
    """Open the configured python-can bus, with receive filters for the consumed messages.

    With ``bus.can_filters: true`` on SocketCAN the filters are installed in the
    kernel: frames with other IDs never reach Python. Other interfaces get no
    python-can filters (python-can's software filter makes a non-blocking
    ``recv()`` return None at the first non-matching frame, which would leave the
    rest queued); :func:`drain` filters them instead, by :func:`accepted_ids`.
    """
    b = config.bus
    missing = missing_interface_package(b.interface)
    if missing is not None:
        raise BusError(missing)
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


def uses_raw_io(config: Any) -> bool:
    """Whether the daemon's loop uses :class:`~hil_runtime.rawcan.RawCanLink` (``bus.io``): ``raw``,
    or ``auto`` on socketcan on an x86 host (the ring reader relies on x86's memory order)."""
    from .rawcan import x86_host

    io = config.bus.io
    return io == "raw" or (io == "auto" and config.bus.interface == "socketcan" and x86_host())


_RAW_REFUSED: list[str] = []  # bus.io auto fell back to python-can (logged once per process)


def daemon_opener(config: Any, consumed: Iterable[str]) -> Any:
    """The daemon's bus for ``config`` (each open, so a reload may change it): the raw link
    (:func:`open_raw`) when :func:`uses_raw_io`, else python-can's (:func:`open_bus`).

    Under ``bus.io: auto`` a raw link the OS refuses (EPERM/EACCES: an AF_PACKET socket needs
    CAP_NET_RAW; EAFNOSUPPORT: a sandbox without AF_PACKET) falls back to python-can with one
    warning; ``bus.io: raw`` fails instead.
    """
    if not uses_raw_io(config):
        return open_bus(config, consumed)
    f = config.frames
    try:
        return open_raw(config, consumed, (f.command.message, f.status.message, f.estimate.message)
                        + ((f.reference.message,) if f.reference is not None else ()))
    except BusError as exc:
        cause = exc.__cause__
        # no CAP_NET_RAW (EPERM, EACCES), or a sandbox without AF_PACKET (EAFNOSUPPORT)
        denied = isinstance(cause, OSError) and cause.errno in (errno.EPERM, errno.EACCES, errno.EAFNOSUPPORT)
        if config.bus.io != "auto" or not denied:
            raise
        if not _RAW_REFUSED:
            _RAW_REFUSED.append(str(exc))
            log.warning("%s; bus.io auto: using python-can's socketcan bus instead (a Message per frame; grant "
                        "CAP_NET_RAW, as the systemd unit does, for the raw link)", exc)
        return open_bus(config, consumed)


def open_raw(config: Any, consumed: Iterable[str], sent: Iterable[str] = ()) -> Any:
    """Open the daemon's raw SocketCAN link (``bus.io: raw``): frames are read from a memory-mapped
    receive ring without a Python object per frame. With ``bus.can_filters`` only the consumed
    ids are passed on (as SocketCAN's kernel filters do for python-can); our own frames (``sent``,
    which a packet socket sees too) never are."""
    from .rawcan import RawCanLink

    b = config.bus
    ids = frozenset(config.db.get_message_by_name(n).frame_id for n in consumed)
    own = frozenset(config.db.get_message_by_name(n).frame_id for n in sent)
    try:
        return RawCanLink(b.channel, skip_ids=own, accept_ids=ids if b.can_filters else None)
    except (OSError, ValueError) as exc:
        raise BusError(f"cannot open bus {b.interface}:{b.channel} (io: raw): {exc}") from exc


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
_MAX_FRAMES_F = float(MAX_FRAMES_PER_TICK)


def drain(bus: can.BusABC, out: list, msgs: list | None = None, skip_ids: frozenset[int] = frozenset(),
          accept_ids: frozenset[int] | None = None, max_frames: int = MAX_FRAMES_PER_TICK,
          errors: list | None = None, error_frames: list | None = None, ts_offset: float = 0.0) -> list:
    """The frames waiting on the bus now (non-blocking), as (id, data, is_extended, receive_time):
    the receive time is the message's timestamp minus ``ts_offset`` (the caller's clock: the
    daemon converts the bus's epoch timestamps to its tick clock).

    At most ``max_frames`` are read per call; what is left stays queued for the next tick.
    A receive error ends the call: it is appended to ``errors`` if given, else logged.
    Error frames are never returned; they are appended to ``error_frames`` if given.
    """
    out.clear()
    if msgs is not None:
        msgs.clear()
    for _ in range(max_frames):
        try:
            msg = bus.recv(timeout=0)
        except (can.CanError, OSError) as exc:
            if errors is not None:
                errors.append(exc)
            else:
                log.warning("receive error: %s", exc)
            return out
        if msg is None:
            return out
        fid = msg.arbitration_id
        if msg.is_error_frame:
            if error_frames is not None:
                error_frames.append(msg)
            continue
        if msg.is_remote_frame or fid in skip_ids:
            continue
        if accept_ids is not None and fid not in accept_ids:
            continue
        out.append((fid, bytes(msg.data), msg.is_extended_id, msg.timestamp - ts_offset))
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


class ReloadFlag:
    """Set by SIGHUP (or :meth:`request`); the daemon reloads its config when it is safe to."""

    def __init__(self) -> None:
        self.event = threading.Event()
        self.requests = 0

    def install(self) -> Any:
        """Handle SIGHUP (main thread only); returns the previous handler."""
        return signal.signal(signal.SIGHUP, self._handler)

    def _handler(self, signum: int, frame: Any) -> None:
        self.request()

    def request(self) -> None:
        self.requests += 1
        self.event.set()

    def take(self) -> bool:
        """True once per request burst (several SIGHUPs before the loop looks count as one)."""
        if not self.event.is_set():
            return False
        self.event.clear()
        return True


# --------------------------------------------------------------------------- bus faults

#: errno values that mean the interface is down or gone: the bus is lost at once
DOWN_ERRNOS = frozenset({errno.ENETDOWN, errno.ENODEV, errno.ENXIO, errno.EBADF, errno.ENETUNREACH})

# linux/can/error.h: error classes in the error frame's id, controller flags in data[1]
_ERR_CLASSES = ((0x001, "tx-timeout"), (0x002, "lost-arbitration"), (0x004, "controller"), (0x008, "protocol"),
                (0x010, "transceiver"), (0x020, "no-ack"), (0x040, "bus-off"), (0x080, "bus-error"),
                (0x100, "restarted"))
_CTRL_FLAGS = ((0x01, "rx-overflow"), (0x02, "tx-overflow"), (0x04, "rx-warning"), (0x08, "tx-warning"),
               (0x10, "rx-passive"), (0x20, "tx-passive"), (0x40, "active"))
CAN_ERR_BUSOFF = 0x040
CAN_ERR_CRTL = 0x004


def error_code(exc: BaseException) -> int | None:
    """The errno behind a python-can or OS error (None if there is none)."""
    code = getattr(exc, "error_code", None)  # can.CanOperationError
    if code is None and isinstance(exc, OSError):
        code = exc.errno
    if code is None and isinstance(exc.__cause__, OSError):
        code = exc.__cause__.errno
    return code if isinstance(code, int) else None


def is_down_error(exc: BaseException) -> bool:
    """Interface down or gone (ENETDOWN, ENODEV, ...): lost at once. Anything else (transmit
    buffer full: ENOBUFS or python-can's "Transmit buffer full") counts per tick."""
    return error_code(exc) in DOWN_ERRNOS


def describe_error_frame(msg: can.Message) -> tuple[str, bool]:
    """(``"bus-off"``, ``"controller: tx-passive"``, ..., is it bus-off) for a SocketCAN error frame."""
    cls = msg.arbitration_id
    names = [n for bit, n in _ERR_CLASSES if cls & bit]
    if cls & CAN_ERR_CRTL and len(msg.data) > 1:
        flags = [n for bit, n in _CTRL_FLAGS if msg.data[1] & bit]
        if flags:
            names[names.index("controller")] = "controller: " + "+".join(flags)
    return (", ".join(names) or f"class 0x{cls:X}"), bool(cls & CAN_ERR_BUSOFF)


class Backoff:
    """Exponential backoff: ``initial_s``, doubling per call of :meth:`next`, capped at ``max_s``."""

    def __init__(self, initial_s: float, max_s: float) -> None:
        if not 0.0 < initial_s <= max_s:
            raise ValueError(f"need 0 < initial_s <= max_s, got {initial_s!r}, {max_s!r}")
        self.initial_s = float(initial_s)
        self.max_s = float(max_s)
        self._next = self.initial_s

    def next(self) -> float:
        d = self._next
        self._next = min(self._next * 2.0, self.max_s)
        return d

    def reset(self) -> None:
        self._next = self.initial_s


def _add_counts(a: dict[str, int] | None, b: dict[str, int]) -> dict[str, int]:
    out = dict(a or {})
    for k, v in b.items():
        out[k] = out.get(k, 0) + v
    return out


def interface_problem(interface: str, channel: str, sys_net: Path = Path("/sys/class/net")) -> str | None:
    """Why a SocketCAN channel cannot carry frames now (missing, down); None if it looks usable.

    Only checked for ``socketcan`` where ``/sys/class/net`` exists; other interfaces: None.
    """
    if interface != "socketcan" or not sys_net.is_dir():
        return None
    flags_file = sys_net / channel / "flags"
    try:
        flags = int(flags_file.read_text().strip(), 16)
    except FileNotFoundError:
        return f"no interface {channel}"
    except (OSError, ValueError):
        return None
    return None if flags & 0x1 else f"{channel} is down"  # IFF_UP


class BusLink:
    """The daemon's bus, kept alive across faults.

    Lost at once when an operation reports the interface down or gone (ENETDOWN, ENODEV)
    or an error frame reports bus-off; lost after ``bus.fail_ticks`` consecutive ticks
    with another send or receive error (a full transmit queue: ENOBUFS on SocketCAN when
    no node acknowledges, python-can's "Transmit buffer full"). A lost bus is closed, and
    re-opened after ``bus.retry_initial_s``, doubling per failed attempt up to
    ``bus.retry_max_s`` (the wait restarts from the initial value once the bus has stayed
    up that long). Nothing here raises into the loop except the first :meth:`open`.

    Per tick: :meth:`receive`, :meth:`send` for each frame, :meth:`end_tick`; then
    :meth:`take_lost` says whether (and why) the bus was lost during the tick, and
    :meth:`maintain` re-opens a lost bus when its retry is due.

    :param opener: ``(config, consumed) -> bus`` (default :func:`open_bus`); tests inject faults.
    """

    def __init__(self, config: Any, consumed: Iterable[str], *, opener: Callable[..., can.BusABC] | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.config = config
        self.consumed = list(consumed)
        self._opener = opener or open_bus
        self._clock = clock
        b = config.bus
        self.backoff = Backoff(b.retry_initial_s, b.retry_max_s)
        self.fail_ticks = int(b.fail_ticks)
        self.bus: can.BusABC | None = None
        self.up = False
        self.reason: str | None = "not open"  # why the bus is down (None while up)
        self.next_try_s = math.inf
        self.attempts = 0  # failed re-open attempts since the bus was lost
        self.up_since_s: float | None = None
        self.down_since_s: float | None = None
        self.faults = 0
        self.reopens = 0
        self.tx_errors = 0
        self.rx_errors = 0
        self.error_frames = 0
        self.error_frame_kinds: dict[str, int] = {}
        self._lost: str | None = None
        self._bad_ticks = 0
        self._tick_error: str | None = None
        self._rx_errors: list = []
        self._err_frames: list = []

    @property
    def where(self) -> str:
        return f"{self.config.bus.interface}:{self.config.bus.channel}"

    # ------------------------------------------------------------------ open / close
    def open(self) -> None:
        """First open (start-up): raises :class:`BusError` if the bus cannot be opened."""
        self.bus = self._opener(self.config, self.consumed)
        self._set_up()

    def _set_up(self) -> None:
        self.up = True
        self.reason = None
        self.up_since_s = self._clock()
        self.down_since_s = None
        self.attempts = 0
        self._bad_ticks = 0
        self.next_try_s = math.inf

    def close(self) -> None:
        bus, self.bus = self.bus, None
        if bus is not None and hasattr(bus, "next_frame"):
            self._keep_raw_stats(bus)
        if bus is not None:
            try:
                bus.shutdown()
            except Exception as exc:  # noqa: BLE001 - a dead bus may fail to close; it is dropped anyway
                log.debug("bus shutdown failed: %s", exc)

    def reconfigure(self, config: Any, consumed: Iterable[str]) -> bool:
        """New settings (config reload): re-open now. False if that failed (then retried with backoff)."""
        self.close()
        self.config = config
        self.consumed = list(consumed)
        b = config.bus
        self.backoff = Backoff(b.retry_initial_s, b.retry_max_s)
        self.fail_ticks = int(b.fail_ticks)
        self.up = False
        self.up_since_s = None
        self.down_since_s = self._clock()
        self.reason = "re-opening with new settings"
        self.attempts = 0
        self.next_try_s = -math.inf
        return self.maintain(self._clock())

    def _lose(self, reason: str) -> None:
        now = self._clock()
        self.faults += 1
        if self.up_since_s is not None and now - self.up_since_s >= self.backoff.max_s:
            self.backoff.reset()  # it had been fine for a while: start over with short waits
        self.up = False
        self.up_since_s = None
        self.down_since_s = now
        self.reason = reason
        self._lost = reason
        self.attempts = 0
        self.close()
        delay = self.backoff.next()
        self.next_try_s = now + delay
        log.error("bus %s lost: %s; re-opening in %.3g s", self.where, reason, delay)

    def take_lost(self) -> str | None:
        """Why the bus was lost since the last call (None: it was not)."""
        r, self._lost = self._lost, None
        return r

    def maintain(self, now_s: float) -> bool:
        """Re-open a lost bus when its retry is due; True if it is up again now."""
        if self.up or now_s < self.next_try_s:
            return False
        b = self.config.bus
        problem = interface_problem(b.interface, b.channel)
        if problem is None:
            try:
                self.bus = self._opener(self.config, self.consumed)
            except Exception as exc:  # noqa: BLE001 - BusError, OSError, ...: retried
                problem = str(exc)
        if problem is not None:
            self.attempts += 1
            delay = self.backoff.next()
            self.next_try_s = now_s + delay
            self.reason = problem
            log.warning("bus %s still down (attempt %d): %s; next try in %.3g s", self.where, self.attempts,
                        problem, delay)
            return False
        down_s = now_s - self.down_since_s if self.down_since_s is not None else 0.0
        self.reopens += 1
        self._set_up()
        log.warning("bus %s re-opened after %.1f s down", self.where, down_s)
        return True

    # ------------------------------------------------------------------ per tick
    def receive(self, out: list, msgs: list | None, skip_ids: frozenset[int],
                accept_ids: frozenset[int] | None, ts_offset: float = 0.0) -> list:
        """:func:`drain` the bus (nothing while it is down); error frames and receive errors are judged here.
        ``ts_offset``: subtracted from each frame's timestamp (see :func:`drain`)."""
        if not self.up or self.bus is None:
            out.clear()
            if msgs is not None:
                msgs.clear()
            return out
        rx_err = self._rx_errors
        err_frames = self._err_frames
        drain(self.bus, out, msgs, skip_ids, accept_ids, errors=rx_err, error_frames=err_frames, ts_offset=ts_offset)
        if err_frames:
            self._error_frames(err_frames)
            err_frames.clear()
        if rx_err:
            exc = rx_err[0]
            rx_err.clear()
            self.rx_errors += 1
            if self.up:
                if is_down_error(exc):
                    self._lose(f"receive failed: {exc}")
                else:
                    self._tick_error = f"receive failed: {exc}"
        return out

    def _error_frames(self, frames: list) -> None:
        for m in frames:
            self.error_frames += 1
            text, bus_off = describe_error_frame(m)
            n = self.error_frame_kinds.get(text, 0) + 1
            self.error_frame_kinds[text] = n
            if bus_off and self.up:
                self._lose(f"error frame: {text}")
            elif n == 1 or n % 1000 == 0:
                log.warning("error frame on %s: %s (%d so far)", self.where, text, n)

    def send(self, msg: can.Message) -> bool:
        """Send without waiting; False if not sent (the bus is down, or the error is counted)."""
        if not self.up or self.bus is None:
            return False
        try:
            self.bus.send(msg, timeout=0)
        except (can.CanError, OSError) as exc:
            self._send_failed(exc)
            return False
        return True

    def _send_failed(self, exc: BaseException) -> None:
        self.tx_errors += 1
        if is_down_error(exc):
            self._lose(f"send failed: {exc}")
        else:
            self._tick_error = f"send failed: {exc}"
            if self.tx_errors == 1 or self.tx_errors % 1000 == 0:
                log.warning("send failed on %s (%d so far): %s", self.where, self.tx_errors, exc)

    # ------------------------------------------------------------------ per tick, raw link (bus.io: raw)
    #: the receive time (epoch s) of the last frame with id :attr:`watch_id` in the last receive_raw (NaN: none)
    watch_ts = math.nan
    watch_id = -1.0

    def receive_raw(self, core: Any, ring: Any, ts_offset: float = 0.0) -> None:
        """Drain a :class:`~hil_runtime.rawcan.RawCanLink` straight into ``core.rx_frame`` (the payload
        is checked in the receive ring itself, with the kernel's receive timestamp minus ``ts_offset``:
        the tick's clock) and into the frame-log ``ring``; no Python object is made per frame. Error
        frames are judged as in :meth:`receive` (that path allocates)."""
        self.watch_ts = math.nan
        bus = self.bus
        if not self.up or bus is None:
            return
        left = _MAX_FRAMES_F
        try:
            mv = bus.next_frame()
            while mv is not None:
                if bus.is_error:
                    self._error_frames((bus.message(),))
                elif bus.is_extended:  # no consumed message has a 29-bit id (as RxRouter.receive counts it)
                    core.counters.unknown += 1
                elif not bus.is_remote:
                    cid = bus.can_id
                    off = bus.data_offset
                    core.rx_frame(cid, mv, off, bus.dlc, bus.timestamp - ts_offset)
                    if cid == self.watch_id:
                        self.watch_ts = bus.timestamp
                    if ring is not None:
                        ring.put_frame(_REC_RX, 0, bus.timestamp, cid, bus.dlc, mv, off)
                bus.release()
                left -= 1.0
                if left <= 0.0:  # a flood: the rest waits for the next tick
                    break
                mv = bus.next_frame()
        except OSError as exc:
            self.rx_errors += 1
            if is_down_error(exc):
                self._lose(f"receive failed: {exc}")
            else:
                self._tick_error = f"receive failed: {exc}"

    def send_raw(self, frame: bytearray) -> bool:
        """Send one 16-byte ``can_frame`` on the raw link; False if not sent (as :meth:`send`)."""
        if not self.up or self.bus is None:
            return False
        try:
            self.bus.send(frame)
        except OSError as exc:
            self._send_failed(exc)
            return False
        self._raw_sent += 1.0
        return True

    def end_tick(self) -> None:
        """Judge the tick: ``fail_ticks`` consecutive ticks with an error lose the bus."""
        err, self._tick_error = self._tick_error, None
        if not self.up:
            return
        if err is None:
            self._bad_ticks = 0
            return
        self._bad_ticks += 1
        if self._bad_ticks >= self.fail_ticks:
            self._lose(f"{err} ({self._bad_ticks} ticks in a row)")

    raw_stats: dict[str, int] | None = None  # counts of the raw links closed so far (re-opens)
    _raw_sent = 0.0  # frames sent on raw links (a float: no object per send)

    @staticmethod
    def _raw_counts(bus: Any) -> dict[str, int]:
        try:
            drops = int(bus.drops())  # the kernel's ring drops (a getsockopt: off the hot path)
        except OSError:
            drops = 0
        return {"frames": int(bus.frames), "skipped_own_ids": int(bus.skipped), "filtered": int(bus.unknown),
                "ring_drops": drops}

    def _keep_raw_stats(self, bus: Any) -> None:
        self.raw_stats = _add_counts(self.raw_stats, self._raw_counts(bus))

    def summary(self) -> dict[str, Any]:
        out = {"interface": self.config.bus.interface, "channel": self.config.bus.channel, "up": self.up,
               "faults": self.faults, "reopens": self.reopens, "tx_errors": self.tx_errors,
               "rx_errors": self.rx_errors, "error_frames": self.error_frames,
               "error_frame_kinds": dict(self.error_frame_kinds), "down_reason": self.reason}
        raw_open = self.bus is not None and hasattr(self.bus, "next_frame")
        if self.raw_stats is not None or raw_open:
            stats = _add_counts(self.raw_stats, self._raw_counts(self.bus) if raw_open else {})
            stats["sent"] = int(self._raw_sent)
            # each frame we send comes back once (the CAN core's loopback) and is skipped by id;
            # more skipped than sent: another node sends with our ids (a second daemon?)
            stats["foreign_frames_with_our_ids"] = max(0, stats.get("skipped_own_ids", 0) - stats["sent"])
            out["raw_link"] = stats
        return out
