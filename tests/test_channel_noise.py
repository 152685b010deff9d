"""Channel gain, RSS generation, normalized differences, Sigma (eq. 11-22) and SNR."""

from __future__ import annotations

import numpy as np
import pytest

from qada_gtsam import (
    Intrinsics,
    LedMap,
    ReceiverSpec,
    effective_snr,
    normalized_differences,
    normdiff_covariance,
)
from qada_gtsam.model.channel import add_rss_noise, channel_gains, channel_geometry, expected_rss
from qada_gtsam.model.measurement import predict_mu
from qada_gtsam.model.observation import normdiff_whitener
from qada_gtsam.model.usability import Usability, geometric_usability
from qada_gtsam.scenarios import load_scenario
from tests.helpers import central_difference

L = 2.5e-3


@pytest.fixture
def bench():
    return load_scenario("paper_bench")


def test_effective_snr_of_the_paper_constants(reference, bench):
    c = reference["paper_constants"]
    value = effective_snr(c["Pt_W"], c["aperture_radius_m"], c["responsivity_A_per_W"],
                          c["lambertian_order"], c["noise_psd_A2_per_Hz"], c["bandwidth_Hz"])
    # 44.7366 dB: the paper prints it truncated to 44.73
    assert abs(10 * np.log10(value) - c["effective_snr_dB"]) < 0.01
    assert abs(bench.effective_snr_db() - 44.73) < 0.01


@pytest.mark.parametrize(("power_w", "order"), [(0.2, 1.0), (1.0, 1.0), (7.0, 2.5), (30.0, 0.0)])
def test_mu_equals_t_of_noiseless_rss_for_any_power_and_order(bench, power_w, order):
    rng = np.random.default_rng(11)
    base = bench.led_map()
    leds = LedMap(base.ids, base.positions, base.normals, np.full(len(base), order),
                  np.full(len(base), power_w))
    rotation, translation = bench.sample_poses(rng, count=6)
    k = bench.receiver.intrinsics.as_vector()
    geometry = channel_geometry(rotation, translation, leds, k, L)
    rss = expected_rss(channel_gains(geometry, leds, bench.receiver), leds, bench.receiver)
    usable = geometric_usability(geometry, bench.receiver) == Usability.USABLE
    assert usable.sum() > 100
    t = normalized_differences(rss[usable])
    mu = predict_mu(rotation, translation, leds.positions, k, L).mu[usable]
    np.testing.assert_allclose(t, mu, atol=1e-12)


def test_channel_gain_straight_below_the_led_matches_eq_13():
    leds = LedMap(np.array([1]), np.array([[0.0, 0.0, 2.0]]), np.array([[0.0, 0.0, -1.0]]),
                  np.array([1.0]), np.array([1.0]))
    receiver = ReceiverSpec(aperture_radius=L, qpd_radius=5e-3)
    geometry = channel_geometry(np.eye(3)[None], np.zeros((1, 3)), leds, np.array([0, 0, 3e-3]), L)
    gains = channel_gains(geometry, leds, receiver)
    # Gamma(0) = gamma + 1 = 2, cos(theta) = 1, d = 2 m, each quadrant a quarter of pi l^2
    np.testing.assert_allclose(gains[0, 0], 2.0 / (2 * np.pi * 4.0) * np.pi * L**2 / 4)


def test_sigma_of_eq_20_matches_the_empirical_covariance_at_50_db():
    rng = np.random.default_rng(5)
    rho = 0.7
    for spot in ([0.0, 0.0], [1.1e-3, -0.6e-3], [-1.8e-3, 0.4e-3]):
        from qada_gtsam import overlap_areas
        areas = overlap_areas(np.array(spot), L)
        mean = areas / areas.sum()  # any scale: t is scale-free
        snr = 10.0 ** (50.0 / 10.0)
        noise_std = mean.sum() / np.sqrt(snr * 4 * (1 + 3 * rho))
        draws = add_rss_noise(np.broadcast_to(mean, (200_000, 4)), noise_std, rho, rng)
        t = normalized_differences(draws)
        empirical = np.cov(t.T)
        mu = normalized_differences(mean)
        predicted = normdiff_covariance(mu, snr, rho)
        np.testing.assert_allclose(np.diag(empirical), np.diag(predicted), rtol=0.05)
        assert abs(empirical[0, 1] - predicted[0, 1]) <= 0.05 * np.sqrt(
            predicted[0, 0] * predicted[1, 1])


