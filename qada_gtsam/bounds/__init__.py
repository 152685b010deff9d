"""CRB and MCRB of the QADA estimators (paper section 3.2): the problem (``problem.py``), the
normalized differences' bounds (``normdiff_bounds.py``) and the raw RSS's (``rss_bounds.py``);
the CRB of a map survey (``survey_bound.py``, issue 28). It imports the model, the graphs' RSS
variables, and the per-epoch estimator and the calibration for the pseudo-true parameters (the
estimator's solve on the expected data), and the survey's problem and linearization."""

from qada_gtsam.bounds.normdiff_bounds import Bounds, compute_bounds
from qada_gtsam.bounds.problem import BoundProblem

__all__ = ["BoundProblem", "Bounds", "compute_bounds"]
