"""No confident wrong answer (issue 24): the per-epoch estimator withholds what fails its
consistency test, online trackers start only from poses that pass and agree, and the smoother
starts only from per-epoch poses that agree with a neighbour."""

from __future__ import annotations

from dataclasses import replace

import gtsam
import numpy as np

from qada_gtsam.assessment.outliers import OutlierTest
from qada_gtsam.evaluation import pose_errors
from qada_gtsam.per_epoch.epoch_gate import gated_epoch_poses
from qada_gtsam.per_epoch.start_gate import AGREEING_EPOCHS, StartCandidate, StartGate
from tests.test_trajectory import simulate


def test_the_per_epoch_estimator_recovers_a_noise_free_log_and_withholds_little_of_a_noisy_one():
    office, trajectory, epochs = simulate(5.0, 1.0, noise_free=True)
    # without noise the rounding alone fails a chi-square test at an infinite SNR: off here
    gated = gated_epoch_poses(epochs, trajectory.stamps_ns, office.receiver,
                              test=OutlierTest(consistency_alpha=1e-300))
    position, orientation = pose_errors(gated.poses, trajectory.world_R_rx, trajectory.world_t_rx)
    assert np.nanmax(position) < 1e-6 and np.nanmax(orientation) < 1e-6
    assert np.mean(np.isfinite(position)) == 1.0
    office, trajectory, epochs = simulate(5.0, 2.0, seed=8)
    gated = gated_epoch_poses(epochs, trajectory.stamps_ns, office.receiver)
    assert gated.withheld <= 1 and gated.ambiguous == 0  # a false alarm rate of 1e-4
    assert np.mean([pose is not None for pose in gated.poses]) > 0.99


def _corrupted(epoch, rows, offset=0.3):
    """``epoch`` with the normalized differences of ``rows`` moved by ``offset`` (a reflection's
    spot), within the lit range."""
    t = epoch.t.copy()
    t[rows] = np.clip(t[rows] + offset, -0.95, 0.95)
    return replace(epoch, t=t)


def test_an_epoch_that_fails_its_consistency_test_is_withheld_not_reported():
    office, trajectory, epochs = simulate(5.0, 0.2, seed=3)
    bad = [_corrupted(epoch, [0, 1]) if index % 2 else epoch
           for index, epoch in enumerate(epochs)]
    gated = gated_epoch_poses(bad, trajectory.stamps_ns, office.receiver)
    odd = np.arange(len(bad)) % 2 == 1
    assert gated.withheld == int(odd.sum())
    assert all(gated.poses[i] is None for i in np.flatnonzero(odd))
    assert all(gated.poses[i] is not None for i in np.flatnonzero(~odd))


def test_an_online_tracker_waits_for_poses_that_pass_and_agree():
    from qada_gtsam.online.ekf import run_ekf
    from qada_gtsam.online.graph_tracker import track_online

    office, trajectory, epochs = simulate(5.0, 2.0, seed=4)
    broken = 10  # the first epochs hold reflections: no start there
    bad = [_corrupted(epoch, [0, 1, 2]) if index < broken else epoch
           for index, epoch in enumerate(epochs)]
    for result in (track_online(bad, trajectory.stamps_ns, office.receiver, covariances=True),
                   run_ekf(bad, trajectory.stamps_ns, office.receiver)):
        poses = getattr(result, "online_poses", None) or result.poses
        first = next(i for i, pose in enumerate(poses) if pose is not None)
        assert first == broken + AGREEING_EPOCHS - 1
        assert result.start_waited == first


def test_a_start_far_from_its_neighbour_does_not_agree():
    office, _, _ = simulate(5.0, 0.1)
    gate = StartGate(office.receiver, office.receiver.intrinsics.model_vector())
    covariance = np.diag([1e-4] * 3 + [0.028**2] * 3)
    here = StartCandidate(0.0, gtsam.Pose3(gtsam.Rot3(), np.array([2.5, 2.5, 1.2])), covariance)
    near = StartCandidate(0.02, gtsam.Pose3(gtsam.Rot3(), np.array([2.51, 2.5, 1.2])), covariance)
    far = StartCandidate(0.02, gtsam.Pose3(gtsam.Rot3(), np.array([3.32, 2.5, 1.2])), covariance)
    assert gate.agree(here, near)
    assert not gate.agree(here, far)


