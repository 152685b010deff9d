"""The batched smoother's start on a long log, coarse to fine.

The smoother starts from each epoch's own pose (:func:`~qada_gtsam.smoothing.batch_smoother.
batch_start`), and from there Levenberg-Marquardt spends most of its first solve pulling the
few starts in a wrong minimum (four LEDs at low power explain a mirror pose) back to the
trajectory: on an hour-long office log at 5 W, 7 of its steps, each a linearization of 180 001
epochs, after 11 s of per-epoch solves. On a long log the same work is done on every
:data:`COARSE_STRIDE`-th epoch first: per-epoch starts there and the smoother on those epochs
alone (the constant-velocity prior over the longer steps), then the trajectory in between
interpolated from its poses and velocities (the positions as the cubic Hermite curve of both
ends' positions and velocities, the rotation along the geodesic). The full solve starts there,
near its optimum, and converges to the same one.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from qada_gtsam.config import ReceiverSpec
from qada_gtsam.epoch import EpochObservation
from qada_gtsam.epoch_table import EpochTable
from qada_gtsam.factors.level_floor import LevelFloor
from qada_gtsam.factors.motion import ConstantVelocityPrior
from qada_gtsam.factors.normdiff import Weighting
from qada_gtsam.intrinsics import Intrinsics
from qada_gtsam.model import so3
from qada_gtsam.smoothing.batch_smoother import (
    BatchProblem,
    BatchState,
    batch_start,
    solve_batched,
)

#: Logs of at least this many epochs start coarse to fine (:func:`coarse_start`).
COARSE_START_EPOCHS = 4096
#: Every how many epochs the coarse solve keeps (0.16 s at 50 Hz).
COARSE_STRIDE = 8
#: Levenberg-Marquardt's relative tolerance of the coarse solve: it gives only a start.
COARSE_RELATIVE_TOLERANCE = 1e-6


def coarse_start(epochs: Sequence[EpochObservation], stamps_ns: NDArray[np.int64],
                 receiver: ReceiverSpec, intrinsics: Intrinsics, prior: ConstantVelocityPrior,
                 weighting: Weighting, stride: int = COARSE_STRIDE,
                 level_floor: LevelFloor | None = None) -> BatchState | None:
    """Start poses and velocities of every epoch (module docstring), or ``None`` when no kept
    epoch has a per-epoch pose (the caller starts from every epoch's instead).

    Parameters
    ----------
    epochs : sequence of EpochObservation
        The log's epochs, K of them (an :class:`~qada_gtsam.epoch_table.EpochTable` is read
        without an object per epoch).
    stamps_ns : ndarray of int64, shape (K,)
    receiver, intrinsics, prior, weighting, level_floor
        As the full solve's.
    stride : int
        Every how many epochs the coarse solve keeps (with the last one).

    Returns
    -------
    BatchState or None
        ``world_T_rx`` (K, 3, 3) and (K, 3) m, and world velocities (K, 3) m/s.
    """
    if stride < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    stamps_ns = np.asarray(stamps_ns, dtype=np.int64)
    count = stamps_ns.size
    kept = np.unique(np.append(np.arange(0, count, stride), count - 1))
    coarse = (epochs.epochs_at(kept) if isinstance(epochs, EpochTable)
              else [epochs[index] for index in kept])
    problem = BatchProblem(coarse, stamps_ns[kept], receiver, intrinsics.model_vector(), prior,
                           weighting, level_floor=level_floor)
    try:
        starts = batch_start(coarse, receiver, intrinsics, stamps_ns[kept])
    except ValueError:  # no kept epoch has a per-epoch pose: they lie between the kept ones
        return None
    solution = solve_batched(problem, starts, relative_tolerance=COARSE_RELATIVE_TOLERANCE)
    rotations = np.array([pose.rotation().matrix() for pose in solution.poses])
    positions = np.array([np.asarray(pose.translation()) for pose in solution.poses])
    return interpolated(stamps_ns, stamps_ns[kept], rotations, positions, solution.velocities)


def interpolated(stamps_ns: NDArray[np.int64], known_ns: NDArray[np.int64],
                 rotations: NDArray[np.float64], positions: NDArray[np.float64],
                 velocities: NDArray[np.float64]) -> BatchState:
    """The states at ``stamps_ns`` (K,) between those known at ``known_ns`` (M,), increasing,
    covering them: rotations (M, 3, 3) along the geodesic, positions (M, 3) m and velocities
    (M, 3) m/s on the cubic Hermite curve of both ends."""
    segment = np.clip(np.searchsorted(known_ns, stamps_ns, side="right") - 1, 0,
                      max(known_ns.size - 2, 0))
    after = np.minimum(segment + 1, known_ns.size - 1)
    length = (known_ns[after] - known_ns[segment]) * 1e-9
    safe = np.where(length > 0.0, length, 1.0)
    fraction = np.where(length > 0.0, (stamps_ns - known_ns[segment]) * 1e-9 / safe, 0.0)
    start_R = rotations[segment]
    turn = so3.log(np.swapaxes(start_R, 1, 2) @ rotations[after])
    world_R = start_R @ so3.exp(fraction[:, None] * turn)
    f, h = fraction[:, None], safe[:, None]
    p0, p1, v0, v1 = positions[segment], positions[after], velocities[segment], velocities[after]
    world_t = ((2 * f**3 - 3 * f**2 + 1) * p0 + (f**3 - 2 * f**2 + f) * h * v0
               + (-2 * f**3 + 3 * f**2) * p1 + (f**3 - f**2) * h * v1)
    world_v = ((6 * f**2 - 6 * f) * p0 / h + (3 * f**2 - 4 * f + 1) * v0
               + (-6 * f**2 + 6 * f) * p1 / h + (3 * f**2 - 2 * f) * v1)
    return BatchState(world_R, world_t, world_v)
