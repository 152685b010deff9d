"""What the per-epoch estimator returns: one epoch's pose with its covariance and status, and the
flags that say why a converged estimate is still not a good pose."""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
from numpy.typing import NDArray

#: Fewest usable LEDs of a pose.
MIN_LEDS_FOR_POSE = 3
#: The flag of an estimate that failed the consistency check.
INCONSISTENT = "flagged inconsistent: no subset of the LEDs passes the outlier test"
#: The flag of a closed-form start from 3 LEDs: P3P has up to four exact solutions.
AMBIGUOUS = ("flagged ambiguous: up to four poses explain 3 LEDs exactly (P3P); "
             "give an initial pose (a tracker) or more LEDs")
#: The flag of a robust estimate where two subsets of the LEDs pass the outlier test with poses
#: that disagree (an outlier among 4 or 5 LEDs can fit a wrong pose).
AMBIGUOUS_SUBSETS = "flagged ambiguous: two subsets of the LEDs pass the outlier test with different poses"
#: The flag of a robust estimate without redundancy (3 LEDs fit any pose exactly).
UNVERIFIABLE = "flagged unverifiable: 3 LEDs leave no redundancy for the outlier test"


@dataclass(frozen=True)
class PoseEstimate:
    """One epoch's pose from the per-epoch estimator
    (:func:`~qada_gtsam.per_epoch.estimate.estimate_poses`, or the reference graph).

    Attributes
    ----------
    world_T_rx : gtsam.Pose3 or None
        The estimate (``None`` when it failed before solving).
    covariance : ndarray, shape (6, 6), or None
        In GTSAM's tangent ``[omega (rad), v (m)]`` at the estimate.
    iterations : int
    final_cost : float
        ``0.5 * sum of squared whitened residuals``.
    converged : bool
    reason : str
        Why it stopped or failed.
    leds_used : int
    variance_factor : float
        A-posteriori variance factor applied to ``covariance`` (1 when the noise level is known).
    initializer : str
        Where the initial pose came from.
    saturated_leds : int
        LEDs whose predicted spot leaves ``|s_j| < l`` at the estimate (their ``mu`` saturates and
        they no longer inform the pose; typically observations at the edge pushed out by noise).
    excluded_led_ids : tuple of int
        LEDs the outlier test removed (robust estimation only).
    flag : str
        Why a converged estimate is still not a good pose (empty when it is): 3 LEDs and a
        closed-form start (:data:`AMBIGUOUS`), or, with a robust loss, no subset of the LEDs
        passed the outlier test (:data:`INCONSISTENT`, :mod:`~qada_gtsam.assessment.outliers`),
        two subsets passed with poses that disagree (:data:`AMBIGUOUS_SUBSETS`), or 3 LEDs left
        nothing to test (:data:`UNVERIFIABLE`).
    """

    world_T_rx: gtsam.Pose3 | None
    covariance: NDArray[np.float64] | None
    iterations: int
    final_cost: float
    converged: bool
    reason: str
    leds_used: int
    variance_factor: float = 1.0
    initializer: str = ""
    saturated_leds: int = 0
    excluded_led_ids: tuple[int, ...] = ()
    flag: str = ""

    @property
    def ok(self) -> bool:
        """A converged estimate that no check flagged."""
        return self.converged and self.world_T_rx is not None and not self.flag

    @property
    def status(self) -> str:
        """``ok``, or why not: the flag, or the solver's reason."""
        return "ok" if self.ok else (self.flag or self.reason)

    def to_dict(self) -> dict:
        """Plain data for JSON/YAML (pose as translation and quaternion ``[x, y, z, w]``)."""
        pose = None
        if self.world_T_rx is not None:
            q = self.world_T_rx.rotation().toQuaternion()
            pose = {"translation_m": [float(v) for v in self.world_T_rx.translation()],
                    "quaternion_xyzw": [q.x(), q.y(), q.z(), q.w()]}
        return {"pose": pose,
                "covariance": None if self.covariance is None else self.covariance.tolist(),
                "iterations": self.iterations, "final_cost": self.final_cost,
                "converged": self.converged, "reason": self.reason, "leds_used": self.leds_used,
                "variance_factor": self.variance_factor, "initializer": self.initializer,
                "saturated_leds": self.saturated_leds,
                "excluded_led_ids": list(self.excluded_led_ids), "flag": self.flag}


def failed_estimate(reason: str, leds: int) -> PoseEstimate:
    """The estimate of an epoch that got no pose, and why."""
    return PoseEstimate(None, None, 0, float("nan"), False, reason, leds)
