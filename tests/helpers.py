"""Simulation helpers shared by the estimator tests."""

from __future__ import annotations

import sys

import numpy as np

from qada_gtsam.epoch import EpochObservation
from qada_gtsam.scenarios import load_scenario
from qada_gtsam.simulation import simulate_observations, simulated_epochs

NOISE_FREE = 1e-30


def bench_epochs(seed: int, snr_db: float | None = None, poses: int | None = None
                 ) -> tuple[list[EpochObservation], np.ndarray, np.ndarray]:
    """Epochs of the paper's bench, with the true rotations and positions."""
    bench = load_scenario("paper_bench")
    rng = np.random.default_rng(seed)
    rotation, translation = bench.sample_poses(rng, count=poses)
    noise = NOISE_FREE if snr_db is None else bench.noise_std(snr_db)
    leds = bench.led_map()
    sim = simulate_observations(rotation, translation, leds, bench.receiver,
                                bench.receiver.intrinsics, noise, rng)
    return simulated_epochs(sim, leds, bench.receiver, noise), rotation, translation


def office_epochs(samples: int, seed: int = 0, noise_free: bool = False):
    """Epochs along the office path with exact intrinsics, with the true poses."""
    office = load_scenario("paper_office")
    _, rotation, translation = office.path_poses(samples=samples)
    leds = office.led_map()
    noise = NOISE_FREE if noise_free else office.noise_std()
    sim = simulate_observations(rotation, translation, leds, office.receiver,
                                office.receiver.intrinsics, noise, np.random.default_rng(seed))
    return office, simulated_epochs(sim, leds, office.receiver, noise), rotation, translation


def office_log_with_and_without_noise_level(power_w: float = 1.0, duration_s: float = 2.0,
                                            seed: int = 2):
    """A simulated office-circle log as epochs of a receiver file with ``noise_std`` and as
    those of one without (relative SNRs, no raw noise level), with the trajectory and scenario."""
    from dataclasses import replace

    from qada_gtsam.scenarios.trajectory import office_circle_trajectory

    office = load_scenario("paper_office")
    rng = np.random.default_rng(seed)
    trajectory = office_circle_trajectory(duration_s=duration_s, rng=rng)
    leds = office.led_map(power_w)
    sim = simulate_observations(trajectory.world_R_rx, trajectory.world_t_rx, leds,
                                office.receiver, office.receiver.intrinsics, office.noise_std(),
                                rng)
    known = simulated_epochs(sim, leds, office.receiver, office.noise_std())
    unknown = simulated_epochs(sim, leds, replace(office.receiver, noise_std=None), None)
    assert not unknown[0].noise_known and unknown[0].raw.noise_std is None
    return office, trajectory, known, unknown


def central_difference(function, dim: int, step: float) -> np.ndarray:
    """Numerical Jacobian of ``function(delta)`` at ``delta = 0``: shape (*output, dim)."""
    columns = []
    for axis in range(dim):
        delta = np.zeros(dim)
        delta[axis] = step
        columns.append((function(delta) - function(-delta)) / (2 * step))
    return np.stack(columns, axis=-1)


def qada(*args) -> int:
    """Run the ``qada`` entry point in-process (its error handling included); the exit code."""
    from qada_gtsam.tools.cli import main

    saved = sys.argv
    sys.argv = ["qada", *map(str, args)]
    try:
        main()
    except SystemExit as exit_:
        return int(exit_.code or 0)
    finally:
        sys.argv = saved
    return 0


def assert_mu_jacobians_match(pose, leds: np.ndarray, k: np.ndarray, aperture_radius: float,
                              relative: float = 1e-6) -> None:
    """``predict_mu``'s analytic Jacobians against central differences: the pose through
    ``Pose3.retract`` (GTSAM's right perturbation), the intrinsics by addition."""
    from qada_gtsam.model.measurement import predict_mu
    from qada_gtsam.model.poses import pose_arrays

    rotation, translation = pose_arrays(pose)
    prediction = predict_mu(rotation, translation, leds, k, aperture_radius, jacobians=True)
    assert prediction.d_mu_d_pose.shape == (len(leds), 2, 6)
    assert prediction.d_mu_d_intrinsics.shape == (len(leds), 2, 3)
    numeric_pose = central_difference(
        lambda delta: predict_mu(*pose_arrays(pose.retract(delta)), leds, k,
                                 aperture_radius).mu, 6, 1e-7)
    numeric_k = central_difference(
        lambda delta: predict_mu(rotation, translation, leds, k + delta, aperture_radius).mu,
        3, 1e-10)
    for analytic, numeric in ((prediction.d_mu_d_pose, numeric_pose),
                              (prediction.d_mu_d_intrinsics, numeric_k)):
        np.testing.assert_allclose(analytic, numeric,
                                   atol=relative * max(np.abs(numeric).max(), 1e-12))
