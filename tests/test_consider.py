"""The receiver file's parameter covariance in the tracked poses: the consider form (issue 24).

Each estimator's sensitivity ``S = d(pose) / d(theta)`` is checked against finite differences
(the estimator re-run with ``theta`` moved), the Schmidt update against the augmented Kalman
update's algebra, and ``C + S P S^T`` against the estimator's own covariance.
"""

from __future__ import annotations

from dataclasses import replace

import gtsam
import numpy as np
import pytest
from filterpy.kalman import ExtendedKalmanFilter

from qada_gtsam.assessment.consider import (
    ParameterUncertainty,
    conditional_covariances,
    consider_covariance,
    epoch_sensitivities,
    schmidt_update,
    split_joint,
)
from qada_gtsam.intrinsics import Intrinsics
from qada_gtsam.online.ekf import run_ekf
from qada_gtsam.online.graph_tracker import track_online
from qada_gtsam.per_epoch.estimate import estimate_pose
from qada_gtsam.pipelines.common import with_log_noise_level
from qada_gtsam.rss_log import log_epochs
from qada_gtsam.scenarios import load_scenario
from qada_gtsam.simulated_logs import office_circle_log
from qada_gtsam.simulation import AsBuiltTruth
from qada_gtsam.smoothing.trajectory import smooth_trajectory

K0 = Intrinsics(1e-4, -5e-5, 3.0e-3)
P3 = np.diag([1e-5, 1e-5, 2e-5]) ** 2
#: Steps of the finite differences, m (the model is smooth on this scale).
STEP_M = 1e-6


def office(duration_s: float, noise_std: float | None = None, seed: int = 3):
    """A receiver file with ``K0`` and ``P3`` and an office log of it (``noise_std`` A)."""
    receiver = load_scenario("paper_office").receiver.with_intrinsics(K0, P3)
    simulated = office_circle_log(np.random.default_rng(seed), power_w=5.0,
                                  duration_s=duration_s,
                                  receiver=replace(receiver, noise_std=noise_std))
    data = with_log_noise_level(log_epochs(simulated.log, simulated.led_map, simulated.receiver))
    return receiver, data


def moved(column: int, sign: float) -> Intrinsics:
    vector = K0.as_vector()
    vector[column] += sign * STEP_M
    return Intrinsics.from_vector(vector)


def finite_difference(solve, column: int) -> np.ndarray:
    """Central difference of the poses ``solve(intrinsics)`` returns, (K, 6) per metre."""
    minus, plus = solve(moved(column, -1.0)), solve(moved(column, 1.0))
    return np.array([np.full(6, np.nan) if a is None or b is None else a.localCoordinates(b)
                     for a, b in zip(minus, plus, strict=True)]) / (2 * STEP_M)


def test_uncertainty_reads_the_receiver_file_and_drops_exact_entries():
    receiver = load_scenario("paper_office").receiver
    assert ParameterUncertainty.of(receiver) is None
    uncertainty = ParameterUncertainty.of(receiver.with_intrinsics(K0, P3))
    assert uncertainty.names == ["um", "vm", "h"] and uncertainty.selection.fixed.size == 3
    full = np.zeros((7, 7))
    full[:3, :3], full[3, 3] = P3, 1e-6
    built = ParameterUncertainty.of(receiver.with_intrinsics(K0, parameter_covariance=full))
    assert built.names == ["um", "vm", "h", "gain_2"] and built.selection.fixed.size == 7
    np.testing.assert_array_equal(built.covariance, full[:4, :4])


