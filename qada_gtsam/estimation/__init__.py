"""Estimators on the QADA factors: single pose, self-calibration."""
