"""Progress lines on stderr for long computations (at most one line per ~second)."""

from __future__ import annotations

import sys
import time


class StderrProgress:
    """Callable ``(done, total)`` that prints ``label: done/total (pct) eta`` to stderr."""

    def __init__(self, label: str, interval: float = 1.0, stream=None):
        self.label = label
        self.interval = interval
        self.stream = stream or sys.stderr
        self.start = time.perf_counter()
        self.last = -1e9

    def __call__(self, done: int, total: int) -> None:
        now = time.perf_counter()
        if done < total and now - self.last < self.interval:
            return
        self.last = now
        elapsed = now - self.start
        eta = elapsed / done * (total - done) if done else float("nan")
        pct = 100.0 * done / max(total, 1)
        print(f"{self.label}: {done}/{total} ({pct:.0f}%), {elapsed:.1f} s elapsed, "
              f"eta {eta:.1f} s", file=self.stream, flush=True)
