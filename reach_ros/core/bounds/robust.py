"""The robust DP of the sound bounds: V_low (and V_up) stage by stage with the robust policy.

:func:`solve_bounds` classifies the lattice's sub-boxes (inner / outer of the safe set and the
target), builds the system's operator, and runs the stages from N down to 0; each stage bounds
the actions (screened on the half lattice where asked), picks the robust policy with the one
policy rule, and reduces the sub-box values to cell values.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..compiled import (
    first_best,
    rank_candidates,
    run_split,
    screened_cells,
    screened_planes,
)
from ..grid import Grid
from ..problems import Problem
from ..regions import Region, cell_classes
from ..solvers.instance import ContinuousInstance
from ..solvers.policy import PolicyPass
from ..systems import HeadingRobot, Unicycle
from .heading import HeadingBoundOperator
from .linear import LinearBoundOperator
from .settings import BoundSettings, check_bounds
from .unicycle import UnicycleBoundOperator

__all__ = ["BoundTables", "block_reduce", "bound_sets", "solve_bounds"]


def block_reduce(a: np.ndarray, factor, reduce) -> np.ndarray:
    """Reduce the last axes of ``a`` over blocks (lattice -> cells): ``factor x factor``
    blocks of the last two axes for an int, or one factor per trailing axis for a tuple
    (``(f_yaw, f, f)`` on an (x, y, yaw) lattice laid out (yaw, y, x)).

    Parameters
    ----------
    a : ndarray (..., f_1 n_1, ..., f_k n_k)
        Values on the lattice.
    factor : int or tuple of int
        Lattice cells per table cell along each of the last two (or k) axes.
    reduce : callable
        ``numpy.min``, ``numpy.max``, ``numpy.any`` or ``numpy.all``.

    Returns
    -------
    ndarray (..., n_1, ..., n_k)
        The reduction over each cell's lattice cells.
    """
    factors = (int(factor),) * 2 if np.ndim(factor) == 0 else tuple(int(f) for f in factor)
    if all(f == 1 for f in factors):
        return a
    pair = {np.min: np.minimum, np.max: np.maximum, np.any: np.logical_or,
            np.all: np.logical_and}[reduce]
    k = len(factors)
    lead = (slice(None),) * (a.ndim - k)
    out = a[lead + tuple(slice(None, None, f) for f in factors)].copy()
    for offs in np.ndindex(*factors):
        if any(offs):
            pair(out, a[lead + tuple(slice(o, None, f) for o, f in zip(offs, factors))],
                 out=out)
    return out


def bound_sets(problem: Problem, safe_region: Region, target_region: Region, grid: Grid
               ) -> tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...], np.ndarray]:
    """The problem's (final, ones, continue) on the certain cells (lower bound) and on the
    possible ones (upper bound), and the certainly safe mask that swept motions must keep.

    Parameters
    ----------
    problem : Problem
        The problem.
    safe_region, target_region : Region
        The continuous safe set and target.
    grid : Grid
        The grid they are classified on (:func:`reach_ros.core.regions.cell_classes`).

    Returns
    -------
    lower : tuple of ndarray
        (final, ones, continue) for the lower bound.
    upper : tuple of ndarray
        The same for the upper bound.
    safe_low : ndarray of bool
        Cells wholly inside the safe set.
    """
    safe_in, safe_out = cell_classes(safe_region, grid)
    target_in, target_out = cell_classes(target_region, grid)
    return (problem.sets(safe_in, target_in), problem.sets(safe_out, target_out), safe_in)


def _half_operator(op: HeadingBoundOperator | LinearBoundOperator | UnicycleBoundOperator,
                   grid: Grid, settings: BoundSettings,
                   screen_factors: tuple[int, int] | None = None
                   ) -> HeadingBoundOperator | UnicycleBoundOperator | None:
    """The operator on the half lattice, which carries the companion bound and screens the
    actions (module docstring, "Two lattices"), or None (both bounds on the lattice, every
    action computed there) for an odd ``subboxes`` or a linear-Gaussian system. For the
    unicycle: half of each even factor (x and y, yaw; an odd one becomes 1), None where the
    lattice is the cell grid itself; ``screen_factors`` (x and y, yaw) chooses another
    (each a divisor of the lattice's)."""
    s = settings.subboxes
    if isinstance(op, UnicycleBoundOperator):
        s_half = s // 2 if s % 2 == 0 else 1
        z = settings.yaw_subboxes
        z_half = z // 2 if z % 2 == 0 else 1
        if screen_factors is not None:
            s_half, z_half = (int(x) for x in screen_factors)
            if s % s_half or z % z_half:
                raise ValueError(f"screen factors {screen_factors} must divide ({s}, {z})")
        if s == 1 and z == 1:
            return None
        return UnicycleBoundOperator.build(op.robot, grid, BoundSettings(
            s_half, settings.intervals, 0, z_half))
    if not isinstance(op, HeadingBoundOperator) or s % 2:
        return None
    return HeadingBoundOperator.build(op.robot, grid,
                                      BoundSettings(s // 2, settings.intervals, 0))


@dataclass
class _BoundStep:
    """One bound's DP step on its lattice: V_{k+1} -> the cell Q the policy rule reads and
    the lattice values of V_k before the problem's sets are applied.

    Without a ``screen`` operator, or for a bound that holds for any policy (the optimum
    over every action), every action is computed on the lattice (:meth:`HeadingBoundOperator.
    q_values`, then :func:`reach_ros.core.compiled.screened_cells` with every action a
    candidate). With one, every action is bounded on the half lattice first (the screen,
    from V_{k+1}'s extremes over each of its boxes), and only each cell's ``k`` best actions
    by the worst screening bound over the cell are computed on the lattice, each tightened by
    its screening bound; the policy rule chooses among them only."""

    op: HeadingBoundOperator | LinearBoundOperator | UnicycleBoundOperator
    screen: HeadingBoundOperator | UnicycleBoundOperator | None
    lower: bool
    blocked: np.ndarray | None
    screen_blocked: np.ndarray | None
    f: int | tuple[int, int, int]
    k: int
    maximise: bool
    tie_tol: float
    lattice_cont: np.ndarray
    cont: np.ndarray

    def __call__(self, v: np.ndarray, policy: bool, robust: bool,
                 previous: np.ndarray | None = None) -> tuple[np.ndarray | None, np.ndarray]:
        """``(cq, best)``: ``cq`` (m, *cells) the worst bound per action over each cell's
        continuing lattice cells (None unless ``policy``); ``best`` the lattice value, the
        worst over the actions the policy rule may pick (``robust``) or the optimum over
        every action. A screened step ranks the actions by their screening bound, ties broken
        by ``previous`` (the cell Q of the step before)."""
        sign = 1.0 if self.maximise else -1.0
        cells = self.cont.shape
        cq = np.empty((self.op.n_actions, *cells)) if policy else None
        if isinstance(self.op, UnicycleBoundOperator):  # (x, y, yaw)
            return self._planes(v, policy, robust, previous, sign, cells, cq)
        if self.screen is None or not robust:
            q = self.op.q_values(v, self.lower, self.blocked)
            best = np.empty(q.shape[1:])
            if policy:  # every action a candidate
                every = np.broadcast_to(np.arange(len(q))[:, None, None], (len(q), *cells))
                run_split(screened_cells, cells[0], np.ascontiguousarray(every), q,
                          self.lattice_cont, self.cont, self.f, sign, self.tie_tol, cq, best)
            if not robust:  # a bound that holds for any policy: the optimum over actions
                best = q.max(axis=0) if self.maximise else q.min(axis=0)
            return cq, best
        g = self.f // self.screen.settings.subboxes
        screen = self.screen.q_values(block_reduce(v, g, np.min if self.lower else np.max),
                                      self.lower, self.screen_blocked)
        cand = np.empty((self.k, *cells), np.int64)
        run_split(rank_candidates, cells[0], screen, self.f // g, sign,
                  np.zeros((0, 0, 0)) if previous is None else previous, cand)
        fine = self.op.candidate_values(v, self.lower, self.blocked, cand, screen, g)
        best = np.empty(fine.shape[1:])
        run_split(screened_cells, cells[0], cand, fine, self.lattice_cont, self.cont, self.f,
                  sign, self.tie_tol, cq, best)
        return cq, best

    def _planes(self, v: np.ndarray, policy: bool, robust: bool, previous: np.ndarray | None,
                sign: float, cells: tuple[int, ...], cq: np.ndarray | None
                ) -> tuple[np.ndarray | None, np.ndarray]:
        """The unicycle's step (:meth:`__call__` on the (yaw, y, x) lattice): every action
        on the lattice for a bound that holds for any policy (or without a screen), else the
        screen on the half lattice, each cell's ``k`` best by its worst screening bound, and
        only those on the lattice (:meth:`UnicycleBoundOperator.candidate_values`)."""
        op, m = self.op, self.op.n_actions
        fz, f = self.f[0], self.f[1]
        if not robust:
            q = op.q_values(v, self.lower, self.blocked)
            best = q.max(axis=0) if self.maximise else q.min(axis=0)
            if policy:
                every = np.ascontiguousarray(np.broadcast_to(
                    np.arange(m).reshape(m, 1, 1, 1), (m, *cells)))
                run_split(screened_planes, cells[0] * cells[1], every, q, self.lattice_cont,
                          self.cont, fz, f, sign, self.tie_tol, cq,
                          np.empty(q.shape[1:], np.float32))
            return cq, best
        if self.screen is None:
            cand = np.ascontiguousarray(np.broadcast_to(np.arange(m).reshape(m, 1, 1, 1),
                                                        (m, *cells)))
            fine = op.candidate_values(v, self.lower, self.blocked, cand)
        else:
            hz, h = self.screen.settings.yaw_subboxes, self.screen.settings.subboxes
            ratio = (fz // hz, f // h)
            coarse = block_reduce(v, (ratio[0], ratio[1], ratio[1]),
                                  np.min if self.lower else np.max)
            screen = self.screen.q_values(coarse, self.lower, self.screen_blocked)
            # each action's worst screening bound over the cell's boxes ranks it
            worst = block_reduce(screen, (hz, h, h), np.min if sign > 0 else np.max)
            flat = np.ascontiguousarray(worst, np.float64).reshape(m, cells[0] * cells[1],
                                                                   cells[2])
            prev = (np.zeros((0, 0, 0)) if previous is None else
                    np.ascontiguousarray(previous).reshape(m, cells[0] * cells[1], cells[2]))
            # the k best by the screen and the action the cell took at the step after (its
            # previous choice: the policy seldom changes from one step to the next, and a
            # screen that is vacuous somewhere ranks nothing); where that choice is among the
            # k best already, the extra slot repeats the best (the product computes each
            # action once per cell, so a repeat costs nothing there)
            sticky = previous is not None and self.k < m
            cand = np.empty((self.k, cells[0] * cells[1], cells[2]), np.int64)
            run_split(rank_candidates, cells[0] * cells[1], flat, 1, sign, prev, cand)
            cand = cand.reshape(self.k, *cells)
            if sticky:
                last = first_best(previous, sign)
                missing = ~(cand == last[None]).any(axis=0)
                cand = np.concatenate([cand, np.where(missing, last, cand[0])[None]])
            del flat, worst
            fine = op.candidate_values(v, self.lower, self.blocked, cand, screen, ratio)
            del screen
        if cq is None:
            cq = np.empty((m, *cells))
        best = np.empty(fine.shape[1:], np.float32)
        run_split(screened_planes, cells[0] * cells[1], cand, fine, self.lattice_cont,
                  self.cont, fz, f, sign, self.tie_tol, cq, best)
        return (cq if policy else None), best


@dataclass
class _Bound:
    """One bound of the robust DP on its lattice (``f`` sub-boxes per cell and axis): its
    (final, ones, continue) sets there, its lattice values and its table."""

    lower: bool
    f: int | tuple[int, int, int]
    final: np.ndarray
    ones: np.ndarray
    cont: np.ndarray
    table: np.ndarray
    v: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.v = self.final.astype(float)
        self.table[-1] = self._cells(self.v)

    def update(self, k: int, best: np.ndarray) -> None:
        """V_k on the lattice from the step's ``best``, and its cell table row."""
        self.v = np.where(self.ones, 1.0, np.where(self.cont, np.clip(best, 0.0, 1.0), 0.0))
        self.table[k] = self._cells(self.v)

    def _cells(self, v: np.ndarray) -> np.ndarray:
        """The table's cell value: the worst (lower) or best (upper) over its lattice."""
        return block_reduce(v, self.f, np.min if self.lower else np.max)


@dataclass
class BoundTables:
    """``values_lower``/``values_upper`` (N + 1, *grid.shape) (upper None for ``lower`` only),
    and the robust ``policy`` (N, *grid.shape): it maximises V_low (max problems) or
    minimises V_up (min problems; V_low for ``lower`` only)."""

    values_lower: np.ndarray
    values_upper: np.ndarray | None
    policy: np.ndarray
    info: dict


def solve_bounds(
    instance: ContinuousInstance,
    path: str = "landing",
    settings: BoundSettings | None = None,
    mode: str = "both",
    operator: HeadingBoundOperator | LinearBoundOperator | None = None,
    memory: int | None = None,
    tie_tol: float = 1e-12,
    screen_factors: tuple[int, int] | None = None,
) -> BoundTables:
    """Robust DP for V_low and V_up, for all six problems.

    ``V_low,N = 1`` on the cells wholly in the final set; ``V_low,k = 1_ones + 1_cont *
    opt_u Q_low`` with the certain cell classes, and the same for V_up with the possible ones.
    The policy is read by :class:`reach_ros.core.solvers.policy.PolicyPass` (the package's one
    tie-breaking rule) from Q_low (max problems) or Q_up (min problems), and the bound the
    policy guarantees is the value of the action it takes, not the optimum within the tie
    tolerance. That bound runs on the lattice, its actions screened on the half lattice
    (``settings.candidates``); the other bound of ``both`` runs on the half lattice for an
    even ``settings.subboxes`` (module docstring, "Screening" and "Two lattices"). Every
    step is sequential; its compiled loops use every CPU (:func:`reach_ros.core.compiled.
    run_split`).

    Parameters
    ----------
    instance : ContinuousInstance
        The problem; the system (the heading robot or a linear-Gaussian model: others raise
        :class:`BoundError`); the continuous safe set and target, classified conservatively
        per cell; the grid of the tables; N.
    path : str
        ``landing`` or ``swept`` path semantics.
    settings : BoundSettings, optional
        Sub-boxes and heading intervals.
    mode : str
        ``lower`` (V_low only) or ``both``.
    operator : HeadingBoundOperator, optional
        A prebuilt operator for this robot, grid and ``settings`` (the half lattice's is
        built here).
    memory : int, optional
        Bytes available (default: measured).
    tie_tol : float
        Tie tolerance of the policy rule.
    screen_factors : tuple of int, optional
        The unicycle: the screen's sub-boxes per cell (x and y, yaw), default half of each
        even factor of the lattice (measurements of the choice, docs/benchmarks.md).

    Returns
    -------
    BoundTables
        V_low, V_up (or None) and the robust policy.

    Raises
    ------
    BoundError
        A system that cannot be certified, a mode outside :data:`BOUND_MODES` or ``none``,
        or an estimated memory need above 70 % of the available memory (before any work).
    """
    prob, system, grid, horizon = instance.problem, instance.system, instance.grid, instance.horizon
    safe_region, target_region = instance.safe_region, instance.target_region
    settings = settings or BoundSettings()
    robot, need = check_bounds(system, grid, horizon, settings, path, mode, memory,
                               prob.maximise)
    both = mode == "both"
    if operator is not None:
        op = operator
    elif isinstance(robot, Unicycle):
        op = UnicycleBoundOperator.build(robot, grid, settings)
    elif isinstance(robot, HeadingRobot):
        op = HeadingBoundOperator.build(robot, grid, settings)
    else:
        op = LinearBoundOperator.build(robot, grid, settings)
    half = _half_operator(op, grid, settings, screen_factors)
    k_cand = settings.candidates
    screen = half if half is not None and 0 < k_cand < op.n_actions else None
    # the policy is read from the lower bound (max problems, or lower only) or the upper
    # bound (min problems with both): that bound runs on the lattice, screened where a screen
    # exists; the companion bound holds for any policy and runs on the screen's half lattice
    by_lower = prob.maximise or not both
    robust = prob.maximise == by_lower  # the policy's bound holds under the policy itself
    f = settings.subboxes if grid.ndim == 2 else settings.factors(grid)[::-1]
    comp_op = half if half is not None else op
    comp_f = (f if half is None else half.settings.subboxes if grid.ndim == 2
              else half.settings.factors(grid)[::-1])
    sets: dict[int, tuple] = {}

    def sets_on(factor: int) -> tuple:
        """:func:`bound_sets` on the lattice of ``factor`` sub-boxes per cell, once."""
        if factor not in sets:
            lattice_op = op if factor == f else comp_op
            sets[factor] = bound_sets(prob, safe_region, target_region, lattice_op.grid)
        return sets[factor]

    lat = {True: f if by_lower else comp_f, False: comp_f if by_lower else f}
    low = _Bound(True, lat[True], *sets_on(lat[True])[0], np.empty((horizon + 1, *grid.shape)))
    up = (_Bound(False, lat[False], *sets_on(lat[False])[1],
                 np.empty((horizon + 1, *grid.shape))) if both else None)
    pol = low if by_lower else up
    pol_cont = np.ascontiguousarray(block_reduce(pol.cont, f, np.any))
    policies = PolicyPass(horizon, pol_cont, prob.maximise, tie_tol)

    def blocked_on(factor: int) -> np.ndarray | None:
        """The lower bound's blocked mass on the lattice of ``factor`` (swept semantics)."""
        if path != "swept":
            return None
        (_, ones_s, cont_s), _, safe_s = sets_on(factor)
        return (op if factor == f else comp_op).blocked_mass(safe_s, ones_s | cont_s)

    def screen_blocked() -> np.ndarray | None:
        """The screen's blocked mass: its safe and live boxes are those whose every lattice
        cell is, so a box dead here holds a lattice cell where V_{k+1} is 0, and the
        screen's input, the minimum over the box, is 0 there (what the blocked mass's
        "window holds a dead cell: not charged" needs). The half lattice's own classes would
        not do: a box neither wholly in the target nor wholly safe is dead on its own, yet
        where the target reaches into the unsafe set its lattice cells can all be live (in
        the target, V = 1, or safe and continuing) and the screen would skip charging pairs
        that its input does not zero (optimistic)."""
        if path != "swept":
            return None
        (_, ones_s, cont_s), _, safe_s = sets_on(f)
        ratio = (tuple(a // b for a, b in zip(f, comp_f)) if grid.ndim == 3
                 else f // comp_f)
        return comp_op.blocked_mass(block_reduce(safe_s, ratio, np.all),
                                    block_reduce(ones_s | cont_s, ratio, np.all))

    def step(bound: _Bound) -> _BoundStep:
        fine = bound.f == f
        screened = fine and screen is not None and robust and bound is pol
        lower = bound.lower
        return _BoundStep(op if fine else comp_op, screen if screened else None, lower,
                          blocked_on(bound.f) if lower else None,
                          screen_blocked() if screened and lower else None, bound.f,
                          settings.candidates,
                          prob.maximise, tie_tol, np.ascontiguousarray(pol.cont), pol_cont)

    low_step = step(low)
    up_step = step(up) if both else None
    other, other_step = (up, up_step) if by_lower else (low, low_step)
    pol_step = low_step if by_lower else up_step
    previous = None
    for k in range(horizon - 1, -1, -1):
        cq, best = pol_step(pol.v, True, robust, previous)
        policies.push(cq)
        pol.update(k, best)
        if both:
            other.update(k, other_step(other.v, False, False)[1])
        previous = cq
    # the last pass only breaks the ties of mu_0 (whichever it picks, V_0 holds): the
    # unicycle's stays screened, the 2-D one computes every action
    further = (pol_step(pol.v, True, robust and grid.ndim == 3, previous)[0]
               if horizon else None)
    policy = policies.finish(further)
    info = {"subboxes": settings.subboxes, "intervals": settings.intervals,
            "candidates": settings.candidates if screen is not None else 0,
            "companion_subboxes": (comp_f if np.ndim(comp_f) == 0 else comp_f[-1])
            if both else None, "yaw_subboxes": settings.yaw_subboxes if grid.ndim == 3 else None,
            "path": path,
            "mode": mode, "memory_estimate_bytes": need, "columns": int(len(op.columns)),
            "shapes": [list(s) for s in op.shapes]}
    return BoundTables(low.table, up.table if both else None, policy, info)