def test_an_online_start_at_low_power_does_not_settle_in_a_second_minimum():
    """0.5 W, an independently seeded log (the consistency study's seed 2027, log 7, its first
    4 s): the start's per-epoch estimate is 0.8 m off with a std of a metre, and the start epoch
    keeps 3 LEDs clear of the dark rule. Its own factor's Gauss-Newton step once took ISAM2 and
    the fixed-lag smoother into a second minimum (2.3 m off with a 10 cm std: mean NEES 904 over
    these 4 s). With the start as its per-epoch estimate and the first second solved to
    convergence, both stay in the right basin and their NEES stays that of chi-square(6)."""
    from qada_gtsam.experiments.consistency_study import (
        ConsistencyStudy,
        consistency_log,
        track_errors,
    )
    from qada_gtsam.pipelines.track import track_log

    study = ConsistencyStudy(powers_w=(0.5,), trials=8, seed=2027, duration_s=4.0)
    data, receiver, rotations, positions = consistency_log(study, 0.5, 7)
    for mode in ("isam2", "fixed-lag"):
        track = track_log(data, receiver, mode=mode, with_fit=False)
        errors = track_errors(track.poses, track.covariances, rotations, positions)
        nees = errors["nees"][np.isfinite(errors["nees"])]
        assert track.start_waited < 20 and nees.size > 150
        assert np.nanmax(errors["position"]) < 1.0
        assert 3.0 < np.mean(nees) < 8.0 and np.max(nees) < 40.0


def test_a_rank_deficient_covariance_is_not_reported():
    """The per-epoch gate withholds a pose whose covariance is the pseudo-inverse of a
    rank-deficient information (seen on a 5 W epoch of a self-calibration study: smallest
    eigenvalue -5.6e-22 against 1.1e-5, which Cholesky passed and inversion did not)."""
    from qada_gtsam.per_epoch.epoch_gate import _positive_definite

    rng = np.random.default_rng(3)
    jacobian = rng.normal(size=(8, 6))
    assert _positive_definite(np.linalg.inv(jacobian.T @ jacobian))
    jacobian[:, 5] = jacobian[:, 4]  # one direction unobserved
    assert not _positive_definite(np.linalg.pinv(jacobian.T @ jacobian, hermitian=True))
    assert not _positive_definite(np.full((6, 6), np.nan))


def test_an_epoch_whose_second_minimum_is_the_worse_keeps_its_pose_and_covers_the_other():
    """0.3 W and each epoch cut to its 4 strongest LEDs: planar flips pass the consistency
    test. Where the second minimum explains the epoch less well, the first pose is reported with
    its covariance grown by the difference (a regression: that branch had lost the difference).
    With the likelihood region on: a flip is judged against the basin's own covariance, not the
    region's (which had hidden every flip of this log inside its 99.9% ellipsoid)."""
    office, trajectory, epochs = simulate(0.3, 2.0, seed=11)
    strongest = [epoch.subset(np.argsort(-epoch.snr)[:4]) if len(epoch) > 4 else epoch
                 for epoch in epochs]
    gated = gated_epoch_poses(strongest, trajectory.stamps_ns, office.receiver)
    assert gated.ambiguous >= 1
    for covariance in gated.covariances:
        if covariance is not None:
            assert np.all(np.linalg.eigvalsh(covariance) > 0)


