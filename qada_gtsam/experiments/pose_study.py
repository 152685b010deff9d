"""``qada montecarlo pose`` and ``qada bound pose`` on the office path (paper section 4.2)."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import ClassVar

import gtsam
import numpy as np

from qada_gtsam.baselines.pnp import PNP_SOLVERS, camera_pose
from qada_gtsam.bounds import BoundProblem, compute_bounds
from qada_gtsam.estimation.pose import MIN_LEDS_FOR_POSE, estimate_pose
from qada_gtsam.experiments.calibration_study import NOISE_FREE_STD, trial_generators
from qada_gtsam.experiments.summary import METHODS, ErrorAndBounds, Failures, StudySettings
from qada_gtsam.intrinsics import Intrinsics
from qada_gtsam.model.observation import snr_db
from qada_gtsam.scenarios import load_scenario
from qada_gtsam.simulation import simulate_observations, simulated_epochs

INTRINSICS_MODES = ("exact", "calibrated", "design")


@dataclass(frozen=True)
class PoseStudy(StudySettings):
    """Settings (paper section 4.2 defaults: 25 LEDs at 5 W, receiver pointing up).

    ``trials`` noise draws of the whole path; per trial the true intrinsics are drawn around the
    design values with the calibration uncertainty of Fig. 7, and the estimator uses them
    (``exact``, LSM-K), a calibrated estimate drawn around them (``calibrated``, LSM) or the design
    values (``design``, LSM-X).
    """

    allowed_methods: ClassVar[tuple[str, ...]] = (*METHODS, "bas", "pnp")

    trials: int = 20
    moment_draws: int = 2000
    power_w: float = 5.0
    tilt_max_deg: float = 0.0
    samples: int = 100
    intrinsics: str = "exact"
    pnp_solver: str = "sqpnp"

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.pnp_solver not in PNP_SOLVERS:
            raise ValueError(f"pnp_solver must be one of {sorted(PNP_SOLVERS)}, "
                             f"got {self.pnp_solver!r}")
        if self.intrinsics not in INTRINSICS_MODES:
            raise ValueError(f"intrinsics must be one of {INTRINSICS_MODES}, got {self.intrinsics!r}")
        if not self.power_w > 0 or self.samples < 1:
            raise ValueError("need power_w > 0 and samples >= 1")
        if not 0.0 <= self.tilt_max_deg < 90.0:
            raise ValueError(f"tilt_max_deg must lie in [0, 90), got {self.tilt_max_deg}")


def _estimate(study: PoseStudy, epoch, receiver, intrinsics: Intrinsics):
    """One epoch's pose by the study's method; the result has ``ok``, ``reason``, ``world_T_rx``."""
    if study.method == "pnp":
        return camera_pose(epoch, intrinsics, receiver.aperture_radius, solver=study.pnp_solver)
    if study.method == "bas":
        return camera_pose(epoch, intrinsics, receiver.aperture_radius, solver="sqpnp", refine=True)
    return estimate_pose(epoch, receiver, intrinsics=intrinsics, weighting=METHODS[study.method])


def run_pose_study(study: PoseStudy, *, estimate: bool = True,
                   progress: Callable[[int], None] | None = None) -> dict:
    """Estimate every path sample in ``trials`` noise draws and compute its bounds.

    Returns ``{"position": {"rmse", "rmcrb", "rcrb", ...}, "orientation": {...}}`` (m, rad; the
    bounds as the root of the mean variance over samples and trials), failures by reason,
    the mean received SNR and timings.
    """
    office = load_scenario("paper_office")
    leds = office.led_map(study.power_w)
    receiver = office.receiver
    noise = NOISE_FREE_STD if study.noise_free else office.noise_std()
    position, orientation = ErrorAndBounds(), ErrorAndBounds()
    failures = Failures()
    snrs, worst = [], 0.0
    timings = {"estimate_s": 0.0, "bounds_s": 0.0}
    for trial in range(study.trials):
        rng, bound_rng = trial_generators(study.seed, trial)
        truth = office.sample_true_intrinsics(rng)
        used = {"exact": truth, "design": receiver.intrinsics,
                "calibrated": Intrinsics.from_vector(rng.multivariate_normal(
                    truth.as_vector(), office.intrinsics_covariance()))}[study.intrinsics]
        _, rotation, translation = office.path_poses(study.samples,
                                                     np.radians(study.tilt_max_deg), rng)
        sim = simulate_observations(rotation, translation, leds, receiver, truth, noise, rng)
        epochs = simulated_epochs(sim, leds, receiver, noise)
        for index, epoch in enumerate(epochs):
            if len(epoch) < MIN_LEDS_FOR_POSE:
                failures.add(f"fewer than {MIN_LEDS_FOR_POSE} usable LEDs")
                continue
            true_pose = gtsam.Pose3(gtsam.Rot3(rotation[index]), gtsam.Point3(*translation[index]))
            if estimate:
                start = time.perf_counter()
                result = _estimate(study, epoch, receiver, used)
                timings["estimate_s"] += time.perf_counter() - start
                if not result.ok:
                    failures.add(result.reason)
                else:
                    error = true_pose.localCoordinates(result.world_T_rx)
                    orientation.squared_errors.append(float(error[:3] @ error[:3]))
                    position.squared_errors.append(float(error[3:] @ error[3:]))
                    worst = max(worst, float(np.abs(error).max()))
            if study.noise_free:
                continue
            start = time.perf_counter()
            problem = BoundProblem(rotation[index:index + 1], translation[index:index + 1],
                                   truth.as_vector(), leds, receiver, sim.usable[index:index + 1],
                                   False)
            bounds = compute_bounds(problem, noise, bound_rng, draws=study.moment_draws,
                                    exact=study.exact_bounds)
            timings["bounds_s"] += time.perf_counter() - start
            snrs.append(bounds.mean_snr)
            for name, matrix in bounds.named().items():
                orientation.add_bound(name, np.trace(matrix[:3, :3]))
                position.add_bound(name, np.trace(matrix[3:, 3:]))
        if progress:
            progress(trial + 1)
    out = {"position": position.to_dict(estimate), "orientation": orientation.to_dict(estimate),
           "settings": asdict(study), "trials": study.trials,
           "estimates_attempted": study.trials * study.samples, "failures": failures.to_dict(),
           "mean_received_snr_db": float(snr_db(np.mean(snrs))) if snrs else None,
           "timings": timings}
    if estimate:
        out["max_abs_tangent_error"] = worst
    return out
