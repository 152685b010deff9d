"""The library side of the commands: a log tracked (``track.py``: every mode, the trackers with an
IMU, the fit test), calibrated (``calibrate.py``) or surveyed (``survey.py``), and what they share
(``common.py``: the modes, the measurement option, a log at its noise level). It imports every
estimator role; the command line (:mod:`qada_gtsam.tools`) calls it and the studies
(:mod:`qada_gtsam.experiments`) run it; it imports neither."""
