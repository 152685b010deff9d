"""The smoother's leave-one-out reference: the deletion formula against a solve without the
epoch's measurement."""

from __future__ import annotations

import numpy as np

from qada_gtsam.per_epoch.noise_level import absolute_epochs
from qada_gtsam.smoothing.leave_one_out import leave_one_out_poses
from qada_gtsam.smoothing.trajectory import smooth_once
from tests.test_trajectory import simulate


def test_the_deletion_formula_is_the_solve_without_the_epoch():
    office, trajectory, epochs = simulate(1.0, 2.0, seed=5)
    receiver, k = office.receiver, office.receiver.intrinsics.model_vector()
    epochs = absolute_epochs(epochs, receiver, k)
    full = smooth_once(epochs, trajectory.stamps_ns, receiver, pose_covariances=True)
    moved = leave_one_out_poses(epochs, None, full.poses, full.pose_covariances, receiver, k)
    for index in (17, 50, 83):
        # the epoch without LEDs: the motion prior alone holds its pose
        without = list(epochs)
        without[index] = epochs[index].subset(np.zeros(0, np.int64))
        resolved = smooth_once(without, trajectory.stamps_ns, receiver, initial_poses=full.poses,
                               initial_velocities=full.velocities)
        information = np.linalg.inv(full.pose_covariances[index])
        shift = full.poses[index].localCoordinates(resolved.poses[index])
        error = moved[index].localCoordinates(resolved.poses[index])
        assert np.sqrt(shift @ information @ shift) > 0.5  # 1-2 std: the epoch's own weight
        assert np.sqrt(error @ information @ error) < 0.05 * np.sqrt(shift @ information @ shift)
