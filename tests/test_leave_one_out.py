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


def test_the_batched_solve_gives_the_held_out_poses_the_deletion_computes():
    """The batched smoother's held-out poses come from the terms of its marginals'
    linearization: the same poses as the deletion on its own, from the epochs and weights."""
    from qada_gtsam.assessment.dark_rule import at_reference

    office, trajectory, epochs = simulate(1.0, 2.0, seed=7)
    receiver, k = office.receiver, office.receiver.intrinsics.model_vector()
    epochs = absolute_epochs(epochs, receiver, k)
    first = smooth_once(epochs, trajectory.stamps_ns, receiver, pose_covariances=True)
    used, weights, _ = at_reference(epochs, trajectory.stamps_ns, first.poses, k,
                                    receiver.aperture_radius, receiver.noise_correlation)
    for kept, weights_mu in ((epochs, None), (used, weights)):
        solve = smooth_once(kept, trajectory.stamps_ns, receiver, pose_covariances=True,
                            held_out_poses=True, weights_mu=weights_mu)
        assert solve.held_out_poses is not None
        alone = leave_one_out_poses(kept, weights_mu, solve.poses, solve.pose_covariances,
                                    receiver, k)
        moved = [np.max(np.abs(a.localCoordinates(b))) for a, b in
                 zip(solve.held_out_poses, solve.poses, strict=True)]
        assert max(moved) > 1e-4  # the deletion moves the poses
        for a, b in zip(solve.held_out_poses, alone, strict=True):
            np.testing.assert_allclose(a.localCoordinates(b), 0.0, atol=1e-12)
    graph = smooth_once(epochs, trajectory.stamps_ns, receiver, pose_covariances=True,
                        held_out_poses=True, solver="graph")
    assert graph.held_out_poses is None  # the graph smoother leaves them to the deletion