def test_whitener_inverts_sigma():
    rng = np.random.default_rng(0)
    mu = rng.uniform(-0.9, 0.9, (50, 2))
    mu[0] = 0.0
    snr = rng.uniform(1e3, 1e6, 50)
    whitener = normdiff_whitener(mu, snr, 0.7)
    sigma = normdiff_covariance(mu, snr, 0.7)
    np.testing.assert_allclose(np.swapaxes(whitener, -1, -2) @ whitener @ sigma,
                               np.broadcast_to(np.eye(2), (50, 2, 2)), atol=1e-9)


def test_rss_noise_has_the_correlation_of_eq_15():
    draws = add_rss_noise(np.zeros((100_000, 4)), 2.0, 0.7, np.random.default_rng(3))
    expected = 4.0 * (np.full((4, 4), 0.7) + 0.3 * np.eye(4))
    np.testing.assert_allclose(np.cov(draws.T), expected, atol=0.05)


def test_power_fluctuation_scales_rss_but_not_t():
    rng = np.random.default_rng(4)
    mean = np.tile([1.0, 2.0, 3.0, 4.0], (10_000, 1))
    noisy = add_rss_noise(mean, 1e-12, 0.7, rng, power_sigma=0.0667)
    np.testing.assert_allclose(np.std(noisy.sum(axis=1) / 10.0), 0.0667, rtol=0.05)
    np.testing.assert_allclose(normalized_differences(noisy), normalized_differences(mean),
                               atol=1e-9)


def test_geometric_usability_reasons(bench):
    receiver = bench.receiver
    leds = LedMap(np.arange(1, 5), np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0], [0.9, 0.0, 1.0],
                                             [2 / 3, 2 / 3, 1.0]]),
                  np.tile([0.0, 0.0, -1.0], (4, 1)), np.ones(4), np.ones(4))
    geometry = channel_geometry(np.eye(3)[None], np.zeros((1, 3)), leds,
                                Intrinsics(0.0, 0.0, 3e-3).as_vector(), L)
    reasons = geometric_usability(geometry, receiver)[0]
    assert [Usability(r) for r in reasons] == [Usability.USABLE, Usability.BEHIND,
                                               Usability.QUADRANT_UNLIT, Usability.OFF_QPD]


def test_area_jacobian_matches_central_differences():
    from qada_gtsam import overlap_areas
    from qada_gtsam.model.aperture import overlap_area_jacobian
    spots = np.random.default_rng(8).uniform(-1.5 * L, 1.5 * L, size=(300, 2))
    analytic = overlap_area_jacobian(spots, L)
    numeric = central_difference(lambda delta: overlap_areas(spots + delta, L), 2, 1e-10)
    np.testing.assert_allclose(analytic, numeric, atol=1e-6 * L)


@pytest.mark.parametrize("order", [1.0, 2.7])
def test_rss_jacobians_match_central_differences_through_retract(bench, order):
    import gtsam

    from qada_gtsam.model.channel import expected_rss_jacobians
    base = bench.led_map()
    leds = LedMap(base.ids, base.positions, base.normals, np.full(len(base), order), base.powers_w)
    rotation, translation = bench.sample_poses(np.random.default_rng(9), count=1, tilt_rad=0.4)
    k = bench.receiver.intrinsics.as_vector()
    g, d_pose, d_k = expected_rss_jacobians(rotation, translation, leds, k, bench.receiver)
    assert d_pose.shape == (1, 25, 4, 6) and d_k.shape == (1, 25, 4, 3)
    pose = gtsam.Pose3(gtsam.Rot3(rotation[0]), gtsam.Point3(*translation[0]))

    def rss(p, kk):
        return expected_rss_jacobians(p.rotation().matrix()[None], np.asarray(p.translation())[None],
                                      leds, kk, bench.receiver)[0][0]
    numeric_pose = central_difference(lambda delta: rss(pose.retract(delta), k), 6, 1e-7)
    numeric_k = central_difference(lambda delta: rss(pose, k + delta), 3, 1e-10)
    np.testing.assert_allclose(d_pose[0], numeric_pose, atol=1e-6 * np.abs(numeric_pose).max())
    np.testing.assert_allclose(d_k[0], numeric_k, atol=1e-5 * np.abs(numeric_k).max())
    np.testing.assert_allclose(g[0], rss(pose, k))


def test_rss_jacobians_tolerate_leds_behind_the_receiver(bench):
    from qada_gtsam.model.channel import expected_rss_jacobians
    leds = bench.led_map()
    upside_down = np.diag([1.0, -1.0, -1.0])[None]  # boresight down: every LED is behind
    g, d_pose, d_k = expected_rss_jacobians(upside_down, np.zeros((1, 3)), leds,
                                            bench.receiver.intrinsics.as_vector(), bench.receiver)
    assert np.all(g == 0) and np.all(np.isfinite(d_pose)) and np.all(np.isfinite(d_k))
