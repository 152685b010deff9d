"""GTSAM graph pieces the estimators share: the Levenberg-Marquardt loop over a factor graph and
the damping rules every batch solver follows (``solver.py``), the RSS measurement's LED gain
variables (``rss_graph.py``) and the factors one epoch adds to a trajectory graph
(``epoch_factors.py``, for the smoother and the online trackers). It imports the model, the
observations and the factors; no estimator."""
