"""The importer's dark rule biases what it keeps; the estimators' selection does not (issue 18:
the IMU trackers' NEES at 1 W)."""

from __future__ import annotations

import gtsam
import numpy as np

from qada_gtsam.estimation.dark_rule import DARK_RULE_MARGIN_STDS, clear_of_dark_rule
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


def test_the_dark_rule_biases_a_nearly_dark_led_and_the_selection_at_the_pose_leaves_it_out():
    simulated = office_circle_log(np.random.default_rng(3), power_w=1.0, duration_s=20.0)
    index, near, clear = _pose_with_a_nearly_dark_led(simulated)
    truth, receiver, led_map = simulated.log.ground_truth, simulated.receiver, simulated.led_map
    rotation, position = truth.world_R_rx[index], truth.world_t_rx[index]
    stamps = truth.stamps_ns[0] + np.arange(DRAWS, dtype=np.int64) * 20_000_000
    log = rss_log_from_poses(stamps, np.repeat(rotation[None], DRAWS, 0),
                             np.repeat(position[None], DRAWS, 0), led_map, receiver,
                             simulated.true_intrinsics, receiver.noise_std,
                             np.random.default_rng(11))
    data = log_epochs(log, led_map, receiver)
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