#: A 4-LED epoch of the as-built self-calibration study (seed 2031, log 6, epoch 110): LEDs 14,
#: 18, 19, 20 of the office (three on one line), their normalized image points with the
#: calibrated receiver, and the true pose. SQPnP converged to the planar flip, which explained
#: the four LEDs better than the truth (whitened cost 0.12 against 0.87), and IPPE's homography
#: is undetermined by a T of four points (OpenCV returns NaN): no candidate led to the truth, and
#: the flip was reported with a 7 mm covariance (NEES 58 000).
T_SHAPED_LEDS = np.array([[2.5, 3.5, 3.0], [3.5, 2.5, 3.0], [3.5, 3.5, 3.0], [3.5, 4.5, 3.0]])
T_SHAPED_IMAGE = np.array([[3.770583466130135e-01, 3.419882763110810e-01],
                           [-4.423891531008160e-01, 3.174610618909834e-01],
                           [-9.664082089134480e-05, -7.915026452402013e-02],
                           [4.695216409861546e-01, -4.997532867808054e-01]])
T_SHAPED_TRUTH = np.array([[-0.66447745, -0.73631444, -0.12771358, 3.61442105],
                           [0.74609489, -0.66337398, -0.05724831, 3.50402476],
                           [-0.0425691, -0.13332666, 0.9901575, 1.36169928],
                           [0.0, 0.0, 0.0, 1.0]])


def test_four_leds_with_three_on_a_line_give_a_candidate_in_each_basin():
    """The second-minimum search of a T of four LEDs: SQPnP gives the flip and IPPE nothing
    finite, and the P3P solutions of its triples add candidates near the truth (0.03 of the
    tangent norm measured) and near the flip."""
    import cv2

    from qada_gtsam.epoch import EpochObservation
    from qada_gtsam.per_epoch.epoch_gate import closed_form_candidates
    from qada_gtsam.per_epoch.start import solve_pnp_candidates

    truth = gtsam.Pose3(T_SHAPED_TRUTH)

    def off(pose):
        return float(np.linalg.norm(truth.localCoordinates(pose)))

    sqpnp = solve_pnp_candidates(T_SHAPED_LEDS, T_SHAPED_IMAGE, cv2.SOLVEPNP_SQPNP)
    assert len(sqpnp) == 1 and off(sqpnp[0]) > 2.0
    ippe = solve_pnp_candidates(T_SHAPED_LEDS, T_SHAPED_IMAGE, cv2.SOLVEPNP_IPPE)
    assert not any(np.all(np.isfinite(pose.matrix())) for pose in ippe)
    epoch = EpochObservation(np.array([14, 18, 19, 20]), T_SHAPED_LEDS, np.zeros((4, 2)),
                             np.ones(4), True)
    distances = sorted(off(pose) for pose in closed_form_candidates(epoch, T_SHAPED_IMAGE))
    assert distances[0] < 0.1 and distances[-1] > 2.0


def test_two_minima_share_the_covariance_by_their_laplace_masses():
    """Equal costs and basins: ``C + d d^T / 2``; a far costlier other minimum: the reported
    covariance alone; and the error of a pose reported at the wrong one of two equal minima has
    a NEES of about 2 (inside the chi-square(6) band), where ``C + d d^T`` gave under 1."""
    from scipy.stats import chi2

    from qada_gtsam.per_epoch.epoch_gate import two_minima_covariance

    rng = np.random.default_rng(8)
    root = rng.normal(size=(6, 6))
    covariance = root @ root.T * 1e-4 + np.eye(6) * 1e-5
    difference = rng.normal(size=6)
    even = two_minima_covariance(covariance, covariance, difference, (1.0, 1.0),
                                 (covariance, covariance))
    assert np.allclose(even, covariance + 0.5 * np.outer(difference, difference))
    lopsided = two_minima_covariance(covariance, covariance, difference, (1.0, 80.0),
                                     (covariance, covariance))
    assert np.allclose(lopsided, covariance, rtol=1e-9, atol=0)
    nees = difference @ np.linalg.solve(even, difference)
    assert abs(nees - 2.0) < 0.01 and chi2.ppf(0.025, 6) < nees
    bound = covariance + np.outer(difference, difference)
    assert difference @ np.linalg.solve(bound, difference) < 1.0
