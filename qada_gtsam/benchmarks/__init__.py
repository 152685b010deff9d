"""``qada bench``: speed and scale, each comparison run side by side in one process on the same
data (calibration scaling against the paper's dense solver, pose throughput against OpenCV,
streaming latency, Monte Carlo on 1 and 2 processes, long logs). Results are plain dicts for
JSON. They import the pipelines, the experiments and the estimators; the long-log benchmark runs
the commands themselves in child processes (:mod:`qada_gtsam.tools.long_log_jobs`) and imports
nothing of the command line."""
