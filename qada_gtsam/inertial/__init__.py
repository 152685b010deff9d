"""Estimators with an IMU: ``preintegration.py`` (GTSAM's preintegrated IMU factors between QADA
epochs, the samples on the receiver's clock), ``graph.py`` (the inertial smoother and online
trackers), ``ekf.py`` (the inertial error-state EKF) and ``extrinsic_calibration.py`` (the IMU's
extrinsic and time offset). It imports the online trackers, the smoother, the per-epoch
estimator, the IMU's data (:mod:`qada_gtsam.imu`) and the shared pieces below."""
