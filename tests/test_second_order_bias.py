"""The per-epoch estimate's second-order bias (Box 1971) against Monte Carlo, and its removal in
the epoch gate."""

from __future__ import annotations

import gtsam
import numpy as np

from qada_gtsam.assessment.dark_rule import weights_mu_at
from qada_gtsam.per_epoch.batched_pose import estimate_poses_batched
from qada_gtsam.per_epoch.second_order_bias import bias_removed, second_order_bias
from qada_gtsam.scenarios import load_scenario
from qada_gtsam.simulation import simulate_observations, simulated_epochs


def _four_led_draws(draws: int, power_w: float, seed: int, chosen=None):
    """``draws`` noisy epochs of one tilted pose under the office ceiling, each with the same 4
    LEDs: the strongest (by expected RSS) of those every draw keeps, or ``chosen``."""
    office = load_scenario("paper_office")
    leds = office.led_map(power_w)
    tilt = gtsam.Rot3.Ry(np.radians(8.0)).compose(gtsam.Rot3.Rx(np.radians(-5.0)))
    truth = gtsam.Pose3(tilt, np.array([1.3, 2.1, 1.0]))
    rotations = np.repeat(truth.rotation().matrix()[None], draws, axis=0)
    translations = np.repeat(np.asarray(truth.translation())[None], draws, axis=0)
    noise = office.noise_std()
    simulated = simulate_observations(rotations, translations, leds, office.receiver,
                                      office.receiver.intrinsics, noise,
                                      np.random.default_rng(seed))
    epochs = simulated_epochs(simulated, leds, office.receiver, noise)
    if chosen is None:
        common = set(epochs[0].led_ids.tolist())
        for epoch in epochs:
            common &= set(epoch.led_ids.tolist())
        expected_sum = simulated.mean_rss[0].sum(axis=-1)
        chosen = sorted(common, key=lambda led: -expected_sum[led])[:4]
    epochs = [epoch.subset(np.flatnonzero(np.isin(epoch.led_ids, chosen))) for epoch in epochs]
    assert all(len(epoch) == 4 for epoch in epochs)
    return office, truth, epochs


def test_box_bias_predicts_the_mean_error_of_a_curved_epoch():
    """4 LEDs at 2.5 W: the estimate's mean error is 10 of its standard errors along the
    boresight; Box's second order explains it to within 4 on every axis (the third order is
    left: at 1.5 W, 0.24 std of bias, it explains 60%), and removing the plug-in bias at each
    estimate removes most of it."""
    draws = 10_000
    office, truth, epochs = _four_led_draws(draws, power_w=2.5, seed=21)
    receiver, k = office.receiver, office.receiver.intrinsics.model_vector()
    weights_mu = [weights_mu_at(epoch, truth, k, receiver.aperture_radius) for epoch in epochs]
    rotation = np.repeat(truth.rotation().matrix()[None], draws, axis=0)
    translation = np.repeat(np.asarray(truth.translation())[None], draws, axis=0)
    batch = estimate_poses_batched(epochs, receiver, initial=(rotation, translation),
                                   weights_mu=weights_mu, relative_tolerance=1e-12)
    assert batch.ok.mean() > 0.99
    ok = np.flatnonzero(batch.ok)
    errors = np.array([truth.localCoordinates(gtsam.Pose3(gtsam.Rot3(batch.world_R_rx[row]),
                                                          batch.world_t_rx[row]))
                       for row in ok])
    mean, standard_error = errors.mean(axis=0), errors.std(axis=0) / np.sqrt(len(errors))
    # the prediction at the truth, with the truth's weights (Box's expansion point)
    predicted, bias_stds = second_order_bias(epochs[:1], weights_mu[:1], rotation[:1],
                                             translation[:1], receiver, k)
    assert mean[5] > 6 * standard_error[5]  # a bias the test can see: too far from the LEDs
    assert 0.05 < bias_stds[0] < 0.5
    np.testing.assert_array_less(np.abs(mean - predicted[0]), 4 * standard_error)
    assert abs(mean[5] - predicted[0, 5]) < 0.4 * mean[5]
    # evaluated at each estimate (plug-in, as the gate does), removing it removes the bias
    bias, _ = second_order_bias([epochs[row] for row in ok], [weights_mu[row] for row in ok],
                                batch.world_R_rx[ok], batch.world_t_rx[ok], receiver, k)
    moved_R, moved_t = bias_removed(batch.world_R_rx[ok], batch.world_t_rx[ok], bias)
    corrected = np.array([truth.localCoordinates(gtsam.Pose3(gtsam.Rot3(r), p))
                          for r, p in zip(moved_R, moved_t, strict=True)])
    assert abs(corrected.mean(axis=0)[5]) < 0.4 * mean[5]


