"""Fixed-rate scheduling on absolute deadlines of a monotonic clock.

``RateKeeper`` is openpilot's rate keeper in spirit: deadline k is
``start + k * period`` (never ``last_wakeup + period``, so errors do not
accumulate); when a tick runs past one or more deadlines they are *skipped and
counted*, never caught up in a burst. The clock and the sleep function are
injected so tests drive it with a fake clock.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable


class RateKeeper:
    """Wait for the next absolute deadline; count missed periods.

    :param period_s: the nominal period.
    :param clock: monotonic clock in seconds (``time.monotonic`` by default).
    :param sleep: sleep function (``time.sleep`` by default).
    :param spin_s: busy-wait this long before each deadline instead of sleeping,
        to cut the OS wake-up latency out of the period error (0 = sleep only).
    """

    def __init__(
        self,
        period_s: float,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
        spin_s: float = 0.0,
    ) -> None:
        if not period_s > 0.0:
            raise ValueError(f"period_s must be > 0, got {period_s!r}")
        self.period_s = float(period_s)
        self.spin_s = max(0.0, float(spin_s))
        self._clock = clock
        self._sleep = sleep
        self.start_s = clock()
        self.index = 0  # index of the deadline last waited for
        self.missed = 0  # periods skipped because a tick overran
        self.last_wakeup_s = self.start_s
        self.last_lateness_s = 0.0  # wake-up time minus deadline of the last tick

    def deadline(self, index: int) -> float:
        return self.start_s + index * self.period_s

    def wait(self) -> int:
        """Block until the next deadline; return how many deadlines were skipped.

        If ``now`` is already past deadline ``index + 1``, the deadlines that have
        fully passed are skipped (counted in ``missed``) and the tick runs at once
        on the latest passed deadline's slot, so the loop never bursts.
        """
        now = self._clock()
        nxt = self.index + 1
        target = self.deadline(nxt)
        skipped = 0
        if now >= target + self.period_s:
            # overran: jump to the latest deadline that has passed
            latest = int(math.floor((now - self.start_s) / self.period_s))
            skipped = latest - nxt
            nxt = latest
            target = self.deadline(nxt)
            self.missed += skipped
        else:
            remaining = target - now
            if remaining > self.spin_s:
                self._sleep(remaining - self.spin_s)
            while self._clock() < target:
                pass
        self.index = nxt
        woke = self._clock()
        self.last_lateness_s = woke - target
        self.last_wakeup_s = woke
        return skipped
