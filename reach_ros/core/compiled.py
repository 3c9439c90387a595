"""Compiled loops of the DP's hot paths (numba, ``nogil``), run on a pool of threads.

The loops compiled here fall in three groups, because numpy's and scipy's generic kernels are
memory-bound or single-threaded on them (docs/benchmarks.md, "Robots with a heading"):

* :func:`stencil_planes`: the heading stencil kernel's expectation (paper section 4.1,
  ``Q_k(u, c) = sum_c' T(c' | c, u) V_{k+1}(c')`` with T a per-(action, yaw bin) stencil of
  (dx, dy, dyaw) offsets), plane by plane, with the swept correction, the traversable factor
  and the round-off flush fused into the same pass;
* :func:`bound_rows`, :func:`candidate_rows`, :func:`rank_candidates`, :func:`screened_cells`
  and :func:`blocked_cells`: the sound bounds' stencil product over window extremes (for every
  action, or for each cell's candidate actions), the choice of the candidates, the robust
  policy step and the blocked mass (:mod:`reach_ros.core.bounds`); the unicycle's (x, y, yaw)
  counterparts :func:`shape_planes` and :func:`finish_planes` (the candidates' product, one
  window shape at a time, then the margins and float32 rounding outwards),
  :func:`screened_planes` and :func:`blocked_planes` (with :func:`footprint_offsets`
  and :func:`offset_table`);
* :func:`policy_cells`: the policy rule of :func:`reach_ros.core.solvers.policy.select_policy`
  cell by cell (the same comparisons in the same order, so the same actions), and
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

__all__ = [
    "blocked_cells",
    "blocked_planes",
    "bound_rows",
    "candidate_rows",
    "candidate_runs",
    "finish_planes",
    "first_best",
    "footprint_offsets",
    "offset_table",
    "policy_cells",
    "rank_candidates",
    "run_split",
    "screened_cells",
    "screened_planes",
    "shape_planes",
    "slide_axis",
    "slide_blocks",
    "slide_rows",
    "spread_cells",
    "stencil_planes",
    "threads",
    "warm_up",
]

_POOL: ThreadPoolExecutor | None = None
#: the index of a 64-bit word's single set bit b: ``_BIT_INDEX[(b * _DE_BRUIJN) >> 58]``
_DE_BRUIJN = np.uint64(0x03F79D71B4CB0A89)
_BIT_INDEX = np.zeros(64, np.int64)
for _i in range(64):
    _BIT_INDEX[((1 << _i) * 0x03F79D71B4CB0A89 % (1 << 64)) >> 58] = _i
del _i
#: cells per segment of a row in :func:`candidate_rows` (an action's sum is computed on the
#: segments where some cell has it as a candidate)
SEGMENT_CELLS = 32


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
    """Cells ``lo..hi-1`` of :func:`reach_ros.core.solvers.policy.select_policy`'s rule.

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


@njit(nogil=True, cache=True, fastmath={"contract"})
def bound_rows(lo, hi, ext, sid, ox, oy, w, reach, live, scale, blocked, out
               ):  # pragma: no cover - compiled
    """Rows ``lo..hi-1`` of the bounds' stencil product (:meth:`reach_ros.core.bounds.
    HeadingBoundOperator.q_values`): ``out[u, y, x] = clip(scale * sum_c w[u, c] ext[sid[c],
    reach + y + oy[c], reach + x + ox[c]] - blocked[u, y nx + x], 0, 1)``.

    The sum runs in the precision of ``ext`` and ``w`` (float32), eight columns and two
    actions at a time (:func:`_eight_columns`), products fused into additions where the CPU
    can (one rounding fewer); every term is non-negative, so whatever the order its round-off
    stays within the relative gamma that ``scale`` removes. Rows that are not ``live`` (every
    window extreme within reach is 0) are exactly 0 before the blocked mass.

    Parameters
    ----------
    lo, hi : int
        The rows.
    ext : numpy.ndarray
        ``(n_shapes, ny + 2 reach, nx + 2 reach)`` window extremes.
    sid, ox, oy : numpy.ndarray
        Per stencil column: the window shape and the x, y offsets.
    w : numpy.ndarray
        ``(m, n_cols)`` weights, the dtype of ``ext``.
    reach : int
        The padding of ``ext``.
    live : numpy.ndarray
        Boolean per row.
    scale : float
        The margin factor applied to every sum.
    blocked : numpy.ndarray
        ``(m, ny nx)`` mass subtracted after the scaling, or ``(0, 0)`` for none.
    out : numpy.ndarray
        ``(m, ny, nx)`` float64 output.
    """
    m, ncol = w.shape
    nx = out.shape[2]
    has_blocked = blocked.shape[0] > 0
    acc = np.zeros((m, nx), ext.dtype)
    whole = ncol - ncol % 8
    for y in range(lo, hi):
        acc[:] = 0
        if live[y]:
            for c in range(0, whole, 8):
                _eight_columns(acc, w, c, ext[sid[c], reach + y + oy[c], reach + ox[c]:],
                               ext[sid[c + 1], reach + y + oy[c + 1], reach + ox[c + 1]:],
                               ext[sid[c + 2], reach + y + oy[c + 2], reach + ox[c + 2]:],
                               ext[sid[c + 3], reach + y + oy[c + 3], reach + ox[c + 3]:],
                               ext[sid[c + 4], reach + y + oy[c + 4], reach + ox[c + 4]:],
                               ext[sid[c + 5], reach + y + oy[c + 5], reach + ox[c + 5]:],
                               ext[sid[c + 6], reach + y + oy[c + 6], reach + ox[c + 6]:],
                               ext[sid[c + 7], reach + y + oy[c + 7], reach + ox[c + 7]:], nx)
            for c in range(whole, ncol):
                e = ext[sid[c], reach + y + oy[c], reach + ox[c]:]
                for u in range(m):
                    _axpy(acc[u], w[u, c], e, nx)
        for u in range(m):
            for x in range(nx):
                val = scale * acc[u, x]
                if has_blocked:
                    val -= blocked[u, y * nx + x]
                out[u, y, x] = min(1.0, max(0.0, val))


@njit(nogil=True, cache=True, fastmath={"contract"})
def _eight_columns(acc, w, c, e0, e1, e2, e3, e4, e5, e6, e7, nx):  # pragma: no cover
    """``acc[u, :nx] += sum_{j < 8} w[u, c + j] e_j[:nx]``, two actions per pass over x."""
    m = acc.shape[0]
    for u in range(0, m - 1, 2):
        _segment_pair(acc[u], acc[u + 1], 0, nx, w[u], w[u + 1], c, e0, e1, e2, e3, e4, e5,
                      e6, e7)
    if m % 2:
        _segment(acc[m - 1], 0, nx, w[m - 1], c, e0, e1, e2, e3, e4, e5, e6, e7)


