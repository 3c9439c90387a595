"""Background computation of the tables of every configured problem (no rclpy import).

:class:`Worker` owns one Python thread. :meth:`Worker.request` queues a job (configuration plus
environment map) and returns its generation number; a newer request cancels the job in progress
(at the next DP step) and the newest one wins, so the thread never works on stale input. A
finished job becomes an immutable :class:`Snapshot` handed to ``on_ready``; the caller swaps it
in atomically while the previous snapshot keeps being served. Tables come from the
:class:`TableCache` when a valid entry exists, else they are solved and stored (atomically).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from ..cache import TableCache
from ..config import ConfigError, ReachConfig
from ..core.chunked import ChunkedTable
from ..core.kernels import Kernel
from ..core.tables import ValueTable
from ..large import solve_chunked
from ..limits import configured_decision
from ..mapio import MapFormatError, OccupancyMap
from ..model import Model, build_model, describe_problem_crop, solve, table_key

Log = Callable[[str], None]


class Cancelled(Exception):
    """Raised inside a computation that a newer request or :meth:`Worker.stop` superseded."""


@dataclass(frozen=True)
class Job:
    """One requested computation."""

    generation: int
    config: ReachConfig
    occupancy: OccupancyMap | None
    reason: str
    use_cache: bool = True


@dataclass(frozen=True)
class Snapshot:
    """The tables of one generation, with what produced them; never mutated once made."""

    generation: int
    model: Model
    tables: dict[str, ValueTable]
    sources: dict[str, str]  # problem -> "cache" | "computed"
    seconds: float  # wall time of the job
    finished: float  # time.time() when it finished
    reason: str

    @property
    def frame_id(self) -> str:
        return str(self.model.config["frame_id"])


def _kernel_signature(cfg: ReachConfig) -> tuple:
    """What the transition kernel depends on (grid, system, kernel parameters)."""
    names = sorted(n for n in cfg.params if n.split(".")[0] in ("grid", "system", "kernel"))
    return tuple((n, repr(cfg[n])) for n in names)


class Worker:
    """A background thread that turns :class:`Job` requests into :class:`Snapshot` results."""

    def __init__(
        self,
        cache: TableCache | None,
        on_ready: Callable[[Snapshot], None],
        on_error: Callable[[Job, str], None],
        log: Log,
        progress_interval: float = 1.0,
    ):
        self._cache = cache
        self._on_ready = on_ready
        self._on_error = on_error
        self._log = log
        self._progress_interval = progress_interval
        self._cond = threading.Condition()
        self._pending: Job | None = None
        self._running: Job | None = None
        self._generation = 0
        self._stopping = False
        self._kernel: tuple[tuple, Kernel] | None = None
        self._thread = threading.Thread(target=self._loop, name="reach_worker", daemon=True)
        self._thread.start()

    # -- interface ------------------------------------------------------------------------
    def request(
        self,
        config: ReachConfig,
        occupancy: OccupancyMap | None,
        reason: str,
        use_cache: bool = True,
    ) -> int:
        """Queue a computation (superseding any queued or running one); its generation."""
        with self._cond:
            self._generation += 1
            self._pending = Job(self._generation, config, occupancy, reason, use_cache)
            self._cond.notify_all()
            return self._generation

    @property
    def busy(self) -> bool:
        """Whether a job is queued or running."""
        with self._cond:
            return self._pending is not None or self._running is not None

    def stop(self, timeout: float = 10.0) -> bool:
        """Cancel any job and end the thread; True if it ended within ``timeout`` seconds."""
        with self._cond:
            self._stopping = True
            self._pending = None
            self._cond.notify_all()
        self._thread.join(timeout)
        return not self._thread.is_alive()

    # -- thread ---------------------------------------------------------------------------
    def _superseded(self, job: Job) -> bool:
        with self._cond:
            return self._stopping or self._generation != job.generation

    def _loop(self) -> None:
        while True:
            with self._cond:
                while self._pending is None and not self._stopping:
                    self._cond.wait()
                if self._stopping:
                    return
                job, self._pending = self._pending, None
                self._running = job
            try:
                snapshot = self._run(job)
            except Cancelled:
                self._log(f"generation {job.generation} ({job.reason}): cancelled")
                snapshot = None
            except (ConfigError, MapFormatError, ValueError, OSError) as exc:
                self._on_error(job, str(exc))
                snapshot = None
            except Exception as exc:  # the thread must outlive any failure of one job
                self._on_error(job, f"{type(exc).__name__}: {exc}")
                snapshot = None
            finally:
                with self._cond:
                    self._running = None
            if snapshot is not None and not self._superseded(job):
                try:
                    self._on_ready(snapshot)
                except Exception as exc:
                    self._on_error(job, f"serving the new tables failed: "
                                        f"{type(exc).__name__}: {exc}")

    def _model(self, job: Job) -> Model:
        sig = _kernel_signature(job.config)
        kernel = self._kernel[1] if self._kernel and self._kernel[0] == sig else None
        model = build_model(job.config, job.occupancy, kernel=kernel)
        self._kernel = (sig, model.kernel)
        return model

    def _run(self, job: Job) -> Snapshot:
        t0 = time.perf_counter()
        model = self._model(job)
        tables: dict[str, ValueTable] = {}
        sources: dict[str, str] = {}
        keep: list = []
        for problem in job.config["problems"]:
            if self._superseded(job):
                raise Cancelled
            key = table_key(model, problem)
            cfg = job.config
            engine, why = self._engine(cfg, model.grid.n_cells)
            blocked = engine == "blocked"
            table = None
            if self._cache is not None and job.use_cache:
                load = self._cache.load_chunked if blocked else self._cache.load
                table = load(problem, key, model.safe_mask, model.target_mask, cfg["horizon"],
                             model.system.n_actions)
            if table is not None:
                sources[problem] = "cache"
            else:
                self._log(f"generation {job.generation} ({job.reason}): computing {problem} "
                          f"({cfg['method']}, N = {cfg['horizon']}, on "
                          f"{describe_problem_crop(model, problem)}; {engine} engine: {why})")
                progress = self._progress(job, problem)
                if blocked:
                    table = self._solve_blocked(model, problem, key, progress)
                else:
                    table = solve(model, problem, progress=progress)
                sources[problem] = "computed"
                self._log(f"generation {job.generation}: {problem} solved in "
                          f"{table.metadata.get('compute_seconds', 0.0):.2f} s")
                if self._cache is not None and not blocked and not self._superseded(job):
                    self._cache.store(problem, key, table)
            tables[problem] = table
            if self._cache is not None:
                keep.append(self._cache.chunked_path(problem, key) if blocked
                            else self._cache.path(problem, key))
        if self._cache is not None:
            self._cache.trim(keep=[k for k in keep if k is not None])
        return Snapshot(job.generation, model, tables, sources, time.perf_counter() - t0,
                        time.time(), job.reason)

    def _engine(self, cfg: ReachConfig, cells: int) -> tuple[str, str]:
        """The configuration's engine and why; under ``auto`` the in-memory DP where this node
        has no table cache (the blocked DP writes its chunked table there)."""
        engine, why = configured_decision(cfg, cells)
        if engine == "blocked" and self._cache is None and cfg["compute.engine"] == "auto":
            return "memory", ("auto: the blocked DP needs the table cache, which this node "
                              "runs without")
        return engine, why

    def _solve_blocked(self, model: Model, problem: str, key: str,
                       progress: Callable[[int, int], None]) -> ChunkedTable:
        """The blocked DP into the cache's chunked table (published only when complete)."""
        if self._cache is None:
            raise ValueError("compute.engine: the blocked DP writes its chunked table into the "
                             "table cache, and this node has none")
        cfg = model.config
        return solve_chunked(model, problem, self._cache.chunked_path_for_writing(problem, key),
                             scheduler=cfg["compute.scheduler"], block=cfg["compute.block"],
                             chunk=cfg["table.chunk"], value_dtype=cfg["table.values_dtype"],
                             keep_horizons=cfg["table.keep_horizons"] or None,
                             progress=progress)

    def _progress(self, job: Job, problem: str) -> Callable[[int, int], None]:
        state = {"last": time.perf_counter()}

        def report(done: int, total: int) -> None:
            if self._superseded(job):
                raise Cancelled
            now = time.perf_counter()
            if now - state["last"] >= self._progress_interval:
                state["last"] = now
                self._log(f"generation {job.generation}: {problem} step {done}/{total}")

        return report
