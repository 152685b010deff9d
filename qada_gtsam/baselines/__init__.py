"""Camera baselines of the paper (PnP and BAS) through OpenCV, fed by spot centres from eq. 29,
and the paper's dense Gauss-Newton (``dense_gauss_newton.py``) as the calibration's reference. It
imports the model, the per-epoch estimator's closed forms and the calibration."""