@njit(nogil=True, cache=True, fastmath={"contract"})
def candidate_rows(lo, hi, ext, sid, ox, oy, w, reach, live, cand, f, g, scale, blocked,
                   screen, lower, out):  # pragma: no cover - compiled
    """Rows ``lo..hi-1`` of the screened bound product (:func:`reach_ros.core.bounds.
    solve_bounds`): on the lattice of ``f x f`` lattice cells per cell, ``out[j, y, x]`` is
    the bound of action ``u = cand[j, y // f, x // f]`` (the cell's j-th candidate), the
    stencil sum of :func:`bound_rows` for that action, tightened by the screening bound
    ``screen[u, y // g, x // g]`` of the coarser lattice cell that holds it (a bound for
    every point of that box, so for each lattice cell inside it too): the larger of the two
    for a lower bound, the smaller for an upper bound. Runs of cells with the same candidate
    share one pass over x.

    Parameters
    ----------
    lo, hi : int
        Lattice rows.
    ext, sid, ox, oy, w, reach, live, scale, blocked
        As for :func:`bound_rows` (``blocked`` indexed by action).
    cand : numpy.ndarray
        ``(k, ny, nx)`` int64 candidate actions per cell, distinct within a cell.
    f : int
        Lattice cells per cell and axis.
    g : int
        Lattice cells per screening box and axis (``f`` is a multiple of it).
    screen : numpy.ndarray
        ``(m, f ny / g, f nx / g)`` the screening boxes' bounds per action (the same bound:
        lower or upper), or ``(0, 0, 0)`` for none.
    lower : bool
        Whether this is the lower bound.
    out : numpy.ndarray
        ``(k, f ny, f nx)`` float64 output.
    """
    k, _, ncells_x = cand.shape
    m, ncol = w.shape
    nx = out.shape[2]
    has_blocked = blocked.shape[0] > 0
    tighten = screen.shape[0] > 0
    acc = np.zeros((m, nx), ext.dtype)
    whole = ncol - ncol % 8
    n_seg = (ncells_x + SEGMENT_CELLS - 1) // SEGMENT_CELLS
    wanted = np.zeros((m, n_seg), np.bool_)  # some cell of the segment has u as a candidate
    for y in range(lo, hi):
        cy = y // f
        wanted[:] = False
        for j in range(k):
            for cx in range(ncells_x):
                wanted[cand[j, cy, cx], cx // SEGMENT_CELLS] = True
        acc[:] = 0
        if live[y]:
            row = reach + y
            for c in range(0, whole, 8):
                e0 = ext[sid[c], row + oy[c], reach + ox[c]:]
                e1 = ext[sid[c + 1], row + oy[c + 1], reach + ox[c + 1]:]
                e2 = ext[sid[c + 2], row + oy[c + 2], reach + ox[c + 2]:]
                e3 = ext[sid[c + 3], row + oy[c + 3], reach + ox[c + 3]:]
                e4 = ext[sid[c + 4], row + oy[c + 4], reach + ox[c + 4]:]
                e5 = ext[sid[c + 5], row + oy[c + 5], reach + ox[c + 5]:]
                e6 = ext[sid[c + 6], row + oy[c + 6], reach + ox[c + 6]:]
                e7 = ext[sid[c + 7], row + oy[c + 7], reach + ox[c + 7]:]
                for sg in range(n_seg):
                    x0 = sg * SEGMENT_CELLS * f
                    n = min(nx - x0, SEGMENT_CELLS * f)
                    held = -1  # an action waiting for a partner, so two share a pass
                    for u in range(m):
                        if not wanted[u, sg]:
                            continue
                        if held < 0:
                            held = u
                            continue
                        _segment_pair(acc[held], acc[u], x0, n, w[held], w[u], c,
                                      e0, e1, e2, e3, e4, e5, e6, e7)
                        held = -1
                    if held >= 0:
                        _segment(acc[held], x0, n, w[held], c, e0, e1, e2, e3, e4, e5, e6, e7)
            for c in range(whole, ncol):
                e = ext[sid[c], row + oy[c], reach + ox[c]:]
                for u in range(m):
                    a = acc[u]
                    p0 = w[u, c]
                    for sg in range(n_seg):
                        if wanted[u, sg]:
                            x0 = sg * SEGMENT_CELLS * f
                            for x in range(x0, min(nx, x0 + SEGMENT_CELLS * f)):
                                a[x] += p0 * e[x]
        for j in range(k):
            for cx in range(ncells_x):
                u = cand[j, cy, cx]
                for x in range(cx * f, cx * f + f):
                    val = scale * acc[u, x]
                    if has_blocked:
                        val -= blocked[u, y * nx + x]
                    val = min(1.0, max(0.0, val))
                    if tighten:
                        other = screen[u, y // g, x // g]
                        val = max(val, other) if lower else min(val, other)
                    out[j, y, x] = val


@njit(nogil=True, cache=True, fastmath={"contract"}, inline="always")
def _segment(acc, x0, n, wu, c, e0, e1, e2, e3, e4, e5, e6, e7):  # pragma: no cover
    """``acc[x0:x0+n] += sum_{j < 8} wu[c + j] e_j[x0:x0+n]`` on 0-based views (which the
    compiler vectorises where an offset loop it does not)."""
    a = acc[x0:x0 + n]
    f0, f1, f2, f3 = e0[x0:x0 + n], e1[x0:x0 + n], e2[x0:x0 + n], e3[x0:x0 + n]
    f4, f5, f6, f7 = e4[x0:x0 + n], e5[x0:x0 + n], e6[x0:x0 + n], e7[x0:x0 + n]
    p0, p1, p2, p3 = wu[c], wu[c + 1], wu[c + 2], wu[c + 3]
    p4, p5, p6, p7 = wu[c + 4], wu[c + 5], wu[c + 6], wu[c + 7]
    for x in range(n):
        a[x] += ((p0 * f0[x] + p1 * f1[x] + p2 * f2[x] + p3 * f3[x])
                 + (p4 * f4[x] + p5 * f5[x] + p6 * f6[x] + p7 * f7[x]))


@njit(nogil=True, cache=True, fastmath={"contract"}, inline="always")
def _segment_pair(acc, bcc, x0, n, wu, wv, c, e0, e1, e2, e3, e4, e5, e6, e7
                  ):  # pragma: no cover - compiled
    """:func:`_segment` for two actions at once (each input loaded once for both)."""
    a, b = acc[x0:x0 + n], bcc[x0:x0 + n]
    f0, f1, f2, f3 = e0[x0:x0 + n], e1[x0:x0 + n], e2[x0:x0 + n], e3[x0:x0 + n]
    f4, f5, f6, f7 = e4[x0:x0 + n], e5[x0:x0 + n], e6[x0:x0 + n], e7[x0:x0 + n]
    p0, p1, p2, p3 = wu[c], wu[c + 1], wu[c + 2], wu[c + 3]
    p4, p5, p6, p7 = wu[c + 4], wu[c + 5], wu[c + 6], wu[c + 7]
    q0, q1, q2, q3 = wv[c], wv[c + 1], wv[c + 2], wv[c + 3]
    q4, q5, q6, q7 = wv[c + 4], wv[c + 5], wv[c + 6], wv[c + 7]
    for x in range(n):
        g0, g1, g2, g3 = f0[x], f1[x], f2[x], f3[x]
        g4, g5, g6, g7 = f4[x], f5[x], f6[x], f7[x]
        a[x] += ((p0 * g0 + p1 * g1 + p2 * g2 + p3 * g3) + (p4 * g4 + p5 * g5 + p6 * g6 + p7 * g7))
        b[x] += ((q0 * g0 + q1 * g1 + q2 * g2 + q3 * g3) + (q4 * g4 + q5 * g5 + q6 * g6 + q7 * g7))


@njit(nogil=True, cache=True)
def rank_candidates(lo, hi, screen, h, sign, previous, cand):  # pragma: no cover - compiled
    """Cell rows ``lo..hi-1``: each cell's ``k = cand.shape[0]`` best actions, best first, by
    their worst ``screen`` value over the cell's ``h x h`` screening boxes (``sign`` 1: the
    largest is best, -1: the smallest), then by ``previous`` (the same sense), then the lower
    action.

    Parameters
    ----------
    lo, hi : int
        Rows of cells.
    screen : numpy.ndarray
        ``(m, h ny, h nx)`` per action on the screening boxes.
    h : int
        Screening boxes per cell and axis.
    sign : float
        1 or -1.
    previous : numpy.ndarray
        ``(m, ny, nx)`` the tie-break per cell, or ``(0, 0, 0)`` for none.
    cand : numpy.ndarray
        ``(k, ny, nx)`` int64 output.
    """
    m = screen.shape[0]
    k, _, nx = cand.shape
    top = np.empty(k)
    tie = np.empty(k)
    has_previous = previous.shape[0] > 0
    worst = np.empty((m, nx))
    for cy in range(lo, hi):
        for u in range(m):  # the worst screening value over each cell of the row, per action
            for cx in range(nx):
                worst[u, cx] = np.inf
            for i in range(cy * h, cy * h + h):
                row = screen[u, i]
                for cx in range(nx):
                    for j in range(cx * h, cx * h + h):
                        worst[u, cx] = min(worst[u, cx], sign * row[j])
        for cx in range(nx):
            n = 0
            for u in range(m):
                val = worst[u, cx]
                sec = sign * previous[u, cy, cx] if has_previous else 0.0
                pos = n  # insert after every entry at least as good (earlier actions first)
                while pos > 0 and (top[pos - 1] < val
                                   or (top[pos - 1] == val and tie[pos - 1] < sec)):
                    pos -= 1
                if pos >= k:
                    continue
                for q in range(min(n, k - 1), pos, -1):
                    top[q], tie[q] = top[q - 1], tie[q - 1]
                    cand[q, cy, cx] = cand[q - 1, cy, cx]
                top[pos], tie[pos] = val, sec
                cand[pos, cy, cx] = u
                n = min(n + 1, k)


@njit(nogil=True, cache=True)
def screened_cells(lo, hi, cand, fine, lattice_cont, cont, f, sign, tie_tol, cq, best
                   ):  # pragma: no cover - compiled
    """Cell rows ``lo..hi-1`` of the screened robust DP step (:func:`reach_ros.core.bounds.
    solve_bounds`), on the lattice of ``f x f`` lattice cells per cell, among each cell's
    candidate actions only, whose bounds on the lattice are ``fine`` (every action, for a step
    that screens none). With ``s = sign`` (1 for max problems, -1 for min problems): a
    candidate's ``cq`` is its worst (``s``-smallest) bound over the cell's lattice cells in
    ``lattice_cont``, 0 where the cell is not in ``cont``; the picks are the candidates within
    ``tie_tol`` of the cell's ``s``-best ``cq``; each lattice cell keeps the worst bound over
    the picks (whichever of them the policy rule chooses, that value holds). Every other
    action gets a ``cq`` worse than the worst candidate's by 1, so the policy rule never picks
    it and its bound is never needed.

    Parameters
    ----------
    lo, hi : int
        Rows of cells.
    cand : numpy.ndarray
        ``(k, ny, nx)`` int64 candidate actions.
    fine : numpy.ndarray
        ``(k, f ny, f nx)`` the candidates' bounds on the lattice (:func:`candidate_rows`).
    lattice_cont, cont : numpy.ndarray
        Boolean continue sets on the lattice and on the cells.
    f : int
        Lattice cells per cell and axis.
    sign : float
        1 or -1.
    tie_tol : float
        The policy rule's tie tolerance.
    cq : numpy.ndarray
        ``(m, ny, nx)`` output: per candidate the worst (``sign``-smallest) bound over the
        cell's continuing lattice cells (0 outside ``cont``).
    best : numpy.ndarray
        ``(f ny, f nx)`` output: the worst over the candidates within ``tie_tol`` of the
        cell's best ``cq``.
    """
    m = cq.shape[0]
    k = cand.shape[0]
    nx = cont.shape[1]
    worst = np.empty(k)
    for cy in range(lo, hi):
        for cx in range(nx):
            top = -np.inf
            bottom = np.inf
            for j in range(k):
                w = 0.0
                if cont[cy, cx]:
                    w = np.inf
                    for i in range(cy * f, cy * f + f):
                        for jj in range(cx * f, cx * f + f):
                            if lattice_cont[i, jj]:
                                w = min(w, sign * fine[j, i, jj])
                worst[j] = w
                top = max(top, w)
                bottom = min(bottom, w)
            for u in range(m):
                cq[u, cy, cx] = sign * (bottom - 1.0)
            for j in range(k):
                cq[cand[j, cy, cx], cy, cx] = sign * worst[j]
            for i in range(cy * f, cy * f + f):
                for jj in range(cx * f, cx * f + f):
                    val = np.inf
                    for j in range(k):
                        if worst[j] >= top - tie_tol:
                            val = min(val, sign * fine[j, i, jj])
                    best[i, jj] = sign * val


@njit(nogil=True, cache=True)
def _footprint_bits(bits, unsafe, by, bx, span, row_ptr, row_x, offset_bits, word_span):
    """The bit set of the heading intervals blocked from the padded cell
    (by, bx): all of them from an unsafe cell, else the OR of ``offset_bits[dy, dx]`` (the
    motions whose footprint holds that offset; words ``word_span[dy, dx]`` only) over the
    unsafe border cells within ``span`` (``row_ptr`` / ``row_x``: the border row by row, x
    ascending; a footprint is 4-connected and holds its own cell, so from a safe cell it
    meets the unsafe set exactly where it meets that border)."""
    zero = np.uint64(0)
    if unsafe[by, bx]:
        bits[:] = ~zero
        return
    bits[:] = zero
    for dy in range(2 * span + 1):
        prow = by + dy - span
        first, last = row_ptr[prow], row_ptr[prow + 1]
        while first < last:  # the first border x >= bx - span
            mid = (first + last) // 2
            if row_x[mid] < bx - span:
                first = mid + 1
            else:
                last = mid
        t = first
        while t < row_ptr[prow + 1] and row_x[t] <= bx + span:
            dx = row_x[t] - bx + span
            ob = offset_bits[dy, dx]
            for k in range(word_span[dy, dx, 0], word_span[dy, dx, 1]):
                bits[k] |= ob[k]
            t += 1


@njit(nogil=True, cache=True)
def blocked_cells(lo, hi, cells, unsafe, row_ptr, row_x, reach, offset_bits, word_span,
                  land_ax, land_ay, land_wx, land_wy, dead_sum, cum_p, run_margin, out
                  ):  # pragma: no cover - compiled
    """Cells ``cells[lo..hi-1]`` of the bounds' blocked mass (:meth:`reach_ros.core.bounds.
    HeadingBoundOperator.blocked_mass`): ``out[:, b]`` = the sum of the lower-rounded masses
    of the heading intervals I whose swept footprint meets an unsafe lattice cell while their
    landing window holds no dead cell (where it does, its window minimum is 0 already).

    The footprint of I (the union of its pieces' windows) is 4-connected and holds b, so from
    a safe b it meets the unsafe set exactly where it meets the unsafe cells with a safe
    4-neighbour (the border, listed per padded row in ``row_ptr``/``row_x``): for each border
    cell within reach, the intervals whose footprint holds its offset are OR-ed in as a bit
    set (``offset_bits``). From an unsafe b every interval is blocked. The masses of each run
    of consecutive counted intervals are one difference of the prefix sums ``cum_p``, plus
    ``run_margin`` for the round-off of the sums (so the result is never below the exact sum).

    Parameters
    ----------
    lo, hi : int
        The range of ``cells``.
    cells : numpy.ndarray
        Flat lattice cells to fill.
    unsafe : numpy.ndarray
        ``(ny + 2 reach, nx + 2 reach)`` the padded unsafe mask.
    row_ptr, row_x : numpy.ndarray
        The border cells of each padded row y: x positions ``row_x[row_ptr[y]:row_ptr[y+1]]``,
        ascending.
    reach : int
        The padding.
    offset_bits : numpy.ndarray
        ``(2 reach + 1, 2 reach + 1, n_words)`` uint64: bit I of ``[dy + reach, dx + reach]``
        is set where the footprint of interval I holds the offset (dx, dy).
    word_span : numpy.ndarray
        ``(2 reach + 1, 2 reach + 1, 2)`` int64: the words of each offset that hold a set bit
        lie in ``[span[0], span[1])``.
    land_ax, land_ay, land_wx, land_wy : numpy.ndarray
        Per interval, the landing window's anchor and widths.
    dead_sum : numpy.ndarray
        ``(ny + 2 reach + 1, nx + 2 reach + 1)`` summed-area table of the padded dead mask.
    cum_p : numpy.ndarray
        ``(n_I + 1, m)`` prefix sums of the lower-rounded interval masses.
    run_margin : float
        Added per run and action.
    out : numpy.ndarray
        ``(m, ny nx)`` zeros on entry.
    """
    n_words = offset_bits.shape[2]
    m = cum_p.shape[1]
    n_int = cum_p.shape[0] - 1
    nx = unsafe.shape[1] - 2 * reach
    bits = np.zeros(n_words, np.uint64)
    zero = np.uint64(0)
    for i in range(lo, hi):
        b = cells[i]
        by, bx = b // nx + reach, b % nx + reach
        _footprint_bits(bits, unsafe, by, bx, reach, row_ptr, row_x, offset_bits, word_span)
        start, last = -1, -2  # the open run of counted intervals [start, last]
        for k in range(n_words):
            word = bits[k]
            while word != zero:
                low = word & (~word + np.uint64(1))  # the lowest set bit
                word ^= low
                it = k * 64 + _BIT_INDEX[(low * _DE_BRUIJN) >> np.uint64(58)]
                if it >= n_int:
                    break
                y0, x0 = by + land_ay[it], bx + land_ax[it]
                y1, x1 = y0 + land_wy[it], x0 + land_wx[it]
                if (dead_sum[y1, x1] - dead_sum[y0, x1] - dead_sum[y1, x0]
                        + dead_sum[y0, x0]) != 0:
                    continue
                if it != last + 1:
                    if start >= 0:
                        for u in range(m):
                            out[u, b] += cum_p[last + 1, u] - cum_p[start, u] + run_margin
                    start = it
                last = it
        if start >= 0:
            for u in range(m):
                out[u, b] += cum_p[last + 1, u] - cum_p[start, u] + run_margin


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
    cols = np.zeros(1, np.int64)
    bound_rows(0, 1, np.zeros((1, 1, 1), np.float32), cols, cols, cols,
               np.zeros((1, 1), np.float32), 0, np.ones(1, np.bool_), 1.0, np.zeros((0, 0)),
               np.zeros((1, 1, 1)))
    blocked_cells(0, 1, cols, np.zeros((1, 1), np.bool_), np.zeros(2, np.int64), cols, 0,
                  np.zeros((1, 1, 1), np.uint64), np.zeros((1, 1, 2), np.int64), cols, cols,
                  cols + 1, cols + 1,
                  np.zeros((2, 2), np.int64), np.zeros((2, 1)), 0.0, np.zeros((1, 1)))
    lattice = np.ones((1, 1), np.bool_)
    cand = np.zeros((1, 1, 1), np.int64)
    for lower in (True, False):
        candidate_rows(0, 1, np.zeros((1, 1, 1), np.float32), cols, cols, cols,
                       np.zeros((1, 1), np.float32), 0, np.ones(1, np.bool_), cand, 1, 1, 1.0,
                       np.zeros((0, 0)), np.zeros((1, 1, 1)), lower, np.zeros((1, 1, 1)))
    rank_candidates(0, 1, np.zeros((1, 1, 1)), 1, 1.0, np.zeros((0, 0, 0)), cand)
    screened_cells(0, 1, cand, np.zeros((1, 1, 1)), lattice, lattice, 1, 1.0, 1e-12,
                   np.zeros((1, 1, 1)), np.zeros((1, 1)))
    cube = np.ones((1, 1, 1), np.bool_)
    cand4 = np.zeros((1, 1, 1, 1), np.int64)
    acc = np.zeros((1, 1, 1, 1), np.float32)
    screened_planes(0, 1, cand4, acc, cube, cube, 1, 1, 1.0, 1e-12, np.zeros((1, 1, 1, 1)),
                    np.zeros((1, 1, 1), np.float32))
    for lower in (True, False):
        slide_axis(np.zeros((1, 2, 2), np.float32), 2, 1, lower, False)
        slide_axis(np.zeros((2, 1, 2), np.float32), 2, 2, lower, True)
    run_ptr, run_x0, run_n = candidate_runs(cand4, 1, 4)
    first_best(np.zeros((2, 3)), 1.0)
    shape_planes(0, 1, np.zeros((1, 1, 1, 1), np.float32), np.zeros(2, np.int64), cols, cols,
                 cols, cols, np.zeros(1, np.float32), 1, 1, 0, np.ones(1, np.bool_), run_ptr,
                 run_x0, run_n, 1, 1, True, acc)
    for lower in (True, False):
        finish_planes(0, 1, acc, np.zeros_like(acc), cand4, 1, 1, 1.0, np.zeros(1),
                      np.zeros((1, 1, 1), np.float32), np.zeros((1, 1, 1, 1), np.float32), 1,
                      1, lower)
    offsets = footprint_offsets(np.zeros((1, 1), np.int64), np.zeros((1, 1), np.int64),
                                np.ones((1, 1), np.int64), np.ones((1, 1), np.int64), 0, 1)
    table = np.zeros((1, 1, 1, 1, 1), np.uint64)
    offset_table(offsets, table)
    blocked_planes(0, 1, cols, np.zeros((1, 1), np.bool_), np.zeros(2, np.int64), cols,
                   np.zeros((1, 4), np.int64), 0, table, cols, cols, cols, cols, cols,
                   np.zeros((1, 1, 1, 2), np.uint64), np.zeros(1),
                   0.0, np.zeros(1, np.float32), 0)


@njit(nogil=True, cache=True)
def _first_best(lo, hi, q, sign, out):  # pragma: no cover - compiled
    """Cells ``lo..hi-1`` of :func:`first_best`, 1024 at a time (each action's values of a
    block are contiguous)."""
    m = q.shape[0]
    for c0 in range(lo, hi, 1024):
        c1 = min(hi, c0 + 1024)
        for i in range(c0, c1):
            out[i] = 0
        for u in range(1, m):
            for i in range(c0, c1):
                if sign * q[u, i] > sign * q[out[i], i]:
                    out[i] = u


def first_best(q: np.ndarray, sign: float) -> np.ndarray:
    """``np.argmax(sign * q, axis=0)`` (per cell the first action with the best value) on
    every CPU; numpy's reduction over the first axis strides through memory.

    Parameters
    ----------
    q : numpy.ndarray
        ``(m, *cells)``.
    sign : float
        1 (the largest is best) or -1 (the smallest).

    Returns
    -------
    numpy.ndarray
        ``cells``-shaped int64.
    """
    flat = np.ascontiguousarray(q).reshape(q.shape[0], -1)
    out = np.empty(flat.shape[1], np.int64)
    run_split(_first_best, flat.shape[1], flat, float(sign), out)
    return out.reshape(q.shape[1:])


@njit(nogil=True, cache=True)
def _row_runs(lo, hi, cand, m, gap, ptr, x0, n):  # pragma: no cover - compiled
    """Cell rows ``lo..hi-1`` (row = cz ny + cy) of :func:`candidate_runs`: with ``x0`` of
    length 0, the count of runs of each (a, cz, cy) into ``ptr[(a nz + cz) ny + cy + 1]``;
    else the runs themselves, written from ``ptr[(a nz + cz) ny + cy]`` on. Each action's
    candidate cells of the row are listed in order first (k nx work, not m nx)."""
    k, nz, ny, nx = cand.shape
    fill = x0.shape[0] > 0
    cells = np.empty((m, nx), np.int64)  # each action's candidate cells of the row, in order
    count = np.zeros(m, np.int64)
    for row in range(lo, hi):
        cz, cy = row // ny, row % ny
        count[:] = 0
        for cx in range(nx):
            for s in range(k):
                a = cand[s, cz, cy, cx]
                c = count[a]
                if c == 0 or cells[a, c - 1] != cx:  # a repeated candidate counts once
                    cells[a, c] = cx
                    count[a] = c + 1
        for a in range(m):
            q = (a * nz + cz) * ny + cy
            runs = 0
            pos = ptr[q] if fill else 0
            i = 0
            while i < count[a]:
                start = cells[a, i]
                end = start + 1
                i += 1
                while i < count[a] and cells[a, i] - end <= gap:  # bridge the gap
                    end = cells[a, i] + 1
                    i += 1
                if fill:
                    x0[pos + runs] = start
                    n[pos + runs] = end - start
                runs += 1
            if not fill:
                ptr[q + 1] = runs


def candidate_runs(cand: np.ndarray, m: int, gap: int
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The spans of cells where each action is a candidate, per cell row: CSR over rows
    ``(a, cz, cy)`` (``ptr``, length ``m nz ny + 1``) of ``(x0, n)`` in cells, runs of
    candidate cells with gaps of at most ``gap`` other cells bridged (the product computes a
    bridged gap too, harmlessly: its result is read only where the action is a candidate,
    and a longer run is cheaper than two short ones); counted, then filled, on every CPU
    (:func:`_row_runs`).

    Parameters
    ----------
    cand : numpy.ndarray
        ``(k, nz, ny, nx)`` int64 candidate actions per cell.
    m : int
        Actions.
    gap : int
        The longest gap bridged, in cells.

    Returns
    -------
    ptr, x0, n : numpy.ndarray
        int64.
    """
    cand = np.ascontiguousarray(cand, np.int64)
    _, nz, ny, _ = cand.shape
    ptr = np.zeros(m * nz * ny + 1, np.int64)
    none = np.zeros(0, np.int64)
    run_split(_row_runs, nz * ny, cand, m, gap, ptr, none, none)
    np.cumsum(ptr, out=ptr)
    x0 = np.empty(max(int(ptr[-1]), 1), np.int64)
    n = np.empty_like(x0)
    run_split(_row_runs, nz * ny, cand, m, gap, ptr, x0, n)
    return ptr, x0[:ptr[-1]], n[:ptr[-1]]


@njit(nogil=True, cache=True, inline="always")
def _entry_row(ext, e_sid, e_dpsi, e_dy, e_dx, e, j, n_psi, base, reach):  # pragma: no cover
    """The row of the window extremes that stencil entry ``e`` of yaw plane ``j`` reads for
    lattice row ``base - reach``, from its first column on (:func:`shape_planes`)."""
    return ext[e_sid[e], (j + e_dpsi[e]) % n_psi, base + e_dy[e], reach + e_dx[e]:]


@njit(nogil=True, cache=True, fastmath={"contract"})
def shape_planes(lo, hi, ext, ptr, e_sid, e_dpsi, e_dy, e_dx, e_w, n_psi, m, reach, live,
                 run_ptr, run_x0, run_n, fz, f, first, acc):  # pragma: no cover - compiled
    """Yaw lattice planes ``lo..hi-1`` (each row y of a plane j for every action a in turn, so
    that the actions share the rows of ``ext`` they read while these are in cache) of one
    group of window shapes' share of the unicycle's bound product (:meth:`reach_ros.core.
    bounds.UnicycleBoundOperator.candidate_values`): on the spans where ``a`` is a candidate
    (:func:`candidate_runs`), ``acc[a, j, y, x] += sum_e w[e] ext[sid[e], (j + dpsi[e]) %
    n_psi, reach + y + dy[e], reach + x + dx[e]]`` over the group's entries e of plane
    p = a n_psi + j (``ptr[p]:ptr[p+1]``), eight entries per pass over a span.

    The sum runs in float32 (the precision of ``ext``, ``w`` and ``acc``); every term is
    non-negative, so whatever the order (shape by shape, entry by entry) its round-off stays
    within the relative gamma of the entries per plane that :func:`finish_planes` removes.
    Distinct planes j write distinct elements of ``acc``, so they can run on any threads.

    Parameters
    ----------
    lo, hi : int
        The yaw planes.
    ext : numpy.ndarray
        ``(shapes, n_psi, ny + 2 reach, nx + 2 reach)`` float32: the group's window extremes.
    ptr, e_sid, e_dpsi, e_dy, e_dx, e_w : numpy.ndarray
        The group's entries sorted by plane: shape within the group, yaw offset (modulo
        n_psi), y and x offsets, weight (float32).
    n_psi, m : int
        Yaw planes of the lattice and actions.
    reach : int
        The padding of ``ext``.
    live : numpy.ndarray
        Boolean per lattice row: False where every extreme read is 0 (the sum is 0).
    run_ptr, run_x0, run_n : numpy.ndarray
        The candidate spans of :func:`candidate_runs` (cells).
    fz, f : int
        Lattice cells per cell in yaw and in x and y.
    first : bool
        The first group: the spans of ``acc`` are set to 0 first (elsewhere ``acc`` is left
        as it was: never read).
    acc : numpy.ndarray
        ``(m, n_psi, ny, nx)`` float32 sums per action, added to on the spans.
    """
    ny = acc.shape[2]
    ncy = ny // f
    nz = n_psi // fz
    for j in range(lo, hi):
        cz = j // fz
        for y in range(ny):
            for a in range(m):
                q = (a * nz + cz) * ncy + y // f
                r0, r1 = run_ptr[q], run_ptr[q + 1]
                if r0 == r1:
                    continue
                out = acc[a, j, y]
                if first:  # the sums start at 0 on the spans (the only elements read)
                    for r in range(r0, r1):
                        out[run_x0[r] * f:(run_x0[r] + run_n[r]) * f] = 0.0
                p = a * n_psi + j
                e0, e1 = ptr[p], ptr[p + 1]
                if e0 == e1 or not live[y]:
                    continue
                base = reach + y
                e = e0
                while e + 8 <= e1:
                    c0 = _entry_row(ext, e_sid, e_dpsi, e_dy, e_dx, e, j, n_psi, base, reach)
                    c1 = _entry_row(ext, e_sid, e_dpsi, e_dy, e_dx, e + 1, j, n_psi, base, reach)
                    c2 = _entry_row(ext, e_sid, e_dpsi, e_dy, e_dx, e + 2, j, n_psi, base, reach)
                    c3 = _entry_row(ext, e_sid, e_dpsi, e_dy, e_dx, e + 3, j, n_psi, base, reach)
                    c4 = _entry_row(ext, e_sid, e_dpsi, e_dy, e_dx, e + 4, j, n_psi, base, reach)
                    c5 = _entry_row(ext, e_sid, e_dpsi, e_dy, e_dx, e + 5, j, n_psi, base, reach)
                    c6 = _entry_row(ext, e_sid, e_dpsi, e_dy, e_dx, e + 6, j, n_psi, base, reach)
                    c7 = _entry_row(ext, e_sid, e_dpsi, e_dy, e_dx, e + 7, j, n_psi, base, reach)
                    for r in range(r0, r1):
                        _segment(out, run_x0[r] * f, run_n[r] * f, e_w, e, c0, c1, c2, c3, c4, c5,
                                 c6, c7)
                    e += 8
                while e < e1:
                    row = _entry_row(ext, e_sid, e_dpsi, e_dy, e_dx, e, j, n_psi, base, reach)
                    w = e_w[e]
                    for r in range(r0, r1):
                        x0 = run_x0[r] * f
                        _axpy(out[x0:], w, row[x0:], run_n[r] * f)
                    e += 1


@njit(nogil=True, cache=True)
def _round32(val, down):  # pragma: no cover - compiled
    """``val`` (float64) as a float32 rounded down (``down``) or up."""
    r = np.float32(val)
    if down:
        if np.float64(r) > val:
            r = np.nextafter(r, np.float32(-np.inf))
    elif np.float64(r) < val:
        r = np.nextafter(r, np.float32(np.inf))
    return r


@njit(nogil=True, cache=True)
def finish_planes(lo, hi, acc, out, cand, fz, f, scale, add, blocked, screen, gz, g, lower
                  ):  # pragma: no cover - compiled
    """Rows ``lo..hi-1`` (flat over (slot, yaw, y)) of the unicycle's bound from the sums of
    :func:`shape_planes`: ``out[s, z, y, x] = clip(scale * acc[a, z, y, x] + add[a] -
    blocked[a n_psi + z, y, x], 0, 1)`` for the cell's s-th candidate a, rounded to float32
    downwards (``lower``) or upwards, then tightened by the screening bound
    ``screen[a, z // gz, y // g, x // g]`` (a bound for every point of the coarser box that
    holds the lattice cell): the larger of the two for a lower bound, the smaller for an upper
    bound.

    Parameters
    ----------
    lo, hi : int
        Rows.
    acc : numpy.ndarray
        ``(m, n_psi, ny, nx)`` float32 sums per action.
    out : numpy.ndarray
        ``(k, n_psi, ny, nx)`` float32 bounds of the candidates, written.
    cand : numpy.ndarray
        ``(k, nz, ncy, ncx)`` int64 candidates per cell.
    fz, f : int
        Lattice cells per cell in yaw and in x and y.
    scale : float
        The margin factor of every sum.
    add : numpy.ndarray
        ``(m,)`` the mass added after it per action (the upper bound's tail; 0 for lower).
    blocked : numpy.ndarray
        ``(m n_psi, ny, nx)`` float32 mass (rounded up) subtracted after the scaling, or
        ``(0, 0, 0)`` for none.
    screen : numpy.ndarray
        ``(m, n_psi / gz, ny / g, nx / g)`` float32 screening bounds, or ``(0, 0, 0, 0)``.
    gz, g : int
        Lattice cells per screening box in yaw and in x and y.
    lower : bool
        Whether this is the lower bound.
    """
    _, n_psi, ny, nx = out.shape
    ncx = cand.shape[3]
    has_blocked = blocked.shape[0] > 0
    tighten = screen.shape[0] > 0
    per = n_psi * ny
    box_of = np.arange(nx) // g  # the screening box of each column, divided once
    for i in range(lo, hi):
        s = i // per
        z = (i % per) // ny
        y = i % ny
        cz, cy = z // fz, y // f
        sz, sy = z // gz, y // g
        row = out[s, z, y]
        for cx in range(ncx):
            a = cand[s, cz, cy, cx]
            sums = acc[a, z, y]
            grow = blocked[a * n_psi + z, y] if has_blocked else sums
            tail = add[a]
            for t in range(f):
                x = cx * f + t
                val = scale * np.float64(sums[x]) + tail
                if has_blocked:
                    # the subtraction's own rounding (half an ulp of 1) rounded away too
                    val = val - np.float64(grow[x]) - 2.3e-16
                val = min(1.0, max(0.0, val))
                r = _round32(val, lower)
                if tighten:
                    other = screen[a, sz, sy, box_of[x]]
                    r = max(r, other) if lower else min(r, other)
                row[x] = r


@njit(nogil=True, cache=True)
def screened_planes(lo, hi, cand, fine, lattice_cont, cont, fz, f, sign, tie_tol, cq, best
                    ):  # pragma: no cover - compiled
    """Cell rows ``lo..hi-1`` (flat over (yaw, y)) of the robust DP step on an (x, y, yaw)
    lattice of ``fz x f x f`` lattice cells per cell, among each cell's candidates (the 3-D
    :func:`screened_cells`): with ``s = sign``, a candidate's ``cq`` is its worst
    (``s``-smallest) bound over the cell's lattice cells in ``lattice_cont`` (0 outside
    ``cont``); each lattice cell keeps the worst bound over the candidates within ``tie_tol``
    of the cell's best ``cq`` (whichever of them the policy rule picks, that value holds);
    every other action gets a ``cq`` worse than the worst candidate's by 1, so the policy
    rule never picks it.

    Parameters
    ----------
    lo, hi : int
        Rows of cells, ``row = yaw * ny + y``.
    cand : numpy.ndarray
        ``(k, nz, ny, nx)`` int64 candidates per cell (a repeat is harmless).
    fine : numpy.ndarray
        ``(k, fz nz, f ny, f nx)`` the candidates' bounds on the lattice.
    lattice_cont, cont : numpy.ndarray
        Boolean continue sets on the lattice and on the cells ``(nz, ny, nx)``.
    fz, f : int
        Lattice cells per cell in yaw and in x and y.
    sign : float
        1 or -1.
    tie_tol : float
        The policy rule's tie tolerance.
    cq : numpy.ndarray
        ``(m, nz, ny, nx)`` output.
    best : numpy.ndarray
        ``(fz nz, f ny, f nx)`` output.
    """
    m = cq.shape[0]
    k = cand.shape[0]
    ny, nx = cont.shape[1], cont.shape[2]
    worst = np.empty(k)
    for row in range(lo, hi):
        cz, cy = row // ny, row % ny
        for cx in range(nx):
            top = -np.inf
            bottom = np.inf
            for j in range(k):
                w = 0.0
                if cont[cz, cy, cx]:
                    w = np.inf
                    for z in range(cz * fz, cz * fz + fz):
                        for i in range(cy * f, cy * f + f):
                            for jj in range(cx * f, cx * f + f):
                                if lattice_cont[z, i, jj]:
                                    w = min(w, sign * np.float64(fine[j, z, i, jj]))
                worst[j] = w
                top = max(top, w)
                bottom = min(bottom, w)
            for u in range(m):
                cq[u, cz, cy, cx] = sign * (bottom - 1.0)
            for j in range(k):
                cq[cand[j, cz, cy, cx], cz, cy, cx] = sign * worst[j]
            for z in range(cz * fz, cz * fz + fz):
                for i in range(cy * f, cy * f + f):
                    for jj in range(cx * f, cx * f + f):
                        val = np.inf
                        for j in range(k):
                            if worst[j] >= top - tie_tol:
                                val = min(val, sign * np.float64(fine[j, z, i, jj]))
                        best[z, i, jj] = sign * val


@njit(nogil=True, cache=True)
def footprint_offsets(px, py, qx, qy, span, n_words):  # pragma: no cover - compiled
    """``(2 span + 1, 2 span + 1, n_words)`` uint64 offset bits of the unicycle's blocked mass
    (:func:`blocked_planes`): bit i of word ``i // 64`` at ``[dy + span, dx + span]`` set
    where one of pair i's pieces' windows (anchors ``px``, ``py``, widths ``qx``, ``qy``,
    ``(P, K)`` lattice cells) holds the offset (dx, dy), offsets beyond +- span dropped.

    Parameters
    ----------
    px, py, qx, qy : numpy.ndarray
        ``(P, K)`` int64 anchors and widths of the K pieces' (x, y) windows of each pair.
    span : int
        The offsets kept: -span..span per axis.
    n_words : int
        64-bit words per offset, at least ``ceil(P / 64)``.
    """
    side = 2 * span + 1
    bits = np.zeros((side, side, n_words), np.uint64)
    n, n_pieces = px.shape
    for i in range(n):
        word = i >> 6
        bit = np.uint64(1) << np.uint64(i & 63)
        for k in range(n_pieces):
            x0, x1 = max(px[i, k], -span), min(px[i, k] + qx[i, k], span + 1)
            y0, y1 = max(py[i, k], -span), min(py[i, k] + qy[i, k], span + 1)
            for dy in range(y0, y1):
                for dx in range(x0, x1):
                    bits[dy + span, dx + span, word] |= bit
    return bits


@njit(nogil=True, cache=True)
def offset_table(offset_bits, table):  # pragma: no cover - compiled
    """The 2-D sparse table of :func:`footprint_offsets`' bits for rectangle ORs:
    ``table[ly, lx, y, x]`` = the OR of ``offset_bits[y:y + 2^ly, x:x + 2^lx]`` (entries
    whose block leaves the offsets: undefined), ``table`` ``(L, L, side, side, n_words)``
    with 2^(L - 1) <= side."""
    n_l, side = table.shape[0], offset_bits.shape[0]
    table[0, 0] = offset_bits
    for ly in range(n_l):
        for lx in range(n_l):
            if ly == 0 and lx == 0:
                continue
            if lx > 0:
                src, dy, dx = table[ly, lx - 1], 0, 1 << (lx - 1)
            else:
                src, dy, dx = table[ly - 1, lx], 1 << (ly - 1), 0
            dst = table[ly, lx]
            for y in range(side - (1 << ly) + 1):
                for x in range(side - (1 << lx) + 1):
                    for k in range(table.shape[4]):
                        dst[y, x, k] = src[y, x, k] | src[y + dy, x + dx, k]


@njit(nogil=True, cache=True)
def blocked_planes(lo, hi, cells, unsafe, rect_ptr, rect_of, rects, reach, table, win_of,
                   win_shape, win_x, win_y, win_z, dead_bits, p_low, margin, out, span
                   ):  # pragma: no cover - compiled
    """Cells ``cells[lo..hi-1]`` of one (action, yaw plane) plane of the unicycle's blocked
    mass (:meth:`reach_ros.core.bounds.UnicycleBoundOperator.blocked_mass`): ``out[b]`` = the
    sum of the lower-rounded masses of the noise pairs whose swept footprint meets an unsafe
    (x, y) lattice cell while their (x, y, yaw) landing window holds no dead cell, rounded up.

    The pairs blocked from b: from an unsafe b all of them, else the OR, over the rectangles
    of unsafe cells (``rects``) that meet b's +- span neighbourhood, of the offset bits over
    the rectangle's part there (four reads of ``table``, :func:`offset_table`). Whether a
    landing window holds a dead cell is one bit of ``dead_bits`` (the window's shape, yaw and
    y at its anchor, x packed 64 cells a word); many pairs share one window, and the 64
    answers of the cells b with one (y, x // 64) are read once per window and kept (a stamp
    per window). The masses are summed in pair order.

    Parameters
    ----------
    lo, hi : int
        The range of ``cells``.
    cells : numpy.ndarray
        Flat (x, y) lattice cells to fill, ascending.
    unsafe : numpy.ndarray
        ``(ny + 2 reach, nx + 2 reach)`` the padded unsafe mask.
    rect_ptr, rect_of : numpy.ndarray
        Per padded row y, ``rect_of[rect_ptr[y]:rect_ptr[y + 1]]`` the rectangles that meet
        rows y - span..y + span.
    rects : numpy.ndarray
        ``(R, 4)`` int64 rectangles (first row, last row, first x, last x; padded) whose union
        is the unsafe set.
    reach : int
        The padding.
    table : numpy.ndarray
        :func:`offset_table` of the ``(2 span + 1, 2 span + 1, n_words)`` offset bits (bit i
        set where pair i's footprint holds the offset (dx, dy), at ``[dy + span, dx + span]``,
        :func:`footprint_offsets`).
    win_of : numpy.ndarray
        ``(P,)`` int64 the landing window of each pair (an index of the ``win_*`` arrays).
    win_shape, win_x, win_y, win_z : numpy.ndarray
        ``(W,)`` int64 per distinct landing window its shape (the first index of
        ``dead_bits``), x and y anchor (relative to b) and yaw plane (absolute).
    dead_bits : numpy.ndarray
        ``(S, n_psi, ny + 2 reach, n_x_words)`` uint64: bit x % 64 of word x // 64 set where
        the window of shape s anchored at padded (x, y) and yaw plane z holds a dead cell.
    p_low : numpy.ndarray
        ``(P,)`` lower-rounded pair masses.
    margin : float
        Relative round-up of the sum.
    out : numpy.ndarray
        ``(ny nx,)`` float32 zeros on entry; each filled cell's sum rounded up to float32.
    span : int
        The footprints' reach (at most ``reach``): every footprint offset within +- span.
    """
    n_words = table.shape[4]
    n_pair = win_of.shape[0]
    nx = unsafe.shape[1] - 2 * reach
    n_xw = dead_bits.shape[3]
    log2 = np.zeros(2 * span + 2, np.int64)
    for t in range(2, 2 * span + 2):
        log2[t] = log2[t // 2] + 1
    bits = np.zeros(n_words, np.uint64)
    zero = np.uint64(0)
    one = np.uint64(1)
    n_win = win_x.shape[0]
    stamp = np.full(n_win, -1, np.int64)  # the (y, x // 64) whose answers dead_word holds
    dead_word = np.zeros(n_win, np.uint64)
    for i in range(lo, hi):
        b = cells[i]
        by, bx = b // nx + reach, b % nx + reach
        if unsafe[by, bx]:
            bits[:] = ~zero
        else:
            bits[:] = zero
            for t in range(rect_ptr[by], rect_ptr[by + 1]):
                rc = rect_of[t]
                x0, x1 = max(rects[rc, 2], bx - span), min(rects[rc, 3], bx + span)
                if x0 > x1:
                    continue
                y0 = max(rects[rc, 0], by - span) - by + span
                y1 = min(rects[rc, 1], by + span) - by + span
                x0, x1 = x0 - bx + span, x1 - bx + span
                ly, lx = log2[y1 - y0 + 1], log2[x1 - x0 + 1]
                blk = table[ly, lx]
                y2, x2 = y1 - (1 << ly) + 1, x1 - (1 << lx) + 1
                for k in range(n_words):
                    bits[k] |= blk[y0, x0, k] | blk[y2, x0, k] | blk[y0, x2, k] | blk[y2, x2, k]
        base = bx - (bx & 63)
        key = by * n_xw + (bx >> 6)
        col = np.uint64(bx & 63)
        total = 0.0
        for k in range(n_words):
            word = bits[k]
            while word != zero:
                low = word & (~word + one)
                word ^= low
                it = k * 64 + _BIT_INDEX[(low * _DE_BRUIJN) >> np.uint64(58)]
                if it >= n_pair:
                    break
                w = win_of[it]
                if stamp[w] != key:
                    stamp[w] = key
                    row = dead_bits[win_shape[w], win_z[w], by + win_y[w]]
                    o = base + win_x[w]  # bit o + t: the window of cell base + t
                    q, r = o >> 6, np.uint64(o & 63)
                    lo_w = row[q] if 0 <= q < n_xw else zero
                    hi_w = row[q + 1] if 0 <= q + 1 < n_xw else zero
                    if r == zero:
                        dead_word[w] = lo_w
                    else:
                        dead_word[w] = (lo_w >> r) | (hi_w << (np.uint64(64) - r))
                if (dead_word[w] >> col) & one:
                    continue
                total += p_low[it]
        if total > 0:
            out[b] = _round32(total * (1.0 + margin), False)


@njit(nogil=True, cache=True)
def slide_blocks(lo, hi, src, w, lower, wrap, out):  # pragma: no cover - compiled
    """Items ``lo..hi-1`` of the running extreme along the middle axis of ``src`` (``(no, n,
    ni)``): ``out[o, i, :] = min`` (``lower``) or ``max`` of ``src[o, i + t, :]`` over t in
    0..w-1, the rows beyond the end 0 (``wrap`` False) or wrapping (True; w <= n), by van
    Herk / Gil-Werman (item = (o, block b of w rows): the suffix extremes of block b, then
    the prefix extremes of block b + 1 merged in, about two comparisons per element whatever
    w). Exact: comparisons only, no arithmetic. Items write distinct rows of ``out``,
    so the ranges can run on any threads.

    Parameters
    ----------
    lo, hi : int
        The items: ``o * nb + b`` with nb = ceil(n / w) blocks.
    src, out : numpy.ndarray
        ``(no, n, ni)`` float32, distinct arrays.
    w : int
        The window, 1 <= w (<= n where ``wrap``).
    lower, wrap : bool
        Min (else max); wrapping rows (else 0 beyond the end).
    """
    no, n, ni = src.shape
    nb = (n + w - 1) // w
    run = np.empty(ni, np.float32)
    zero = np.float32(0.0)
    for item in range(lo, hi):
        o = item // nb
        b = item % nb
        i0 = b * w
        i1 = min(i0 + w, n)
        # the suffix extremes of block b's rows i0..i1-1
        for x in range(ni):
            out[o, i1 - 1, x] = src[o, i1 - 1, x]
        for i in range(i1 - 2, i0 - 1, -1):
            for x in range(ni):
                if lower:
                    out[o, i, x] = min(src[o, i, x], out[o, i + 1, x])
                else:
                    out[o, i, x] = max(src[o, i, x], out[o, i + 1, x])
        # the window of row i0 + t is the suffix from i0 + t, rows i1..i0+w-1 (a last block
        # cut by the end: every window of the block holds them) and rows i0+w..i0+w+t-1
        has_run = False
        for t in range(0, i1 - i0):
            first = i1 if t == 0 else i0 + w + t - 1
            for j in range(first, i0 + w + t):
                jj = j
                if jj >= n:
                    jj = jj - n if wrap else -1
                for x in range(ni):
                    val = src[o, jj, x] if jj >= 0 else zero
                    if not has_run:
                        run[x] = val
                    elif lower:
                        run[x] = min(run[x], val)
                    else:
                        run[x] = max(run[x], val)
                has_run = True
            if has_run:
                for x in range(ni):
                    if lower:
                        out[o, i0 + t, x] = min(out[o, i0 + t, x], run[x])
                    else:
                        out[o, i0 + t, x] = max(out[o, i0 + t, x], run[x])


@njit(nogil=True, cache=True)
def slide_rows(lo, hi, src, w, lower, wrap, out):  # pragma: no cover - compiled
    """Rows ``lo..hi-1`` of the running extreme along the last axis of ``src`` (``(no, n)``):
    :func:`slide_blocks` with one element per row, by van Herk / Gil-Werman on the row
    extended by w - 1 elements (0 or wrapped): ``out[i] = ext(h[i], g[i + w - 1])`` with h
    the suffix and g the prefix extremes within blocks of w. Exact (comparisons only)."""
    no, n = src.shape
    m = n + w - 1
    e = np.empty(m, np.float32)
    g = np.empty(m, np.float32)
    h = np.empty(m, np.float32)
    for o in range(lo, hi):
        for i in range(n):
            e[i] = src[o, i]
        for i in range(n, m):
            e[i] = src[o, i - n] if wrap else np.float32(0.0)
        for i in range(m):
            if i % w == 0:
                g[i] = e[i]
            elif lower:
                g[i] = min(g[i - 1], e[i])
            else:
                g[i] = max(g[i - 1], e[i])
        for i in range(m - 1, -1, -1):
            if i == m - 1 or (i + 1) % w == 0:
                h[i] = e[i]
            elif lower:
                h[i] = min(h[i + 1], e[i])
            else:
                h[i] = max(h[i + 1], e[i])
        for i in range(n):
            if lower:
                out[o, i] = min(h[i], g[i + w - 1])
            else:
                out[o, i] = max(h[i], g[i + w - 1])


def slide_axis(a: np.ndarray, w: int, axis: int, lower: bool, wrap: bool,
               out: np.ndarray | None = None) -> np.ndarray:
    """``out[i] = min`` (``lower``) or ``max`` of ``a[i], ..., a[i + w - 1]`` along ``axis``
    of a float32 array: beyond the end 0 (``wrap`` False) or wrapping (True; a width of at
    least the axis' length is the whole axis), by :func:`slide_blocks` on every CPU
    (:func:`run_split`). ``a`` itself is returned for w = 1.

    Parameters
    ----------
    a : numpy.ndarray
        C-contiguous float32.
    w : int
        The window.
    axis : int
        The axis.
    lower, wrap : bool
        Min (else max); wrapping (else 0 beyond the end).
    out : numpy.ndarray, optional
        A float32 array of ``a``'s shape to write (not ``a``).

    Returns
    -------
    numpy.ndarray
        The running extremes (``out`` where given).
    """
    a = np.ascontiguousarray(a, np.float32)
    n = a.shape[axis]
    if w <= 1:
        return a
    if wrap:
        w = min(w, n)
    no = int(np.prod(a.shape[:axis], dtype=np.int64))
    ni = int(np.prod(a.shape[axis + 1:], dtype=np.int64))
    if out is None:
        out = np.empty_like(a)
    src3 = a.reshape(no, n, ni)
    out3 = out.reshape(no, n, ni)
    if ni == 1:  # the last axis: one row at a time
        run_split(slide_rows, no, src3.reshape(no, n), int(w), bool(lower), bool(wrap),
                  out3.reshape(no, n))
        return out
    nb = -(-n // w)
    run_split(slide_blocks, no * nb, src3, int(w), bool(lower), bool(wrap), out3)
    return out
