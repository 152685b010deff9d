"""Motion priors: Jacobians of the constant-velocity step, its noise model, and the trackers through
a stretch with fewer than 3 usable LEDs (issue 6)."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from qada_gtsam.evaluation import nees_in_band, pose_errors, pose_nees
from qada_gtsam.factors.motion import (
    ConstantVelocityPrior,
    ConstantVelocityStep,
    RandomWalkPrior,
    motion_prior,
    pose_key,
    velocity_key,
)
from qada_gtsam.online.ekf import run_ekf
from qada_gtsam.online.graph_tracker import track_online
from qada_gtsam.simulation import apply_outages
from qada_gtsam.smoothing.trajectory import smooth_trajectory
from tests.helpers import central_difference
from tests.test_trajectory import simulate


def test_constant_velocity_jacobians_match_numerical_differentiation():
    rng = np.random.default_rng(3)
    previous = gtsam.Pose3.Expmap(rng.normal(size=6))
    current = previous.retract(0.3 * rng.normal(size=6))
    previous_velocity, current_velocity = rng.normal(size=3), rng.normal(size=3)
    step = ConstantVelocityStep(0.02)
    error = step.error(previous, previous_velocity, current, current_velocity)
    numeric = [
        central_difference(lambda d: step.error(previous.retract(d), previous_velocity, current,
                                                current_velocity), 6, 1e-6),
        central_difference(lambda d: step.error(previous, previous_velocity + d, current,
                                                current_velocity), 3, 1e-6),
        central_difference(lambda d: step.error(previous, previous_velocity, current.retract(d),
                                                current_velocity), 6, 1e-6),
        central_difference(lambda d: step.error(previous, previous_velocity, current,
                                                current_velocity + d), 3, 1e-6)]
    for analytic, expected in zip(step.jacobians(previous, current, error), numeric, strict=True):
        np.testing.assert_allclose(analytic, expected, atol=1e-8)


def test_constant_velocity_factor_is_zero_on_constant_velocity_and_has_the_right_shape():
    prior = ConstantVelocityPrior()
    graph = prior.factors(1, 0.1)
    velocity = np.array([0.5, -0.2, 0.1])
    values = gtsam.Values()
    start = gtsam.Pose3(gtsam.Rot3.Rz(0.3), gtsam.Point3(1.0, 2.0, 1.0))
    values.insert(pose_key(0), start)
    values.insert(pose_key(1), gtsam.Pose3(start.rotation(),
                                           gtsam.Point3(*(np.asarray(start.translation())
                                                          + 0.1 * velocity))))
    values.insert(velocity_key(0), velocity)
    values.insert(velocity_key(1), velocity)
    assert graph.error(values) < 1e-20
    linear = graph.linearize(values)
    assert linear.jacobian()[0].shape == (9, 18)


def test_constant_velocity_noise_is_the_discretized_white_acceleration():
    """Simulating the continuous model finely reproduces the step covariance."""
    prior = ConstantVelocityPrior(acceleration_density=0.4)
    rng = np.random.default_rng(0)
    dt, substeps, draws = 0.5, 200, 20000
    h = dt / substeps
    accelerations = rng.normal(scale=prior.acceleration_density / np.sqrt(h),
                               size=(draws, substeps))
    velocity = np.cumsum(accelerations * h, axis=1)
    position = np.sum(velocity * h, axis=1)
    empirical = np.cov(np.vstack([position, velocity[:, -1]]))
    expected = prior.covariance(dt)[np.ix_([3, 6], [3, 6])]
    np.testing.assert_allclose(empirical, expected, rtol=0.05)


def test_motion_priors_by_name():
    assert isinstance(motion_prior("random-walk"), RandomWalkPrior)
    assert isinstance(motion_prior("constant-velocity"), ConstantVelocityPrior)
    with pytest.raises(ValueError, match="constant-velocity"):
        motion_prior("spline")


def test_constant_velocity_smoother_recovers_a_noise_free_log_and_its_velocity():
    office, trajectory, epochs = simulate(5.0, 2.0, noise_free=True)
    result = smooth_trajectory(epochs, trajectory.stamps_ns, office.receiver,
                               prior=ConstantVelocityPrior())
    assert result.converged, result.reason
    position, orientation = pose_errors(result.poses, trajectory.world_R_rx, trajectory.world_t_rx)
    assert position.max() < 1e-6 and orientation.max() < 1e-6
    finite_difference = np.gradient(trajectory.world_t_rx, 0.02, axis=0)
    np.testing.assert_allclose(result.velocities[5:-5], finite_difference[5:-5], atol=0.01)


@pytest.fixture(scope="module")
def blackout_log():
    """10 s at 1 W, 10% dropout and a 1 s stretch (4-5 s) with at most 2 LEDs."""
    office, trajectory, epochs = simulate(1.0, 10.0, seed=7)
    epochs, _ = apply_outages(epochs, trajectory.stamps_ns, np.random.default_rng(8),
                              dropout_fraction=0.1, blackout_s=(4.0, 5.0))
    seconds = (trajectory.stamps_ns - trajectory.stamps_ns[0]) * 1e-9
    blind = (seconds >= 4.0) & (seconds < 5.0)
    assert all(len(epochs[index]) < 3 for index in np.flatnonzero(blind))
    return office, trajectory, epochs, blind


def _nees(poses, covariances, trajectory):
    return pose_nees(poses, covariances, trajectory.world_R_rx, trajectory.world_t_rx)


def test_smoother_covariance_grows_honestly_through_a_blackout(blackout_log):
    office, trajectory, epochs, blind = blackout_log
    result = smooth_trajectory(epochs, trajectory.stamps_ns, office.receiver,
                               pose_covariances=True)
    assert all(covariance is not None for covariance in result.pose_covariances)
    middle = np.flatnonzero(blind)[len(np.flatnonzero(blind)) // 2]
    # grows: 3.9x over the 1.2 s before (4.15x while the later solves chose their LEDs at the
    # previous solve, which kept 31 more LED observations before the blackout than the
    # leave-one-out reference does; the growth through the blackout itself is the same)
    assert (np.trace(result.pose_covariances[middle][3:, 3:])
            > 3.5 * np.trace(result.pose_covariances[middle - 60][3:, 3:]))
    assert nees_in_band(_nees(result.poses, result.pose_covariances, trajectory)[blind]) >= 0.9


@pytest.mark.parametrize("mode", ["isam2", "fixed-lag"])
def test_online_trackers_stay_consistent_through_a_blackout_like_the_ekf(mode, blackout_log):
    """With the same constant-velocity model the online smoothers' filtered poses match the EKF's
    and their covariances hold through the blackout."""
    office, trajectory, epochs, blind = blackout_log
    online = track_online(epochs, trajectory.stamps_ns, office.receiver, mode=mode,
                          covariances=True)
    filtered = run_ekf(epochs, trajectory.stamps_ns, office.receiver)
    nees = _nees(online.online_poses, online.online_covariances, trajectory)
    assert nees_in_band(nees[25:]) >= 0.9
    assert nees_in_band(nees[blind]) >= 0.9
    tracked, _ = pose_errors(online.online_poses, trajectory.world_R_rx, trajectory.world_t_rx)
    reference, _ = pose_errors(filtered.poses, trajectory.world_R_rx, trajectory.world_t_rx)
    np.testing.assert_allclose(np.sqrt(np.mean(tracked[blind] ** 2)),
                               np.sqrt(np.mean(reference[blind] ** 2)), rtol=0.2)


@pytest.mark.parametrize("tracker", ["ekf", "isam2", "fixed-lag"])
def test_uncertain_intrinsics_are_estimated_along_and_widen_the_covariance(tracker):
    """Trackers started from calibrated intrinsics off by their stated uncertainty stay
    consistent when given that covariance, and are overconfident without it."""
    from qada_gtsam.intrinsics import Intrinsics

    office, trajectory, epochs = simulate(5.0, 10.0, seed=9)
    covariance = 9.0 * office.intrinsics_covariance()  # a poor calibration: 35 um and 78 um
    offset = np.sqrt(np.diag(covariance)) * np.array([1.0, -1.0, 1.0])
    start = Intrinsics.from_vector(office.receiver.intrinsics.as_vector() + offset)

    def run(with_covariance: bool):
        given = covariance if with_covariance else None
        if tracker == "ekf":
            result = run_ekf(epochs, trajectory.stamps_ns, office.receiver, intrinsics=start,
                             intrinsics_covariance=given)
            return result.poses, result.covariances, result.intrinsics
        result = track_online(epochs, trajectory.stamps_ns, office.receiver, mode=tracker,
                              intrinsics=start, covariances=True, intrinsics_covariance=given)
        return result.online_poses, result.online_covariances, result.intrinsics

    poses, covariances, final = run(True)
    informed = _nees(poses, covariances, trajectory)[25:]
    assert nees_in_band(informed) >= 0.9
    error_before = np.abs(offset)
    error_after = np.abs(final.as_vector() - office.receiver.intrinsics.as_vector())
    assert error_after[2] < 0.5 * error_before[2]  # h is learnt from the motion
    poses, covariances, _ = run(False)
    assert np.mean(_nees(poses, covariances, trajectory)[25:]) > 1.5 * np.mean(informed)
