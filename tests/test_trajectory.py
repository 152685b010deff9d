"""Timed trajectories and the batch smoother with a random-walk motion prior (issue 6, part)."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from qada_gtsam.epoch import EpochObservation
from qada_gtsam.evaluation import pose_errors, pose_nees
from qada_gtsam.per_epoch.estimate import estimate_pose
from qada_gtsam.scenarios import load_scenario
from qada_gtsam.scenarios.trajectory import office_circle_trajectory
from qada_gtsam.simulation import simulate_observations, simulated_epochs
from qada_gtsam.smoothing.trajectory import REFERENCE_RELATIVE_TOLERANCE, smooth_trajectory


def simulate(power_w: float, duration_s: float, seed: int = 0, noise_free: bool = False):
    office = load_scenario("paper_office")
    rng = np.random.default_rng(seed)
    trajectory = office_circle_trajectory(duration_s=duration_s, rng=rng)
    leds = office.led_map(power_w)
    noise = 1e-30 if noise_free else office.noise_std()
    sim = simulate_observations(trajectory.world_R_rx, trajectory.world_t_rx, leds,
                                office.receiver, office.receiver.intrinsics, noise, rng)
    return office, trajectory, simulated_epochs(sim, leds, office.receiver, noise)


def test_trajectory_has_the_requested_speed_rate_and_wobble():
    trajectory = office_circle_trajectory(duration_s=10.0, rng=np.random.default_rng(1))
    assert len(trajectory) == 501
    np.testing.assert_array_equal(np.diff(trajectory.stamps_ns), 20_000_000)
    step = np.linalg.norm(np.diff(trajectory.world_t_rx[:, :2], axis=0), axis=1)
    np.testing.assert_allclose(step * 50.0, 0.5, rtol=1e-3)
    tilt = np.degrees(np.arccos(trajectory.world_R_rx[:, 2, 2]))
    assert 7.0 < tilt.max() <= 10.0 * np.sqrt(2) + 1e-9


def test_noise_free_log_is_recovered():
    office, trajectory, epochs = simulate(5.0, 2.0, noise_free=True)
    result = smooth_trajectory(epochs, trajectory.stamps_ns, office.receiver)
    assert result.converged, result.reason
    position, orientation = pose_errors(result.poses, trajectory.world_R_rx, trajectory.world_t_rx)
    assert position.max() < 1e-9 and orientation.max() < 1e-9


def test_smoothing_halves_the_per_epoch_error_at_1_w():
    office, trajectory, epochs = simulate(1.0, 6.0, seed=2)
    per_epoch = [estimate_pose(epoch, office.receiver) for epoch in epochs]
    single, _ = pose_errors([e.world_T_rx if e.ok else None for e in per_epoch],
                            trajectory.world_R_rx, trajectory.world_t_rx)
    smoothed, _ = pose_errors(smooth_trajectory(epochs, trajectory.stamps_ns,
                                                office.receiver).poses,
                              trajectory.world_R_rx, trajectory.world_t_rx)
    assert np.sqrt(np.mean(smoothed**2)) <= 0.5 * np.sqrt(np.nanmean(single**2))


def test_epochs_without_leds_still_get_poses():
    office, trajectory, epochs = simulate(5.0, 2.0, seed=3)
    blind = [epoch if not 40 <= index < 60 else epoch.subset(np.arange(0))
             for index, epoch in enumerate(epochs)]
    result = smooth_trajectory(blind, trajectory.stamps_ns, office.receiver)
    assert result.converged and not result.measured[40:60].any()
    position, _ = pose_errors(result.poses, trajectory.world_R_rx, trajectory.world_t_rx)
    assert np.all(np.isfinite(position)) and position[40:60].max() < 0.2


def test_bad_logs_are_clear_errors():
    office, trajectory, epochs = simulate(5.0, 1.0)
    with pytest.raises(ValueError, match="strictly increasing"):
        smooth_trajectory(epochs, trajectory.stamps_ns[::-1], office.receiver)
    with pytest.raises(ValueError, match="timestamps"):
        smooth_trajectory(epochs, trajectory.stamps_ns[:-1], office.receiver)
    empty = [EpochObservation(e.led_ids[:0], e.led_positions[:0], e.t[:0], e.snr[:0], True)
             for e in epochs]
    with pytest.raises(ValueError, match="no epoch of the log has a closed-form pose"):
        smooth_trajectory(empty, trajectory.stamps_ns, office.receiver)


def simulate_misaligned(wobble_deg: float, duration_s: float, noise_free: bool):
    from qada_gtsam.intrinsics import Intrinsics

    office = load_scenario("paper_office")
    truth = Intrinsics(0.5e-3, -0.3e-3, 2.9e-3)
    rng = np.random.default_rng(4)
    trajectory = office_circle_trajectory(duration_s=duration_s, wobble_deg=wobble_deg, rng=rng)
    leds = office.led_map(5.0)
    noise = 1e-30 if noise_free else office.noise_std()
    sim = simulate_observations(trajectory.world_R_rx, trajectory.world_t_rx, leds,
                                office.receiver, truth, noise, rng)
    return office, truth, trajectory, simulated_epochs(sim, leds, office.receiver, noise)


def test_self_calibration_from_a_moving_noise_free_log_recovers_the_intrinsics():
    office, truth, trajectory, epochs = simulate_misaligned(10.0, 4.0, noise_free=True)
    result = smooth_trajectory(epochs, trajectory.stamps_ns, office.receiver,
                               intrinsics_mode="free")
    assert result.converged, result.reason
    np.testing.assert_allclose(result.intrinsics.as_vector(), truth.as_vector(),
                               atol=1e-9 * truth.h)


def test_without_orientation_change_h_is_reported_poorly_observable():
    from qada_gtsam.factors.motion import RandomWalkPrior

    office, _, trajectory, epochs = simulate_misaligned(0.0, 4.0, noise_free=False)
    result = smooth_trajectory(epochs, trajectory.stamps_ns, office.receiver,
                               intrinsics_mode="free", prior=RandomWalkPrior(1.0, 1.0),
                               max_iterations=30)
    assert "h" in result.observability.poorly_observable


def test_an_intrinsics_prior_needs_a_covariance():
    office, trajectory, epochs = simulate(5.0, 1.0)
    with pytest.raises(ValueError, match="intrinsics_covariance"):
        smooth_trajectory(epochs, trajectory.stamps_ns, office.receiver, intrinsics_mode="prior")
    with_covariance = office.receiver.with_intrinsics(office.receiver.intrinsics,
                                                      office.intrinsics_covariance())
    result = smooth_trajectory(epochs, trajectory.stamps_ns, with_covariance,
                               intrinsics_mode="prior")
    assert result.converged and result.intrinsics_covariance.shape == (3, 3)


@pytest.mark.parametrize("mode", ["isam2", "fixed-lag"])
def test_online_trackers_agree_with_the_batch_solution_at_the_final_epoch(mode):
    from qada_gtsam.online.graph_tracker import track_online
    from qada_gtsam.per_epoch.start_gate import AGREEING_EPOCHS

    office, trajectory, epochs = simulate(1.0, 4.0, seed=5)
    batch = smooth_trajectory(epochs, trajectory.stamps_ns, office.receiver)
    online = track_online(epochs, trajectory.stamps_ns, office.receiver, mode=mode,
                          lag_s=0.5, covariances=True)
    # the start gate waits for AGREEING_EPOCHS consecutive per-epoch poses that agree
    assert online.start_waited == AGREEING_EPOCHS - 1
    assert online.coverage == 1.0 - online.start_waited / len(epochs)
    last = len(epochs) - 1
    difference = batch.poses[last].localCoordinates(online.online_poses[last])
    assert np.all(np.abs(difference) <= 3 * np.sqrt(np.diag(online.online_covariances[last])))
    causal, _ = pose_errors(online.online_poses, trajectory.world_R_rx, trajectory.world_t_rx)
    per_epoch = [estimate_pose(epoch, office.receiver) for epoch in epochs]
    single, _ = pose_errors([e.world_T_rx if e.ok else None for e in per_epoch],
                            trajectory.world_R_rx, trajectory.world_t_rx)
    assert np.sqrt(np.nanmean(causal**2)) < np.sqrt(np.nanmean(single**2))
    if mode == "isam2":
        final, _ = pose_errors(online.final_poses, trajectory.world_R_rx, trajectory.world_t_rx)
        batch_error, _ = pose_errors(batch.poses, trajectory.world_R_rx, trajectory.world_t_rx)
        smoothed = np.isfinite(final)  # from the start on
        np.testing.assert_allclose(np.sqrt(np.mean(final[smoothed]**2)),
                                   np.sqrt(np.mean(batch_error[smoothed]**2)), rtol=0.05)


@pytest.mark.parametrize("intrinsics_std", [None, 2e-5])
def test_a_bounded_isam2_horizon_gives_the_whole_history_online_estimates(intrinsics_std):
    """Linearized once, the problem is linear: marginalizing the past beyond the horizon changes
    no online estimate or covariance (also with a shared intrinsics variable)."""
    from qada_gtsam.online.graph_tracker import track_online

    office, trajectory, epochs = simulate(1.0, 3.0, seed=7)
    covariance = None if intrinsics_std is None else np.diag(np.full(3, intrinsics_std**2))
    runs = [track_online(epochs, trajectory.stamps_ns, office.receiver, mode="isam2",
                         covariances=True, horizon_s=horizon, intrinsics_covariance=covariance)
            for horizon in (None, 1.5)]
    whole, bounded = runs
    for a, b, ca, cb in zip(whole.online_poses, bounded.online_poses, whole.online_covariances,
                            bounded.online_covariances, strict=True):
        if a is None:  # before the start gate accepted a start: neither has a pose
            assert b is None
            continue
        np.testing.assert_allclose(a.localCoordinates(b), 0.0, atol=1e-9)
        np.testing.assert_allclose(cb, ca, rtol=1e-6, atol=1e-14)
    # the smoothed trajectory: poses that left the horizon keep their last estimate, within a
    # fraction of their (filtered) standard deviation of the whole-history smoothing
    ratios = [np.max(np.abs(a.localCoordinates(b)) / np.sqrt(np.diag(c)))
              for a, b, c in zip(whole.final_poses, bounded.final_poses,
                                 whole.online_covariances, strict=True) if a is not None]
    assert max(ratios) < 0.5  # measured 0.12 (fixed) and 0.27 (shared intrinsics) at 1 W


def test_a_factor_linearized_at_its_own_variables_matches_the_full_linearization():
    from qada_gtsam.factors.motion import ConstantVelocityPrior, pose_key, velocity_key
    from qada_gtsam.graphs.epoch_factors import EpochFactors
    from qada_gtsam.online.linearized import LocalLinearizer

    office, trajectory, epochs = simulate(5.0, 1.0, seed=2)
    factory = EpochFactors(office.receiver, office.receiver.intrinsics.as_vector(),
                           ConstantVelocityPrior())
    everything = gtsam.Values()
    for index in range(3):
        everything.insert(factory.initial_values(index, gtsam.Pose3(
            gtsam.Rot3(trajectory.world_R_rx[index]), trajectory.world_t_rx[index] + 0.01)))
        everything.update(velocity_key(index), np.array([0.3, -0.1, 0.02]) * index)
    graph = factory.factors(2, epochs[2], 0.02)
    linearizer = LocalLinearizer()
    linearizer.remember(pose_key(1), everything.atPose3(pose_key(1)))
    linearizer.remember(velocity_key(1), everything.atVector(velocity_key(1)))
    new = factory.initial_values(2, everything.atPose3(pose_key(2)))
    new.update(velocity_key(2), everything.atVector(velocity_key(2)))
    linear = linearizer.linearized(graph, new)
    for index in range(graph.size()):
        expected = graph.at(index).linearize(everything)
        got = linear.at(index).linearize(everything)
        np.testing.assert_allclose(got.augmentedInformation(), expected.augmentedInformation(),
                                   rtol=1e-9, atol=1e-9)
        assert linear.at(index).error(everything) == pytest.approx(
            graph.at(index).error(everything), rel=1e-9)


@pytest.mark.parametrize("case", ["paper", "as-built", "unweighted", "blackout"])
def test_the_batched_smoother_gives_the_graph_smoother_answer(case):
    """The batched smoother is the GTSAM graph's problem solved in numpy batches: the same poses,
    velocities and covariances (also for a receiver as built, unweighted, and through epochs
    without LEDs)."""
    from dataclasses import replace

    office, trajectory, epochs = simulate(5.0, 2.0, seed=11)
    receiver, weighting = office.receiver, "sigma"
    if case == "as-built":
        receiver = replace(receiver, intrinsics=receiver.intrinsics.with_build(
            (1.0, 1.01, 0.99, 1.005), 30e-6))
    if case == "unweighted":
        weighting = "unweighted"
    if case == "blackout":
        epochs = [epoch.subset(np.zeros(0, dtype=np.int64)) if 40 <= index < 60 else epoch
                  for index, epoch in enumerate(epochs)]
    # every solve to the graph's tolerance: the reference solves' looser one stops each path
    # anywhere within it (test_the_reference_solves_stop_within_a_small_part_of_the_std)
    runs = [smooth_trajectory(epochs, trajectory.stamps_ns, receiver, weighting=weighting,
                              pose_covariances=True, solver=solver, reference_tolerance=1e-12)
            for solver in ("batched", "graph")]
    batched, graph = runs
    assert batched.converged and graph.converged
    assert batched.final_cost == pytest.approx(graph.final_cost, rel=1e-9)
    for a, b, ca, cb in zip(batched.poses, graph.poses, batched.pose_covariances,
                            graph.pose_covariances, strict=True):
        # both stop within the solver's tolerance: 1e-7 (rad, m), or a thousandth of a std for
        # the unweighted cost, whose scale makes the relative tolerance stop earlier
        tolerance = np.maximum(1e-7, 1e-3 * np.sqrt(np.diag(cb)))
        assert np.all(np.abs(a.localCoordinates(b)) <= tolerance)
        np.testing.assert_allclose(ca, cb, rtol=1e-4, atol=1e-6 * np.abs(cb).max())
    np.testing.assert_allclose(batched.velocities, graph.velocities, atol=1e-6)


@pytest.mark.parametrize("power_w, seed", [(5.0, 11), (0.5, 6)])
def test_the_reference_solves_stop_within_a_small_part_of_the_std(power_w, seed):
    """The solves before the last stop at REFERENCE_RELATIVE_TOLERANCE: the smoother's answer
    stays within a hundredth of its std of the one with every solve converged to 1e-12."""
    office, trajectory, epochs = simulate(power_w, 4.0, seed=seed)
    loose, tight = (smooth_trajectory(epochs, trajectory.stamps_ns, office.receiver,
                                      pose_covariances=True, reference_tolerance=tolerance)
                    for tolerance in (REFERENCE_RELATIVE_TOLERANCE, 1e-12))
    assert loose.iterations <= tight.iterations
    for a, b, covariance in zip(loose.poses, tight.poses, tight.pose_covariances, strict=True):
        assert np.all(np.abs(a.localCoordinates(b)) <= 1e-2 * np.sqrt(np.diag(covariance)))


def test_the_block_tridiagonal_marginals_are_the_inverse_diagonal_blocks():
    from qada_gtsam.smoothing.banded_algebra import BatchSystem, marginal_blocks

    rng = np.random.default_rng(3)
    count, size = 6, 9
    factors = rng.normal(size=(2 * count * size, count * size))
    for row in range(factors.shape[0]):  # a banded design: each row touches two blocks
        block = (row // (2 * size)) % count
        keep = np.zeros(count * size, dtype=bool)
        keep[block * size:min(block + 2, count) * size] = True
        factors[row, ~keep] = 0.0
    dense = factors.T @ factors + np.eye(count * size)
    blocks = [dense[i * size:(i + 1) * size] for i in range(count)]
    system = BatchSystem.of_blocks(
        np.array([b[:, i * size:(i + 1) * size] for i, b in enumerate(blocks)]),
        np.array([b[:, (i + 1) * size:(i + 2) * size] for i, b in enumerate(blocks[:-1])]),
        np.zeros((count, size)), 0.0)
    inverse = np.linalg.inv(dense)
    for index, block in enumerate(marginal_blocks(system)):
        np.testing.assert_allclose(block, inverse[index * size:(index + 1) * size,
                                                  index * size:(index + 1) * size], rtol=1e-9)


def test_online_tracking_rejects_bad_settings():
    from qada_gtsam.online.graph_tracker import track_online

    office, trajectory, epochs = simulate(5.0, 1.0)
    with pytest.raises(ValueError, match="mode"):
        track_online(epochs, trajectory.stamps_ns, office.receiver, mode="kalman")
    with pytest.raises(ValueError, match="lag"):
        track_online(epochs, trajectory.stamps_ns, office.receiver, mode="fixed-lag", lag_s=0)


def test_ekf_is_consistent_by_nees_and_beats_per_epoch_estimation():
    from scipy.stats import chi2

    from qada_gtsam.online.ekf import run_ekf

    office, trajectory, epochs = simulate(5.0, 10.0, seed=6)
    result = run_ekf(epochs, trajectory.stamps_ns, office.receiver)
    assert result.coverage == 1.0 - result.start_waited / len(epochs)  # the start gate's wait
    nees = pose_nees(result.poses, result.covariances, trajectory.world_R_rx,
                     trajectory.world_t_rx)
    nees = nees[25:]  # after the initial transient
    inside = (nees > chi2.ppf(0.025, 6)) & (nees < chi2.ppf(0.975, 6))
    assert inside.mean() >= 0.9
    filtered, _ = pose_errors(result.poses, trajectory.world_R_rx, trajectory.world_t_rx)
    per_epoch = [estimate_pose(epoch, office.receiver) for epoch in epochs]
    single, _ = pose_errors([e.world_T_rx if e.ok else None for e in per_epoch],
                            trajectory.world_R_rx, trajectory.world_t_rx)
    assert np.sqrt(np.nanmean(filtered**2)) < 0.7 * np.sqrt(np.nanmean(single**2))


def test_trajectory_study_reports_every_mode_and_self_calibration():
    from qada_gtsam.experiments.trajectory_study import MODES, TrajectoryStudy, run_trajectory_study
    from qada_gtsam.per_epoch.start_gate import AGREEING_EPOCHS

    result = run_trajectory_study(TrajectoryStudy(trials=1, duration_s=3.0, power_w=5.0,
                                                  calibrate=True))
    for mode in MODES:
        keys = {"position", "orientation", "coverage", "ms_per_epoch", "measurement"}
        assert set(result[mode]) == (keys if mode == "epoch" else keys | {"consistency"})
        # the online trackers wait for a start they can trust (AGREEING_EPOCHS agreeing poses)
        assert result[mode]["coverage"] >= 1.0 - (AGREEING_EPOCHS - 1) / 151
        assert result[mode]["position"]["rmse"] < 0.2
    assert result["smooth"]["position"]["rmse"] < result["epoch"]["position"]["rmse"]
    assert {"km", "h"} <= set(result["intrinsics"])


def test_ekf_covariance_grows_honestly_through_a_blackout():
    from scipy.stats import chi2

    from qada_gtsam.online.ekf import run_ekf
    from qada_gtsam.simulation import apply_outages

    office, trajectory, epochs = simulate(5.0, 10.0, seed=7)
    epochs, removed = apply_outages(epochs, trajectory.stamps_ns, np.random.default_rng(8),
                                    dropout_fraction=0.1, blackout_s=(4.0, 5.0))
    assert removed["dropout"] > 0 and removed["blackout"] > 0
    seconds = (trajectory.stamps_ns - trajectory.stamps_ns[0]) * 1e-9
    blind = np.flatnonzero((seconds >= 4.0) & (seconds < 5.0))
    assert all(len(epochs[index]) < 3 for index in blind)
    result = run_ekf(epochs, trajectory.stamps_ns, office.receiver)
    # epochs with fewer than 3 LEDs still get poses; none but the start gate's wait goes without
    assert result.coverage == 1.0 - result.start_waited / len(epochs)
    before = np.trace(result.covariances[blind[0] - 1])
    during = np.trace(result.covariances[blind[-1]])
    assert during > 10 * before
    nees = pose_nees(result.poses, result.covariances, trajectory.world_R_rx,
                     trajectory.world_t_rx)
    nees = nees[25:]
    inside = (nees > chi2.ppf(0.025, 6)) & (nees < chi2.ppf(0.975, 6))
    assert inside.mean() >= 0.9
    in_blackout = nees[blind - 25]
    assert np.mean(in_blackout < chi2.ppf(0.975, 6)) >= 0.9  # not overconfident while blind


def test_a_log_without_noise_std_is_tracked_as_well_as_one_with_it():
    """The motion prior has units: without an estimated noise level the trackers followed it
    (30 cm against 3.3 cm for the smoother); with it they match the run that knows sigma_eta."""
    from qada_gtsam.online.ekf import run_ekf
    from qada_gtsam.online.graph_tracker import track_online
    from tests.helpers import office_log_with_and_without_noise_level

    office, trajectory, known, unknown = office_log_with_and_without_noise_level()
    stamps, receiver = trajectory.stamps_ns, office.receiver
    runs = {"smooth": lambda e: smooth_trajectory(e, stamps, receiver).poses,
            "isam2": lambda e: track_online(e, stamps, receiver).online_poses,
            "ekf": lambda e: run_ekf(e, stamps, receiver).poses}
    for mode, run in runs.items():
        rmse = [np.sqrt(np.nanmean(pose_errors(run(e), trajectory.world_R_rx,
                                               trajectory.world_t_rx)[0] ** 2))
                for e in (known, unknown)]
        assert rmse[1] < 1.2 * rmse[0], mode


def test_a_logged_receiver_without_noise_std_is_read_and_tracked_as_with_it():
    """The importer estimates the noise level from the log's negative (dark-quadrant) readings,
    so its dark-quadrant rule works without noise_std; the trackers then match."""
    from dataclasses import replace

    from qada_gtsam.online.graph_tracker import track_online
    from qada_gtsam.rss_log import RssLog, dark_quadrant_noise_std, log_epochs
    from qada_gtsam.simulated_logs import office_circle_log

    simulated = office_circle_log(np.random.default_rng(4), duration_s=4.0, power_w=5.0)
    truth_std = simulated.receiver.noise_std
    assert dark_quadrant_noise_std(simulated.log) == pytest.approx(truth_std, rel=0.05)
    with_std = log_epochs(simulated.log, simulated.led_map, simulated.receiver)
    without = log_epochs(simulated.log, simulated.led_map,
                         replace(simulated.receiver, noise_std=None))
    assert not without.epochs[0].noise_known
    dark = with_std.unusable["dark_quadrant"]
    assert abs(without.unusable["dark_quadrant"] - dark) <= 0.02 * dark
    assert without.skipped.get("negative", 0) <= 0.01 * dark
    truth = simulated.log.ground_truth
    rmse = [np.sqrt(np.nanmean(pose_errors(
        track_online(data.epochs, data.stamps_ns, simulated.receiver).online_poses,
        truth.world_R_rx, truth.world_t_rx)[0] ** 2)) for data in (with_std, without)]
    assert rmse[1] < 1.2 * rmse[0]
    # a log clipped at zero has no negative readings: no estimate, the old rules
    clipped = RssLog([replace(epoch, rss=np.clip(epoch.rss, 0.0, None))
                      for epoch in simulated.log.epochs])
    assert dark_quadrant_noise_std(clipped) is None
