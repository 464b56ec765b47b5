"""The systemd notify protocol (``sd_notify(3)``), hand-written: one datagram per message.

systemd passes ``NOTIFY_SOCKET`` (a file-system path, or ``@name`` for the abstract
namespace) to a ``Type=notify`` service; the service sends newline-separated
``KEY=value`` fields (``READY=1``, ``STATUS=...``, ``WATCHDOG=1``, ``RELOADING=1``,
``STOPPING=1``) as one Unix datagram each. Without ``NOTIFY_SOCKET`` every call is a
no-op. Sends never block and never raise: a full or missing socket drops the message
(counted, logged once), because control must not wait for systemd.

:class:`WatchdogGate` decides when the loop sends ``WATCHDOG=1``: at most once per half
the ``WATCHDOG_USEC`` interval, and only while the loop keeps its deadlines (a loop
that is stuck sends nothing by itself; one that overruns persistently withholds it, so
systemd restarts the service).
"""

from __future__ import annotations

import logging
import os
import socket
import time
from collections.abc import Mapping

log = logging.getLogger(__name__)


def notify_address(value: str) -> str | None:
    """The ``socket.sendto`` address for a ``NOTIFY_SOCKET`` value (None: unusable or empty).

    ``/path`` is a file-system socket, ``@name`` the abstract namespace (a leading NUL).
    """
    if not value:
        return None
    if value[0] == "@":
        return "\0" + value[1:] if len(value) > 1 else None
    if value[0] == "/":
        return value
    return None  # e.g. systemd's newer "vsock:CID:PORT": not supported here


def watchdog_interval_s(environ: Mapping[str, str], pid: int | None = None) -> float | None:
    """The watchdog timeout systemd asked for (``WATCHDOG_USEC``), in seconds; None if off.

    Like ``sd_watchdog_enabled(3)``: ignored when ``WATCHDOG_PID`` names another process.
    """
    text = environ.get("WATCHDOG_USEC", "")
    if not text:
        return None
    want_pid = environ.get("WATCHDOG_PID", "")
    if want_pid:
        try:
            if int(want_pid) != (os.getpid() if pid is None else pid):
                return None
        except ValueError:
            return None
    try:
        usec = int(text)
    except ValueError:
        log.warning("WATCHDOG_USEC=%r is not an integer: watchdog notifications off", text)
        return None
    return usec * 1e-6 if usec > 0 else None


class Notifier:
    """Send sd_notify messages to ``NOTIFY_SOCKET`` (a no-op without it).

    :param environ: where to read ``NOTIFY_SOCKET`` / ``WATCHDOG_USEC`` / ``WATCHDOG_PID``
        (default ``os.environ``).
    """

    def __init__(self, environ: Mapping[str, str] | None = None) -> None:
        env = os.environ if environ is None else environ
        raw = env.get("NOTIFY_SOCKET", "")
        self.address = notify_address(raw)
        self.watchdog_s = watchdog_interval_s(env)
        self.sent = 0
        self.dropped = 0
        self._sock: socket.socket | None = None
        if raw and self.address is None:
            log.warning("NOTIFY_SOCKET=%r is neither a path nor an @abstract name: systemd notifications off", raw)
        if self.address is not None:
            try:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
                self._sock.setblocking(False)
            except OSError as exc:
                log.warning("cannot create the notify socket: %s: systemd notifications off", exc)
                self.address = None

    @property
    def enabled(self) -> bool:
        return self._sock is not None

    def notify(self, *fields: str) -> bool:
        """Send ``fields`` (``KEY=value`` each) as one datagram; False if off or dropped."""
        if self._sock is None:
            return False
        data = "\n".join(fields).encode("utf-8", "replace")
        try:
            self._sock.sendto(data, self.address)
        except OSError as exc:  # full queue (EAGAIN), no listener (ECONNREFUSED, ENOENT), ...
            self.dropped += 1
            if self.dropped == 1 or self.dropped % 1000 == 0:
                log.warning("sd_notify to %s failed (%d dropped so far): %s", self.address.replace("\0", "@"),
                            self.dropped, exc)
            return False
        self.sent += 1
        return True

    def ready(self, status: str | None = None) -> bool:
        return self.notify("READY=1", *(() if status is None else (f"STATUS={_one_line(status)}",)))

    def status(self, text: str) -> bool:
        return self.notify(f"STATUS={_one_line(text)}")

    def watchdog(self) -> bool:
        return self.notify("WATCHDOG=1")

    def reloading(self, status: str | None = None) -> bool:
        # MONOTONIC_USEC lets systemd >= 253 (Type=notify-reload) match the reload; older ones ignore it
        usec = time.clock_gettime_ns(time.CLOCK_MONOTONIC) // 1000
        return self.notify("RELOADING=1", f"MONOTONIC_USEC={usec}",
                           *(() if status is None else (f"STATUS={_one_line(status)}",)))

    def stopping(self, status: str | None = None) -> bool:
        return self.notify("STOPPING=1", *(() if status is None else (f"STATUS={_one_line(status)}",)))

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


class WatchdogGate:
    """When the loop may send ``WATCHDOG=1``: due every ``interval_s`` and healthy.

    Healthy: of the deadlines that fell in the window since the last decision, at most
    ``max_missed_fraction`` were missed (skipped because ticks overran). A single long
    tick is tolerated; a loop that keeps overrunning is not. The loop calls :meth:`poll`
    every tick with its clock and the scheduler's counters; a loop that is stuck does not
    call it at all, so systemd's timer runs out either way.

    :param interval_s: how often to ping (half of ``WATCHDOG_USEC``, as sd_watchdog_enabled(3) advises).
    """

    def __init__(self, interval_s: float, max_missed_fraction: float = 0.5) -> None:
        if not interval_s > 0.0:
            raise ValueError(f"interval_s must be > 0, got {interval_s!r}")
        self.interval_s = float(interval_s)
        self.max_missed_fraction = float(max_missed_fraction)
        self._t_last: float | None = None
        self._deadlines_last = 0
        self._missed_last = 0
        self.withheld = 0  # windows that were due but unhealthy
        self.last_reason: str | None = None

    def poll(self, now_s: float, deadlines: int, missed: int) -> bool | None:
        """None: not due yet; True: send WATCHDOG=1 now; False: due, but the loop is unhealthy.

        :param deadlines: deadlines passed so far (run or skipped), e.g. ``RateKeeper.index``.
        :param missed: of those, skipped ones (``RateKeeper.missed``).
        """
        if self._t_last is None:  # the first call starts the first window and pings at once
            self._t_last, self._deadlines_last, self._missed_last = now_s, deadlines, missed
            return True
        if now_s - self._t_last < self.interval_s:
            return None
        d_deadlines = deadlines - self._deadlines_last
        d_missed = missed - self._missed_last
        self._t_last, self._deadlines_last, self._missed_last = now_s, deadlines, missed
        if d_deadlines > 0 and d_missed > self.max_missed_fraction * d_deadlines:
            self.withheld += 1
            self.last_reason = f"{d_missed} of {d_deadlines} deadlines missed in the last {self.interval_s:g} s"
            return False
        self.last_reason = None
        return True
