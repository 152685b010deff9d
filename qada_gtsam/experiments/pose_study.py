"""``qada montecarlo pose`` and ``qada bound pose`` on the office path (paper section 4.2)."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field, replace
from typing import ClassVar

import gtsam
import numpy as np
from numpy.typing import NDArray

from qada_gtsam.baselines.pnp import PNP_SOLVERS, camera_pose
from qada_gtsam.bounds import BoundProblem, Bounds, compute_bounds
from qada_gtsam.bounds.rss_bounds import rss_crb
from qada_gtsam.config import ReceiverSpec
from qada_gtsam.epoch import EpochObservation
from qada_gtsam.experiments.calibration_study import NOISE_FREE_STD, trial_generators
from qada_gtsam.experiments.measurement import (
    MeasurementSettings,
    check_measurement_settings,
    rss_settings,
    true_led_map,
)
from qada_gtsam.experiments.receiver_build import ReceiverBuildSettings, check_receiver_build
from qada_gtsam.experiments.summary import METHODS, ErrorAndBounds, Failures, StudySettings
from qada_gtsam.factors.normdiff import Robust
from qada_gtsam.faults import FaultSettings, fault_generator
from qada_gtsam.intrinsics import Intrinsics
from qada_gtsam.model.observation import snr_db
from qada_gtsam.per_epoch.estimate import estimate_poses
from qada_gtsam.per_epoch.result import MIN_LEDS_FOR_POSE
from qada_gtsam.scenarios import load_scenario
from qada_gtsam.scenarios.office import office_grid
from qada_gtsam.simulation import simulate_observations, simulated_epochs

INTRINSICS_MODES = ("exact", "calibrated", "design")


@dataclass(frozen=True)
class PoseStudy(StudySettings, MeasurementSettings, ReceiverBuildSettings):
    """Settings (paper section 4.2 defaults: 25 LEDs at 5 W, receiver pointing up).

    ``trials`` noise draws of the whole path; per trial the true intrinsics are drawn around the
    design values with the calibration uncertainty of Fig. 7, and the estimator uses them
    (``exact``, LSM-K), a calibrated estimate drawn around them (``calibrated``, LSM) or the design
    values (``design``, LSM-X). ``power_sigma`` is the LED power fluctuation ``sigma_kappa`` of
    Fig. 8; ``calibration_sigma_scale`` scales the calibrated estimate's uncertainty (Fig. 9).
    ``geometry`` is ``path`` (the circle of Fig. 6, ``samples`` points) or ``grid`` (the horizontal
    grid of Fig. 10/11, ``grid_spacing_m`` apart, ``vertical_distance_m`` below the LEDs, orientations
    ``Rz(a) Rx(b) Rz(g)`` with ``b ~ U[0, tilt_max]``; ``samples`` is then ignored).
    ``faults`` are injected into the RSS (:mod:`qada_gtsam.faults`; outages start at a fraction
    of the path); ``robust`` is the per-LED loss of lsm and lsm-weighted, which brings the outlier
    test and the consistency check (:mod:`qada_gtsam.assessment.outliers`). The measurement
    fields are :class:`~qada_gtsam.experiments.measurement.MeasurementSettings`'s; the receiver
    fields (:class:`~qada_gtsam.experiments.receiver_build.ReceiverBuildSettings`) build the
    simulated receiver and luminaires: ``exact`` and ``calibrated`` then know its gains and dead
    cross (an as-built calibration), ``design`` does not.
    """

    allowed_methods: ClassVar[tuple[str, ...]] = (*METHODS, "bas", "pnp")

    trials: int = 20
    moment_draws: int = 2000
    power_w: float = 5.0
    tilt_max_deg: float = 0.0
    samples: int = 100
    intrinsics: str = "exact"
    pnp_solver: str = "sqpnp"
    power_sigma: float = 0.0
    calibration_sigma_scale: float = 1.0
    geometry: str = "path"
    vertical_distance_m: float = 2.0
    grid_spacing_m: float = 0.2
    robust: str = "none"
    faults: FaultSettings = field(default_factory=FaultSettings)

    def __post_init__(self) -> None:
        super().__post_init__()
        check_measurement_settings(self)
        check_receiver_build(self)
        if self.robust not in tuple(Robust):
            raise ValueError(f"robust must be one of {[r.value for r in Robust]}, "
                             f"got {self.robust!r}")
        if self.pnp_solver not in PNP_SOLVERS:
            raise ValueError(f"pnp_solver must be one of {sorted(PNP_SOLVERS)}, "
                             f"got {self.pnp_solver!r}")
        if self.intrinsics not in INTRINSICS_MODES:
            raise ValueError(f"intrinsics must be one of {INTRINSICS_MODES}, got {self.intrinsics!r}")
        if not self.power_w > 0 or self.samples < 1:
            raise ValueError("need power_w > 0 and samples >= 1")
        if not 0.0 <= self.tilt_max_deg < 90.0:
            raise ValueError(f"tilt_max_deg must lie in [0, 90), got {self.tilt_max_deg}")
        if self.power_sigma < 0 or self.calibration_sigma_scale < 0:
            raise ValueError("power_sigma and calibration_sigma_scale must be >= 0")
        if self.geometry not in ("path", "grid"):
            raise ValueError(f"geometry must be path or grid, got {self.geometry!r}")
        if not 0.0 < self.vertical_distance_m <= 3.0:
            raise ValueError(f"vertical_distance_m must lie in (0, 3] m, got {self.vertical_distance_m}")

    @property
    def faulty(self) -> bool:
        """Whether the draws carry a fault or the paper's power fluctuation."""
        return self.faults.rss_faults().active or self.power_sigma > 0.0

    def clean(self) -> PoseStudy:
        """The same draws without faults, fluctuation or robust loss: the reference run."""
        return replace(self, faults=FaultSettings(), power_sigma=0.0, robust="none")


