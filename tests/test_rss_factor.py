"""The raw-RSS factor: Jacobians of every key against central differences, and its residual."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from qada_gtsam.factors import Robust
from qada_gtsam.factors.rss import RssKeys, RssModel, gain_key, order_key, rss_factor
from qada_gtsam.model.channel import channel_gain_jacobians, led_gains
from qada_gtsam.scenarios import load_scenario
from tests.helpers import bench_epochs, central_difference

K = np.array([5e-4, -3e-4, 3e-3])


def _values(epoch, rotation, translation, orders: str):
    """A pose and intrinsics near the truth, log gains near the truth, orders near 1."""
    bench = load_scenario("paper_bench")
    rng = np.random.default_rng(5)
    keys = {"pose": gtsam.symbol("x", 0), "k": gtsam.symbol("k", 0)}
    values = gtsam.Values()
    truth = gtsam.Pose3(gtsam.Rot3(rotation), gtsam.Point3(*translation))
    values.insert(keys["pose"], truth.retract(np.r_[rng.normal(0, 0.01, 3),
                                                    rng.normal(0, 0.005, 3)]))
    values.insert(keys["k"], K + 2e-5)
    gains = led_gains(bench.led_map().subset(bench.led_map().indices_of(epoch.led_ids)),
                      bench.receiver)
    for led, gain in zip(epoch.led_ids, gains, strict=True):
        values.insert(gain_key(led), np.array([np.log(gain) + rng.normal(0, 0.05)]))
    order_keys = None
    if orders == "shared":
        order_keys = [order_key()] * len(epoch)
        values.insert(order_key(), np.array([1.1]))
    elif orders == "per-led":
        order_keys = [order_key(led) for led in epoch.led_ids]
        for key in order_keys:
            values.insert(key, np.array([1.0 + rng.uniform(0, 0.3)]))
    return values, RssKeys(keys["pose"], keys["k"], gains=[gain_key(led) for led in epoch.led_ids],
                           orders=order_keys)


def _numerical(factor, values, key):
    """Central differences of the whitened error in ``key``'s tangent."""
    if key == gtsam.symbol("x", 0):
        pose = values.atPose3(key)

        def error(delta):
            moved = gtsam.Values(values)
            moved.update(key, pose.retract(delta))
            return factor.unwhitenedError(moved)
        return central_difference(error, 6, 1e-7)
    vector = values.atVector(key)
    step = 1e-11 if vector.size == 3 else 1e-7

    def error(delta):
        moved = gtsam.Values(values)
        moved.update(key, vector + delta)
        return factor.unwhitenedError(moved)
    return central_difference(error, vector.size, step)


@pytest.mark.parametrize("orders", ["fixed", "shared", "per-led"])
@pytest.mark.parametrize("power_sigma", [0.0, 0.05])
@pytest.mark.parametrize("robust", list(Robust))
def test_rss_factor_jacobians_match_central_differences(orders, power_sigma, robust):
    epochs, rotation, translation = bench_epochs(seed=3, snr_db=45.0)
    bench = load_scenario("paper_bench")
    values, keys = _values(epochs[0], rotation[0], translation[0], orders)
    plain = rss_factor(RssModel(epochs[0], bench.receiver, power_sigma), keys)
    norms = np.linalg.norm(plain.unwhitenedError(values).reshape(-1, 4), axis=1)
    threshold = float(np.median(norms))  # LEDs on both sides of the robust threshold
    assert np.sum(norms < threshold) >= 3 and np.sum(norms > threshold) >= 3
    model = RssModel(epochs[0], bench.receiver, power_sigma, robust, threshold)
    factor = rss_factor(model, keys)
    analytic, _ = factor.linearize(values).jacobian()
    if robust is not Robust.NONE:
        # the factor's error is sum rho(d_j), GTSAM's loss of the whitened 4-vectors' norms
        create = (gtsam.noiseModel.mEstimator.Huber if robust is Robust.HUBER
                  else gtsam.noiseModel.mEstimator.Cauchy).Create
        estimator = create(threshold)
        assert factor.error(values) == pytest.approx(
            sum(estimator.loss(float(n)) for n in norms), rel=1e-12)
    # the square-rooted residual's exact Jacobian (normdiff.robust_residuals)
    offset = 0
    for key in factor.keys():
        numeric = _numerical(factor, values, key)
        block = analytic[:, offset:offset + numeric.shape[1]]
        offset += numeric.shape[1]
        scale = np.max(np.abs(numeric)) + 1e-300
        assert np.max(np.abs(block - numeric)) < 2e-5 * scale, gtsam.DefaultKeyFormatter(key)
    assert offset == analytic.shape[1]


def test_rss_residual_is_the_whitened_noise_at_the_truth():
    """At the true pose, intrinsics and gains the whitened residual is the drawn noise: unit
    variance per component when sigma_eta is right."""
    epochs, rotation, translation = bench_epochs(seed=4, snr_db=45.0, poses=20)
    bench = load_scenario("paper_bench")
    leds = bench.led_map()
    residuals = []
    for epoch, world_R_rx, world_t_rx in zip(epochs, rotation, translation, strict=True):
        gains = led_gains(leds.subset(leds.indices_of(epoch.led_ids)), bench.receiver)
        keys = RssKeys(gtsam.symbol("x", 0), intrinsics_value=bench.receiver.intrinsics.as_vector(),
                       gain_values=gains)
        factor = rss_factor(RssModel(epoch, bench.receiver), keys)
        values = gtsam.Values()
        values.insert(keys.pose, gtsam.Pose3(gtsam.Rot3(world_R_rx), gtsam.Point3(*world_t_rx)))
        residuals.append(factor.unwhitenedError(values))
    residual = np.concatenate(residuals)
    assert residual.size > 1000
    assert abs(np.std(residual) - 1.0) < 0.05
    assert abs(np.mean(residual)) < 0.1


def test_channel_gain_order_jacobian_matches_central_differences():
    bench = load_scenario("paper_bench")
    leds = bench.led_map()
    rotation, translation = bench.sample_poses(np.random.default_rng(2), count=1)
    orders = np.linspace(0.8, 1.6, len(leds))

    def h(delta):
        return channel_gain_jacobians(rotation, translation, leds, K, bench.receiver,
                                      lambertian_orders=orders + delta[0]).h
    numeric = central_difference(h, 1, 1e-7)[..., 0]
    analytic = channel_gain_jacobians(rotation, translation, leds, K, bench.receiver,
                                      lambertian_orders=orders).d_h_d_order
    assert np.max(np.abs(analytic - numeric)) < 1e-6 * np.max(np.abs(numeric))


def test_epochs_without_raw_rss_are_refused_with_advice():
    from qada_gtsam.epoch import EpochObservation

    epochs, _, _ = bench_epochs(seed=3)
    bare = EpochObservation(epochs[0].led_ids, epochs[0].led_positions, epochs[0].t,
                            epochs[0].snr, True)
    with pytest.raises(ValueError, match="--measurement normdiff"):
        RssModel(bare, load_scenario("paper_bench").receiver)
