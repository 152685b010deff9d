"""``qada montecarlo calibration`` and ``qada bound calibration`` on the paper's bench (section 4.1)."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, replace
from typing import ClassVar

import gtsam
import numpy as np
from numpy.typing import NDArray

from qada_gtsam.baselines.bas_calibration import bas_calibrate
from qada_gtsam.bounds import BoundProblem, Bounds, compute_bounds
from qada_gtsam.bounds.normdiff_bounds import tangent_offset
from qada_gtsam.bounds.rss_bounds import rss_crb
from qada_gtsam.calibration.bench import MIN_LEDS_PER_POSE, calibrate
from qada_gtsam.config import LedMap, ReceiverSpec
from qada_gtsam.epoch import EpochObservation
from qada_gtsam.epoch_table import epoch_from_rss
from qada_gtsam.experiments.measurement import (
    MeasurementSettings,
    check_measurement_settings,
    rss_settings,
    true_led_map,
)
from qada_gtsam.experiments.receiver_build import ReceiverBuildSettings, check_receiver_build
from qada_gtsam.experiments.summary import METHODS, ErrorAndBounds, Failures, StudySettings
from qada_gtsam.graphs.rss_graph import Measurement, OrderMode
from qada_gtsam.intrinsics import Intrinsics
from qada_gtsam.model.observation import snr_db
from qada_gtsam.model.usability import Usability
from qada_gtsam.scenarios import load_scenario
from qada_gtsam.simulation import simulate_observations, simulated_epochs

NOISE_FREE_STD = 1e-30


@dataclass(frozen=True)
class CalibrationStudy(StudySettings, MeasurementSettings, ReceiverBuildSettings):
    """Settings (paper section 4.1 defaults: NL = 25, NT = 4, theta_beta = pi/9); the
    measurement fields are :class:`~qada_gtsam.experiments.measurement.MeasurementSettings`'s,
    ``power_sigma`` the true LED power fluctuation, the receiver fields
    :class:`~qada_gtsam.experiments.receiver_build.ReceiverBuildSettings`' (a receiver as built;
    with ``model="as-built"`` the gains and the dead cross are estimated and reported too)."""

    allowed_methods: ClassVar[tuple[str, ...]] = (*METHODS, "bas")

    snr_db: float = 55.0
    leds_per_side: int = 5
    poses: int = 4
    tilt_deg: float = 20.0
    power_sigma: float = 0.0

    def __post_init__(self) -> None:
        if self.method == "pnp":
            raise ValueError("pnp estimates poses, not intrinsics: the camera-calibration baseline "
                             "is --method bas")
        super().__post_init__()
        check_measurement_settings(self)
        check_receiver_build(self)
        if self.model == "as-built" and self.method == "bas":
            raise ValueError("the camera-calibration baseline (bas) has the paper's model only")
        if self.poses < 2 or self.leds_per_side < 2:
            raise ValueError("need poses >= 2 and leds_per_side >= 2")
        if not 0.0 <= self.tilt_deg < 90.0:
            raise ValueError(f"tilt must lie in [0, 90) degrees, got {self.tilt_deg}")


@dataclass(frozen=True)
class CalibrationTrial:
    """One draw: per method the parameter error (``[um, vm, h]`` in m, then with the as-built
    model the gains of quadrants 2-4 and the dead cross) or the reason it failed."""

    errors: dict[str, NDArray[np.float64] | str]
    weak: dict[str, bool]
    bounds: Bounds | None
    estimate_seconds: float
    bounds_seconds: float


def trial_generators(seed: int, trial: int) -> tuple[np.random.Generator, np.random.Generator]:
    """Independent streams for the simulation and the bounds' moments of one trial: the same
    draws whatever the method, the order or the process that runs the trial."""
    return np.random.default_rng([seed, trial, 0]), np.random.default_rng([seed, trial, 1])


def _estimate_intrinsics(method: str, epochs: list[EpochObservation], design: ReceiverSpec,
                         study: CalibrationStudy, leds: LedMap
                         ) -> tuple[NDArray[np.float64], bool] | str:
    """Intrinsics and the weak-observability flag, or the reason of a failure."""
    if method == "bas":
        baseline = bas_calibrate(epochs, design)
        return (baseline.intrinsics.as_vector(), False) if baseline.ok else baseline.reason
    try:
        result = calibrate(epochs, design, weighting=METHODS[method],
                           measurement=study.measurement, rss=rss_settings(study), led_map=leds,
                           model=study.model)
    except ValueError as exc:
        return f"infeasible: {str(exc).split(';')[0]}"
    if not result.converged:
        return result.reason
    vector = (result.intrinsics.parameter_vector() if study.model == "as-built"
              else result.intrinsics.as_vector())
    return vector, bool(result.observability.poorly_observable)


def calibration_trials(study: CalibrationStudy, methods: Sequence[str], *, estimate: bool = True,
                       bounds: bool = True, trials: range | None = None
                       ) -> Iterator[CalibrationTrial]:
    """Simulate the study's draws and run every method on each (same draws for all).

    ``trials`` selects a range of the study's trials (default: all); each trial has its own
    random streams, so any split gives the same trials.
    """
    bench = load_scenario("paper_bench")
    build = study.as_built()
    leds = build.luminaires(bench.led_map(study.leds_per_side))
    truth = build.receiver_intrinsics(bench.receiver.intrinsics)
    # the bounds estimate every parameter of the truth's model: the gains and the dead cross of
    # a receiver as built are nuisance parameters of km and h (or of interest, --model as-built)
    bound_vector = (truth.parameter_vector() if study.model == "as-built" or not truth.is_ideal
                    else truth.as_vector())
    true_vector = truth.parameter_vector() if study.model == "as-built" else truth.as_vector()
    design = bench.receiver.with_intrinsics(bench.design_intrinsics)
    noise = NOISE_FREE_STD if study.noise_free else bench.noise_std(study.snr_db)
    for trial in trials if trials is not None else range(study.trials):
        rng, bound_rng = trial_generators(study.seed, trial)
        simulated_leds = true_led_map(leds, study, study.seed, trial)
        rotation, translation = bench.sample_poses(rng, count=study.poses,
                                                   tilt_rad=np.radians(study.tilt_deg))
        sim = simulate_observations(rotation, translation, simulated_leds, bench.receiver, truth,
                                    noise, rng, power_sigma=study.power_sigma)
        epochs = simulated_epochs(sim, leds, design, noise)
        errors, weak = {}, {}
        start = time.perf_counter()
        for method in methods if estimate else ():
            outcome = _estimate_intrinsics(method, epochs, design, study, leds)
            if isinstance(outcome, str):
                errors[method] = outcome
            else:
                errors[method] = outcome[0] - true_vector[:outcome[0].size]
                weak[method] = outcome[1]
        middle = time.perf_counter()
        used = [index for index, epoch in enumerate(epochs) if len(epoch) >= MIN_LEDS_PER_POSE]
        result = None
        if bounds and not study.noise_free and len(used) >= 2:
            problem = BoundProblem(rotation[used], translation[used], bound_vector,
                                   simulated_leds, bench.receiver, sim.usable[used], True)
            result = compute_bounds(problem, noise, bound_rng, draws=study.moment_draws,
                                    exact=study.exact_bounds, power_sigma=study.power_sigma)
            result = _with_rss_bounds(result, problem, noise, study, sim.mean_rss[used],
                                      leds, design)
        yield CalibrationTrial(errors, weak, result, middle - start, time.perf_counter() - middle)


def _with_rss_bounds(bounds: Bounds, problem: BoundProblem, noise_std: float,
                     study: CalibrationStudy, mean_rss: NDArray[np.float64], assumed_leds: LedMap,
                     design: ReceiverSpec) -> Bounds:
    """``crb_rss`` (true model, gains as nuisance, orders as the estimator treats them) and, with
    a misspecified fixed Lambertian order, ``mcrb_rss``: that CRB plus the outer product of the
    RSS estimator's offset on noiseless data (its pseudo-true parameters; high-SNR MCRB, M1 ~ M2)."""
    crb = rss_crb(problem, noise_std, power_sigma=study.power_sigma,
                  lambertian_order=study.lambertian_order, gain_prior=study.gain_prior)
    misspecified = (study.true_lambertian_order is not None
                    and OrderMode(study.lambertian_order) is OrderMode.FIXED
                    and not np.allclose(assumed_leds.lambertian_orders, study.true_lambertian_order))
    if not misspecified:
        return replace(bounds, crb_rss=crb)
    noiseless = [epoch_from_rss(assumed_leds, rss, design, noise_std=noise_std,
                                extra_reasons=np.where(usable, 0, Usability.OUTSIDE_FOV))[0]
                 for rss, usable in zip(mean_rss, problem.usable, strict=True)]
    poses = [gtsam.Pose3(gtsam.Rot3(rotation), gtsam.Point3(*translation))
             for rotation, translation in zip(problem.world_R_rx, problem.world_t_rx, strict=True)]
    fit = calibrate(noiseless, design, initial_intrinsics=Intrinsics.from_vector(problem.intrinsics),
                    initial_poses=poses, measurement=Measurement.RSS, rss=rss_settings(study),
                    led_map=assumed_leds)
    pseudo = BoundProblem(np.stack([p.rotation().matrix() for p in fit.poses]),
                          np.stack([np.asarray(p.translation()) for p in fit.poses]),
                          fit.intrinsics.as_vector(), problem.led_map, problem.receiver,
                          problem.usable, True)
    eps = tangent_offset(problem, pseudo)
    return replace(bounds, crb_rss=crb, mcrb_rss=crb + np.outer(eps, eps))


