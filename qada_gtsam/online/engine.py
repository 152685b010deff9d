"""What a streaming tracker (:class:`~qada_gtsam.online.streaming.StreamingTracker`) asks of
the estimator it drives, epoch after epoch: ISAM2 and the fixed-lag smoother
(:class:`~qada_gtsam.online.graph_engine.GraphEngine`) and the EKF
(:class:`~qada_gtsam.online.ekf_engine.EkfEngine`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import gtsam
import numpy as np
from numpy.typing import NDArray

from qada_gtsam.assessment.consider import ParameterUncertainty
from qada_gtsam.assessment.dark_rule import DarkRuleGuard
from qada_gtsam.config import ReceiverSpec
from qada_gtsam.epoch import EpochObservation
from qada_gtsam.intrinsics import Intrinsics, ParameterSelection
from qada_gtsam.per_epoch.start_gate import StartCandidate


@dataclass(frozen=True)
class EngineUpdate:
    """What one epoch's update gave a tracker (ISAM2, the fixed-lag smoother or the EKF).

    Attributes
    ----------
    world_T_rx : gtsam.Pose3 or None
        The pose to report (``None``: withheld or lost).
    velocity : ndarray, shape (3,), or None
        World velocity, m/s (``None`` without a velocity in the state).
    timed : bool
        Whether the update ran to an estimate (its time is the epoch's latency).
    diverged : bool
        The divergence monitor fired at this epoch (the pose is withheld).
    restarted : bool
        The tracker lost the receiver and starts afresh at a later epoch.
    leds_excluded : int
        LEDs left out of this update by the innovation gate (the EKF's robust tracking).
    imu_biases : ndarray, shape (6,), or None
        The IMU's accelerometer (m/s^2) and gyroscope (rad/s) biases after the update (an
        estimator with an IMU).
    held : bool
        The estimator holds the epoch in a window (a warm-up): its pose comes with a later
        update's ``released``.
    released : tuple of (int, EngineUpdate)
        Epochs held before, by index, with what is now computed for them (a pose, velocity and
        biases, or nothing; no latency or covariance), oldest first; given with this epoch's
        update.
    """

    world_T_rx: gtsam.Pose3 | None = None
    velocity: NDArray[np.float64] | None = None
    timed: bool = False
    diverged: bool = False
    restarted: bool = False
    leds_excluded: int = 0
    imu_biases: NDArray[np.float64] | None = None
    held: bool = False
    released: tuple[tuple[int, EngineUpdate], ...] = ()


class Starter(Protocol):
    """Gives an estimator its start (:class:`~qada_gtsam.per_epoch.start_gate.StartGate`)."""

    def offer(self, epoch: EpochObservation, stamp_ns: int) -> StartCandidate | None:
        """The start at this epoch, or ``None`` to wait."""


class Engine(Protocol):
    """An online estimator between epochs.

    Attributes
    ----------
    gate : Starter
        Offered each epoch while the estimator holds no start (a
        :class:`~qada_gtsam.per_epoch.start_gate.StartGate`).
    guard : DarkRuleGuard
        Its dark-rule selection (it sees every epoch, tracked or not, in time order).
    k : ndarray
        The receiver's parameter vector the estimator starts from.
    """

    gate: Starter
    guard: DarkRuleGuard
    k: NDArray[np.float64]

    @property
    def tracking(self) -> bool:
        """Whether it holds a start."""

    def update(self, index: int, stamp_ns: int, dt_s: float | None, epoch: EpochObservation,
               start: StartCandidate | None) -> EngineUpdate:
        """Epoch ``index`` at ``stamp_ns``, ``dt_s`` after the one before; from ``start`` when
        the start gate has just given one."""

    def covariance(self, index: int
                   ) -> tuple[NDArray[np.float64] | None, NDArray[np.float64] | None]:
        """The last update's pose covariance (6x6) and its parameter sensitivity (6xE)."""

    def intrinsics(self) -> Intrinsics | None:
        """The receiver's parameters at the end, when estimated along."""


class ImuEngine(Engine, Protocol):
    """An online estimator that also takes IMU samples (the inertial EKF,
    :class:`~qada_gtsam.inertial.ekf_engine.InertialEkfEngine`, and the inertial graph's ISAM2
    and fixed-lag smoother, :class:`~qada_gtsam.inertial.graph_engine.InertialGraphEngine`,
    which holds epochs for its warm-up and has a ``flush()`` for the end of the stream).

    Attributes
    ----------
    imu_newest_ns : int or None
        The newest sample kept, in the receiver clock (ns); ``None`` before the first.
    """

    imu_newest_ns: int | None

    def push_imu(self, stamp_ns: int, angular_velocity: NDArray[np.float64],
                 linear_acceleration: NDArray[np.float64]) -> str | None:
        """Keep one sample (IMU clock, rad/s, m/s^2), or return why it is skipped."""


def held_parameters(receiver: ReceiverSpec, intrinsics: Intrinsics | None,
                    intrinsics_covariance: NDArray[np.float64] | None,
                    consider: ParameterUncertainty | None) -> ParameterSelection:
    """The receiver parameters a tracker holds: the consider form's (``consider``, held at the
    file's values) or those ``intrinsics_covariance`` makes a variable estimated along.

    Raises
    ------
    ValueError
        With both ``intrinsics_covariance`` and ``consider``.
    """
    if consider is not None and intrinsics_covariance is not None:
        raise ValueError("give either intrinsics_covariance (estimated along) or consider "
                         "(held at the file's values), not both")
    if consider is not None:
        return consider.selection
    return ParameterSelection.for_covariance(intrinsics or receiver.intrinsics,
                                             intrinsics_covariance)
