"""The IMU beside the receiver, as data: its file (``spec.py``: Kalibr's keys, the extrinsic, the
time offset), a stream's validation (``validation.py``) and its simulation (``simulation.py``).
It imports the model layer and the logs (:mod:`qada_gtsam.rss_log`) only; the estimators with an
IMU are :mod:`qada_gtsam.inertial`."""
