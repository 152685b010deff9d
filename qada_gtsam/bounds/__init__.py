"""CRB and MCRB of the QADA estimators (paper section 3.2)."""

from qada_gtsam.bounds.normdiff_bounds import Bounds, compute_bounds
from qada_gtsam.bounds.problem import BoundProblem

__all__ = ["BoundProblem", "Bounds", "compute_bounds"]
