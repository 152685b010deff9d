"""Batch smoothing of a whole log: ``trajectory.py`` (``smooth_trajectory``: the GTSAM graph,
``--solver graph``, and the choice of solver), ``batch_smoother.py`` (the same problem linearized
in numpy batches and solved banded, ``--solver batched``) and ``map_survey.py`` (the LED positions
as variables of that banded system: ``qada survey``, ``--refine-map``); ``leave_one_out.py``
the reference poses of the later solves (each pose without its own epoch's measurement) and
``graph_consider.py`` the graph smoother's consider sensitivities. It imports the per-epoch
estimator (its starts and noise level) and the shared pieces below; not the online trackers, the
calibration or the inertial estimators."""
