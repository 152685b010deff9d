"""``qada bench``: speed and scale, each comparison run side by side in one process on the same
data (calibration scaling against the paper's dense solver, pose throughput against OpenCV,
streaming latency, Monte Carlo on 1 and 2 processes). Results are plain dicts for JSON."""
