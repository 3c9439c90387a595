"""The solvers of the six problems on a gridded system, sharing one policy rule.

* :mod:`.dp` - dynamic programming (the reference; one pure Bellman step per stage);
* :mod:`.lp` - the paper's stage-wise and joint linear programs, through :mod:`.highs`;
* :mod:`.rbf` - the radial-basis-function LP approximation with sampled constraints;
* :mod:`.blocked` - the DP on blocks with halos, on Dask, for tables that outgrow memory;
* :mod:`.policy` - the one tie-breaking rule every solver reads its policy with;
* :mod:`.crop` - the box of the grid a problem's values can change in;
* :mod:`.settings` - per-solver settings dataclasses, overridable by keyword.

Nothing is imported here, so that reading one solver does not load HiGHS or Dask.
"""

__all__: list[str] = []