def test_consider_algebra_round_trips():
    rng = np.random.default_rng(0)
    root = rng.normal(size=(9, 9))
    joint = root @ root.T
    conditional, sensitivity = split_joint(joint)
    np.testing.assert_allclose(consider_covariance(conditional, sensitivity, joint[6:, 6:]),
                               joint[:6, :6], rtol=1e-12, atol=1e-12)
    back = conditional_covariances([joint[:6, :6]], sensitivity[None], joint[6:, 6:])[0]
    np.testing.assert_allclose(back, conditional, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("solver", ["batched", "graph"])
def test_smoother_sensitivity_is_the_derivative_of_the_solution(solver):
    """Noise-free, the Gauss-Newton sensitivity is the exact derivative of the re-solved
    smoother (measured: 7e-5 of the largest entry, the differences' own error)."""
    receiver, data = office(3.0, noise_std=4e-12)
    consider = ParameterUncertainty.of(receiver)
    result = smooth_trajectory(data.epochs, data.stamps_ns, receiver, pose_covariances=True,
                               consider=consider, solver=solver, max_iterations=100)

    def solve(intrinsics):
        return smooth_trajectory(data.epochs, data.stamps_ns, receiver, intrinsics=intrinsics,
                                 solver=solver, initial_poses=result.poses,
                                 max_iterations=100).poses

    for column in range(3):
        expected = finite_difference(solve, column)
        error = np.nanmax(np.abs(result.parameter_sensitivities[:, :, column] - expected))
        assert error < 1e-3 * np.nanmax(np.abs(expected))
    for total, held, sensitivity in zip(result.pose_covariances,
                                        result.conditional_pose_covariances,
                                        result.parameter_sensitivities, strict=True):
        np.testing.assert_allclose(total, held + sensitivity @ P3 @ sensitivity.T, rtol=1e-9)


def test_batched_and_graph_smoothers_give_the_same_sensitivities():
    receiver, data = office(2.0)
    consider = ParameterUncertainty.of(receiver)
    # one solve: the reference solves choose LEDs at each solver's own first solution, which
    # the two reach to their own tolerances (a 0.3% difference in S through the drops)
    batched, graph = (smooth_trajectory(data.epochs, data.stamps_ns, receiver,
                                        pose_covariances=True, consider=consider, solver=solver,
                                        reference_solves=1)
                      for solver in ("batched", "graph"))
    scale = np.abs(batched.parameter_sensitivities).max()
    np.testing.assert_allclose(batched.parameter_sensitivities, graph.parameter_sensitivities,
                               atol=1e-6 * scale)


@pytest.mark.parametrize("mode", ["isam2", "fixed-lag"])
def test_online_sensitivity_follows_the_re_run_tracker(mode):
    """The pin holds the estimate at the file's values (the poses of the tracker with the
    parameters fixed) and the regression on it is the tracker's sensitivity. Noise-free the
    finite differences agree to 1.0% of the largest entry (measured; the rest is the tracker's
    linearization at a prediction that itself moves with ``theta``). The pin is checked at the
    office's noise: noise-free data would hold ``theta`` a million times tighter than ``P``
    and pull it against the pin."""
    receiver, data = office(3.0)
    consider = ParameterUncertainty.of(receiver)
    result = track_online(data.epochs, data.stamps_ns, receiver, mode=mode, covariances=True,
                          consider=consider)
    fixed = track_online(data.epochs, data.stamps_ns, receiver, mode=mode, covariances=True)
    for pose, reference, covariance in zip(result.online_poses, fixed.online_poses,
                                           fixed.online_covariances, strict=True):
        if pose is None:  # before the start gate's start, in both
            assert reference is None
            continue
        error = pose.localCoordinates(reference)
        assert error @ np.linalg.solve(covariance, error) < 1e-3**2
    held = conditional_covariances(result.online_covariances, result.parameter_sensitivities,
                                   P3)
    for covariance, reference in zip(held, fixed.online_covariances, strict=True):
        if reference is None:
            continue
        np.testing.assert_allclose(covariance, reference, rtol=1e-5, atol=1e-8 * np.abs(
            reference).max())

    # nearly noise-free (the start gate's consistency test refuses a start at 4e-12, where the
    # moved parameters misfit the data by far more than its noise; at 4e-11: 1.0% of the entry)
    receiver, data = office(3.0, noise_std=4e-11)
    result = track_online(data.epochs, data.stamps_ns, receiver, mode=mode, covariances=True,
                          consider=consider)

    def solve(intrinsics):
        return track_online(data.epochs, data.stamps_ns, receiver, mode=mode,
                            intrinsics=intrinsics).online_poses

    for column in range(3):
        expected = finite_difference(solve, column)
        error = np.nanmax(np.abs(result.parameter_sensitivities[:, :, column] - expected))
        assert error < 0.02 * np.nanmax(np.abs(expected))

def test_schmidt_update_is_the_augmented_update_without_the_parameters_gain():
    rng = np.random.default_rng(4)
    size, considered, rows = 12, 9, 10
    root = rng.normal(size=(size, size))
    covariance = root @ root.T + np.eye(size)
    jacobian = rng.normal(size=(rows, size))
    noise_root = rng.normal(size=(rows, rows))
    noise = noise_root @ noise_root.T + np.eye(rows)
    innovation = rng.normal(size=rows)
    delta, updated = schmidt_update(covariance, jacobian, noise, innovation, considered)

    augmented = ExtendedKalmanFilter(dim_x=size, dim_z=rows)
    augmented.x, augmented.P = np.zeros((size, 1)), covariance.copy()
    augmented.update(innovation.reshape(-1, 1), lambda _x: jacobian,
                     lambda _x: np.zeros((rows, 1)), R=noise)
    np.testing.assert_allclose(delta[:considered], augmented.x.ravel()[:considered], rtol=1e-10)
    np.testing.assert_array_equal(delta[considered:], 0.0)
    np.testing.assert_allclose(updated[:considered], augmented.P[:considered], rtol=1e-9,
                               atol=1e-12)
    np.testing.assert_allclose(updated[considered:, considered:],
                               covariance[considered:, considered:], rtol=1e-12)
    # the augmented filter learns the parameters; the Schmidt filter does not
    assert np.trace(augmented.P[considered:, considered:]) < np.trace(
        covariance[considered:, considered:])


@pytest.mark.xfail(strict=True, reason=(
    "issue 24: the EKF now chooses and corrects its LEDs at the prediction with the parameters "
    "it holds (the dark-rule guard), so the re-run filters' finite differences include the "
    "guard's dependence on theta, which the Schmidt sensitivity does not model: 10.0% of the "
    "largest entry after 50 epochs against the 8% this test holds (measured)"))
def test_schmidt_ekf_sensitivity_follows_the_re_run_filter():
    """``P_x,theta P_theta,theta^-1`` is the filter's sensitivity to the considered values, to
    6.2% of the largest entry after the first second on this log (measured: the filter's gain
    moves with its linearization point, a term the covariance algebra leaves out; the start
    pose's own dependence on the values, through the closed form, decays within that second).
    Noise-free data are no test here: the pose covariance is then all ``S P S^T``, rank 3, and
    the update loses its precision."""
    receiver, data = office(5.0)
    consider = ParameterUncertainty.of(receiver)
    result = run_ekf(data.epochs, data.stamps_ns, receiver, consider=consider)
    plain = run_ekf(data.epochs, data.stamps_ns, receiver)

    def solve(intrinsics):
        return run_ekf(data.epochs, data.stamps_ns, receiver.with_intrinsics(intrinsics, P3),
                       consider=ParameterUncertainty.of(receiver.with_intrinsics(intrinsics,
                                                                                 P3))).poses

    later = slice(50, None)
    for column in range(3):
        expected = finite_difference(solve, column)[later]
        error = np.nanmax(np.abs(result.parameter_sensitivities[later, :, column] - expected))
        assert error < 0.08 * np.nanmax(np.abs(expected))
    # the consider covariance exceeds the filter's with the parameters exact, most along z
    ratio = result.covariances[-1][5, 5] / plain.covariances[-1][5, 5]
    assert ratio > 2.0


def test_epoch_sensitivity_is_the_derivative_of_the_per_epoch_solution():
    receiver, data = office(4.0, noise_std=4e-12)
    epochs = [epoch for epoch in data.epochs[::40] if len(epoch) >= 5]
    assert len(epochs) >= 3
    consider = ParameterUncertainty.of(receiver)
    poses = [estimate_pose(epoch, receiver).world_T_rx for epoch in epochs]
    sensitivities = epoch_sensitivities(epochs, poses, consider, receiver)

    def solve(intrinsics):
        return [estimate_pose(epoch, receiver, intrinsics=intrinsics).world_T_rx
                for epoch in epochs]

    for column in range(3):
        expected = finite_difference(solve, column)
        np.testing.assert_allclose(sensitivities[:, :, column], expected,
                                   atol=1e-3 * np.nanmax(np.abs(expected)))



def test_body_pose_intrinsics_factor_jacobians():
    from qada_gtsam.factors.motion import pose_key
    from qada_gtsam.factors.normdiff import NormDiffModel
    from qada_gtsam.factors.normdiff_factors import body_pose_intrinsics_factor
    from tests.test_imu import _spec

    receiver, data = office(0.2)
    consider = ParameterUncertainty.of(receiver)
    model = NormDiffModel(data.epochs[3], receiver.aperture_radius, receiver.noise_correlation)
    imu_T_rx = gtsam.Pose3(_spec().rx_T_imu).inverse()
    key, k_key = pose_key(0), gtsam.symbol("k", 0)
    factor = body_pose_intrinsics_factor(key, k_key, model, imu_T_rx, consider.selection)
    pose = office_truth_pose(receiver, 3).compose(imu_T_rx.inverse())
    values = gtsam.Values()
    values.insert(key, pose)
    values.insert(k_key, consider.selection.start() + 1e-6)
    analytic, _ = factor.linearize(values).jacobian()
    numeric = []
    for axis in range(9):
        errors = []
        for sign in (1.0, -1.0):
            moved = gtsam.Values()
            delta = np.zeros(9)
            delta[axis] = sign * (1e-7 if axis < 6 else 1e-10)
            moved.insert(key, pose.retract(delta[:6]))
            moved.insert(k_key, values.atVector(k_key) + delta[6:])
            errors.append(factor.whitenedError(moved))
        numeric.append((errors[0] - errors[1]) / (2 * (1e-7 if axis < 6 else 1e-10)))
    numeric = np.column_stack(numeric)
    np.testing.assert_allclose(analytic[:, :6], numeric[:, :6], atol=1e-6 * np.abs(
        numeric[:, :6]).max())
    np.testing.assert_allclose(analytic[:, 6:], numeric[:, 6:], atol=1e-5 * np.abs(
        numeric[:, 6:]).max())


def office_truth_pose(receiver, index: int) -> gtsam.Pose3:
    """The true pose of epoch ``index`` of :func:`office`'s log (same seed)."""
    simulated = office_circle_log(np.random.default_rng(3), power_w=5.0, duration_s=0.2,
                                  receiver=receiver)
    truth = simulated.log.ground_truth
    return gtsam.Pose3(gtsam.Rot3(truth.world_R_rx[index]), truth.world_t_rx[index])


def imu_office(duration_s: float):
    """A receiver file with ``K0`` and ``P3``, an office log with an IMU, the IMU's file."""
    from tests.test_imu import _spec

    spec = _spec()
    receiver = load_scenario("paper_office").receiver.with_intrinsics(K0, P3)
    simulated = office_circle_log(np.random.default_rng(3), power_w=5.0,
                                  duration_s=duration_s, receiver=replace(receiver,
                                                                          noise_std=None),
                                  imu=spec)
    data = with_log_noise_level(log_epochs(simulated.log, simulated.led_map, simulated.receiver))
    return receiver, data, simulated.log.imu, spec


@pytest.mark.parametrize("tracker", ["smooth", "isam2", "ekf"])
def test_inertial_trackers_carry_the_parameters(tracker):
    """With an IMU: the graph smoother's and ISAM2's ``S`` follow the re-run tracker to 0.2%
    and 0.5% of the largest entry (measured on this log), the Schmidt filter's to 1.2% after
    the first second; with the parameters held the poses and ``C`` are the plain tracker's."""
    from qada_gtsam.inertial.ekf import run_inertial_ekf
    from qada_gtsam.inertial.graph import smooth_inertial
    from qada_gtsam.inertial.online import track_online_inertial

    receiver, data, imu, spec = imu_office(3.0)
    consider = ParameterUncertainty.of(receiver)

    def run(intrinsics=None, uncertain=None):
        if tracker == "smooth":
            result = smooth_inertial(data.epochs, data.stamps_ns, receiver, imu, spec,
                                     intrinsics=intrinsics, consider=uncertain)
            return result, result.poses, result.pose_covariances
        if tracker == "isam2":
            result = track_online_inertial(data.epochs, data.stamps_ns, receiver, imu, spec,
                                           intrinsics=intrinsics, covariances=True,
                                           consider=uncertain)
            return result, result.online_poses, result.online_covariances
        moved = receiver.with_intrinsics(intrinsics or K0, P3)
        result = run_inertial_ekf(data.epochs, data.stamps_ns, moved, imu, spec,
                                  consider=uncertain and ParameterUncertainty.of(moved))
        return result, result.poses, result.covariances

    result, poses, covariances = run(uncertain=consider)
    _, plain_poses, plain_covariances = run()
    kept = [i for i, c in enumerate(plain_covariances) if c is not None and poses[i] is not None]
    if tracker != "ekf":  # the Schmidt gain differs from the plain filter's by design
        held = conditional_covariances(covariances, result.parameter_sensitivities, P3)
        for i in kept:
            error = poses[i].localCoordinates(plain_poses[i])
            assert error @ np.linalg.solve(plain_covariances[i], error) < 1e-3**2
            np.testing.assert_allclose(held[i], plain_covariances[i], rtol=1e-5,
                                       atol=1e-8 * np.abs(plain_covariances[i]).max())
    later = [i for i in kept if i >= (50 if tracker == "ekf" else 0)]
    tolerance = {"smooth": 0.005, "isam2": 0.01, "ekf": 0.03}[tracker]
    for column in (0, 2) if tracker == "smooth" else (2,):
        expected = finite_difference(lambda intrinsics: run(
            intrinsics, consider if tracker == "ekf" else None)[1], column)
        error = np.abs(result.parameter_sensitivities[later, :, column] - expected[later]).max()
        assert error < tolerance * np.abs(expected[later]).max()
    ratio = covariances[kept[-1]][5, 5] / plain_covariances[kept[-1]][5, 5]
    assert ratio > 2.0


def test_the_self_calibrating_smoother_reports_the_joint_marginals():
    """With free intrinsics the poses' marginals include the shared parameters: they equal the
    consider covariance ``C + S P S^T`` of the smoother with the parameters fixed at the
    estimate and ``P`` their marginal (a Schur-complement identity)."""
    from qada_gtsam.smoothing.trajectory import SELF_CALIBRATION_PRIOR

    receiver, data = office(3.0)
    # one solve each: the same LEDs and weights in both graphs (the reference solves would
    # choose them at each one's own first solution)
    free = smooth_trajectory(data.epochs, data.stamps_ns, receiver, intrinsics_mode="free",
                             prior=SELF_CALIBRATION_PRIOR, pose_covariances=True,
                             conditional_covariances=True, reference_solves=1)
    held = smooth_trajectory(data.epochs, data.stamps_ns, receiver, intrinsics=free.intrinsics,
                             prior=SELF_CALIBRATION_PRIOR, pose_covariances=True,
                             initial_poses=free.poses, solver="graph", reference_solves=1,
                             consider=ParameterUncertainty.from_covariance(
                                 free.intrinsics, free.intrinsics_covariance))
    for joint, considered, conditional in zip(free.pose_covariances, held.pose_covariances,
                                              free.conditional_pose_covariances, strict=True):
        np.testing.assert_allclose(considered, joint, rtol=1e-3, atol=1e-6 * np.abs(joint).max())
        assert np.trace(joint) > 1.2 * np.trace(conditional)  # the parameters' share is real


def test_the_observability_warning_names_h_with_the_distance():
    from qada_gtsam.assessment.observability import height_distance_trade, observability_of

    # a receiver under a plane of LEDs, moved away from them in proportion to h: ratio 1
    receiver, data = office(0.2)
    epochs = [epoch for epoch in data.epochs if len(epoch)]
    poses = [office_truth_pose(receiver, index) for index in range(len(epochs))]
    derivatives = []
    for epoch, pose in zip(epochs, poses, strict=True):
        offset = np.asarray(pose.translation()) - epoch.led_positions.mean(axis=0)
        world = offset / K0.h  # d(position)/dh for a pure scaling of the distance
        derivatives.append(np.concatenate([np.zeros(3), pose.rotation().matrix().T @ world]))
    ratio, distance = height_distance_trade(epochs, poses, np.array(derivatives), K0.h)
    assert ratio == pytest.approx(1.0, rel=1e-12) and 1.0 < distance < 3.0
    weak = observability_of(np.diag([1e-12, 1e-12, (0.1 * K0.h) ** 2]), K0, 2.5e-3,
                            height_distance=(ratio, distance))
    assert weak.poorly_observable == ["h"]
    assert weak.weak_direction == "h with the distance to the LEDs"
    assert "h with the distance to the LEDs" in weak.warning()
    assert weak.to_dict()["weak_direction"] == weak.weak_direction
    # the same std without the trade (a bench), or with km the weaker: not named
    bench = observability_of(np.diag([1e-12, 1e-12, (0.1 * K0.h) ** 2]), K0, 2.5e-3)
    assert bench.weak_direction is None and "distance" not in bench.warning()
    misaligned = observability_of(np.diag([(0.5 * 2.5e-3) ** 2, 1e-12, (0.1 * K0.h) ** 2]), K0,
                                  2.5e-3, height_distance=(ratio, distance))
    assert misaligned.weak_direction is None
    assert observability_of(np.diag([1e-14, 1e-14, 1e-14]), K0, 2.5e-3,
                            height_distance=(ratio, distance)).warning() is None


def test_rss_trackers_carry_the_parameters():
    """With the raw RSS and LED gain variables: the graph smoother's ``S`` (the gains
    re-estimated with the poses) follows the re-solved smoother, and ISAM2's pinned parameters
    leave its poses and ``C`` those of the plain tracker."""
    receiver, data = office(2.0, noise_std=4e-12)
    consider = ParameterUncertainty.of(receiver)
    result = smooth_trajectory(data.epochs, data.stamps_ns, receiver, pose_covariances=True,
                               consider=consider, measurement="rss", max_iterations=100)

    def solve(intrinsics):
        return smooth_trajectory(data.epochs, data.stamps_ns, receiver, intrinsics=intrinsics,
                                 measurement="rss", initial_poses=result.poses,
                                 max_iterations=100).poses

    expected = finite_difference(solve, 2)
    error = np.abs(result.parameter_sensitivities[:, :, 2] - expected).max()
    assert error < 1e-3 * np.abs(expected).max()
    receiver, data = office(2.0)
    online = track_online(data.epochs, data.stamps_ns, receiver, covariances=True,
                          consider=consider, measurement="rss")
    plain = track_online(data.epochs, data.stamps_ns, receiver, covariances=True,
                         measurement="rss")
    held = conditional_covariances(online.online_covariances, online.parameter_sensitivities,
                                   P3)
    for pose, reference, covariance, conditional in zip(
            online.online_poses, plain.online_poses, plain.online_covariances, held, strict=True):
        assert (pose is None) == (reference is None)  # the same start gate's wait
        if pose is None:
            continue
        error = pose.localCoordinates(reference)
        assert error @ np.linalg.solve(covariance, error) < 1e-3**2
        np.testing.assert_allclose(conditional, covariance, rtol=1e-4,
                                   atol=1e-8 * np.abs(covariance).max())


def test_an_as_built_file_carries_all_seven_parameters():
    """A 7x7 ``parameter_covariance`` (an as-built calibration's): the batched smoother's ``S``
    for a gain and the dead cross follows the re-solved smoother, and the EKF carries them."""
    theta = Intrinsics(1e-4, -5e-5, 3.0e-3, (1.0, 1.01, 0.99, 1.005), 30e-6)
    covariance = np.diag([1e-5, 1e-5, 2e-5, 2e-3, 2e-3, 2e-3, 1e-5]) ** 2
    receiver = load_scenario("paper_office").receiver.with_intrinsics(
        theta, parameter_covariance=covariance)
    simulated = office_circle_log(np.random.default_rng(3), power_w=5.0, duration_s=2.0,
                                  receiver=replace(receiver, noise_std=4e-12),
                                  as_built=AsBuiltTruth(theta.quadrant_gains, theta.quadrant_gap))
    data = with_log_noise_level(log_epochs(simulated.log, simulated.led_map, simulated.receiver))
    consider = ParameterUncertainty.of(receiver)
    assert consider.names == ["um", "vm", "h", "gain_2", "gain_3", "gain_4", "gap"]
    result = smooth_trajectory(data.epochs, data.stamps_ns, receiver, pose_covariances=True,
                               consider=consider, max_iterations=100)
    for column, step in ((3, 1e-4), (6, 1e-6)):
        solutions = []
        for sign in (-1.0, 1.0):
            vector = theta.parameter_vector()
            vector[column] += sign * step
            solutions.append(smooth_trajectory(
                data.epochs, data.stamps_ns, receiver, intrinsics=Intrinsics.from_vector(vector),
                initial_poses=result.poses, max_iterations=100).poses)
        expected = np.array([a.localCoordinates(b) for a, b in zip(*solutions, strict=True)]) / (
            2 * step)
        error = np.abs(result.parameter_sensitivities[:, :, column] - expected).max()
        assert error < 1e-3 * np.abs(expected).max()
    filtered = run_ekf(data.epochs, data.stamps_ns, receiver, consider=consider)
    assert filtered.parameter_sensitivities.shape == (len(data.epochs), 6, 7)
    plain = run_ekf(data.epochs, data.stamps_ns, receiver)
    assert np.trace(filtered.covariances[-1]) > np.trace(plain.covariances[-1])
