"""Keeping the node serving: guarded handlers, bounded warnings, serving-thread health.

* :func:`guarded` wraps a service handler so that any exception in it is logged (with the
  service name and the exception, not the request), counted in a :class:`Faults` and answered
  with the service's defined failed response; an exception can no longer escape into the
  executor and end its thread.
* :class:`ServingThread` spins an executor in a daemon thread and records why it ended, so
  that ``/diagnostics`` can say ERROR when a serving thread is gone.
* :class:`WarningLimiter` and :func:`clip` bound what bad requests cost in log volume: echoed
  input is cut to a few dozen characters, an identical warning is repeated at most once per
  ``period``, and each service may log at most ``burst`` warnings at once, refilled at
  ``rate`` per second; suppressed lines are counted in the next line that passes. (rclpy's own
  ``throttle_duration_sec`` is keyed by the *call site*, so it would also hide the first
  occurrence of every *different* reason raised from the same line.) :func:`limited` puts a
  logger behind a limiter, so that the ERROR lines of guarded handlers are bounded the same
  way.

No rclpy import: everything here is plain Python and testable without a ROS graph.
"""

from __future__ import annotations

import inspect
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

#: how many characters of client input a log line echoes
CLIP_CHARS = 64


def clip(value: Any, limit: int = CLIP_CHARS) -> str:
    """``repr(value)`` cut to ``limit`` characters, saying how long the original was."""
    text = value if isinstance(value, str) else repr(value)
    if len(text) <= limit:
        return repr(text) if isinstance(value, str) else text
    shown = repr(text[:limit]) if isinstance(value, str) else text[:limit]
    return f"{shown}... ({len(text)} chars)"


def shorten(text: str, limit: int = 200) -> str:
    """Plain ``text`` (no quotes) cut to ``limit`` characters."""
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text)} chars)"


class Faults:
    """Thread-safe count of unexpected handler exceptions, with the latest one."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.count = 0
        self.last = ""

    def record(self, where: str, exc: BaseException) -> str:
        """Count one exception; the one-line description that was stored."""
        frame = traceback.extract_tb(exc.__traceback__)[-1:] if exc.__traceback__ else []
        at = f" at {frame[0].filename.rsplit('/', 1)[-1]}:{frame[0].lineno}" if frame else ""
        text = f"{where}: {type(exc).__name__}: {shorten(str(exc))}{at}"
        with self._lock:
            self.count += 1
            self.last = text
        return text


def guarded(
    where: str,
    handler: Callable[..., Any],
    fallback: Callable[[Any], Any],
    faults: Faults,
    log: Callable[[str], None],
) -> Callable[..., Any]:
    """``handler`` that answers ``fallback(response)`` instead of raising (reason logged).

    ``fallback`` receives the response object rclpy passed in (or None for callbacks without
    one) and returns the defined failed answer.
    """

    def failed(exc: Exception, args: tuple) -> Any:
        text = faults.record(where, exc)
        try:
            log(f"internal error, answered with the failed response: {text}")
        except Exception:  # noqa: BLE001 - a broken logger must not take the thread down
            pass
        return fallback(args[-1] if len(args) >= 2 else None)

    if inspect.iscoroutinefunction(handler):
        # a coroutine handler (awaiting work done off the executor's thread) stays one, so
        # that the executor keeps serving other callbacks while it waits
        async def run_async(*args: Any) -> Any:
            try:
                return await handler(*args)
            except Exception as exc:  # noqa: BLE001 - as below
                return failed(exc, args)

        run_async.__name__ = getattr(handler, "__name__", "handler")
        run_async.__doc__ = handler.__doc__
        return run_async

    def run(*args: Any) -> Any:
        try:
            return handler(*args)
        except Exception as exc:  # noqa: BLE001 - the point: nothing may escape into the executor
            return failed(exc, args)

    run.__name__ = getattr(handler, "__name__", "handler")
    run.__doc__ = handler.__doc__
    return run


def limited(limiter: WarningLimiter, key: str, log: Callable[[str], None]
            ) -> Callable[[str], None]:
    """``log`` behind ``limiter`` under ``key``: the lines it admits are written, the rest
    counted into the next one that passes (for ERROR lines a client can cause)."""

    def write(text: str) -> None:
        line = limiter.admit(key, text)
        if line is not None:
            log(line)

    return write


class ServingThread:
    """An executor spun in a daemon thread; :attr:`failure` says why it ended, if it did."""

    def __init__(self, spin: Callable[[], None], name: str, expected: tuple[type, ...] = ()):
        self._spin = spin
        self._expected = expected
        self.failure: str | None = None
        self.stopping = False
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def start(self) -> None:
        self._thread.start()

    def _run(self) -> None:
        try:
            self._spin()
        except self._expected:
            pass
        except BaseException as exc:  # noqa: BLE001 - recorded for /diagnostics
            self.failure = f"{type(exc).__name__}: {shorten(str(exc))}"
            return
        if not self.stopping:
            self.failure = "the executor returned while the node was still running"

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    def health(self) -> str | None:
        """None while serving; else why not (for an ERROR in /diagnostics)."""
        if self.stopping:
            return None
        if self.failure is not None:
            return self.failure
        if self._thread.ident is not None and not self._thread.is_alive():
            return "the thread ended"
        return None

    def join(self, timeout: float) -> None:
        if self._thread.ident is not None:
            self._thread.join(timeout)


@dataclass
class _Bucket:
    tokens: float
    stamp: float
    suppressed: int = 0
    recent: dict[str, float] = field(default_factory=dict)


class WarningLimiter:
    """Decides which warnings are written (module docstring); thread-safe."""

    def __init__(self, burst: int = 10, rate: float = 1.0, period: float = 10.0,
                 clock: Callable[[], float] = time.monotonic, max_recent: int = 256):
        self.burst, self.rate, self.period = burst, rate, period
        self._clock = clock
        self._max_recent = max_recent
        self._buckets: dict[str, _Bucket] = {}
        self._lock = threading.Lock()

    def admit(self, key: str, message: str) -> str | None:
        """The line to write for ``message`` under ``key`` (a service), or None to drop it."""
        now = self._clock()
        with self._lock:
            b = self._buckets.get(key)
            if b is None:
                b = self._buckets[key] = _Bucket(float(self.burst), now)
            b.tokens = min(float(self.burst), b.tokens + (now - b.stamp) * self.rate)
            b.stamp = now
            last = b.recent.get(message)
            if (last is not None and now - last < self.period) or b.tokens < 1.0:
                b.suppressed += 1
                return None
            b.tokens -= 1.0
            b.recent[message] = now
            if len(b.recent) > self._max_recent:
                cutoff = now - self.period
                b.recent = {m: t for m, t in b.recent.items() if t >= cutoff}
                while len(b.recent) > self._max_recent:
                    b.recent.pop(next(iter(b.recent)))
            suppressed, b.suppressed = b.suppressed, 0
        if suppressed:
            return f"{message} ({suppressed} similar warnings suppressed before this one)"
        return message
