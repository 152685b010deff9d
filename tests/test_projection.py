"""Spot centres (eq. 4-7) and the analytic Jacobians of mu (Appendix A)."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from qada_gtsam import Intrinsics, predict_mu, spot_centers
from qada_gtsam.model.poses import pose_arrays
from tests.helpers import assert_mu_jacobians_match

L = 2.5e-3
K = np.array([4e-4, -2e-4, 2.9e-3])


def random_setup(seed: int):
    rng = np.random.default_rng(seed)
    pose = gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(0, 0.15, 3)),
                       gtsam.Point3(*rng.uniform(-0.3, 0.3, 3)))
    leds = np.column_stack([rng.uniform(-0.5, 0.5, (8, 2)), rng.uniform(1.5, 2.5, 8)])
    leds = np.asarray(pose.transformFrom(leds.T)).T  # in front of the receiver
    return pose, leds


def test_reference_spot_centres(reference):
    for case in reference["projection"]:
        k = case["intrinsics"]
        pose = (np.array(case["world_R_rx"]), np.array(case["world_t_rx_m"]))
        spots = spot_centers(pose, case["led_positions_m"],
                             Intrinsics(k["um_m"], k["vm_m"], k["h_m"]))
        np.testing.assert_allclose(spots, case["spot_m"], atol=1e-15)
        rotation, translation = pose
        p_rx = (np.array(case["led_positions_m"]) - translation) @ rotation
        np.testing.assert_allclose(p_rx, case["led_in_rx_m"], atol=1e-12)


def test_spot_centres_accept_a_pose3_and_match_arrays():
    pose, leds = random_setup(0)
    spots = spot_centers(pose, leds, Intrinsics.from_vector(K))
    rotation, translation = pose_arrays(pose)
    np.testing.assert_allclose(spots, spot_centers((rotation, translation), leds,
                                                   Intrinsics.from_vector(K)))


@pytest.mark.parametrize("seed", range(5))
def test_jacobians_match_central_differences(seed):
    """Pose through ``Pose3.retract`` (GTSAM's right perturbation), intrinsics by addition."""
    pose, leds = random_setup(seed)
    assert_mu_jacobians_match(pose, leds, K, L)


def test_jacobians_are_only_computed_when_asked_for():
    pose, leds = random_setup(1)
    prediction = predict_mu(*pose_arrays(pose), leds, K, L)
    assert prediction.d_mu_d_pose is None and prediction.d_mu_d_intrinsics is None


def test_batched_prediction_equals_per_pose_prediction():
    poses = [random_setup(seed)[0] for seed in range(4)]
    _, leds = random_setup(0)
    rotation, translation = pose_arrays(poses)
    batch = predict_mu(rotation, translation, leds, K, L, jacobians=True)
    for index, pose in enumerate(poses):
        single = predict_mu(*pose_arrays(pose), leds, K, L, jacobians=True)
        np.testing.assert_allclose(batch.mu[index], single.mu)
        np.testing.assert_allclose(batch.d_mu_d_pose[index], single.d_mu_d_pose)


def test_errors_for_bad_input():
    pose, leds = random_setup(2)
    k = Intrinsics.from_vector(K)
    with pytest.raises(ValueError, match="behind the receiver"):
        spot_centers(pose, np.vstack([leds, pose.transformFrom(np.array([0.0, 0.0, -1.0]))]), k)
    with pytest.raises(ValueError, match="non-finite"):
        spot_centers(pose, np.array([[0.0, np.nan, 2.0]]), k)
    with pytest.raises(ValueError, match=r"\(\.\.\., 3\)"):
        spot_centers(pose, np.array([[0.0, 2.0]]), k)
    with pytest.raises(ValueError, match="aperture height"):
        Intrinsics(0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="aperture height"):
        Intrinsics(0.0, 0.0, -1e-3)
    with pytest.raises(ValueError, match="non-finite"):
        Intrinsics(np.inf, 0.0, 1e-3)
    with pytest.raises(ValueError, match="Pose3"):
        spot_centers("pose", leds, k)


@pytest.mark.parametrize("model", ["paper", "as-built", "luminaires"])
def test_led_position_jacobians_match_central_differences(model):
    """``d mu_j / d p_j`` (the survey's LED variables) for point sources, an as-built receiver
    (theta) and emitting discs; each LED's mu depends on its own position only."""
    from qada_gtsam.model.measurement import d_mu_d_led_positions
    from qada_gtsam.model.spot_model import Luminaires
    from tests.helpers import central_difference

    pose, leds = random_setup(7)
    rotation, translation = pose_arrays(pose)
    k = K if model != "as-built" else np.array([*K, 1.05, 0.97, 1.02, 30e-6])
    luminaires = (Luminaires(np.full(len(leds), 0.03), np.tile([0.0, 0.0, -1.0], (len(leds), 1)))
                  if model == "luminaires" else None)
    prediction = predict_mu(rotation, translation, leds, k, L, jacobians=True,
                            luminaires=luminaires)
    analytic = d_mu_d_led_positions(prediction.d_mu_d_pose, rotation)
    assert analytic.shape == (len(leds), 2, 3)
    for j in range(len(leds)):
        def mu_of(delta, j=j):
            moved = leds.copy()
            moved[j] += delta
            return predict_mu(rotation, translation, moved, k, L, luminaires=luminaires).mu
        numeric = central_difference(mu_of, 3, 1e-7)
        np.testing.assert_allclose(analytic[j], numeric[j],
                                   atol=1e-6 * max(np.abs(numeric[j]).max(), 1e-12))
        others = np.delete(numeric, j, axis=0)
        assert np.abs(others).max() < 1e-9
