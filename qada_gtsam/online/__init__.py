"""The online trackers, fed one message at a time: ``streaming.py`` (``StreamingTracker``: RSS
messages in, each epoch's estimate out as soon as it can be computed), driving ISAM2 and the
fixed-lag smoother (``graph_engine.py``; ``graph_tracker.py``: ``track_online``, a loop over the
streaming tracker) or the error-state EKF on filterpy (``ekf_engine.py``; ``ekf.py``:
``run_ekf``, the same loop); ``engine.py`` what the streaming tracker asks of them,
``incremental.py`` and ``linearized.py`` the graph trackers' solvers, at a flat cost per epoch
(``settle.py``: the first second after a start solved to convergence), ``update_clock.py`` each
update's wall and CPU time. It imports the per-epoch estimator (starts, the start gate, the noise
level) and the shared pieces below; not the smoother."""
