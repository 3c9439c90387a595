"""Sound lower and upper bounds on the continuous system's probabilities.

The gridded value is an estimate (every start point of a cell behaves like its centre or like
the cell average). This package computes, for the heading robot (and, in :mod:`.linear`,
linear-Gaussian systems, in :mod:`.unicycle` the differential-drive robot), tables
V_low <= W <= V_up where W is the continuous system's
probability from *every* start point of the cell, by an induction carried on a **sub-box
lattice**: each cell C is split into s x s sub-boxes B (``BoundSettings.subboxes``), and the
bound is kept per sub-box. If V_low,k+1(B') <= W_k+1(x') for every x' in every sub-box B', then

    V_low,k(B) = min_{x in B}  sum_I p_I(u*) min_{B' met from x under I} V_low,k+1(B'),
    u*(C)      = argmax_u  min_{B in C}  (the same sum with u),

is again a lower bound on every x in B under the cell-wise policy u* (induction), and the
table serves V_low(C) = min_{B in C} V_low(B). Keeping the bound per sub-box matters: a bound
kept per cell lets the adversary move the robot anywhere inside its landing cell at every
step (measured: 0.68 / 0.77 of the nominal Omega(0.9) kept at 20 / 40 steps at 0.5 m cells);
per sub-box it can move it only inside a sub-box (0.81 / 0.89 with s = 2).

* **Heading intervals** I: ``n_I`` equal intervals of [0, 2 pi) shared by all actions, with the
  wrapped normal mass p_I(u) = sum_k Phi((b - u + 2 pi k)/sigma) - Phi((a - u + 2 pi k)/sigma)
  rounded down (lower bound; the mass that falls short of 1 counts 0) or up (upper bound).
* **Landing box**: for x in B and theta in I the landing point lies in B + hull(arc_L(I)), the
  exact bounding box of the arc (end points plus the axis extremes inside I), rounded outwards
  rigorously (:func:`_window`). The open sub-boxes it meets, relative to B, are a small window
  (anchor, width): the min (max for V_up) of V over it stands for the interval.
* **Policy and ties**: u* is read by :class:`reach_ros.core.solvers.policy.PolicyPass` from the
  cell's worst sub-box; the sub-box values are the worst over every action within the tie tolerance
  (the rule's candidates), so they hold whichever of them the rule picks.
* **Screening** (``BoundSettings.candidates`` k > 0, even s): every action is first bounded on
  the half lattice (s / 2 sub-boxes per cell and axis, V_{k+1}'s extremes over each of its
  boxes: a bound for every point of the box), and only each cell's k best actions by that
  screening bound (ties to the one best at the step before) are computed on the lattice, each
  tightened by its screening bound. The policy rule chooses among them only (every other
  action is given a cell value below the worst candidate's), so no other action's bound is
  ever needed: the certificate is the same, only the choice of the robust policy is narrowed.
  k = 1 keeps all but about 0.001 of the share of Omega(0.9) that every action keeps
  (docs/benchmarks.md), at a fraction of the cost.
* **Two lattices**: with ``mode: both`` the bound the robust policy follows (V_low for max
  problems, V_up for min problems) runs on the lattice; the other one, which holds for any
  policy (the optimum over every action), runs on the half lattice for an even s. Each is a
  sound bound on its own lattice; the companion is only coarser, so the gap is wider.
* **Swept semantics**: the motion from x in B with theta in I lies in B + hull({0} u arc(I)),
  cut into pieces of one sub-box length. Where a piece's box meets a sub-box that is not
  certainly safe (or leaves the grid), the lower bound charges the interval 0. It does so as
  ``landing part - blocked mass``: since ell <= 1, ``sum_I p_I ell_I clear_I >= sum_I p_I
  ell_I - sum_I p_I (1 - clear_I)``, and intervals whose landing window meets a sub-box with
  V = 0 at every stage (outside ones u continue, or off the grid) are not charged twice. The
  blocked mass is map dependent but stage independent, so it is computed once per solve
  (:meth:`HeadingBoundOperator.blocked_mass`: bit sets of the intervals per offset, OR-ed over
  the unsafe set's border, and prefix sums of the masses rounded up). The upper bound ignores
  blocking (blocking only removes mass).
* **Translation invariance**: on the lattice the operator is one stencil per action over the
  window-extreme arrays ``Vmin_shape`` (``Vmin_shape[b] = min of V over the window anchored at
  b``), applied by a compiled loop over rows (:func:`reach_ros.core.compiled.bound_rows`;
  :func:`reach_ros.core.compiled.candidate_rows` for the screened candidates). The sum runs in
  float32; every term is non-negative, so its round-off is at most gamma_{k+2} relative (k
  terms, each input rounded once), and the lower bound is scaled down and the upper bound up
  by that much (:meth:`HeadingBoundOperator.margin`, about 2e-5 per step at 4 sub-boxes).
* **Classification**: the lower bound uses sub-boxes wholly in the safe set / target
  (:func:`reach_ros.core.regions.cell_classes` ``inner`` on the lattice), the upper bound
  sub-boxes that may meet them (``outer``); the problem's (final, ones, continue) sets are
  taken on each.

What is guaranteed: the continuous heading robot under the model's noise, from every start
point of the cell, following the cell-wise robust policy (:attr:`BoundTables.policy`), has
probability >= V_low (max problems; for min problems the robust policy minimises V_up and
V_low bounds every policy from below). What is not: model error (the real noise, step length
and map).

**The differential-drive robot** (:mod:`.unicycle`, issue 19): the same induction on an
(x, y, yaw) lattice of ``s x s x yaw_subboxes`` sub-boxes per cell (yaw periodic). The noise
is a pair of independent normals (speed, turn rate) whose standard deviations grow with the
command, each cut into intervals of rigorously rounded mass (tails beyond 8 sigma: 0 for
V_low, 1 for V_up; a zero std is a point mass); each (sub-box, interval pair) lands in the box
enclosed from the exact arc (chord v t sinc(omega t / 2) in the direction yaw + omega t / 2,
turn omega t), rounded outwards; swept blocking encloses the arc over time pieces of one
lattice cell. The stencil is per (action, yaw plane), summed over a group of window shapes
at a time on the spans where the action is a candidate
(:func:`reach_ros.core.compiled.shape_planes`), Q and the blocked mass stored as float32
rounded outwards; screening as above on the half lattice (half of each even factor), plus
the cell's previous choice as a candidate; the policy pass runs on the (yaw, y, x) cells
(:func:`.robust.block_reduce` over three axes).

The family: :mod:`.settings` (what is asked, what can be certified, the memory it takes),
:mod:`.heading` (the heading robot's operator), :mod:`.linear` (the linear-Gaussian operator),
:mod:`.unicycle` (the unicycle's), :mod:`.robust` (the robust DP over the stages). This
package exports their public names.
"""

from .heading import HeadingBoundOperator, interval_masses
from .robust import BoundTables, block_reduce, bound_sets, solve_bounds
from .settings import (
    BOUND_MODES,
    BoundError,
    BoundSettings,
    bound_memory_bytes,
    check_bounds,
    check_bounds_system,
)
from .unicycle import UnicycleBoundOperator

__all__ = [
    "BOUND_MODES",
    "BoundError",
    "BoundSettings",
    "BoundTables",
    "HeadingBoundOperator",
    "UnicycleBoundOperator",
    "block_reduce",
    "bound_memory_bytes",
    "bound_sets",
    "check_bounds",
    "check_bounds_system",
    "interval_masses",
    "solve_bounds",
]
