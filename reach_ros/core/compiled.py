"""Compiled loops of the DP's hot paths (numba, ``nogil``), run on a pool of threads.

Two loops are compiled here because numpy's and scipy's generic kernels are memory-bound or
single-threaded on them (docs/benchmarks.md, "Robots with a heading"):

* :func:`stencil_planes`: the heading stencil kernel's expectation (paper section 4.1,
  ``Q_k(u, c) = sum_c' T(c' | c, u) V_{k+1}(c')`` with T a per-(action, yaw bin) stencil of
  (dx, dy, dyaw) offsets), plane by plane, with the swept correction, the traversable factor
  and the round-off flush fused into the same pass;
* :func:`policy_cells`: the policy rule of :func:`reach_ros.core.policy.select_policy` cell
  by cell (the same comparisons in the same order, so the same actions), and
  :func:`spread_cells`, the per-cell max and min over actions in one pass.

Every function takes plain arrays and releases the GIL, so :func:`run_split` runs one call per
thread on contiguous ranges of rows. The first call of a process compiles (or loads from
numba's on-disk cache) in about a second.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from numba import njit

__all__ = ["policy_cells", "run_split", "spread_cells", "stencil_planes", "threads", "warm_up"]

_POOL: ThreadPoolExecutor | None = None


def threads() -> int:
    """The threads of :func:`run_split`: the CPUs this process may run on.

    Returns
    -------
    int
        ``len(os.sched_getaffinity(0))`` (``os.cpu_count()`` where that is not available).
    """
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def run_split(fn: Callable, total: int, *args) -> None:
    """``fn(lo, hi, *args)`` on :func:`threads` contiguous ranges covering ``range(total)``.

    Parameters
    ----------
    fn : callable
        A compiled ``nogil`` function whose first two arguments are a row range.
    total : int
        The number of rows.
    *args
        The remaining arguments, shared by every range (each range writes its own rows).
    """
    global _POOL
    n = min(threads(), max(total, 1))
    if n == 1:
        fn(0, total, *args)
        return
    if _POOL is None:
        _POOL = ThreadPoolExecutor(max_workers=threads(), thread_name_prefix="reach_ros_dp")
    bounds = np.linspace(0, total, n + 1).astype(np.int64)
    futures = [_POOL.submit(fn, int(lo), int(hi), *args) for lo, hi in zip(bounds[:-1],
                                                                           bounds[1:])]
    for f in futures:
        f.result()


@njit(nogil=True, cache=True)
def _axpy(dst, w, src, n):  # pragma: no cover - compiled
    for i in range(n):
        dst[i] += w * src[i]


@njit(nogil=True, cache=True)
def stencil_planes(lo, hi, vpad, pad, ptr, e_bin, e_dy, e_dx, e_w, live, box, cptr, ccell,
                   crow_ptr, ccol, cdat, vflat, trav, floor, out):  # pragma: no cover - compiled
    """Planes ``lo..hi-1`` of ``out`` (one plane per (action, yaw bin)), in place.

    Parameters
    ----------
    lo, hi : int
        The planes to fill.
    vpad : numpy.ndarray
        ``(n_yaw, n_y + 2 pad, n_x + 2 pad)``: V (times the traversable mask) zero-padded.
    pad : int
        The padding (the stencil's largest |dx|, |dy|).
    ptr, e_bin, e_dy, e_dx, e_w : numpy.ndarray
        The stencil entries sorted by plane: plane p's are ``ptr[p]:ptr[p+1]``, each the
        landing yaw bin, the y and x offsets and the mass.
    live : numpy.ndarray
        Boolean per row y: some source row within reach of y is not zero (else the row is 0).
    box : numpy.ndarray
        ``(y0, y1, x0, x1)``: outside it every expectation is exactly 0.
    cptr, ccell, crow_ptr, ccol, cdat : numpy.ndarray
        The swept correction's nonzero rows by plane: plane p's rows ``cptr[p]:cptr[p+1]``,
        each a cell of the plane with its CSR entries ``crow_ptr[i]:crow_ptr[i+1]`` (columns
        into ``vflat``).
    vflat : numpy.ndarray
        V times the traversable mask, flat.
    trav : numpy.ndarray
        The (x, y) traversable mask as floats, ``(n_y, n_x)``; empty for landing semantics.
    floor : float
        Values below it after the correction are flushed to 0 (swept semantics only).
    out : numpy.ndarray
        ``(planes, n_y, n_x)`` zeros on entry.
    """
    y0, y1, x0, x1 = box[0], box[1], box[2], box[3]
    n = x1 - x0
    for p in range(lo, hi):
        o = out[p]
        for y in range(y0, y1):
            if not live[y]:
                continue
            orow = o[y, x0:x1]
            for e in range(ptr[p], ptr[p + 1]):
                s0 = pad + e_dx[e] + x0
                _axpy(orow, e_w[e], vpad[e_bin[e], y + pad + e_dy[e], s0:s0 + n], n)
        if trav.shape[0] == 0:
            continue
        of = o.reshape(-1)
        for i in range(cptr[p], cptr[p + 1]):
            acc = 0.0
            for j in range(crow_ptr[i], crow_ptr[i + 1]):
                acc += cdat[j] * vflat[ccol[j]]
            of[ccell[i]] -= acc
        for y in range(y0, y1):
            orow = o[y]
            trow = trav[y]
            for x in range(x0, x1):
                val = orow[x] * trow[x]
                orow[x] = val if val >= floor else 0.0


@njit(nogil=True, cache=True)
def spread_cells(lo, hi, q, qmax, qmin):  # pragma: no cover - compiled
    """Cells ``lo..hi-1``: ``qmax``/``qmin`` = max/min over the actions of ``q`` ``(m, n)``.

    Parameters
    ----------
    lo, hi : int
        The cells.
    q : numpy.ndarray
        ``(m, n)``.
    qmax, qmin : numpy.ndarray
        ``(n,)`` outputs.
    """
    m = q.shape[0]
    for c in range(lo, hi):
        hi_v = q[0, c]
        lo_v = hi_v
        for a in range(1, m):
            x = q[a, c]
            if x > hi_v:
                hi_v = x
            if x < lo_v:
                lo_v = x
        qmax[c] = hi_v
        qmin[c] = lo_v


@njit(nogil=True, cache=True)
def policy_cells(lo, hi, q, further, sooner, has_sooner, qmax, qmin, fmax, fmin, cont, sign,
                 tie_tol, policy):  # pragma: no cover - compiled
    """Cells ``lo..hi-1`` of :func:`reach_ros.core.policy.select_policy`'s rule.

    Parameters
    ----------
    lo, hi : int
        The cells.
    q, further, sooner : numpy.ndarray
        Q_k, Q_{k-1} and sum_{i>k} Q_i, each ``(m, n)`` (``sooner`` ignored unless
        ``has_sooner``).
    has_sooner : bool
        Whether ``sooner`` is given.
    qmax, qmin, fmax, fmin : numpy.ndarray
        ``(n,)`` spreads of ``q`` and ``further``.
    cont : numpy.ndarray
        ``(n,)`` boolean continue set.
    sign : float
        1 for max-problems, -1 for min-problems.
    tie_tol : float
        The tie tolerance.
    policy : numpy.ndarray
        ``(n,)`` int16 output, -1 on entry.
    """
    m = q.shape[0]
    tied = np.empty(m, np.bool_)
    for c in range(lo, hi):
        if not cont[c]:
            continue
        if qmax[c] - qmin[c] <= tie_tol and fmax[c] - fmin[c] <= tie_tol:
            if not has_sooner:
                continue
            smax = sooner[0, c]
            smin = smax
            for a in range(1, m):
                x = sooner[a, c]
                smax = max(smax, x)
                smin = min(smin, x)
            if smax - smin <= tie_tol:
                continue
        best = 0
        top = sign * q[0, c]
        for a in range(1, m):
            s = sign * q[a, c]
            if s > top:
                top = s
                best = a
        count = 0
        for a in range(m):
            tied[a] = sign * q[a, c] >= top - tie_tol
            count += tied[a]
        if count > 1:
            if has_sooner:
                stop = -np.inf
                for a in range(m):
                    if tied[a]:
                        stop = max(stop, sign * sooner[a, c])
                for a in range(m):
                    if tied[a] and not (sign * sooner[a, c] >= stop - tie_tol):
                        tied[a] = False
            ftop = -np.inf
            best = -1
            for a in range(m):
                if tied[a]:
                    s = sign * further[a, c]
                    if best < 0 or s > ftop:
                        ftop = s
                        best = a
        policy[c] = best


def warm_up() -> None:
    """Compile (or load from numba's cache) every loop of this module on tiny inputs, so that
    a timing that follows measures the loops and not their first-call compilation."""
    q = np.zeros((2, 3))
    spread = np.zeros(3), np.zeros(3)
    spread_cells(0, 3, q, *spread)
    policy_cells(0, 3, q, q, q, True, *spread, *spread, np.ones(3, np.bool_), 1.0, 1e-12,
                 np.full(3, -1, np.int16))
    ints, none = np.zeros(2, np.int64), np.zeros(0, np.int64)
    stencil_planes(0, 1, np.zeros((1, 1, 1)), 0, ints, none, none, none, np.zeros(0),
                   np.ones(1, np.bool_), np.array([0, 1, 0, 1], np.int64), ints, none, ints,
                   none, np.zeros(0), np.zeros(1), np.zeros((0, 0)), 0.0, np.zeros((1, 1, 1)))