#: A method run in a study: (method, intrinsics mode, PnP solver).
Variant = tuple[str, str, str]


@dataclass(frozen=True)
class PoseSample:
    """One path sample of one draw: per variant the tangent error ``[omega, v]`` of the estimate
    (in the tangent of the true pose: rad, m) or the reason it failed, and the sample's bounds;
    per variant that ran the outlier test, (reflections among the epoch's LEDs, of them excluded,
    clean LEDs excluded)."""

    errors: dict[str, NDArray[np.float64] | str]
    bounds: Bounds | None
    detections: dict[str, tuple[int, int, int]] = field(default_factory=dict)


def _camera_estimate(method: str, solver: str, epoch: EpochObservation,
                     receiver: ReceiverSpec, intrinsics: Intrinsics):
    """One epoch's pose by a camera baseline (``pnp`` or ``bas``); the result has ``ok``,
    ``reason`` and ``world_T_rx``."""
    if method == "pnp":
        return camera_pose(epoch, intrinsics, receiver.aperture_radius, solver=solver)
    return camera_pose(epoch, intrinsics, receiver.aperture_radius, solver="sqpnp", refine=True)


def _detections(result, reflected_ids: NDArray[np.int64]) -> tuple[int, int, int] | None:
    """(reflections, of them excluded, clean LEDs excluded) of a robust estimate."""
    excluded = getattr(result, "excluded_led_ids", None)
    if excluded is None:
        return None
    hits = int(np.isin(excluded, reflected_ids).sum())
    return reflected_ids.size, hits, len(excluded) - hits


