"""The IMU beside the QADA: its file (Kalibr's keys, the extrinsic, the time offset) and its
simulation."""
