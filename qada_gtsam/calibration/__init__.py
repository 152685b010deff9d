"""The receiver's parameters from data: ``bench.py`` (``calibrate``: every epoch an unknown pose,
the paper's method, paper or as-built model), ``bias.py`` (the nonlinearity bias of a moving-log
calibration, estimated on a simulated copy of the log; that calibration itself is the smoother
with free intrinsics) and ``parameter_prior.py`` (a datasheet's tolerances as priors). It imports
the smoother, the per-epoch estimator and the shared pieces below."""
