"""``qada montecarlo calibration`` and ``qada bound calibration`` on the paper's bench (section 4.1)."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import ClassVar

import numpy as np

from qada_gtsam.baselines.bas_calibration import bas_calibrate
from qada_gtsam.bounds import BoundProblem, compute_bounds
from qada_gtsam.estimation.calibration import calibrate
from qada_gtsam.experiments.summary import METHODS, ErrorAndBounds, Failures, StudySettings
from qada_gtsam.model.observation import snr_db
from qada_gtsam.scenarios import load_scenario
from qada_gtsam.simulation import simulate_observations, simulated_epochs

NOISE_FREE_STD = 1e-30


@dataclass(frozen=True)
class CalibrationStudy(StudySettings):
    """Settings (paper section 4.1 defaults: NL = 25, NT = 4, theta_beta = pi/9)."""

    allowed_methods: ClassVar[tuple[str, ...]] = (*METHODS, "bas")

    snr_db: float = 55.0
    leds_per_side: int = 5
    poses: int = 4
    tilt_deg: float = 20.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.poses < 2 or self.leds_per_side < 2:
            raise ValueError("need poses >= 2 and leds_per_side >= 2")
        if not 0.0 <= self.tilt_deg < 90.0:
            raise ValueError(f"tilt must lie in [0, 90) degrees, got {self.tilt_deg}")


def trial_generators(seed: int, trial: int) -> tuple[np.random.Generator, np.random.Generator]:
    """Independent streams for the simulation and the bounds' moments of one trial: the same
    draws whatever the method, the order or the process that runs the trial."""
    return np.random.default_rng([seed, trial, 0]), np.random.default_rng([seed, trial, 1])


def _estimate_intrinsics(method: str, epochs: list, design) -> tuple[np.ndarray, list[int], bool] | str:
    """Intrinsics, used epochs and the weak-observability flag, or the reason of a failure."""
    if method == "bas":
        baseline = bas_calibrate(epochs, design)
        if not baseline.ok:
            return baseline.reason
        return baseline.intrinsics.as_vector(), baseline.used_epochs, False
    try:
        result = calibrate(epochs, design, weighting=METHODS[method])
    except ValueError as exc:
        return f"infeasible: {str(exc).split(';')[0]}"
    if not result.converged:
        return result.reason
    return (result.intrinsics.as_vector(), result.used_epochs,
            bool(result.observability.poorly_observable))


def run_calibration_study(study: CalibrationStudy, *, estimate: bool = True,
                          progress: Callable[[int], None] | None = None) -> dict:
    """Calibrate on ``trials`` random draws and compute the bounds for the same draws.

    Returns the JSON layout of issue 3: ``{"km": {"rmse", "rmcrb", "rcrb", ...}, "h": {...}}``
    (``km`` = norm of the 2-vector error; ``rmse`` only with ``estimate``), plus ``trials``,
    ``failures`` (counted by reason, never averaged in), ``poorly_observable_trials`` (converged
    estimates that the observability diagnostic flags; they are averaged in), the mean received
    SNR and timings.
    """
    bench = load_scenario("paper_bench")
    leds = bench.led_map(study.leds_per_side)
    truth = bench.receiver.intrinsics
    design = bench.receiver.with_intrinsics(bench.design_intrinsics)
    noise = NOISE_FREE_STD if study.noise_free else bench.noise_std(study.snr_db)
    km, h = ErrorAndBounds(), ErrorAndBounds()
    failures = Failures()
    snrs, relative_errors = [], []
    poorly_observable = 0
    timings = {"estimate_s": 0.0, "bounds_s": 0.0}
    for trial in range(study.trials):
        rng, bound_rng = trial_generators(study.seed, trial)
        rotation, translation = bench.sample_poses(rng, count=study.poses,
                                                   tilt_rad=np.radians(study.tilt_deg))
        sim = simulate_observations(rotation, translation, leds, bench.receiver, truth, noise, rng)
        epochs = simulated_epochs(sim, leds, design, noise)
        used = list(range(study.poses))
        if estimate:
            start = time.perf_counter()
            outcome = _estimate_intrinsics(study.method, epochs, design)
            timings["estimate_s"] += time.perf_counter() - start
            if isinstance(outcome, str):
                failures.add(outcome)
                continue
            estimate_k, used, weak = outcome
            error = estimate_k - truth.as_vector()
            km.squared_errors.append(float(error[:2] @ error[:2]))
            h.squared_errors.append(float(error[2] ** 2))
            relative_errors.append(float(np.max(np.abs(error) / truth.h)))
            poorly_observable += weak
        if study.noise_free:
            continue
        start = time.perf_counter()
        problem = BoundProblem(rotation[used], translation[used], truth.as_vector(), leds,
                               bench.receiver, sim.usable[used], True)
        bounds = compute_bounds(problem, noise, bound_rng, draws=study.moment_draws,
                                exact=study.exact_bounds)
        timings["bounds_s"] += time.perf_counter() - start
        snrs.append(bounds.mean_snr)
        for name, matrix in bounds.named().items():
            km.add_bound(name, matrix[0, 0] + matrix[1, 1])
            h.add_bound(name, matrix[2, 2])
        if progress:
            progress(trial + 1)
    out = {"km": km.to_dict(estimate), "h": h.to_dict(estimate), "settings": asdict(study),
           "trials": study.trials, "failures": failures.to_dict(),
           "mean_received_snr_db": float(snr_db(np.mean(snrs))) if snrs else None,
           "timings": timings}
    if estimate:
        out["max_relative_error"] = max(relative_errors) if relative_errors else None
        out["poorly_observable_trials"] = poorly_observable
    return out
