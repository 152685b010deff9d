"""Two ways the noise selected itself, and what the IMU trackers do instead (issue 18: their NEES
at 1 W): the importer's dark rule biases the LEDs it keeps, and weights from the measured ``t``
bias the estimating equation; the selection at a predicted pose and ``Sigma`` at the predicted
``mu`` do not."""

from __future__ import annotations

import gtsam
import numpy as np

from qada_gtsam.assessment.dark_rule import (
    DARK_RULE_MARGIN_STDS,
    DarkRuleGuard,
    at_reference,
    clear_of_dark_rule,
)
from qada_gtsam.factors.normdiff import NormDiffModel
from qada_gtsam.model.measurement import predict_mu
from qada_gtsam.model.observation import normdiff_whitener
from qada_gtsam.model.usability import DARK_QUADRANT_NOISE_STDS, Usability
from qada_gtsam.rss_log import log_epochs
from qada_gtsam.simulated_logs import office_circle_log, rss_log_from_poses
from qada_gtsam.simulation import simulate_observations

DRAWS = 2000


def _pose_with_a_nearly_dark_led(simulated):
    """A pose of the office log where one LED's weakest quadrant is expected 2-3.5 noise std
    above zero and another's far above the dark rule."""
    truth, receiver = simulated.log.ground_truth, simulated.receiver
    observations = simulate_observations(truth.world_R_rx, truth.world_t_rx, simulated.led_map,
                                         receiver, simulated.true_intrinsics, 1e-30,
                                         np.random.default_rng(0))
    weakest = observations.mean_rss.min(axis=-1) / receiver.noise_std
    usable = observations.reasons == Usability.USABLE
    near = usable & (weakest > 2.0) & (weakest < 3.5)
    clear = usable & (weakest > DARK_QUADRANT_NOISE_STDS + DARK_RULE_MARGIN_STDS + 3.0)
    index = int(np.flatnonzero(near.any(axis=1) & clear.any(axis=1))[0])
    return index, np.flatnonzero(near[index]), np.flatnonzero(clear[index])


def _repeated_epochs(draws: int, seed: int):
    """``draws`` epochs of the office log at 1 W at one pose (:func:`_pose_with_a_nearly_dark_led`),
    imported: the simulation, the pose, the LEDs near and clear of the rule, the epochs."""
    simulated = office_circle_log(np.random.default_rng(3), power_w=1.0, duration_s=20.0)
    index, near, clear = _pose_with_a_nearly_dark_led(simulated)
    truth, receiver, led_map = simulated.log.ground_truth, simulated.receiver, simulated.led_map
    rotation, position = truth.world_R_rx[index], truth.world_t_rx[index]
    stamps = truth.stamps_ns[0] + np.arange(draws, dtype=np.int64) * 20_000_000
    log = rss_log_from_poses(stamps, np.repeat(rotation[None], draws, 0),
                             np.repeat(position[None], draws, 0), led_map, receiver,
                             simulated.true_intrinsics, receiver.noise_std,
                             np.random.default_rng(seed))
    return simulated, (rotation, position), near, clear, log_epochs(log, led_map, receiver)


def test_the_dark_rule_biases_a_nearly_dark_led_and_the_selection_at_the_pose_leaves_it_out():
    simulated, (rotation, position), near, clear, data = _repeated_epochs(DRAWS, 11)
    receiver, led_map = simulated.receiver, simulated.led_map
    pose = gtsam.Pose3(gtsam.Rot3(rotation), position)
    k = simulated.true_intrinsics.model_vector()
    scores, kept_by_guard = {}, {}
    for led in led_map.ids[np.concatenate([near, clear])]:
        whitened, guard = [], []
        for epoch in data.epochs:
            row = np.flatnonzero(epoch.led_ids == led)
            if not row.size:
                continue
            one = epoch.subset(row)
            mu = predict_mu(rotation, position, one.led_positions, k,
                            receiver.aperture_radius).mu
            whitener = normdiff_whitener(mu, one.snr, receiver.noise_correlation)
            whitened.append(np.einsum("nij,nj->ni", whitener, one.t - mu)[0])
            guard.append(bool(clear_of_dark_rule(one, pose, k, receiver.aperture_radius)[0]))
        whitened = np.array(whitened)
        # the mean whitened residual, in units of its own standard error
        scores[int(led)] = np.abs(whitened.mean(axis=0)) * np.sqrt(len(whitened))
        kept_by_guard[int(led)] = np.mean(guard)
    for led in led_map.ids[near]:
        assert scores[int(led)].max() > 5.0  # the rule's selection: biased by far
        assert kept_by_guard[int(led)] == 0.0  # and left out at the pose, every time
    for led in led_map.ids[clear]:
        assert scores[int(led)].max() < 4.0
        assert kept_by_guard[int(led)] == 1.0


