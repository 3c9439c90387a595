"""Gaussian radial-basis-function LP approximation (paper section 4.2, sampled constraints).

The method, its choices where the paper leaves room, and what accuracy to expect are in
docs/rbf.md. By concept:

* :mod:`.basis` - the Gaussian RBF lattice and its (chunked, separable) evaluation;
* :mod:`.sampling` - scenario states and inputs;
* :mod:`.lp` - the stage LPs (HiGHS models, warm-started across stages);
* :mod:`.fit` - the stage-by-stage fit, :func:`fit_rbf`;
* :mod:`.approximation` - the fitted functions, look-ahead and tables on grids;
* :mod:`.settings` - :class:`RBFSettings`;
* :mod:`.solve` - :func:`solve_rbf`, the table with its metadata.
"""

from ..highs import LPError
from .approximation import FORMS, RBFApproximation, problem_regions
from .basis import GaussianRBF
from .fit import fit_rbf
from .sampling import sample_inputs, sample_states
from .settings import RBFSettings
from .solve import solve_rbf

__all__ = [
    "FORMS",
    "GaussianRBF",
    "LPError",
    "RBFApproximation",
    "RBFSettings",
    "fit_rbf",
    "problem_regions",
    "sample_inputs",
    "sample_states",
    "solve_rbf",
]
