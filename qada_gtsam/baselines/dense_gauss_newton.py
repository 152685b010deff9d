"""The paper's calibration solver as the reference: dense Gauss-Newton with the Moore-Penrose
pseudo-inverse over all parameters (eq. 27).

``theta = [k, xi_1, ..., xi_NT]`` (3 + 6 NT parameters); each iteration stacks the unweighted
residuals ``t - mu(theta)`` of every pose and LED and the dense Jacobian ``J`` (2 sum N_i rows),
and steps ``theta += pinv(J) (t - mu)`` (poses by ``T * Exp(xi)``). The cost is the paper's
eq. 26, the same as :func:`~qada_gtsam.calibration.bench.calibrate` with
``weighting="unweighted"``, so both reach the same minimum; the difference is the linear algebra:
the pseudo-inverse of the dense ``J`` costs ``O(NT^3)`` per iteration where GTSAM's sparse
elimination costs ``O(NT)``. It is the benchmark's reference, and a correctness cross-check.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import gtsam
import numpy as np

from qada_gtsam.config import ReceiverSpec
from qada_gtsam.epoch import EpochObservation
from qada_gtsam.intrinsics import Intrinsics
from qada_gtsam.model.measurement import predict_mu
from qada_gtsam.per_epoch.start import initial_pose


@dataclass(frozen=True)
class DenseCalibration:
    """Result of :func:`dense_gauss_newton_calibration`."""

    intrinsics: Intrinsics
    poses: list[gtsam.Pose3]
    iterations: int
    converged: bool
    cost: float


def dense_gauss_newton_calibration(epochs: Sequence[EpochObservation], receiver: ReceiverSpec, *,
                                   initial_poses: Sequence[gtsam.Pose3] | None = None,
                                   max_iterations: int = 50, tolerance: float = 1e-10,
                                   iteration_limit_s: float | None = None) -> DenseCalibration:
    """Calibrate by eq. 27 from the receiver's (design) intrinsics.

    Parameters
    ----------
    epochs : sequence of EpochObservation
        One per pose, each with enough LEDs for a closed-form initial pose.
    receiver : ReceiverSpec
    initial_poses : sequence of gtsam.Pose3, optional
        Default: the closed form with the design intrinsics (as ``calibrate``).
    max_iterations : int
    tolerance : float
        Stop when the step's norm, relative to the parameters' (m and rad), falls below it.
    iteration_limit_s : float, optional
        Stop (unconverged) after the first iteration that ends later than this many seconds.
    """
    import time

    k = receiver.intrinsics.model_vector().copy()
    if initial_poses is None:
        initial_poses = [initial_pose(epoch, k, receiver.aperture_radius)[0] for epoch in epochs]
    if any(pose is None for pose in initial_poses):
        raise ValueError("every epoch needs a closed-form initial pose")
    poses = list(initial_poses)
    count = len(epochs)
    rows = [2 * len(epoch) for epoch in epochs]
    offsets = np.concatenate([[0], np.cumsum(rows)])
    start = time.perf_counter()
    converged, cost, iteration = False, np.inf, 0
    while iteration < max_iterations:
        iteration += 1
        jacobian = np.zeros((offsets[-1], 3 + 6 * count))
        residual = np.zeros(offsets[-1])
        for index, (epoch, pose) in enumerate(zip(epochs, poses, strict=True)):
            prediction = predict_mu(pose.rotation().matrix(), np.asarray(pose.translation()),
                                    epoch.led_positions, k, receiver.aperture_radius,
                                    jacobians=True, luminaires=epoch.luminaires)
            block = slice(offsets[index], offsets[index + 1])
            residual[block] = (epoch.t - prediction.mu).ravel()
            jacobian[block, :3] = prediction.d_mu_d_intrinsics.reshape(-1, 3)
            jacobian[block, 3 + 6 * index:9 + 6 * index] = prediction.d_mu_d_pose.reshape(-1, 6)
        cost = 0.5 * float(residual @ residual)
        step = np.linalg.pinv(jacobian) @ residual
        k = k + step[:3]
        poses = [pose.retract(step[3 + 6 * i:9 + 6 * i]) for i, pose in enumerate(poses)]
        scale = np.linalg.norm(np.concatenate([k, *(np.asarray(p.translation()) for p in poses)]))
        if np.linalg.norm(step) <= tolerance * max(scale, 1e-12):
            converged = True
            break
        if iteration_limit_s is not None and time.perf_counter() - start > iteration_limit_s:
            break
    return DenseCalibration(Intrinsics(float(k[0]), float(k[1]), float(k[2])), poses, iteration,
                            converged, cost)