def test_without_a_noise_level_every_led_is_kept():
    simulated = office_circle_log(np.random.default_rng(3), power_w=1.0, duration_s=1.0)
    receiver = simulated.receiver.__class__(**{**simulated.receiver.__dict__, "noise_std": None})
    data = log_epochs(simulated.log, simulated.led_map, receiver)
    truth = simulated.log.ground_truth
    epoch = next(e for e in data.epochs if len(e))
    pose = gtsam.Pose3(gtsam.Rot3(truth.world_R_rx[0]), truth.world_t_rx[0])
    assert clear_of_dark_rule(epoch, pose, simulated.true_intrinsics.model_vector(),
                              receiver.aperture_radius).all()


def test_weights_at_the_prediction_leave_the_estimating_equation_unbiased():
    """The score of one LED, ``W^T W (t - mu)`` at the true pose, over many draws: zero mean
    with ``Sigma`` at the true ``mu``; biased with ``Sigma`` at the measured ``t``, whose noise
    then sets the weights (residuals whose ``t`` came out small weigh more)."""
    simulated, (rotation, position), _, clear, data = _repeated_epochs(10 * DRAWS, 12)
    receiver, led_map = simulated.receiver, simulated.led_map
    k = simulated.true_intrinsics.model_vector()
    first = data.epochs[0].subset(np.isin(data.epochs[0].led_ids, led_map.ids[clear]))
    led = first.led_ids[np.argmin(first.snr)]  # the clear LED of least SNR: the largest effect
    epochs = [epoch.subset(np.flatnonzero(epoch.led_ids == led)) for epoch in data.epochs]
    mu = predict_mu(rotation, position, epochs[0].led_positions, k, receiver.aperture_radius).mu
    t = np.concatenate([epoch.t for epoch in epochs])
    snr = np.concatenate([epoch.snr for epoch in epochs])
    z = {}
    for name, weights_at in (("measured t", t), ("predicted mu", np.repeat(mu, len(t), 0))):
        whitener = normdiff_whitener(weights_at, snr, receiver.noise_correlation)
        score = np.einsum("nji,njk,nk->ni", whitener, whitener, t - mu)
        z[name] = np.abs(score.mean(axis=0)) / (score.std(axis=0) / np.sqrt(len(score)))
    assert z["predicted mu"].max() < 4.0
    assert z["measured t"].max() > 5.0
    # the factor's model takes the prediction's weights as given
    model = NormDiffModel(epochs[0], receiver.aperture_radius, receiver.noise_correlation,
                          weights_mu=mu)
    np.testing.assert_allclose(model.whiteners(), normdiff_whitener(
        mu, epochs[0].snr, receiver.noise_correlation))


def _pose_with_a_marginal_led(simulated, low: float, high: float):
    """A pose of the office log where one LED's weakest quadrant is expected ``low``-``high``
    noise std above zero: kept by the corrected guard, read high by the rule."""
    truth, receiver = simulated.log.ground_truth, simulated.receiver
    observations = simulate_observations(truth.world_R_rx, truth.world_t_rx, simulated.led_map,
                                         receiver, simulated.true_intrinsics, 1e-30,
                                         np.random.default_rng(0))
    weakest = observations.mean_rss.min(axis=-1) / receiver.noise_std
    marginal = (observations.reasons == Usability.USABLE) & (weakest > low) & (weakest < high)
    index = int(np.flatnonzero(marginal.any(axis=1))[0])
    return index, np.flatnonzero(marginal[index])