def pose_trials(study: PoseStudy, variants: dict[str, Variant], *, estimate: bool = True,
                bounds: bool = True, trials: range | None = None
                ) -> Iterator[tuple[list[PoseSample], float, float]]:
    """Per draw of the path: its samples, and the seconds spent estimating and bounding.

    ``trials`` selects a range of the study's draws (default: all), as for the calibration.
    """
    office = load_scenario("paper_office")
    build = study.as_built()
    leds = build.luminaires(office.led_map(study.power_w))
    receiver = office.receiver
    noise = NOISE_FREE_STD if study.noise_free else office.noise_std()
    for trial in trials if trials is not None else range(study.trials):
        rng, bound_rng = trial_generators(study.seed, trial)
        simulated_leds = true_led_map(leds, study, study.seed, trial)
        truth = build.receiver_intrinsics(office.sample_true_intrinsics(rng))
        calibration_covariance = study.calibration_sigma_scale**2 * office.intrinsics_covariance()
        calibrated = Intrinsics.from_vector(rng.multivariate_normal(truth.as_vector(),
                                                                    calibration_covariance))
        intrinsics = {"exact": truth, "design": receiver.intrinsics,
                      "calibrated": build.receiver_intrinsics(calibrated)}
        if study.geometry == "grid":
            rotation, translation = office_grid(study.vertical_distance_m,
                                                spacing_m=study.grid_spacing_m,
                                                tilt_max_rad=np.radians(study.tilt_max_deg),
                                                room_m=office.room_m, rng=rng)
        else:
            _, rotation, translation = office.path_poses(study.samples,
                                                         np.radians(study.tilt_max_deg), rng)
        sim = simulate_observations(rotation, translation, simulated_leds, receiver, truth, noise,
                                    rng,
                                    power_sigma=study.power_sigma, faults=study.faults,
                                    fault_rng=fault_generator(study.seed, trial))
        samples, estimate_seconds, bound_seconds = [], 0.0, 0.0
        epochs = list(simulated_epochs(sim, leds, receiver, noise))
        start = time.perf_counter()
        batched = {label: estimate_poses(epochs, receiver, intrinsics=intrinsics[mode],
                                         weighting=METHODS[method], robust=study.robust,
                                         measurement=study.measurement,
                                         rss=rss_settings(study), led_map=leds)
                   for label, (method, mode, _) in variants.items()
                   if estimate and method in METHODS}
        estimate_seconds += time.perf_counter() - start
        for index, epoch in enumerate(epochs):
            reflected = (leds.ids[sim.faults.outliers[index] & sim.usable[index]]
                         if sim.faults is not None else np.zeros(0, np.int64))
            if len(epoch) < MIN_LEDS_FOR_POSE:
                reason = f"fewer than {MIN_LEDS_FOR_POSE} usable LEDs"
                samples.append(PoseSample({label: reason for label in variants}, None))
                continue
            true_pose = gtsam.Pose3(gtsam.Rot3(rotation[index]), gtsam.Point3(*translation[index]))
            errors, detections = {}, {}
            start = time.perf_counter()
            for label, (method, mode, solver) in variants.items() if estimate else ():
                result = (batched[label][index] if label in batched else
                          _camera_estimate(method, solver, epoch, receiver, intrinsics[mode]))
                errors[label] = (true_pose.localCoordinates(result.world_T_rx) if result.ok
                                 else getattr(result, "flag", "") or result.reason)
                if study.robust != "none" and (found := _detections(result, reflected)):
                    detections[label] = found
            middle = time.perf_counter()
            result_bounds = None
            if bounds and not study.noise_free:
                problem = BoundProblem(rotation[index:index + 1], translation[index:index + 1],
                                       truth.model_vector(), simulated_leds, receiver,
                                       sim.usable[index:index + 1], False)
                result_bounds = compute_bounds(problem, noise, bound_rng, draws=study.moment_draws,
                                               exact=study.exact_bounds,
                                               power_sigma=study.power_sigma)
                result_bounds = replace(result_bounds, crb_rss=rss_crb(
                    problem, noise, power_sigma=study.power_sigma,
                    lambertian_order=study.lambertian_order, gain_prior=study.gain_prior))
            estimate_seconds += middle - start
            bound_seconds += time.perf_counter() - middle
            samples.append(PoseSample(errors, result_bounds, detections))
        yield samples, estimate_seconds, bound_seconds


def add_pose_bounds(position: ErrorAndBounds, orientation: ErrorAndBounds,
                    bounds: Bounds | None) -> None:
    """Add the traces of the orientation (rad^2) and position (m^2) blocks of every bound."""
    if bounds is None:
        return
    for name, matrix in bounds.named().items():
        orientation.add_bound(name, np.trace(matrix[:3, :3]))
        position.add_bound(name, np.trace(matrix[3:, 3:]))


