"""The batched smoother's coarse-to-fine start on long logs (issue 27): the interpolation is exact
on uniform motion, and the solve from it is the solve from the per-epoch starts."""

from __future__ import annotations

import numpy as np
import pytest

from qada_gtsam.factors.motion import ConstantVelocityPrior
from qada_gtsam.factors.normdiff import Weighting
from qada_gtsam.model import so3
from qada_gtsam.smoothing.batch_smoother import BatchProblem, batch_start, solve_batched
from qada_gtsam.smoothing.coarse_start import coarse_start, interpolated
from tests.test_trajectory import simulate


def test_the_interpolation_is_exact_on_uniform_motion():
    stamps = np.arange(0, 2_000_000_000, 20_000_000, dtype=np.int64)  # 2 s at 50 Hz
    seconds = stamps * 1e-9
    rate, velocity = np.array([0.1, -0.3, 0.7]), np.array([0.4, -0.2, 0.05])
    start_R = so3.exp(np.array([[0.2, 0.1, -0.3]]))[0]
    rotations = start_R @ so3.exp(seconds[:, None] * rate)
    positions = np.array([1.0, 2.0, 1.5]) + seconds[:, None] * velocity
    velocities = np.tile(velocity, (stamps.size, 1))
    known = np.unique(np.append(np.arange(0, stamps.size, 7), stamps.size - 1))
    state = interpolated(stamps, stamps[known], rotations[known], positions[known],
                         velocities[known])
    np.testing.assert_allclose(state.rotations, rotations, atol=1e-12)
    np.testing.assert_allclose(state.positions, positions, atol=1e-12)
    np.testing.assert_allclose(state.velocities, velocities, atol=1e-12)
    # a quadratic path (constant acceleration) too: the cubic Hermite holds it
    acceleration = np.array([0.3, 0.1, -0.2])
    curved = positions + 0.5 * seconds[:, None] ** 2 * acceleration
    speeds = velocities + seconds[:, None] * acceleration
    state = interpolated(stamps, stamps[known], rotations[known], curved[known], speeds[known])
    np.testing.assert_allclose(state.positions, curved, atol=1e-12)
    np.testing.assert_allclose(state.velocities, speeds, atol=1e-12)


@pytest.mark.parametrize("power_w, seed", [(5.0, 3), (0.5, 8)])
def test_the_solve_from_the_coarse_start_is_the_solve_from_the_per_epoch_starts(power_w, seed):
    office, trajectory, epochs = simulate(power_w, 20.0, seed=seed)
    receiver, stamps = office.receiver, trajectory.stamps_ns
    prior, k = ConstantVelocityPrior(), receiver.intrinsics.model_vector()
    problem = BatchProblem(epochs, stamps, receiver, k, prior, Weighting.SIGMA)
    fine = solve_batched(problem, batch_start(epochs, receiver, receiver.intrinsics, stamps),
                         covariances=True)
    start = coarse_start(epochs, stamps, receiver, receiver.intrinsics, prior, Weighting.SIGMA)
    coarse = solve_batched(problem, start)
    assert fine.converged and coarse.converged
    assert coarse.final_cost == pytest.approx(fine.final_cost, rel=1e-10)
    for a, b, covariance in zip(coarse.poses, fine.poses, fine.pose_covariances, strict=True):
        assert np.all(np.abs(a.localCoordinates(b)) <= 1e-4 * np.sqrt(np.diag(covariance)))


def test_a_log_whose_kept_epochs_have_no_pose_starts_from_every_epoch(monkeypatch):
    """Every 8th epoch with 3 LEDs (no per-epoch pose) and the rest with theirs: the coarse start
    has nothing to start from and says so; the smoother then starts from every epoch's."""
    import qada_gtsam.smoothing.trajectory as trajectory
    from qada_gtsam.smoothing.coarse_start import COARSE_STRIDE
    from qada_gtsam.smoothing.trajectory import smooth_once

    office, truth, epochs = simulate(5.0, 4.0, seed=4)
    receiver, stamps = office.receiver, truth.stamps_ns
    sparse = [epoch.subset(np.arange(min(len(epoch), 3))) if index % COARSE_STRIDE == 0
              else epoch for index, epoch in enumerate(epochs)]
    assert coarse_start(sparse, stamps, receiver, receiver.intrinsics, ConstantVelocityPrior(),
                        Weighting.SIGMA) is None
    monkeypatch.setattr(trajectory, "COARSE_START_EPOCHS", 10)
    result = smooth_once(sparse, stamps, receiver)
    assert result.converged
    errors = [np.linalg.norm(np.asarray(pose.translation()) - position)
              for pose, position in zip(result.poses, truth.world_t_rx, strict=True)]
    assert np.sqrt(np.mean(np.square(errors))) < 0.02
