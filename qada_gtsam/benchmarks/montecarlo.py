"""Monte Carlo throughput: trials per second of the calibration study (estimation and bounds, the
paper's bench at 55 dB) on 1 and on 2 local processes, the same trials each time (process
start-up included; one warm-up trial first, so that neither run pays the first-call costs)."""

from __future__ import annotations

from qada_gtsam.benchmarks.timing import timed
from qada_gtsam.experiments.calibration_study import CalibrationStudy
from qada_gtsam.experiments.comparison import sweep_calibration


def montecarlo(trials: int = 100, *, seed: int = 0, draws: int = 500) -> dict:
    """Trials per second with 1 and 2 processes and the speedup."""
    study = {"bench": CalibrationStudy(trials=trials, seed=seed, moment_draws=draws)}
    methods = ("lsm-weighted",)
    sweep_calibration({"warm-up": CalibrationStudy(trials=1, seed=seed, moment_draws=draws)},
                      methods)
    one, one_s = timed(lambda: sweep_calibration(study, methods, jobs=1))
    two, two_s = timed(lambda: sweep_calibration(study, methods, jobs=2))
    same = one["bench"]["methods"] == two["bench"]["methods"]
    return {"trials": trials, "per_s_1proc": trials / one_s, "per_s_2proc": trials / two_s,
            "speedup_2proc": one_s / two_s, "same_results": bool(same)}
