"""What a streaming tracker (:class:`~qada_gtsam.online.streaming.StreamingTracker`) returns:
each epoch's estimate, and the counts of what it did with its messages."""

from __future__ import annotations

from dataclasses import dataclass, field

import gtsam
import numpy as np
from numpy.typing import NDArray

#: Distinct unknown LED ids remembered for the summary.
MAX_UNKNOWN_IDS = 100


@dataclass(frozen=True)
class StreamEstimate:
    """One epoch's result, returned as soon as it is computed.

    Attributes
    ----------
    stamp_ns : int
        The epoch's stamp, ns.
    index : int
        Its position among the epochs tracked (0, 1, ...).
    world_T_rx : gtsam.Pose3 or None
        The estimate right after the epoch's update; ``None`` while the tracker waits for a
        start, when it has diverged (the pose is withheld) or lost the receiver.
    covariance : ndarray, shape (6, 6), or None
        Its covariance in GTSAM's tangent ``[omega, v]`` (rad, m), with considered parameters
        ``C + S P S^T`` (``None`` without an update, without ``covariances`` or where GTSAM
        finds it indeterminate; a withheld pose keeps the covariance of the estimate, as the
        offline trackers do).
    velocity : ndarray, shape (3,), or None
        World velocity, m/s (``None`` under a random-walk prior or without an update).
    parameter_sensitivity : ndarray, shape (6, E), or None
        ``S = d(pose) / d(theta)`` of the considered parameters.
    start_waited : bool
        The start gate did not start the tracker at this epoch.
    diverged : bool
        The divergence monitor fired (robust tracking): the pose is withheld.
    restarted : bool
        The tracker lost the receiver here and waits for a new start.
    leds_excluded : int
        LEDs the EKF's innovation gate left out of this update.
    dark_rule_dropped : int
        LEDs left out as too close to the importer's dark rule at the prediction.
    led_ids : ndarray of int64, shape (N,), or None
    whitened_residuals : ndarray, shape (N, 2), or None
        With ``residuals``: each of the epoch's LEDs (also those the dark rule left out of the
        update) and its residual ``W (t - mu)`` at the reported pose, whitened by eq. 20's
        ``Sigma`` at that ``mu``. Post-fit residuals: where the model explains the LEDs their
        squared norms average somewhat below chi-square(2)'s 2 (the pose is fitted to them; 1.3
        on the follow test's 5 W log); an LED far above its 99% quantile is one it does not.
    imu_biases : ndarray, shape (6,), or None
        The IMU's accelerometer (m/s^2) and gyroscope (rad/s) biases (an estimator with an
        IMU). Its ``velocity`` is then the IMU's, not the receiver's (they differ by the
        rotation rate times the lever arm).
    latency_s : float
        Wall time of the update from the epoch's release to its pose, s (NaN without an
        update); the covariance query is not in it. Time held in the reordering window or the
        warm-up is not in it either.
    cpu_s : float
        The same update's CPU time (all threads), s.
    """

    stamp_ns: int
    index: int
    world_T_rx: gtsam.Pose3 | None = None
    covariance: NDArray[np.float64] | None = None
    velocity: NDArray[np.float64] | None = None
    parameter_sensitivity: NDArray[np.float64] | None = None
    start_waited: bool = False
    diverged: bool = False
    restarted: bool = False
    leds_excluded: int = 0
    dark_rule_dropped: int = 0
    imu_biases: NDArray[np.float64] | None = None
    led_ids: NDArray[np.int64] | None = None
    whitened_residuals: NDArray[np.float64] | None = None
    latency_s: float = float("nan")
    cpu_s: float = float("nan")


@dataclass(frozen=True)
class StreamCounts:
    """What a streaming tracker has done with its messages so far.

    Attributes
    ----------
    messages : int
        Messages pushed.
    epochs : int
        Epochs tracked (each gave one :class:`StreamEstimate`).
    poses : int
        Of them, those with a pose.
    pending : int
        Epochs held (reordering window and warm-up).
    skipped : dict of str to int
        Messages and rows dropped, by :class:`~qada_gtsam.rss_log.Skip` reason.
    unusable : dict of str to int
        LED observations the usability rules left out, by reason.
    unknown_led_ids : tuple of int
        Up to :data:`MAX_UNKNOWN_IDS` distinct LED ids not in the map.
    start_waited, diverged, restarts, leds_excluded, dark_rule_dropped : int
        Sums of the estimates' flags and counts.
    imu_messages : int
        IMU samples pushed (their skips are in ``skipped``).
    imu_waits_exceeded : int
        Epochs tracked without waiting longer for the IMU (module docstring, step 5).
    """

    messages: int = 0
    epochs: int = 0
    poses: int = 0
    pending: int = 0
    skipped: dict[str, int] = field(default_factory=dict)
    unusable: dict[str, int] = field(default_factory=dict)
    unknown_led_ids: tuple[int, ...] = ()
    start_waited: int = 0
    diverged: int = 0
    restarts: int = 0
    leds_excluded: int = 0
    dark_rule_dropped: int = 0
    imu_messages: int = 0
    imu_waits_exceeded: int = 0

    def summary(self) -> str:
        """One line: messages, epochs, poses and every count that is not zero."""
        parts = [f"{self.messages} messages", f"{self.epochs} epochs", f"{self.poses} poses"]
        named = {**self.skipped, **self.unusable, "pending": self.pending,
                 "start_waited": self.start_waited, "diverged": self.diverged,
                 "restarts": self.restarts, "leds_excluded": self.leds_excluded,
                 "dark_rule_dropped": self.dark_rule_dropped,
                 "imu_messages": self.imu_messages,
                 "imu_waits_exceeded": self.imu_waits_exceeded}
        parts += [f"{count} {name.replace('_', ' ')}" for name, count in sorted(named.items())
                  if count]
        if self.unknown_led_ids:
            parts.append(f"unknown LED ids {list(self.unknown_led_ids[:10])}")
        return ", ".join(parts)


def gathered_sensitivities(results: list[StreamEstimate], epochs: int, parameters: int | None
                           ) -> NDArray[np.float64] | None:
    """The parameter sensitivities of a finished log's estimates by epoch index, shape
    (epochs, 6, parameters), NaN where an epoch has none; ``None`` without considered
    parameters (``parameters`` is ``None``)."""
    if parameters is None:
        return None
    sensitivities = np.full((epochs, 6, parameters), np.nan)
    for result in results:
        if result.parameter_sensitivity is not None:
            sensitivities[result.index] = result.parameter_sensitivity
    return sensitivities
