"""The main job on shipped data: self-calibrate on the bench, then track the office path.

A receiver with unknown aperture misalignment (the bench receiver file holds the truth used to
simulate it) is first calibrated from ``poses`` random bench poses, with no pose knowledge. The office
path is then tracked epoch by epoch with the design, the self-calibrated and the exact intrinsics
(the paper's LSM-X, LSM and LSM-K), and the errors are compared.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from qada_gtsam.estimation.calibration import CalibrationResult, calibrate
from qada_gtsam.estimation.pose import estimate_pose
from qada_gtsam.evaluation import ErrorSummary, pose_errors
from qada_gtsam.factors.normdiff import Weighting
from qada_gtsam.intrinsics import Intrinsics
from qada_gtsam.scenarios import load_scenario
from qada_gtsam.simulation import simulate_observations, simulated_epochs


@dataclass(frozen=True)
class TrackingSummary:
    """Per-epoch tracking of the office path with one set of intrinsics."""

    intrinsics: Intrinsics
    position: ErrorSummary
    orientation: ErrorSummary

    def to_dict(self) -> dict:
        return {"intrinsics": self.intrinsics.to_dict(), "position": self.position.to_dict(),
                "orientation": self.orientation.to_dict()}


@dataclass(frozen=True)
class DemoResult:
    """What :func:`run_demo` found."""

    true_intrinsics: Intrinsics
    calibration: CalibrationResult
    tracking: dict[str, TrackingSummary]
    settings: dict

    def to_dict(self) -> dict:
        calibrated = self.calibration.intrinsics.as_vector()
        truth = self.true_intrinsics.as_vector()
        return {
            "settings": self.settings,
            "calibration": {
                "true": self.true_intrinsics.to_dict(),
                "estimate": self.calibration.intrinsics.to_dict(),
                "std_m": self.calibration.observability.std.tolist(),
                "km_error_m": float(np.linalg.norm(calibrated[:2] - truth[:2])),
                "h_error_m": float(abs(calibrated[2] - truth[2])),
                "converged": self.calibration.converged,
                "iterations": self.calibration.iterations,
                "poorly_observable": self.calibration.observability.poorly_observable,
            },
            "tracking": {name: summary.to_dict() for name, summary in self.tracking.items()},
        }


def run_demo(seed: int = 0, *, bench_poses: int = 8, bench_snr_db: float = 55.0,
             path_samples: int = 100, office_power_w: float = 5.0,
             weighting: Weighting | str = Weighting.SIGMA) -> DemoResult:
    """Run the demo (see the module docstring); deterministic for a given ``seed``."""
    rng = np.random.default_rng(seed)
    bench = load_scenario("paper_bench")
    office = load_scenario("paper_office")
    truth = bench.receiver.intrinsics
    design = bench.receiver.with_intrinsics(bench.design_intrinsics)
    leds = bench.led_map()
    rotation, translation = bench.sample_poses(rng, count=bench_poses)
    noise = bench.noise_std(bench_snr_db)
    sim = simulate_observations(rotation, translation, leds, bench.receiver, truth, noise, rng)
    epochs = simulated_epochs(sim, leds, design, noise)
    calibration = calibrate(epochs, design, weighting=weighting)

    office_leds = office.led_map(office_power_w)
    _, path_rotation, path_translation = office.path_poses(samples=path_samples)
    office_noise = office.noise_std()
    path = simulate_observations(path_rotation, path_translation, office_leds, bench.receiver,
                                 truth, office_noise, rng)
    path_epochs = simulated_epochs(path, office_leds, bench.receiver, office_noise)
    tracking = {}
    for name, intrinsics in (("design", bench.design_intrinsics),
                             ("self_calibrated", calibration.intrinsics), ("exact", truth)):
        estimates = []
        for epoch in path_epochs:
            estimate = estimate_pose(epoch, bench.receiver, intrinsics=intrinsics,
                                     weighting=weighting)
            estimates.append(estimate.world_T_rx if estimate.ok else None)
        position, orientation = pose_errors(estimates, path_rotation, path_translation)
        tracking[name] = TrackingSummary(intrinsics, ErrorSummary.of(position),
                                         ErrorSummary.of(orientation))
    settings = {"seed": seed, "bench_poses": bench_poses, "bench_snr_db": bench_snr_db,
                "path_samples": path_samples, "office_power_w": office_power_w,
                "weighting": str(Weighting(weighting))}
    return DemoResult(truth, calibration, tracking, settings)
