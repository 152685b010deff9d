"""The GTSAM normalized-difference factors: Jacobians of linearize() against numerical ones."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from qada_gtsam.epoch import EpochObservation
from qada_gtsam.factors import NormDiffModel, Robust, Weighting, pose_factor, pose_intrinsics_factor
from qada_gtsam.factors.normdiff import ROBUST_THRESHOLDS
from tests.helpers import bench_epochs

L = 2.5e-3
RHO = 0.7
K = np.array([5e-4, -3e-4, 3e-3])


def perturbed_pose(rotation, translation, seed):
    rng = np.random.default_rng(seed)
    truth = gtsam.Pose3(gtsam.Rot3(rotation), gtsam.Point3(*translation))
    return truth.retract(np.concatenate([rng.normal(0, 0.01, 3), rng.normal(0, 0.005, 3)]))


def numerical_jacobians(factor, values, keys):
    """Central differences of the error through ``Pose3.retract`` (pose) and addition (k)."""
    columns = {}
    for key in keys:
        is_pose = key == keys[0]
        step = 1e-7 if is_pose else 1e-11  # intrinsics are mm-sized
        block = []
        for axis in range(6 if is_pose else 3):
            shifted = []
            for sign in (1.0, -1.0):
                moved = gtsam.Values(values)
                vector = np.zeros(6 if is_pose else 3)
                vector[axis] = sign * step
                if is_pose:
                    moved.update(key, values.atPose3(key).retract(vector))
                else:
                    moved.update(key, values.atVector(key) + vector)
                shifted.append(factor.unwhitenedError(moved))
            block.append((shifted[0] - shifted[1]) / (2 * step))
        columns[key] = np.column_stack(block)
    return columns


@pytest.mark.parametrize("weighting", list(Weighting))
@pytest.mark.parametrize("robust", list(Robust))
def test_pose_intrinsics_factor_jacobians(weighting, robust):
    epochs, rotation, translation = bench_epochs(seed=3, snr_db=45.0)
    pose_key, k_key = gtsam.symbol("x", 0), gtsam.symbol("k", 0)
    values = gtsam.Values()
    values.insert(pose_key, perturbed_pose(rotation[0], translation[0], 1))
    values.insert(k_key, K + 2e-5)
    # the Mahalanobis distances at this estimate; a robust threshold at their median puts LEDs
    # on both sides of it
    mahalanobis = pose_intrinsics_factor(pose_key, k_key, NormDiffModel(epochs[0], L, RHO))
    norms = np.linalg.norm(mahalanobis.unwhitenedError(values).reshape(-1, 2), axis=1)
    threshold = float(np.median(norms))
    model = NormDiffModel(epochs[0], L, RHO, weighting, robust, threshold)
    factor = pose_intrinsics_factor(pose_key, k_key, model)
    linear = factor.linearize(values)
    analytic, _ = linear.jacobian()
    numeric = numerical_jacobians(factor, values, [pose_key, k_key])
    rows = 2 * len(epochs[0])
    assert analytic.shape == (rows, 9)
    expected = np.hstack([numeric[pose_key], numeric[k_key]])
    # the robust rows are the exact derivative of the square-rooted residual (normdiff.py)
    np.testing.assert_allclose(analytic, expected, atol=1e-5 * np.abs(expected).max())
    assert np.sum(norms < threshold) >= 3 and np.sum(norms > threshold) >= 3


@pytest.mark.parametrize("weighting", list(Weighting))
def test_pose_factor_jacobian_and_shape(weighting):
    epochs, rotation, translation = bench_epochs(seed=4, snr_db=50.0)
    model = NormDiffModel(epochs[1], L, RHO, weighting)
    key = gtsam.symbol("x", 0)
    factor = pose_factor(key, model, K)
    values = gtsam.Values()
    values.insert(key, perturbed_pose(rotation[1], translation[1], 2))
    analytic, _ = factor.linearize(values).jacobian()
    assert analytic.shape == (2 * len(epochs[1]), 6)
    numeric = numerical_jacobians(factor, values, [key])[key]
    np.testing.assert_allclose(analytic, numeric, atol=1e-5 * np.abs(numeric).max())


@pytest.mark.parametrize("weighting", list(Weighting))
def test_huber_weight_caps_an_outlier_led_and_leaves_clean_ones(weighting):
    epochs, rotation, translation = bench_epochs(seed=5, snr_db=55.0)
    epoch = epochs[0]
    corrupted = epoch.t.copy()
    corrupted[0] = -corrupted[0] + 0.3
    bad = EpochObservation(epoch.led_ids, epoch.led_positions, corrupted, epoch.snr, True)
    key = gtsam.symbol("x", 0)
    values = gtsam.Values()
    values.insert(key, gtsam.Pose3(gtsam.Rot3(rotation[0]), gtsam.Point3(*translation[0])))
    distance = np.linalg.norm(pose_factor(key, NormDiffModel(bad, L, RHO), K)
                              .unwhitenedError(values).reshape(-1, 2), axis=1)
    plain = pose_factor(key, NormDiffModel(bad, L, RHO, weighting), K).unwhitenedError(values)
    huber = pose_factor(key, NormDiffModel(bad, L, RHO, weighting, Robust.HUBER), K)
    weighted = huber.unwhitenedError(values).reshape(-1, 2)
    threshold = ROBUST_THRESHOLDS[Robust.HUBER]
    assert distance[0] > 100 * threshold
    # the square-rooted residual: |r| = sqrt(2 rho(d)) |e| / d, rho(d) = k d - k^2 / 2
    rho = threshold * distance[0] - 0.5 * threshold**2
    np.testing.assert_allclose(np.linalg.norm(weighted[0]),
                               np.sqrt(2.0 * rho) / distance[0] * np.linalg.norm(plain[:2]))
    clean = distance <= threshold
    assert clean.mean() > 0.8
    np.testing.assert_allclose(weighted[clean], plain.reshape(-1, 2)[clean])