def test_the_bias_in_stds_scales_with_the_noise():
    """Box's bias is of order sigma^2 and the std of order sigma: in stds it scales as sigma,
    i.e. as 1 / power (the SNR goes as power squared)."""
    sizes, chosen = {}, None
    for power_w in (2.5, 10.0):
        office, truth, epochs = _four_led_draws(2, power_w=power_w, seed=1, chosen=chosen)
        chosen = epochs[0].led_ids
        receiver, k = office.receiver, office.receiver.intrinsics.model_vector()
        weights_mu = [weights_mu_at(epochs[0], truth, k, receiver.aperture_radius)]
        _, bias_stds = second_order_bias(epochs[:1], weights_mu,
                                         truth.rotation().matrix()[None],
                                         np.asarray(truth.translation())[None], receiver, k)
        sizes[power_w] = (tuple(epochs[0].led_ids.tolist()), bias_stds[0])
    assert sizes[2.5][0] == sizes[10.0][0]  # the same four LEDs
    # to the SNR each draw measured (its RSS sums, a few percent off the expected at 1 W)
    np.testing.assert_allclose(sizes[10.0][1] / sizes[2.5][1], 0.25, rtol=0.05)


def test_the_second_order_moments_are_those_of_the_expansion():
    """The analytic mean and covariance of ``delta_2`` (quadratic forms in Gaussian noise)
    against Box's formula written out and against draws of the expansion itself."""
    from qada_gtsam.factors.normdiff import Weighting
    from qada_gtsam.per_epoch.batched_pose import retract_poses, whitened_jacobians
    from qada_gtsam.per_epoch.padding import pad_epochs
    from qada_gtsam.per_epoch.second_order_bias import HESSIAN_STEP, second_order_moments

    office, truth, epochs = _four_led_draws(2, power_w=1.5, seed=3)
    receiver, k = office.receiver, office.receiver.intrinsics.model_vector()
    weights_mu = [weights_mu_at(epochs[0], truth, k, receiver.aperture_radius)]
    rotation, translation = truth.rotation().matrix()[None], np.asarray(truth.translation())[None]
    moments = second_order_moments(epochs[:1], weights_mu, rotation, translation, receiver, k)
    padded = pad_epochs(epochs[:1], k, receiver, Weighting.SIGMA, weights_mu)
    jacobian = whitened_jacobians(padded, rotation, translation, k,
                                  receiver.aperture_radius).reshape(-1, 6)
    hessians = np.zeros((jacobian.shape[0], 6, 6))
    for axis in range(6):
        step = np.zeros((1, 6))
        step[0, axis] = HESSIAN_STEP
        ahead = whitened_jacobians(padded, *retract_poses(rotation, translation, step), k,
                                   receiver.aperture_radius).reshape(-1, 6)
        behind = whitened_jacobians(padded, *retract_poses(rotation, translation, -step), k,
                                    receiver.aperture_radius).reshape(-1, 6)
        hessians[:, :, axis] = (ahead - behind) / (2 * HESSIAN_STEP)
    hessians = 0.5 * (hessians + np.swapaxes(hessians, 1, 2))
    covariance = np.linalg.inv(jacobian.T @ jacobian)
    traces = np.einsum("nij,ji->n", hessians, covariance)
    np.testing.assert_allclose(moments.bias[0], -0.5 * covariance @ jacobian.T @ traces,
                               rtol=1e-8, atol=1e-12)
    # draws of delta_2 = C [(H delta_1)^T (e - J delta_1) - 1/2 J^T h(delta_1, delta_1)]
    noise = np.random.default_rng(5).standard_normal((50_000, jacobian.shape[0]))
    first = noise @ jacobian @ covariance
    residual = noise - first @ jacobian.T
    curvature = np.einsum("nij,mj->mni", hessians, first)
    second = (np.einsum("mni,mn->mi", curvature, residual)
              - 0.5 * np.einsum("ni,nkl,mk,ml->mi", jacobian, hessians, first, first,
                                optimize=True)) @ covariance
    scale = np.sqrt(np.diag(moments.covariance_increase[0]))
    np.testing.assert_allclose(second.mean(axis=0), moments.bias[0],
                               atol=5 * scale.max() / np.sqrt(len(noise)))
    np.testing.assert_allclose(np.cov(second.T), moments.covariance_increase[0],
                               atol=0.03 * scale.max() ** 2)
    assert np.all(np.linalg.eigvalsh(moments.covariance_increase[0]) > -1e-18)


def test_the_moments_in_chunks_are_those_of_one_batch(monkeypatch):
    """Bounded memory on long logs: the batch is cut into chunks with the same moments."""
    import qada_gtsam.per_epoch.second_order_bias as module

    office, truth, epochs = _four_led_draws(40, power_w=2.5, seed=4)
    receiver, k = office.receiver, office.receiver.intrinsics.model_vector()
    weights_mu = [weights_mu_at(epoch, truth, k, receiver.aperture_radius) for epoch in epochs]
    rotation = np.repeat(truth.rotation().matrix()[None], len(epochs), axis=0)
    translation = np.repeat(np.asarray(truth.translation())[None], len(epochs), axis=0)
    whole = module.second_order_moments(epochs, weights_mu, rotation, translation, receiver, k)
    monkeypatch.setattr(module, "CHUNK_EPOCHS", 7)
    chunked = module.second_order_moments(epochs, weights_mu, rotation, translation, receiver, k)
    np.testing.assert_allclose(chunked.bias, whole.bias, rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(chunked.covariance_increase, whole.covariance_increase,
                               rtol=1e-12, atol=1e-18)
