"""Fixed-rate scheduling on absolute deadlines of a monotonic clock.

``RateKeeper`` is openpilot's rate keeper in spirit: deadline k is
``start + k * period`` (never ``last_wakeup + period``, so errors do not
accumulate); when a tick runs past one or more deadlines they are *skipped and
counted*, never caught up in a burst. The clock and the sleep function are
injected so tests drive it with a fake clock.

Waiting is two-phase: sleep until ``spin_s`` before the deadline, then
busy-wait on the clock for the last stretch. The sleep's wake-up latency (tens
to a few hundred µs on a loaded VM; what cyclictest measures) is thereby taken
off the tick's lateness as long as it stays below ``spin_s``, while the CPU is
only held for ``spin_s`` per period: under SCHED_FIFO a loop that busy-waited
the whole period would starve every other task on its core. The spin is bounded
by ``spin_s`` even when the sleep wakes late.

Before sleeping, the keeper offers the idle time to an *idle hook* (by default
the process's idle-time GC, :data:`hil_runtime.realtime.gc_idle`, set up by
:func:`~hil_runtime.realtime.apply_realtime`): housekeeping runs where it cannot
delay a tick.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

from . import realtime as _realtime


class RateKeeper:
    """Wait for the next absolute deadline; count missed periods.

    :param period_s: the nominal period.
    :param clock: monotonic clock in seconds (``time.monotonic`` by default).
    :param sleep: sleep function (``time.sleep`` by default).
    :param spin_s: busy-wait this long before each deadline instead of sleeping,
        to cut the OS wake-up latency out of the period error (0 = sleep only).
    :param idle: called as ``idle(seconds_left)`` before each sleep with the time
        left until the spin starts; None: the process's idle-time GC
        (:data:`hil_runtime.realtime.gc_idle`), if :func:`~hil_runtime.realtime.apply_realtime`
        set one up.
    """

    def __init__(
        self,
        period_s: float,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
        spin_s: float = 0.0,
        idle: Callable[[float], None] | None = None,
    ) -> None:
        if not period_s > 0.0:
            raise ValueError(f"period_s must be > 0, got {period_s!r}")
        self.period_s = float(period_s)
        self.spin_s = max(0.0, float(spin_s))
        self._clock = clock
        self._sleep = sleep
        self._idle = idle
        self.start_s = clock()
        # index of the deadline last waited for, as a float: the loop then makes no int
        # object per tick (ints above 256 are new objects in CPython; floats reuse a free list)
        self.deadlines = 0.0
        self.missed = 0  # periods skipped because a tick overran
        self.last_wakeup_s = self.start_s
        self.last_lateness_s = 0.0  # wake-up time minus deadline of the last tick
        self.last_oversleep_s = 0.0  # how late the last sleep ended (OS wake-up latency), 0 if none
        self.late_wakeups = 0  # sleeps that ended past the deadline itself (the spin could not absorb them)
        self.phase_error_s = 0.0  # last phase error seen by align()

    @property
    def index(self) -> int:
        """Index of the deadline last waited for (deadlines passed so far, run or skipped)."""
        return int(self.deadlines)

    def deadline(self, index: float) -> float:
        return self.start_s + index * self.period_s

    def align(self, event_s: float, lead_s: float, gain: float = 0.05, max_step_s: float = 5e-6) -> float:
        """Nudge the deadline grid so deadlines fall ``lead_s`` after events like this one (a phase lock).

        For a loop that consumes a periodic frame from another node (the ECU's
        position): called with each frame's receive time (on this keeper's clock),
        it moves the grid by ``gain`` times the phase error, at most ``max_step_s``
        per call, so that the frame has just arrived when the tick drains the bus,
        instead of waiting in the socket for up to a period. The grid moves slowly
        (a period changes by at most ``max_step_s``), never bursts, and tracks a
        remote clock's drift.

        :returns: the phase error in seconds (> 0: the grid is early for this event).
        """
        p = self.period_s
        phase = (event_s + lead_s - self.start_s) % p
        err = phase if phase <= 0.5 * p else phase - p
        step = max(-max_step_s, min(max_step_s, gain * err))
        self.start_s += step
        self.phase_error_s = err
        return err

    def wait(self) -> int:
        """Block until the next deadline; return how many deadlines were skipped.

        If ``now`` is already past deadline ``index + 1``, the deadlines that have
        fully passed are skipped (counted in ``missed``) and the tick runs at once
        on the latest passed deadline's slot, so the loop never bursts.
        """
        now = self._clock()
        nxt = self.deadlines + 1.0
        target = self.start_s + nxt * self.period_s
        skipped = 0
        if now >= target + self.period_s:
            # overran: jump to the latest deadline that has passed
            latest = math.floor((now - self.start_s) / self.period_s)
            skipped = int(latest - nxt)
            nxt = float(latest)
            target = self.deadline(nxt)
            self.missed += skipped
        else:
            remaining = target - now
            if remaining > self.spin_s:
                idle = self._idle if self._idle is not None else _realtime.gc_idle
                if idle is not None:
                    idle(remaining - self.spin_s)
                    remaining = target - self._clock()
            if remaining > self.spin_s:
                wake_at = target - self.spin_s
                self._sleep(remaining - self.spin_s)
                after = self._clock()
                late = after - wake_at
                self.last_oversleep_s = late if late > 0.0 else 0.0  # (max() makes an iterator)
                if after >= target:
                    self.late_wakeups += 1
            else:
                self.last_oversleep_s = 0.0
            while self._clock() < target:
                pass
        self.deadlines = nxt
        woke = self._clock()
        self.last_lateness_s = woke - target
        self.last_wakeup_s = woke
        return skipped