def add_intrinsics_bounds(km: ErrorAndBounds, h: ErrorAndBounds, bounds: Bounds | None,
                          gains: ErrorAndBounds | None = None,
                          gap: ErrorAndBounds | None = None) -> None:
    """Add the intrinsics block of every bound: ``um`` and ``vm`` variances summed for ``km``,
    the three gain ratios' for ``gains`` and the dead cross's for ``gap`` (given only for bounds
    over the as-built ``theta``)."""
    if bounds is None:
        return
    for name, matrix in bounds.named().items():
        km.add_bound(name, matrix[0, 0] + matrix[1, 1])
        h.add_bound(name, matrix[2, 2])
        if gains is not None:  # the as-built bounds: theta (7) before the poses
            gains.add_bound(name, float(np.trace(matrix[3:6, 3:6])))
            gap.add_bound(name, matrix[6, 6])


def run_calibration_study(study: CalibrationStudy, *, estimate: bool = True,
                          progress: Callable[[int], None] | None = None) -> dict:
    """Calibrate on ``trials`` random draws and compute the bounds for the same draws.

    Returns the JSON layout of issue 3: ``{"km": {"rmse", "rmcrb", "rcrb", ...}, "h": {...}}``
    (``km`` = norm of the 2-vector error; ``rmse`` only with ``estimate``; the bounds over the
    draws the method succeeded on), plus ``trials``, ``failures`` (counted by reason, never averaged
    in), ``poorly_observable_trials`` (converged estimates that the observability diagnostic flags;
    they are averaged in), the mean received SNR and timings. With ``model="as-built"`` also
    ``gains`` (norm of the error of the three gain ratios) and ``gap`` (m).
    """
    km, h = ErrorAndBounds(), ErrorAndBounds()
    as_built = study.model == "as-built"
    gains, gap = (ErrorAndBounds(), ErrorAndBounds()) if as_built else (None, None)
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
            if as_built:
                gains.squared_errors.append(float(error[3:6] @ error[3:6]))
                gap.squared_errors.append(float(error[6] ** 2))
            relative_errors.append(float(np.max(np.abs(error[:3])) / truth_h))
            weak_count += trial.weak[study.method]
        add_intrinsics_bounds(km, h, trial.bounds, gains, gap)
        if trial.bounds is not None:
            snrs.append(trial.bounds.mean_snr)
    out = {"km": km.to_dict(estimate), "h": h.to_dict(estimate), "settings": asdict(study),
           "trials": study.trials, "failures": failures.to_dict(),
           "mean_received_snr_db": float(snr_db(np.mean(snrs))) if snrs else None,
           "timings": timings}
    if as_built:
        out["gains"], out["gap"] = gains.to_dict(estimate), gap.to_dict(estimate)
    if estimate:
        out["max_relative_error"] = max(relative_errors) if relative_errors else None
        out["poorly_observable_trials"] = weak_count
    return out
