"""The DP on blocks with halos, on Dask (threads, or a ``distributed`` cluster).

A stencil kernel reads, for a cell, only the cells within its reach r (landing offsets and,
under swept semantics, the cells a motion crosses), so one Bellman step (paper section 3,
eqs. (3)-(6); :func:`reach_ros.core.solvers.dp.dp_step`) of a block of the grid needs V_{k+1}
only on the block grown by r: the overlap scheme of ``dask.array.map_overlap``, here as an explicit
graph of one task per block and step (a block's task also takes the state its previous task
left, which ``map_overlap`` cannot express). Each block's kernel is the global kernel on
the grown block (:func:`block_kernel`; outside the grid V is 0 and nothing is traversable, as
for the global kernel), built once and kept on the workers.

The policy (:mod:`reach_ros.core.solvers.policy`, the one rule of every solver) needs per stage Q_k,
Q_{k-1} and the sum of the later stages' Q. A block's task never keeps Q_k past its step: it
settles mu_{k+1} with it, applies the rule's first two steps to it at once
(:func:`reach_ros.core.solvers.policy.stage_candidates`: the actions within the tolerance of the
optimum, narrowed by the later stages' sum) and folds it into that sum; the next step settles
mu_k from those candidates and Q_{k-1} (:func:`reach_ros.core.solvers.policy.settle_candidates`),
bit for bit :func:`reach_ros.core.solvers.policy.select_policy`'s answer. Values and policies
therefore equal the in-memory DP's (the same float64 arithmetic per cell; only an FFT's
round-off, which depends on the tiling, differs at 1e-16, and can pick another of two actions
that tie exactly).

Per step, the driver pads V_{k+1} by r, scatters the grown blocks, and gathers V_k and
mu_{k+1}, which it hands to a writer (:class:`reach_ros.core.chunked.ChunkedTableWriter`):
memory O(grid) in the driver; on the workers the later stages' sum (m float64 per cell, only
on blocks that V has reached), a few bytes of candidates per cell, and the Q of the blocks in
flight; never O(N x grid).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np

from ..grid import Grid
from ..kernels import Kernel, StencilKernel, SweptStencilKernel, validate_kernel
from .dp import bellman_value
from .instance import ProblemInstance, Progress
from .policy import (
    ALL_TIED,
    Candidates,
    q_spread,
    settle_candidates,
    stage_candidates,
)

__all__ = [
    "Block",
    "auto_block",
    "ClusterRunner",
    "SchedulerError",
    "StageWriter",
    "block_kernel",
    "block_step",
    "connect",
    "kernel_halo",
    "plan_blocks",
    "solve_blocked",
    "ThreadRunner",
]

#: ``writer(kind, k, array)`` with kind ``values`` (V_k) or ``policy`` (mu_k)
StageWriter = Callable[[str, int, np.ndarray], None]


class SchedulerError(RuntimeError):
    """The ``compute.scheduler`` cannot be reached or started; names the address."""


@dataclass(frozen=True)
class Block:
    """Cells ``rows x cols`` of the grid; in the array padded by the halo h, the grown block is
    ``rows.start .. rows.stop + 2h`` (and likewise for the columns)."""

    rows: slice
    cols: slice

    def grown(self, halo: int) -> tuple[slice, slice]:
        """The block grown by ``halo`` cells, as slices of the array padded by ``halo``.

        Parameters
        ----------
        halo : int
            The halo width in cells.

        Returns
        -------
        tuple of slice
            Row and column slices.
        """
        return (slice(self.rows.start, self.rows.stop + 2 * halo),
                slice(self.cols.start, self.cols.stop + 2 * halo))


def plan_blocks(shape: tuple[int, int], block: int) -> list[Block]:
    """Cut a 2-D grid into blocks of at most ``block`` x ``block`` cells.

    Parameters
    ----------
    shape : tuple of int
        ``(ny, nx)``.
    block : int
        Block side in cells.

    Returns
    -------
    list of Block
        Row-major.
    """
    if int(block) < 1:
        raise ValueError(f"block must be a positive cell count, got {block!r}")
    ny, nx = shape
    return [Block(slice(r, min(r + block, ny)), slice(c, min(c + block, nx)))
            for r in range(0, ny, block) for c in range(0, nx, block)]


def auto_block(shape: tuple[int, int], threads: int, halo: int = 0) -> int:
    """The default block side: of the grown sides 1024, 512, 256 (whole FFT tiles of 256
    once grown by the halo on both sides) the largest that gives every thread two blocks.

    Parameters
    ----------
    shape : tuple of int
        ``(ny, nx)``.
    threads : int
        Tasks that run at once.
    halo : int
        The halo width in cells.

    Returns
    -------
    int
        The block side in cells (at least 8).
    """
    for grown in (1024, 512):
        side = max(8, grown - 2 * halo)
        if len(plan_blocks(shape, side)) >= 2 * threads:
            return side
    return max(8, 256 - 2 * halo)


def kernel_halo(kernel: Kernel) -> int:
    """The kernel's reach in cells: the halo a block needs.

    Parameters
    ----------
    kernel : Kernel
        A :class:`StencilKernel` or :class:`SweptStencilKernel` on a 2-D grid.

    Returns
    -------
    int
        The largest |offset| of a landing or crossed cell, at least 1.

    Raises
    ------
    ValueError
        For a kernel without a finite stencil (a per-pair sparse kernel).
    """
    if kernel.grid.ndim != 2:
        raise ValueError(f"the blocked DP runs on 2-D grids, got {kernel.grid.ndim}-D")
    if isinstance(kernel, SweptStencilKernel):
        return max(kernel_halo(kernel.landing), kernel.motion.reach, 1)
    if isinstance(kernel, StencilKernel):
        lo, hi = kernel.window()
        return int(max(np.abs(lo).max(), np.abs(hi).max(), 1))
    raise ValueError(f"the blocked DP needs a stencil kernel (finite reach); got a "
                     f"{type(kernel).__name__} ({kernel.method})")


def _uses_sparse(kernel: StencilKernel) -> bool:
    from ..kernels import SPARSE_BACKEND_MAX_CELLS

    return kernel.backend == "sparse" or (
        kernel.backend == "auto" and kernel.grid.n_cells <= SPARSE_BACKEND_MAX_CELLS)


def block_kernel(kernel: Kernel, block: Block, halo: int) -> Kernel:
    """The kernel on ``block`` grown by ``halo`` (cells beyond the grid: V = 0, untraversable).

    Parameters
    ----------
    kernel : Kernel
        The global stencil kernel.
    block : Block
        The block.
    halo : int
        :func:`kernel_halo` of ``kernel`` (or more).

    Returns
    -------
    Kernel
        A kernel on the grown block whose expectation equals the global one on the block's
        cells. It uses the global kernel's backend (FFT or CSR), so the round-off is alike.
    """
    landing = kernel.landing if isinstance(kernel, SweptStencilKernel) else kernel
    grid = kernel.grid
    (ox, oy), (hx, hy) = grid.origin, grid.resolution
    rows, cols = block.rows, block.cols
    sub = Grid((ox + (cols.start - halo) * hx, oy + (rows.start - halo) * hy), (hx, hy),
               (cols.stop - cols.start + 2 * halo, rows.stop - rows.start + 2 * halo))
    tile = StencilKernel(sub, landing.offsets, landing.weights, landing.method, landing.info,
                         tile_size=landing.tile_size, tiles_per_batch=landing.tiles_per_batch,
                         backend="sparse" if _uses_sparse(landing) else "fft")
    if not isinstance(kernel, SweptStencilKernel):
        return tile
    trav = np.pad(kernel.traversable, halo, constant_values=False)
    return SweptStencilKernel(tile, kernel.motion, trav[block.grown(halo)])


def block_step(
    kernel: Kernel,
    ones: np.ndarray,
    cont: np.ndarray,
    v_grown: np.ndarray,
    pending: tuple[Candidates, np.ndarray | None] | None,
    halo: int,
    maximise: bool,
    tie_tol: float,
    more: bool = True,
) -> tuple[np.ndarray, np.ndarray | None, tuple[Candidates, np.ndarray | None] | None]:
    """One Bellman step on a block and the policy of the stage before it, a pure function.

    Q_k lives only inside the call: the step folds it into what the tie rule
    (:mod:`reach_ros.core.solvers.policy`) still needs of it, the candidates of stage k
    (:func:`reach_ros.core.solvers.policy.stage_candidates`, a few bytes per cell) and the running
    sum sum_{i>=k} Q_i (m floats per cell, exact, so the rule's comparisons are unchanged).
    The sum stays None while V_{k+1} has been 0 on the grown block at every step so far
    (the expectation of a zero V is exactly 0, so every Q so far is 0 on the block): a sum
    of zeros ties everywhere, as no sum does, for any ``tie_tol >= 0``. Such a step skips
    the expectation.

    Parameters
    ----------
    kernel : Kernel
        :func:`block_kernel` of the block.
    ones, cont : numpy.ndarray
        The problem's sets on the block (not grown).
    v_grown : numpy.ndarray
        V_{k+1} on the grown block.
    pending : tuple or None
        From the previous step on this block: ``(candidates of stage k+1,
        sum_{i>k} Q_i or None)``; None at the first step.
    halo : int
        The halo width.
    maximise : bool
        True for the max-problems.
    tie_tol : float
        Tie tolerance of the policy rule (>= 0).
    more : bool
        Whether a stage k's policy is still to come (False at the step of Q_{-1} = E[V_0],
        which only settles mu_0).

    Returns
    -------
    tuple
        ``(V_k, mu_{k+1} or None, (candidates of stage k, sum_{i>=k} Q_i or None) or None)``
        on the block, with ``Q_k = E[V_{k+1}]`` per action
        (:func:`reach_ros.core.solvers.dp.dp_step`, eqs. (3)-(6)) and mu equal to
        :func:`reach_ros.core.solvers.policy.select_policy`'s, as :class:`PolicyPass` streams it.
    """
    sooner = None if pending is None else pending[1]
    if sooner is None and not v_grown.any():
        return _zero_step(ones, cont, pending, kernel.n_actions, maximise, tie_tol, more)
    inner = (slice(None), slice(halo, -halo), slice(halo, -halo))
    # contiguous (the tie rule reads Q per cell as (m, cells)); the grown array goes at once
    q = np.ascontiguousarray(kernel.expectation(v_grown)[inner])
    stats = q_spread(q)
    v = bellman_value(stats[0] if maximise else stats[1], ones, cont)
    mu = None if pending is None else settle_candidates(pending[0], q, stats)
    if not more:
        return v, mu, None
    cands = stage_candidates(q, cont, maximise, tie_tol, sooner, stats)
    sooner = q if sooner is None else np.add(sooner, q, out=sooner)  # Q_k is not read again
    return v, mu, (cands, sooner)


def _zero_step(ones: np.ndarray, cont: np.ndarray, pending: tuple | None, m: int,
               maximise: bool, tie_tol: float, more: bool):
    # Q_k = 0 and no running sum: every action ties at stage k (rules 1 and 2 keep all)
    v = bellman_value(np.zeros(cont.shape), ones, cont)
    mu = None if pending is None else settle_candidates(pending[0], None)
    if not more:
        return v, mu, None
    cont = np.asarray(cont, bool)
    choice = np.full(cont.shape, ALL_TIED if m > 1 else 0, np.int16)
    cands = Candidates(maximise, tie_tol, cont, cont.copy(), choice, np.zeros(0, np.int64),
                       np.zeros((0, m), bool))
    return v, mu, (cands, None)


class ThreadRunner:
    """Block tasks on Dask's threaded scheduler in this process (the Q-functions stay here).

    Parameters
    ----------
    workers : int
        Threads.
    """

    def __init__(self, workers: int):
        self.workers = int(workers)

    @property
    def threads(self) -> int:
        """Tasks that run at once."""
        return self.workers

    def put(self, items: list) -> list:
        """The items themselves (nothing to ship).

        Parameters
        ----------
        items : list
            Block data.

        Returns
        -------
        list
            ``items``.
        """
        return list(items)

    def step(self, calls: list[tuple]) -> tuple[list, list]:
        """Run one task per block.

        Parameters
        ----------
        calls : list of tuple
            Arguments of :func:`_block_task` per block.

        Returns
        -------
        tuple of list
            ``(V_k, mu_{k+1}) per block`` and the handles of Q_k per block.
        """
        import dask

        tasks = [dask.delayed(_block_task, pure=False)(*args) for args in calls]
        results = dask.compute(*tasks, scheduler="threads", num_workers=self.workers)
        return [r[:2] for r in results], [r[2] for r in results]


class ClusterRunner:
    """Block tasks on a ``distributed`` cluster; each block's Q_k stays on its worker.

    Parameters
    ----------
    client : distributed.Client
        The cluster's client.
    """

    def __init__(self, client):
        self.client = client

    @property
    def threads(self) -> int:
        """Tasks that run at once (the cluster's threads)."""
        return max(1, sum(self.client.nthreads().values()))

    def put(self, items: list) -> list:
        """Scatter block data to the workers.

        Parameters
        ----------
        items : list
            Block data.

        Returns
        -------
        list
            Futures.
        """
        return self.client.scatter(list(items), hash=False)

    def step(self, calls: list[tuple]) -> tuple[list, list]:
        """Run one task per block; gather V_k and mu_{k+1}, keep Q_k on the workers.

        Parameters
        ----------
        calls : list of tuple
            Arguments of :func:`_block_task` per block (futures where scattered).

        Returns
        -------
        tuple of list
            ``(V_k, mu_{k+1}) per block`` and the futures of Q_k per block.
        """
        c = self.client
        futures = [c.submit(_block_task, *args, pure=False) for args in calls]
        firsts = [c.submit(_select, f, slice(0, 2), pure=False) for f in futures]
        pending = [c.submit(_select, f, 2, pure=False) for f in futures]
        del futures
        return c.gather(firsts), pending


@contextmanager
def connect(scheduler: str | None, workers: int | None = None):
    """Where the block tasks run, from ``compute.scheduler``.

    Parameters
    ----------
    scheduler : str or None
        Empty or None: Dask's threaded scheduler in this process; ``local``: a
        ``distributed.LocalCluster`` of one single-threaded worker process per core; else the
        address of a ``distributed`` scheduler (``tcp://host:8786``).
    workers : int or None
        Threads or local worker processes (default: the usable cores).

    Returns
    -------
    contextlib.AbstractContextManager
        Yields a :class:`ThreadRunner` or :class:`ClusterRunner`; a local cluster and a
        client are closed on exit.

    Raises
    ------
    SchedulerError
        The scheduler does not answer (within 5 s) or the local cluster cannot start.
    """
    count = workers or len(os.sched_getaffinity(0))
    if not scheduler:
        yield ThreadRunner(count)
        return
    from distributed import Client, LocalCluster

    cluster = None
    try:
        if scheduler == "local":
            cluster = LocalCluster(n_workers=count, threads_per_worker=1, processes=True,
                                   dashboard_address=None)
            client = Client(cluster)
        else:
            client = Client(scheduler, timeout="5s")
    except (OSError, TimeoutError, ValueError, RuntimeError) as exc:
        if cluster is not None:
            cluster.close()
        raise SchedulerError(f"compute.scheduler {scheduler!r}: no Dask scheduler answers "
                             f"({type(exc).__name__}: {exc})") from exc
    try:
        yield ClusterRunner(client)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _select(result: tuple, i: int):
    return result[i]


def solve_blocked(
    instance: ProblemInstance,
    writer: StageWriter,
    runner: ThreadRunner | ClusterRunner,
    block: int = 0,
    tie_tol: float = 1e-12,
    progress: Progress | None = None,
) -> dict:
    """V_0..V_N and mu_0..mu_{N-1} by the blocked DP, handed stage by stage to ``writer``.

    Parameters
    ----------
    instance : ProblemInstance
        The problem, a stencil kernel on a 2-D grid (:func:`kernel_halo`), the masks of A and
        T over its grid and the horizon N.
    writer : callable
        ``writer(kind, k, array)`` with kind ``values`` (V_k, k = N..0) or ``policy``
        (mu_k, k = N-1..0), each grid-shaped.
    runner : ThreadRunner or ClusterRunner
        Where the block tasks run (:func:`connect`).
    block : int
        Block side in cells; 0: :func:`auto_block`.
    tie_tol : float
        Tie tolerance of the policy rule (>= 0).
    progress : callable or None
        ``progress(done, total)`` after each stage.

    Returns
    -------
    dict
        ``{"blocks": count, "halo": cells, "block": side}``.
    """
    if not tie_tol >= 0:
        raise ValueError(f"tie_tol must be >= 0, got {tie_tol!r}")
    prob, kernel, n = instance.problem, instance.kernel, instance.horizon
    validate_kernel(kernel)
    halo = kernel_halo(kernel)
    shape = kernel.grid.shape
    final, ones, cont = instance.sets()
    block = block or auto_block(shape, runner.threads, halo)
    blocks = plan_blocks(shape, block)
    statics = runner.put([(block_kernel(kernel, b, halo), ones[b.rows, b.cols],
                           cont[b.rows, b.cols]) for b in blocks])
    v_next = final.astype(float)
    writer("values", n, v_next)
    pending: list = [None] * len(blocks)
    settling = False  # whether this step settles a policy (mu_{k+1})
    pad = ((halo, halo), (halo, halo))
    for k in range(n - 1, -2, -1):
        # this step: Q_k = E[V_{k+1}] (Q_{-1} = E[V_0] only settles mu_0), mu_{k+1}
        vpad = np.pad(v_next, pad)
        v_fs = runner.put([vpad[b.grown(halo)] for b in blocks])
        del vpad
        firsts, new_pending = runner.step([
            (statics[i], v_fs[i], pending[i], halo, prob.maximise, tie_tol, k >= 0)
            for i in range(len(blocks))])
        del v_fs
        v_k = np.empty(shape)
        mu = np.empty(shape, np.int16) if settling else None
        for b, (v_b, mu_b) in zip(blocks, firsts):
            v_k[b.rows, b.cols] = v_b
            if mu is not None:
                mu[b.rows, b.cols] = mu_b
        pending = new_pending
        settling = True
        if mu is not None:
            writer("policy", k + 1, mu)
        if k < 0:
            break
        writer("values", k, v_k)
        v_next = v_k
        if progress is not None:
            progress(n - k, n)
    return {"blocks": len(blocks), "halo": halo, "block": int(block)}


def _block_task(static: tuple, v_grown: np.ndarray, pending: tuple | None, halo: int,
                maximise: bool, tie_tol: float, more: bool):
    kernel, ones, cont = static
    return block_step(kernel, ones, cont, v_grown, pending, halo, maximise, tie_tol, more)
