"""The online trackers, fed one epoch at a time: ``graph_tracker.py`` (``track_online``: ISAM2 and
the fixed-lag smoother), ``incremental.py`` and ``linearized.py`` (their solvers, at a flat cost
per epoch; ``settle.py``: the first second after a start solved to convergence), ``ekf.py`` (the
error-state EKF on filterpy) and ``update_clock.py`` (each update's wall and CPU time). It
imports the per-epoch estimator (starts, the start gate) and the shared pieces below; not the
smoother."""
