"""Progress lines on stderr for long computations (at most one line per ~second)."""

from __future__ import annotations

import sys
import time
from collections import deque
from collections.abc import Callable

#: steps the rate of the ETA is measured over: the recent ones, so that the first steps (which
#: pay for compiling loops, page faults of fresh arrays and cache warm-up) do not inflate it
RATE_WINDOW = 10


class StderrProgress:
    """Callable ``(done, total)`` that prints ``label: done/total (pct) eta`` to stderr.

    The ETA is the remaining steps at the rate of the last :data:`RATE_WINDOW` steps (from the
    completion of one step to that of a later one, so the first step's warm-up never counts);
    before two steps have completed there is no rate and the line says ``eta unknown``.
    """

    def __init__(self, label: str, interval: float = 1.0, stream=None,
                 clock: Callable[[], float] = time.perf_counter):
        self.label = label
        self.interval = interval
        self.stream = stream or sys.stderr
        self.clock = clock
        self.start = clock()
        self.last = -1e9
        self._recent: deque[tuple[float, int]] = deque(maxlen=RATE_WINDOW + 1)

    def eta(self, done: int, total: int) -> float | None:
        """Seconds left at the recent rate; None before two steps have completed."""
        if len(self._recent) < 2:
            return None
        (t0, d0), (t1, d1) = self._recent[0], self._recent[-1]
        if d1 <= d0:
            return None
        return (t1 - t0) / (d1 - d0) * (total - done)

    def __call__(self, done: int, total: int) -> None:
        now = self.clock()
        if not self._recent or done > self._recent[-1][1]:
            self._recent.append((now, done))
        if done < total and now - self.last < self.interval:
            return
        self.last = now
        elapsed = now - self.start
        eta = self.eta(done, total)
        pct = 100.0 * done / max(total, 1)
        print(f"{self.label}: {done}/{total} ({pct:.0f}%), {elapsed:.1f} s elapsed, "
              + ("eta unknown" if eta is None else f"eta {eta:.1f} s"),
              file=self.stream, flush=True)
