"""The robust loss as the square-rooted residual (issue 24): ``rho`` and ``w`` against GTSAM's
m-estimators, the scale ``s(d) = sqrt(2 rho(d)) / d`` and its derivative, the factors' exact
Jacobians against central differences (both losses, LEDs at ``d = 0``, inside and beyond the
threshold, an LED behind the receiver), the factor's error as ``sum rho(d_j)``, and the batched
estimator's cost and Jacobian as the factor's."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from qada_gtsam.epoch import EpochObservation
from qada_gtsam.factors import NormDiffModel, Robust, Weighting, pose_factor, pose_intrinsics_factor
from qada_gtsam.factors.normdiff import (
    _CAUCHY_SERIES_BELOW,
    ROBUST_THRESHOLDS,
    robust_loss,
    robust_root_scale,
    robust_weights,
)
from qada_gtsam.intrinsics import Intrinsics
from qada_gtsam.model.measurement import predict_mu
from qada_gtsam.model.observation import normdiff_whitener
from qada_gtsam.per_epoch.batched_pose import _cost_and_system
from qada_gtsam.per_epoch.padding import pad_epochs
from qada_gtsam.scenarios import load_scenario
from tests.helpers import bench_epochs, central_difference
from tests.test_factors import numerical_jacobians

LOSSES = [Robust.HUBER, Robust.CAUCHY]
L, RHO = 2.5e-3, 0.7


def _estimator(robust: Robust, threshold: float):
    create = (gtsam.noiseModel.mEstimator.Huber if robust is Robust.HUBER
              else gtsam.noiseModel.mEstimator.Cauchy).Create
    return create(threshold)


@pytest.mark.parametrize("robust", LOSSES)
@pytest.mark.parametrize("threshold", [None, 1.3])
def test_rho_and_w_are_gtsams(robust, threshold):
    k = threshold or ROBUST_THRESHOLDS[robust]
    estimator = _estimator(robust, k)
    distances = np.array([0.0, 1e-12, 1e-6, 0.3, k - 1e-9, k, k + 1e-9, 3.0, 10.0, 1e3, 1e6])
    expected_rho = [estimator.loss(float(d)) for d in distances]
    expected_w = [estimator.weight(float(d)) for d in distances]
    np.testing.assert_allclose(robust_loss(distances, robust, threshold), expected_rho,
                               rtol=1e-13, atol=1e-300)
    np.testing.assert_allclose(robust_weights(distances, robust, threshold), expected_w,
                               rtol=1e-13)


@pytest.mark.parametrize("robust", LOSSES)
def test_the_root_scale_gives_rho_and_its_slope_is_its_derivative(robust):
    k = ROBUST_THRESHOLDS[robust]
    switch = k * np.sqrt(_CAUCHY_SERIES_BELOW)  # Cauchy's series below, closed form above
    distances = np.array([1e-9, 1e-4, switch * (1 - 1e-6), switch * (1 + 1e-6), 0.3, 1.0,
                          k - 1e-3, k + 1e-3, 3.0, 10.0, 100.0, 1e4])
    scale, slope = robust_root_scale(distances, robust)
    # 0.5 |s(d) e|^2 = rho(d) for |e| = d
    np.testing.assert_allclose(0.5 * (scale * distances) ** 2, robust_loss(distances, robust),
                               rtol=1e-12)
    # s'(d) / d against central differences of s (step small against d and against |d - k|;
    # below d = 0.01 the difference quotient divided by d loses its digits)
    wide = distances >= 0.01
    step = 1e-6 * np.minimum(distances[wide], 1.0)
    plus, _ = robust_root_scale(distances[wide] + step, robust)
    minus, _ = robust_root_scale(distances[wide] - step, robust)
    numeric = (plus - minus) / (2 * step) / distances[wide]
    np.testing.assert_allclose(slope[wide], numeric, rtol=1e-5, atol=1e-9 / k**2)
    # at and near d = 0: s = 1 and the limit of s'/d (Huber: 0; Cauchy: q'(0) / k^2 =
    # -1 / (2 k^2), then q'(u) = -1/2 + 2u/3 + O(u^2) with u = (d / k)^2)
    scale0, slope0 = robust_root_scale(np.array([0.0]), robust)
    assert scale0[0] == 1.0
    if robust is Robust.HUBER:
        assert slope0[0] == 0.0 and np.all(slope[distances < k] == 0.0)
        assert np.all(scale[distances < k] == 1.0)
    else:
        assert slope0[0] == -0.5 / k**2
        u = (distances[:2] / k) ** 2
        np.testing.assert_allclose(slope[:2], (-0.5 + 2.0 * u / 3.0) / np.sqrt(1.0 - u / 2.0)
                                   / k**2, rtol=1e-7)
        np.testing.assert_allclose(scale[:2], np.sqrt(1.0 - u / 2.0), rtol=1e-8)
        # no jump where the series meets the closed form
        np.testing.assert_allclose(scale[2], scale[3], rtol=1e-8)
        np.testing.assert_allclose(slope[2], slope[3], rtol=1e-5)


@pytest.mark.parametrize("robust", LOSSES)
def test_the_root_scale_in_the_far_tail_and_behind(robust):
    k = ROBUST_THRESHOLDS[robust]
    distances = np.array([1e6, 1e100, 1e200, 1e300, np.inf])
    scale, slope = robust_root_scale(distances, robust)
    assert np.all(np.isfinite(scale)) and np.all(np.isfinite(slope))
    assert np.all(scale >= 0.0) and np.all(slope <= 0.0)
    assert scale[-1] == 0.0 and slope[-1] == 0.0  # an LED behind the receiver: no residual
    # the closed form where it does not overflow: sqrt(2 rho(d)) / d
    np.testing.assert_allclose(scale[0], np.sqrt(2.0 * robust_loss(1e6, robust)) / 1e6,
                               rtol=1e-12)
    if robust is Robust.CAUCHY:  # s = k sqrt(ln(1 + u)) / d, ln(1 + u) = 2 ln(d / k) there
        np.testing.assert_allclose(scale[1], k * np.sqrt(2.0 * np.log(1e100 / k)) / 1e100,
                                   rtol=1e-12)


def _epoch_with_chosen_distances(weighting_mu_offset: bool = False):
    """A bench epoch whose ``t`` is set from the true pose's ``mu`` so that its LEDs' Mahalanobis
    distances span 0, a tiny one, inside and beyond the thresholds, and one LED behind the
    receiver; with the pose, the model vector and the distances."""
    bench = load_scenario("paper_bench")
    epochs, rotation, translation = bench_epochs(seed=3, snr_db=45.0)
    epoch = epochs[0]
    k = bench.receiver.intrinsics.model_vector()
    mu = predict_mu(rotation[0], translation[0], epoch.led_positions, k, L).mu
    targets = np.array([0.0, 1e-7, 0.4, 1.0, 1.8, 2.3, 2.6, 3.0, 4.0, 6.0, 12.0, 60.0, 400.0])
    rng = np.random.default_rng(11)
    directions = rng.normal(size=(len(targets), 2))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    t = mu.copy()
    rows = np.arange(len(targets))
    for _ in range(3):  # the whitener is at t itself: a short fixed-point iteration
        whitener = normdiff_whitener(t[rows], epoch.snr[rows], RHO)
        t[rows] = mu[rows] - np.linalg.solve(whitener, (targets[:, None] * directions)[..., None])[
            ..., 0]
    # an extra LED 1 m behind the aperture (a boresight z < 0 in the receiver frame)
    behind = translation[0] - rotation[0][:, 2]
    positions = np.vstack([epoch.led_positions, behind])
    observed = EpochObservation(np.r_[epoch.led_ids, 999], positions, np.vstack([t, [0.1, -0.2]]),
                                np.r_[epoch.snr, epoch.snr[0]], True)
    distances = np.linalg.norm(np.einsum("nij,nj->ni", normdiff_whitener(t, epoch.snr, RHO),
                                         mu - t), axis=1)
    pose = gtsam.Pose3(gtsam.Rot3(rotation[0]), gtsam.Point3(*translation[0]))
    return observed, pose, k, distances


@pytest.mark.parametrize("robust", LOSSES)
@pytest.mark.parametrize("weighting", list(Weighting))
@pytest.mark.parametrize("weights_at_mu", [False, True])
def test_robust_factor_jacobians_at_zero_inside_and_beyond_the_threshold(robust, weighting,
                                                                        weights_at_mu):
    epoch, pose, k, distances = _epoch_with_chosen_distances()
    threshold = ROBUST_THRESHOLDS[robust]
    assert distances[0] == 0.0 and 0.0 < distances[1] < 1e-6
    assert np.sum((distances > 0.1) & (distances < threshold)) >= 3
    assert np.sum(distances > threshold) >= 5 and distances.max() > 100 * threshold
    # weights at a prediction make the weighting's whitener differ from the distance's
    weights_mu = None
    if weights_at_mu:
        weights_mu = epoch.t + 0.01
    model = NormDiffModel(epoch, L, RHO, weighting, robust, weights_mu=weights_mu)
    pose_key, k_key = gtsam.symbol("x", 0), gtsam.symbol("k", 0)
    values = gtsam.Values()
    values.insert(pose_key, pose)
    values.insert(k_key, k)
    for factor, keys in ((pose_factor(pose_key, model, k), [pose_key]),
                         (pose_intrinsics_factor(pose_key, k_key, model), [pose_key, k_key])):
        analytic, _ = factor.linearize(values).jacobian()
        numeric = numerical_jacobians(factor, values, keys)
        expected = np.hstack([numeric[key] for key in keys])
        assert analytic.shape == expected.shape == (2 * len(epoch), 6 * len(keys) - 3 * (
            len(keys) - 1))
        # column by column: the pose's and the millimetre-sized intrinsics' scales differ
        for column in range(expected.shape[1]):
            scale = np.abs(expected[:, column]).max()
            np.testing.assert_allclose(analytic[:, column], expected[:, column],
                                       atol=2e-6 * scale)
        # the LED behind the receiver: no residual, no gradient (as before issue 24)
        error = factor.unwhitenedError(values).reshape(-1, 2)
        assert np.all(error[-1] == 0.0) and np.all(analytic[-2:] == 0.0)
    # the gradient J^T r is that of the factor's error (a scalar), by central differences
    factor = pose_factor(pose_key, model, k)
    linear = factor.linearize(values)
    jacobian, rhs = linear.jacobian()

    def cost(delta):
        moved = gtsam.Values()
        moved.insert(pose_key, pose.retract(delta))
        return np.array([factor.error(moved)])
    gradient = central_difference(cost, 6, 1e-7)[0]
    np.testing.assert_allclose(jacobian.T @ -rhs, gradient, rtol=1e-5,
                               atol=1e-7 * np.abs(gradient).max())


@pytest.mark.parametrize("robust", LOSSES)
def test_the_factors_error_is_the_sum_of_rho(robust):
    epoch, pose, k, distances = _epoch_with_chosen_distances()
    epoch = epoch.subset(np.arange(len(epoch) - 1))  # without the LED behind
    key = gtsam.symbol("x", 0)
    values = gtsam.Values()
    values.insert(key, pose)
    model = NormDiffModel(epoch, L, RHO, Weighting.SIGMA, robust)
    estimator = model.robust_estimator()  # GTSAM's, at the default threshold
    rho = np.array([estimator.loss(float(d)) for d in distances])
    sigma = pose_factor(key, model, k)
    assert sigma.error(values) == pytest.approx(rho.sum(), rel=1e-12)
    # unweighted: e = mu - t and d under eq. 20, so the error is sum rho(d) |e|^2 / d^2
    unweighted = pose_factor(key, NormDiffModel(epoch, L, RHO, Weighting.UNWEIGHTED, robust), k)
    plain = pose_factor(key, NormDiffModel(epoch, L, RHO, Weighting.UNWEIGHTED), k)
    squared = np.sum(plain.unwhitenedError(values).reshape(-1, 2) ** 2, axis=1)
    nonzero = distances > 0
    expected = np.sum(rho[nonzero] * squared[nonzero] / distances[nonzero] ** 2)
    assert unweighted.error(values) == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize("robust", [Robust.NONE, *LOSSES])
@pytest.mark.parametrize("weighting", list(Weighting))
def test_the_batched_estimator_has_the_factors_cost_and_jacobian(robust, weighting):
    """One implementation: the batched Gauss-Newton's cost and per-LED blocks are the factor's
    error and Jacobian, an LED behind the receiver included."""
    bench = load_scenario("paper_bench")
    epoch, pose, k, _ = _epoch_with_chosen_distances()
    perturbed = pose.retract(np.r_[1e-3, -2e-3, 1e-3, 2e-4, -1e-4, 3e-4])
    assert perturbed.transformTo(epoch.led_positions[-1])[2] < 0.0  # the last LED is behind
    padded = pad_epochs([epoch], k, bench.receiver, weighting)
    cost, hessian, gradient, blocks = _cost_and_system(
        padded, perturbed.rotation().matrix()[None], np.asarray(perturbed.translation())[None],
        k, L, True, robust, blocks=True)
    key = gtsam.symbol("x", 0)
    factor = pose_factor(key, NormDiffModel(epoch, bench.receiver.aperture_radius,
                                            bench.receiver.noise_correlation, weighting, robust),
                         Intrinsics.from_vector(k).model_vector())
    values = gtsam.Values()
    values.insert(key, perturbed)
    jacobian, rhs = factor.linearize(values).jacobian()
    assert cost[0] == pytest.approx(factor.error(values), rel=1e-12)
    np.testing.assert_allclose(blocks[0].reshape(-1, 6), jacobian, rtol=1e-10,
                               atol=1e-12 * np.abs(jacobian).max())
    np.testing.assert_allclose(gradient[0], jacobian.T @ -rhs, rtol=1e-10,
                               atol=1e-12 * np.abs(gradient).max())
    np.testing.assert_allclose(hessian[0], jacobian.T @ jacobian, rtol=1e-10,
                               atol=1e-12 * np.abs(hessian).max())


def test_the_batched_steps_are_estimate_poses():
    """The batch retracts as ``Pose3.retract`` (GTSAM's exponential map) and damps as the graph's
    Levenberg-Marquardt: on a robust cost from a far start another path can end in another
    minimum."""
    from qada_gtsam.graphs import solver
    from qada_gtsam.per_epoch import batched_pose
    from qada_gtsam.per_epoch.batched_pose import retract_poses

    assert (batched_pose._LAMBDA_START, batched_pose._LAMBDA_MAX) == (solver._LAMBDA_START,
                                                                      solver._LAMBDA_MAX)
    rng = np.random.default_rng(12)
    for angle in (0.0, 1e-9, 1e-4, 0.0999, 0.1001, 0.5, 3.0):
        pose = gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(size=3)), gtsam.Point3(*rng.normal(size=3)))
        omega = rng.normal(size=3)
        step = np.r_[angle * omega / np.linalg.norm(omega), rng.normal(size=3)]
        moved = pose.retract(step)
        rotation, translation = retract_poses(pose.rotation().matrix()[None],
                                         np.asarray(pose.translation())[None], step[None])
        np.testing.assert_allclose(rotation[0], moved.rotation().matrix(), atol=1e-14)
        np.testing.assert_allclose(translation[0], np.asarray(moved.translation()), atol=1e-14)
