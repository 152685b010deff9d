"""Robust estimation (issue 9): outlier test, flags, EKF gating, the fault studies."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from qada_gtsam.assessment.outliers import OutlierTest, led_distances
from qada_gtsam.epoch import EpochObservation
from qada_gtsam.evaluation import pose_errors
from qada_gtsam.experiments.pose_study import PoseStudy, run_pose_study
from qada_gtsam.experiments.trajectory_study import TrajectoryStudy, run_trajectory_study
from qada_gtsam.faults import FaultSettings, fault_generator
from qada_gtsam.online.ekf import run_ekf
from qada_gtsam.per_epoch.estimate import estimate_pose
from qada_gtsam.per_epoch.result import AMBIGUOUS, INCONSISTENT
from qada_gtsam.scenarios import load_scenario
from qada_gtsam.scenarios.trajectory import office_circle_trajectory
from qada_gtsam.simulation import simulate_observations, simulated_epochs


@pytest.fixture(scope="module")
def office_path():
    office = load_scenario("paper_office")
    leds, receiver, noise = office.led_map(5.0), office.receiver, office.noise_std()
    _, rotation, translation = office.path_poses(40, 0.0, np.random.default_rng(0))
    clean = simulate_observations(rotation, translation, leds, receiver, receiver.intrinsics,
                                  noise, np.random.default_rng(1))
    faulty = simulate_observations(rotation, translation, leds, receiver, receiver.intrinsics,
                                   noise, np.random.default_rng(1),
                                   faults=FaultSettings(outlier_fraction=0.15),
                                   fault_rng=fault_generator(0, 0))
    return (receiver, rotation, translation, simulated_epochs(clean, leds, receiver, noise),
            simulated_epochs(faulty, leds, receiver, noise), faulty, leds)


def _position_error(result, rotation, translation):
    truth = gtsam.Pose3(gtsam.Rot3(rotation), gtsam.Point3(*translation))
    return float(np.linalg.norm(truth.localCoordinates(result.world_T_rx)[3:]))


def test_robust_estimate_of_a_clean_epoch_is_close_to_the_plain_one(office_path):
    receiver, _, _, clean, _, _, _ = office_path
    for index in range(0, 40, 4):
        plain = estimate_pose(clean[index], receiver)
        robust = estimate_pose(clean[index], receiver, robust="huber")
        assert robust.ok and robust.excluded_led_ids == ()
        # Huber down-weights the 5% of clean LEDs beyond its threshold: a small part of a sigma
        difference = plain.world_T_rx.localCoordinates(robust.world_T_rx)
        assert difference @ np.linalg.solve(plain.covariance, difference) < 0.5**2


def test_reflections_are_excluded_or_flagged_never_reported_as_good(office_path):
    receiver, rotation, translation, clean, faulty, sim, leds = office_path
    hits = good = 0
    for index, epoch in enumerate(faulty):
        reflected = set(leds.ids[sim.faults.outliers[index] & sim.usable[index]].tolist())
        if not reflected or len(epoch) < 5:
            continue
        robust = estimate_pose(epoch, receiver, robust="huber")
        hits += reflected <= set(robust.excluded_led_ids)
        if robust.ok:
            good += 1
            reference = estimate_pose(clean[index], receiver)
            assert _position_error(robust, rotation[index], translation[index]) < 3 * max(
                _position_error(reference, rotation[index], translation[index]), 0.02)
        else:
            assert robust.flag == INCONSISTENT
    assert good >= 5 and hits >= 0.7 * good


def test_three_leds_from_a_closed_form_start_are_ambiguous(office_path):
    receiver, _, _, clean, _, _, _ = office_path
    three = clean[0].subset(np.arange(3))
    result = estimate_pose(three, receiver)
    assert result.converged and not result.ok and result.flag == AMBIGUOUS
    given = estimate_pose(three, receiver, initial=result.world_T_rx)
    assert given.ok  # a tracker's prediction resolves the ambiguity


def test_an_epoch_no_subset_can_clear_is_flagged(office_path):
    receiver, _, _, clean, _, _, _ = office_path
    epoch = clean[5].subset(np.arange(4))
    t = epoch.t.copy()
    t[0] = -t[0] * 0.5 + 0.3  # a gross error in one of 4 LEDs: any 3 fit, so nothing to check
    broken = EpochObservation(epoch.led_ids, epoch.led_positions, t, epoch.snr, True)
    result = estimate_pose(broken, receiver, robust="cauchy")
    assert not result.ok and result.flag == INCONSISTENT


def test_the_batched_pass_rule_is_the_scalar_one():
    test = OutlierTest()
    rng = np.random.default_rng(3)
    distances = rng.chisquare(2, size=(200, 9)) * rng.uniform(0.5, 3.0, size=(200, 1))
    distances[rng.random((200, 9)) < 0.2] = np.nan  # padding
    known = rng.random(200) < 0.7
    passes = test.passes(distances, known)
    for index in range(200):
        present = distances[index][np.isfinite(distances[index])]
        expected = (present.max(initial=0.0) <= test.led_threshold
                    and (not known[index]
                         or present.sum() <= test.consistency_threshold(present.size)))
        assert passes[index] == expected


def test_exclusion_subsets_are_exhaustive_among_few_leds_and_pruned_among_many():
    from qada_gtsam.per_epoch.exclusion import EXCLUSION_CANDIDATES, exclusion_subsets

    assert len(exclusion_subsets(6, 1, np.arange(6), np.zeros(6))) == 6  # 5 LEDs left: all
    assert len(exclusion_subsets(7, 2, np.arange(6), np.zeros(6))) == 21
    distances = np.array([1.0, 30.0, 2.0, 50.0, 0.5, 3.0, 9.0, 1.5])
    rows = np.arange(10, 18)
    subsets = exclusion_subsets(12, 1, rows, distances)
    assert len(subsets) == EXCLUSION_CANDIDATES
    dropped = [set(rows) - set(subset) for subset in subsets]
    assert dropped == [{13}, {11}, {16}]  # the largest d^2 first


def _pose_distance(a, b) -> float:
    """``sqrt(diff^T C^-1 diff)``: the Mahalanobis distance between two poses under ``b``'s
    6x6 covariance ``C``, ``diff = b.localCoordinates(a)`` in GTSAM's tangent ``[omega, v]`` (rad,
    m). 0.05 means the two estimates differ by 0.05 of the pose's standard deviation in the
    direction in which they differ."""
    difference = b.world_T_rx.localCoordinates(a.world_T_rx)
    return float(np.sqrt(difference @ np.linalg.solve(b.covariance, difference)))


@pytest.mark.parametrize("robust", ["huber", "cauchy"])
def test_the_exclusion_solves_as_the_reference_graph_and_per_epoch(robust):
    """On every epoch of an office path with 10% reflections: each kept subset's robust solve is
    the GTSAM graph's (:func:`reference_pose_graph` from the estimate, within 1e-6 rad or m), and
    an epoch estimated alone gets the outcome it gets in the batch (a pose or not, the flag, the
    excluded LEDs) with a pose within 0.05 of its standard deviation (:func:`_pose_distance`).
    (Until issue 25 this held the batched search against a sequential one.)"""
    from qada_gtsam.per_epoch.exclusion import estimate_poses_robust
    from qada_gtsam.per_epoch.reference_graph import reference_pose_graph

    office = load_scenario("paper_office")
    leds, receiver, noise = office.led_map(5.0), office.receiver, office.noise_std()
    _, rotation, translation = office.path_poses(60, 0.0, np.random.default_rng(7))
    sim = simulate_observations(rotation, translation, leds, receiver, receiver.intrinsics,
                                noise, np.random.default_rng(8),
                                faults=FaultSettings(outlier_fraction=0.1),
                                fault_rng=fault_generator(7, 0))
    faulty = simulated_epochs(sim, leds, receiver, noise)
    batched = estimate_poses_robust(faulty, receiver, robust=robust)
    single = [estimate_pose(epoch, receiver, robust=robust) for epoch in faulty]
    for a, b in zip(batched, single, strict=True):
        assert (a.ok, a.flag, a.excluded_led_ids) == (b.ok, b.flag, b.excluded_led_ids)
    posed = [(a, b) for a, b in zip(batched, single, strict=True) if b.ok]
    assert len(posed) >= 50 and sum(len(b.excluded_led_ids) > 0 for _, b in posed) >= 10
    assert max(_pose_distance(a, b) for a, b in posed) <= 0.05
    for estimate, epoch in zip(batched, faulty, strict=True):
        if not estimate.ok:
            continue
        kept = epoch.subset(np.flatnonzero(~np.isin(epoch.led_ids, estimate.excluded_led_ids)))
        reference = reference_pose_graph(kept, receiver, robust=robust,
                                         initial=estimate.world_T_rx)
        assert np.max(np.abs(reference.world_T_rx.localCoordinates(estimate.world_T_rx))) < 1e-6


def test_the_led_statistic_is_calibrated_on_clean_data(office_path):
    receiver, _, _, clean, _, _, _ = office_path
    distances = np.concatenate([
        led_distances(epoch, _predicted_mu(estimate_pose(epoch, receiver), epoch, receiver),
                      receiver.noise_correlation) for epoch in clean])
    # about chi-square(2) less the pose's 6 of 2N dimensions: mean 2 (1 - 3/N), N ~ 7
    assert 0.9 < distances.mean() < 2.0
    assert np.mean(distances > OutlierTest(alpha=0.05).led_threshold) < 0.06


def _predicted_mu(result, epoch, receiver):
    from qada_gtsam.model.measurement import predict_mu

    pose = result.world_T_rx
    return predict_mu(pose.rotation().matrix(), np.asarray(pose.translation()),
                      epoch.led_positions, receiver.intrinsics.as_vector(),
                      receiver.aperture_radius).mu


def test_ekf_gating_rejects_reflections():
    office = load_scenario("paper_office")
    leds, receiver, noise = office.led_map(1.0), office.receiver, office.noise_std()
    trajectory = office_circle_trajectory(duration_s=8.0, rng=np.random.default_rng(2))
    sim = simulate_observations(trajectory.world_R_rx, trajectory.world_t_rx, leds, receiver,
                                receiver.intrinsics, noise, np.random.default_rng(3),
                                faults=FaultSettings(outlier_fraction=0.1),
                                fault_rng=fault_generator(0, 1))
    epochs = simulated_epochs(sim, leds, receiver, noise)
    errors = {}
    for label, alpha in (("plain", None), ("gated", 1e-3)):
        result = run_ekf(epochs, trajectory.stamps_ns, receiver, gate_alpha=alpha)
        position, _ = pose_errors(result.poses, trajectory.world_R_rx, trajectory.world_t_rx)
        errors[label] = float(np.sqrt(np.nanmean(position**2)))
        if alpha:  # of the reflections the dark-rule guard kept (it drops by the prediction,
            # not by the reading: the same share of reflections as of all LEDs)
            kept = 1.0 - result.dark_rule_dropped / sim.usable.sum()
            assert result.gated_leds >= 0.8 * kept * sim.faults.outliers[sim.usable].sum()
    assert errors["gated"] < 0.5 * errors["plain"]


def test_quick_fault_studies_report_the_clean_reference():
    faults = FaultSettings(outlier_fraction=0.1)
    plain = run_pose_study(PoseStudy(trials=1, samples=30, exact_bounds=False, faults=faults))
    robust = run_pose_study(PoseStudy(trials=1, samples=30, exact_bounds=False, faults=faults,
                                      robust="huber"))
    assert plain["clean"] == robust["clean"]
    assert robust["degradation"]["position"] < 1.5 < plain["degradation"]["position"]
    assert robust["outlier_test"]["reflections_excluded"] > 0
    fluctuating = run_pose_study(PoseStudy(trials=1, samples=30, exact_bounds=False,
                                           power_sigma=0.0667))
    assert fluctuating["degradation"]["position"] == pytest.approx(1.0, abs=0.05)
    trajectory = run_trajectory_study(TrajectoryStudy(
        trials=1, duration_s=4.0, robust="cauchy",
        faults=FaultSettings(outlier_fraction=0.1, stamp_jitter_ms=1.0, gaps=1, gap_s=0.5)))
    assert trajectory["log"]["not_in_log"] >= 20 and trajectory["log"]["reflections"] > 0
    assert trajectory["ekf"]["gating"]["gated_leds"] > 0
    assert trajectory["smooth"]["coverage"] == 1.0


def test_a_kidnapped_receiver_is_flagged_by_the_trackers_never_reported_as_good():
    """After 3 s the observations come from a path 1.5 m away (a kidnapped robot): the robust
    trackers cannot follow under their motion prior; they must say so."""
    from qada_gtsam.online.graph_tracker import track_online

    office = load_scenario("paper_office")
    leds, receiver, noise = office.led_map(5.0), office.receiver, office.noise_std()
    trajectory = office_circle_trajectory(duration_s=6.0, rng=np.random.default_rng(4))
    moved = trajectory.world_t_rx.copy()
    moved[150:, :2] += [1.5, -1.0]
    sim = simulate_observations(trajectory.world_R_rx, moved, leds, receiver,
                                receiver.intrinsics, noise, np.random.default_rng(5))
    epochs = simulated_epochs(sim, leds, receiver, noise)
    online = track_online(epochs, trajectory.stamps_ns, receiver, mode="isam2", robust="cauchy")
    assert online.flagged_epochs > 0
    filtered = run_ekf(epochs, trajectory.stamps_ns, receiver, gate_alpha=1e-3)
    assert filtered.restarts >= 1
    position, _ = pose_errors(filtered.poses, trajectory.world_R_rx, moved)
    assert np.nanmax(position[-50:]) < 0.1  # re-acquired after the restart


@pytest.mark.parametrize(("outliers", "robust"), [(0.0, "huber"), (0.1, "huber"), (0.1, "cauchy")])
def test_robust_per_epoch_tracking_in_a_batch_agrees_with_estimate_pose(outliers, robust):
    """--mode epoch --robust runs the fault detection and exclusion on the whole log at once. The
    same epochs get a pose as estimated one at a time (estimate_pose, a batch of one), and every
    pose is within 0.05 of its standard deviation (sqrt(diff^T C^-1 diff) <= 0.05, C that
    estimate's covariance)."""
    from qada_gtsam.pipelines.common import with_log_noise_level
    from qada_gtsam.pipelines.track import track_log
    from qada_gtsam.rss_log import log_epochs
    from qada_gtsam.simulated_logs import office_circle_log

    faults = FaultSettings(outlier_fraction=outliers)
    simulated = office_circle_log(np.random.default_rng(5), duration_s=3.0, faults=faults,
                                  fault_rng=np.random.default_rng(6))
    data = log_epochs(simulated.log, simulated.led_map, simulated.receiver)
    fast = track_log(data, simulated.receiver, mode="epoch", robust=robust)
    reference = [estimate_pose(epoch, simulated.receiver, robust=robust)
                 for epoch in with_log_noise_level(data).epochs]
    assert [pose is not None for pose in fast.poses] == [r.ok for r in reference]
    distances = []
    for pose, r in zip(fast.poses, reference, strict=True):
        if pose is not None:
            difference = r.world_T_rx.localCoordinates(pose)
            distances.append(np.sqrt(difference @ np.linalg.solve(r.covariance, difference)))
    assert len(distances) >= 100 and max(distances) <= 0.05