def test_the_corrected_guard_takes_the_rules_selection_out_of_the_leds_it_keeps():
    """An LED whose weakest quadrant is expected 4-4.5 std above zero (1-1.5 above the rule):
    the rule lifts its kept readings, the mean whitened residual at the true pose is many
    standard errors off; :func:`truncation_corrected` (the corrected guard) brings it back."""
    simulated = office_circle_log(np.random.default_rng(3), power_w=1.0, duration_s=20.0)
    index, marginal = _pose_with_a_marginal_led(simulated, 4.0, 4.5)
    truth, receiver, led_map = simulated.log.ground_truth, simulated.receiver, simulated.led_map
    rotation, position = truth.world_R_rx[index], truth.world_t_rx[index]
    draws = 4 * DRAWS
    stamps = truth.stamps_ns[0] + np.arange(draws, dtype=np.int64) * 20_000_000
    log = rss_log_from_poses(stamps, np.repeat(rotation[None], draws, 0),
                             np.repeat(position[None], draws, 0), led_map, receiver,
                             simulated.true_intrinsics, receiver.noise_std,
                             np.random.default_rng(21))
    data = log_epochs(log, led_map, receiver)
    pose = gtsam.Pose3(gtsam.Rot3(rotation), position)
    k = simulated.true_intrinsics.model_vector()
    poses = [pose] * len(data.epochs)
    corrected, _, dropped = at_reference(data.epochs, data.stamps_ns, poses, k,
                                         receiver.aperture_radius, receiver.noise_correlation)
    led = int(led_map.ids[marginal[0]])
    scores = {}
    for name, epochs in (("as read", data.epochs), ("corrected", corrected)):
        rows = [epoch.subset(np.flatnonzero(epoch.led_ids == led)) for epoch in epochs]
        rows = [row for row in rows if len(row)]
        mu = predict_mu(rotation, position, rows[0].led_positions, k,
                        receiver.aperture_radius).mu
        t = np.concatenate([row.t for row in rows])
        snr = np.concatenate([row.snr for row in rows])
        whitened = np.einsum("nij,nj->ni", normdiff_whitener(np.repeat(mu, len(t), 0), snr,
                                                             receiver.noise_correlation), t - mu)
        scores[name] = np.abs(whitened.mean(axis=0)) * np.sqrt(len(whitened))
    assert scores["as read"].max() > 6.0
    assert scores["corrected"].max() < 3.5
    # the vectorized selection is the guard's, epoch by epoch in time order
    guard = DarkRuleGuard.corrected(k, receiver.aperture_radius, receiver.noise_correlation)
    sequential = [guard.clear(epoch, stamp * 1e-9, pose)
                  for epoch, stamp in zip(data.epochs, data.stamps_ns, strict=True)]
    assert guard.dropped == dropped
    for one, other in zip(sequential, corrected, strict=True):
        np.testing.assert_array_equal(one.led_ids, other.led_ids)
        np.testing.assert_allclose(one.t, other.t, atol=1e-14)


def test_an_led_whose_corrected_sum_is_not_positive_is_dropped_not_an_error():
    """0.1 W, each epoch cut to its 5 strongest LEDs: at some reference poses an LED is expected
    so far below the rule that its truncation correction takes its whole RSS sum. That LED is
    dark there and dropped (counted), in the batched path and the guard's alike; the per-epoch
    gate had ended in 'non-positive sum' (a regression)."""
    from qada_gtsam.assessment.dark_rule import (
        CORRECTED_MARGIN_STDS,
        at_reference,
        clear_epochs,
    )
    from qada_gtsam.per_epoch.epoch_gate import gated_epoch_poses
    from tests.test_trajectory import simulate

    office, trajectory, epochs = simulate(0.1, 2.0, seed=11)
    strongest = [epoch.subset(np.argsort(-epoch.snr)[:5]) if len(epoch) > 5 else epoch
                 for epoch in epochs]
    gated = gated_epoch_poses(strongest, trajectory.stamps_ns, office.receiver)
    assert gated.dark_rule_dropped > 0
    receiver, k = office.receiver, office.receiver.intrinsics.model_vector()
    # both paths at a reference far from the truth (1 m up): many LEDs expected dark
    lifted = [gtsam.Pose3(gtsam.Rot3(rotation), position + np.array([0.0, 0.0, 1.0]))
              for rotation, position in zip(trajectory.world_R_rx, trajectory.world_t_rx,
                                            strict=True)]
    batched, _, dropped = at_reference(strongest, trajectory.stamps_ns, lifted, k,
                                       receiver.aperture_radius, receiver.noise_correlation)
    guarded, guard_dropped = clear_epochs(strongest, trajectory.stamps_ns, lifted, k,
                                          receiver.aperture_radius, CORRECTED_MARGIN_STDS,
                                          receiver.noise_correlation)
    assert dropped == guard_dropped > 0
    for a, b in zip(batched, guarded, strict=True):
        np.testing.assert_array_equal(a.led_ids, b.led_ids)
        assert np.all(a.raw.rss.sum(axis=1) > 0)