def run_pose_study(study: PoseStudy, *, estimate: bool = True,
                   progress: Callable[[int], None] | None = None) -> dict:
    """Estimate every path sample in ``trials`` noise draws and compute its bounds.

    Returns ``{"position": {"rmse", "rmcrb", "rcrb", ...}, "orientation": {...}}`` (m, rad; the
    bounds as the root of the mean variance over the samples the method succeeded on), failures
    by reason, the mean received SNR and timings. A faulty study (:attr:`PoseStudy.faulty`) also
    runs its clean reference on the same draws and reports it under ``"clean"`` with the ratios
    ``"degradation"`` (faulty RMSE / clean RMSE); with ``robust``, ``"outlier_test"`` counts the
    reflections among the estimated epochs' LEDs and what the test excluded.
    """
    label = study.method
    variants = {label: (study.method, study.intrinsics, study.pnp_solver)}
    tally = _Tally()
    for index, (samples, estimate_seconds, bound_seconds) in enumerate(
            pose_trials(study, variants, estimate=estimate)):
        tally.add(samples, label, estimate_seconds, bound_seconds)
        if progress:
            progress(index + 1)
    out = {"position": tally.position.to_dict(estimate),
           "orientation": tally.orientation.to_dict(estimate),
           "settings": asdict(study), "trials": study.trials,
           "estimates_attempted": len(tally.position.squared_errors) + tally.failures.count,
           "failures": tally.failures.to_dict(),
           "mean_received_snr_db": float(snr_db(np.mean(tally.snrs))) if tally.snrs else None,
           "timings": tally.timings}
    if estimate:
        out["max_abs_tangent_error"] = tally.worst
    if estimate and study.robust != "none":
        out["outlier_test"] = tally.detection_summary()
    if estimate and study.faulty:
        clean = _Tally()
        for samples, estimate_seconds, _ in pose_trials(study.clean(), variants, bounds=False):
            clean.add(samples, label, estimate_seconds, 0.0)
        out["clean"] = {"position": clean.position.to_dict(), "orientation": clean.orientation.to_dict(),
                        "failures": clean.failures.to_dict(),
                        "note": "the same draws without faults, power fluctuation or robust loss"}
        out["degradation"] = {quantity: out[quantity]["rmse"] / out["clean"][quantity]["rmse"]
                              for quantity in ("position", "orientation")}
    return out


@dataclass
class _Tally:
    """Errors, bounds, failures and outlier-test counts of a study's samples."""

    position: ErrorAndBounds = field(default_factory=ErrorAndBounds)
    orientation: ErrorAndBounds = field(default_factory=ErrorAndBounds)
    failures: Failures = field(default_factory=Failures)
    snrs: list[float] = field(default_factory=list)
    worst: float = 0.0
    timings: dict[str, float] = field(default_factory=lambda: {"estimate_s": 0.0, "bounds_s": 0.0})
    detections: NDArray[np.int64] = field(default_factory=lambda: np.zeros(3, np.int64))

    def add(self, samples: list[PoseSample], label: str, estimate_seconds: float,
            bound_seconds: float) -> None:
        self.timings["estimate_s"] += estimate_seconds
        self.timings["bounds_s"] += bound_seconds
        for sample in samples:
            error = sample.errors.get(label)
            if label in sample.detections:
                self.detections += sample.detections[label]
            if isinstance(error, str):
                self.failures.add(error)
                continue
            if error is not None:
                self.orientation.squared_errors.append(float(error[:3] @ error[:3]))
                self.position.squared_errors.append(float(error[3:] @ error[3:]))
                self.worst = max(self.worst, float(np.abs(error).max()))
            add_pose_bounds(self.position, self.orientation, sample.bounds)
            if sample.bounds is not None:
                self.snrs.append(sample.bounds.mean_snr)

    def detection_summary(self) -> dict:
        reflections, excluded, false_alarms = (int(v) for v in self.detections)
        return {"reflections": reflections, "reflections_excluded": excluded,
                "clean_leds_excluded": false_alarms,
                "detection_rate": excluded / reflections if reflections else None,
                "note": "over the epochs that were estimated (3 or more usable LEDs)"}
