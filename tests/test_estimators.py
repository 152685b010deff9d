"""estimate_pose and calibrate: noise-free truth, failures, covariance consistency."""

from __future__ import annotations

from dataclasses import replace

import gtsam
import numpy as np
import pytest

from qada_gtsam.calibration.bench import calibrate
from qada_gtsam.evaluation import pose_nees
from qada_gtsam.per_epoch.estimate import estimate_pose
from qada_gtsam.scenarios import load_scenario
from qada_gtsam.simulation import simulate_observations, simulated_epochs
from tests.helpers import bench_epochs, office_epochs


def pose_of(rotation, translation):
    return gtsam.Pose3(gtsam.Rot3(rotation), gtsam.Point3(*translation))


@pytest.mark.parametrize("weighting", ["sigma", "unweighted"])
def test_noise_free_poses_are_recovered(weighting):
    office, epochs, rotation, translation = office_epochs(30, noise_free=True)
    for epoch, r, t in zip(epochs, rotation, translation, strict=True):
        estimate = estimate_pose(epoch, office.receiver, weighting=weighting)
        assert estimate.converged, estimate.reason
        error = pose_of(r, t).localCoordinates(estimate.world_T_rx)
        assert np.abs(error[3:]).max() <= 1e-9 * np.linalg.norm(t)
        assert np.abs(error[:3]).max() <= 1e-9


@pytest.mark.parametrize("weighting", ["sigma", "unweighted"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_noise_free_calibration_recovers_intrinsics_and_poses(weighting, seed):
    bench = load_scenario("paper_bench")
    epochs, rotation, translation = bench_epochs(seed)
    design = bench.receiver.with_intrinsics(bench.design_intrinsics)
    result = calibrate(epochs, design, weighting=weighting)
    assert result.converged, result.reason
    truth = bench.receiver.intrinsics.as_vector()
    np.testing.assert_allclose(result.intrinsics.as_vector(), truth, rtol=1e-9, atol=1e-9 * truth[2])
    for pose, r, t in zip(result.poses, rotation, translation, strict=True):
        assert np.abs(pose_of(r, t).localCoordinates(pose)).max() <= 1e-9


def test_too_few_leds_is_a_reported_failure_not_an_exception():
    office, epochs, _, _ = office_epochs(5, noise_free=True)
    estimate = estimate_pose(epochs[0].subset(np.arange(2)), office.receiver)
    assert not estimate.converged and estimate.world_T_rx is None
    assert "at least 3" in estimate.reason


def test_calibration_needs_two_poses_with_four_leds():
    bench = load_scenario("paper_bench")
    epochs, _, _ = bench_epochs(0)
    with pytest.raises(ValueError, match="at least 2 poses with at least 4 usable LEDs"):
        calibrate([epochs[0], epochs[1].subset(np.arange(3))], bench.receiver)
    result = calibrate([*epochs[:2], epochs[2].subset(np.arange(3))], bench.receiver)
    assert result.used_epochs == [0, 1]


def test_pose_covariance_is_consistent_over_a_seeded_monte_carlo():
    """Mean NEES of the 6-dof pose over 3 x 40 noisy epochs lies in its 99% band."""
    nees = []
    for seed in range(3):
        office, epochs, rotation, translation = office_epochs(40, seed=seed)
        estimates = [estimate_pose(epoch, office.receiver) for epoch in epochs]
        assert all(estimate.converged for estimate in estimates)
        nees.extend(pose_nees([e.world_T_rx for e in estimates], [e.covariance for e in estimates],
                              rotation, translation))
    mean = np.mean(nees)
    # chi2(6) has mean 6 and variance 12; the mean of n draws has std sqrt(12/n)
    assert abs(mean - 6.0) < 2.58 * np.sqrt(12.0 / len(nees)) + 0.3, mean


def test_sigma_weighting_is_not_worse_than_unweighted_on_the_office_path():
    errors = {"sigma": [], "unweighted": []}
    for seed in range(2):
        office, epochs, _, translation = office_epochs(50, seed=seed)
        for weighting, store in errors.items():
            for epoch, t in zip(epochs, translation, strict=True):
                estimate = estimate_pose(epoch, office.receiver, weighting=weighting)
                store.append(np.sum((np.asarray(estimate.world_T_rx.translation()) - t) ** 2))
    assert np.mean(errors["sigma"]) <= np.mean(errors["unweighted"])


def test_calibration_reports_observability():
    bench = load_scenario("paper_bench")
    epochs, _, _ = bench_epochs(7, snr_db=55.0)
    result = calibrate(epochs, bench.receiver.with_intrinsics(bench.design_intrinsics))
    assert result.converged
    assert result.observability.poorly_observable == []
    assert np.all(result.observability.std > 0)
    assert 0.5 < result.residual_rms < 1.5  # known noise level: whitened residual ~ unit
    data = result.to_dict()
    assert set(data["intrinsics"]) == {"um", "vm", "h"}


def test_unknown_noise_level_gives_the_same_estimate_and_a_scaled_covariance():
    """Logs rarely state their noise: weights need only relative SNR, the covariance scale comes
    from the residuals (a-posteriori variance factor)."""
    bench = load_scenario("paper_bench")
    leds = bench.led_map()
    rng = np.random.default_rng(21)
    rotation, translation = bench.sample_poses(rng, count=8)
    noise = bench.noise_std(50.0)
    sim = simulate_observations(rotation, translation, leds, bench.receiver,
                                bench.receiver.intrinsics, noise, rng)
    design = bench.receiver.with_intrinsics(bench.design_intrinsics)
    assert design.noise_std is not None
    unknown = replace(design, noise_std=None)
    known_result = calibrate(simulated_epochs(sim, leds, design, noise), design)
    unknown_result = calibrate(simulated_epochs(sim, leds, unknown, None), unknown)
    np.testing.assert_allclose(unknown_result.intrinsics.as_vector(),
                               known_result.intrinsics.as_vector(), rtol=1e-9)
    assert known_result.variance_factor == 1.0
    assert abs(unknown_result.variance_factor / (noise**2) - 1.0) < 0.25
    np.testing.assert_allclose(np.sqrt(np.diag(unknown_result.covariance)),
                               np.sqrt(np.diag(known_result.covariance)), rtol=0.15)


def test_ippe_candidates_are_right_for_ceiling_leds_off_the_z0_plane():
    """OpenCV's IPPE assumes object points at z = 0; the office ceiling is at z = 3 m."""
    import cv2

    from qada_gtsam.per_epoch.start import normalized_image_points, solve_pnp_candidates

    office, epochs, rotation, translation = office_epochs(30, noise_free=True)
    k = office.receiver.intrinsics.as_vector()
    for epoch, r, t in zip(epochs, rotation, translation, strict=True):
        image = normalized_image_points(epoch, k, office.receiver.aperture_radius)
        candidates = solve_pnp_candidates(epoch.led_positions, image, cv2.SOLVEPNP_IPPE)
        assert candidates
        best = min(np.abs(pose_of(r, t).localCoordinates(pose)).max() for pose in candidates)
        assert best < 1e-6
