"""``qada montecarlo calibration`` and ``qada bound calibration`` on the paper's bench (section 4.1)."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

from qada_gtsam.baselines.bas_calibration import bas_calibrate
from qada_gtsam.bounds import BoundProblem, Bounds, compute_bounds
from qada_gtsam.config import ReceiverSpec
from qada_gtsam.epoch import EpochObservation
from qada_gtsam.estimation.calibration import MIN_LEDS_PER_POSE, calibrate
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
        if self.method == "pnp":
            raise ValueError("pnp estimates poses, not intrinsics: the camera-calibration baseline "
                             "is --method bas")
        super().__post_init__()
        if self.poses < 2 or self.leds_per_side < 2:
            raise ValueError("need poses >= 2 and leds_per_side >= 2")
        if not 0.0 <= self.tilt_deg < 90.0:
            raise ValueError(f"tilt must lie in [0, 90) degrees, got {self.tilt_deg}")


@dataclass(frozen=True)
class CalibrationTrial:
    """One draw: per method the intrinsics error ``[um, vm, h]`` (m) or the reason it failed."""

    errors: dict[str, NDArray[np.float64] | str]
    weak: dict[str, bool]
    bounds: Bounds | None
    estimate_seconds: float
    bounds_seconds: float


def trial_generators(seed: int, trial: int) -> tuple[np.random.Generator, np.random.Generator]:
    """Independent streams for the simulation and the bounds' moments of one trial: the same
    draws whatever the method, the order or the process that runs the trial."""
    return np.random.default_rng([seed, trial, 0]), np.random.default_rng([seed, trial, 1])


def _estimate_intrinsics(method: str, epochs: list[EpochObservation], design: ReceiverSpec
                         ) -> tuple[NDArray[np.float64], bool] | str:
    """Intrinsics and the weak-observability flag, or the reason of a failure."""
    if method == "bas":
        baseline = bas_calibrate(epochs, design)
        return (baseline.intrinsics.as_vector(), False) if baseline.ok else baseline.reason
    try:
        result = calibrate(epochs, design, weighting=METHODS[method])
    except ValueError as exc:
        return f"infeasible: {str(exc).split(';')[0]}"
    if not result.converged:
        return result.reason
    return result.intrinsics.as_vector(), bool(result.observability.poorly_observable)


def calibration_trials(study: CalibrationStudy, methods: Sequence[str], *, estimate: bool = True,
                       bounds: bool = True, trials: range | None = None
                       ) -> Iterator[CalibrationTrial]:
    """Simulate the study's draws and run every method on each (same draws for all).

    ``trials`` selects a range of the study's trials (default: all); each trial has its own
    random streams, so any split gives the same trials.
    """
    bench = load_scenario("paper_bench")
    leds = bench.led_map(study.leds_per_side)
    truth = bench.receiver.intrinsics
    design = bench.receiver.with_intrinsics(bench.design_intrinsics)
    noise = NOISE_FREE_STD if study.noise_free else bench.noise_std(study.snr_db)
    for trial in trials if trials is not None else range(study.trials):
        rng, bound_rng = trial_generators(study.seed, trial)
        rotation, translation = bench.sample_poses(rng, count=study.poses,
                                                   tilt_rad=np.radians(study.tilt_deg))
        sim = simulate_observations(rotation, translation, leds, bench.receiver, truth, noise, rng)
        epochs = simulated_epochs(sim, leds, design, noise)
        errors, weak = {}, {}
        start = time.perf_counter()
        for method in methods if estimate else ():
            outcome = _estimate_intrinsics(method, epochs, design)
            if isinstance(outcome, str):
                errors[method] = outcome
            else:
                errors[method] = outcome[0] - truth.as_vector()
                weak[method] = outcome[1]
        middle = time.perf_counter()
        used = [index for index, epoch in enumerate(epochs) if len(epoch) >= MIN_LEDS_PER_POSE]
        result = None
        if bounds and not study.noise_free and len(used) >= 2:
            problem = BoundProblem(rotation[used], translation[used], truth.as_vector(), leds,
                                   bench.receiver, sim.usable[used], True)
            result = compute_bounds(problem, noise, bound_rng, draws=study.moment_draws,
                                    exact=study.exact_bounds)
        yield CalibrationTrial(errors, weak, result, middle - start, time.perf_counter() - middle)


def add_intrinsics_bounds(km: ErrorAndBounds, h: ErrorAndBounds, bounds: Bounds | None) -> None:
    """Add the intrinsics block of every bound: ``um`` and ``vm`` variances summed for ``km``."""
    if bounds is None:
        return
    for name, matrix in bounds.named().items():
        km.add_bound(name, matrix[0, 0] + matrix[1, 1])
        h.add_bound(name, matrix[2, 2])


def run_calibration_study(study: CalibrationStudy, *, estimate: bool = True,
                          progress: Callable[[int], None] | None = None) -> dict:
    """Calibrate on ``trials`` random draws and compute the bounds for the same draws.

    Returns the JSON layout of issue 3: ``{"km": {"rmse", "rmcrb", "rcrb", ...}, "h": {...}}``
    (``km`` = norm of the 2-vector error; ``rmse`` only with ``estimate``; the bounds over the
    draws the method succeeded on), plus ``trials``, ``failures`` (counted by reason, never averaged
    in), ``poorly_observable_trials`` (converged estimates that the observability diagnostic flags;
    they are averaged in), the mean received SNR and timings.
    """
    km, h = ErrorAndBounds(), ErrorAndBounds()
    failures = Failures()
    snrs, relative_errors = [], []
    weak_count = 0
    timings = {"estimate_s": 0.0, "bounds_s": 0.0}
    truth_h = load_scenario("paper_bench").receiver.intrinsics.h
    for index, trial in enumerate(calibration_trials(study, [study.method], estimate=estimate)):
        timings["estimate_s"] += trial.estimate_seconds
        timings["bounds_s"] += trial.bounds_seconds
        if progress:
            progress(index + 1)
        if estimate:
            error = trial.errors[study.method]
            if isinstance(error, str):
                failures.add(error)
                continue
            km.squared_errors.append(float(error[:2] @ error[:2]))
            h.squared_errors.append(float(error[2] ** 2))
            relative_errors.append(float(np.max(np.abs(error)) / truth_h))
            weak_count += trial.weak[study.method]
        add_intrinsics_bounds(km, h, trial.bounds)
        if trial.bounds is not None:
            snrs.append(trial.bounds.mean_snr)
    out = {"km": km.to_dict(estimate), "h": h.to_dict(estimate), "settings": asdict(study),
           "trials": study.trials, "failures": failures.to_dict(),
           "mean_received_snr_db": float(snr_db(np.mean(snrs))) if snrs else None,
           "timings": timings}
    if estimate:
        out["max_relative_error"] = max(relative_errors) if relative_errors else None
        out["poorly_observable_trials"] = weak_count
    return out
