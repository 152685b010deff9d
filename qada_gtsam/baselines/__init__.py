"""Camera baselines of the paper (PnP and BAS) through OpenCV, fed by spot centres from eq. 29."""
