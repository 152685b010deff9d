"""Where an online tracker may start: a pose it can trust, or it waits.

A tracker started from a wrong pose with a confident covariance reports wrong poses as good for
as long as it takes to recover (seen on a 5 W office log: ISAM2 and the EKF started 0.82 m off
with a position std of 28 mm, NEES 30 000 at the second epoch). The gate accepts a start only
when the per-epoch estimate of :data:`AGREEING_EPOCHS` consecutive epochs each passes the
per-epoch gate (:func:`~qada_gtsam.per_epoch.epoch_gate.gated_epoch_poses`: the consistency
test and no second minimum; with a robust loss the robust estimate's own outlier test) and each
agrees with the one before it (each from one solve on every LED): the tangent difference
within the chi-square(6) quantile :data:`AGREEMENT_PROBABILITY` of the two covariances plus
the motion the prior allows between
them (the prior's initial speed std over the interval, and its rotation density). Until then the
tracker waits; every epoch it waits at is counted.
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
from numpy.typing import NDArray
from scipy.stats import chi2

from qada_gtsam.assessment.outliers import OutlierTest
from qada_gtsam.config import ReceiverSpec
from qada_gtsam.epoch import EpochObservation
from qada_gtsam.factors.motion import ConstantVelocityPrior
from qada_gtsam.factors.normdiff import Robust
from qada_gtsam.intrinsics import Intrinsics
from qada_gtsam.per_epoch.epoch_gate import (
    MIN_TESTED_LEDS,
    closed_form_candidates,
    consistency_limits,
    distinct_minimum,
    gated_epoch_poses,
    normalized_image_points_of,
)
from qada_gtsam.per_epoch.estimate import estimate_pose

#: Consecutive epochs whose per-epoch poses must pass and agree (0.06 s at 50 Hz).
AGREEING_EPOCHS = 3
#: Epochs waited after which consecutive agreeing poses start the tracker without the
#: consistency test (1 s at 50 Hz; :meth:`StartGate._test`).
MISFIT_FALLBACK_EPOCHS = 50
#: Probability of the chi-square(6) quantile within which consecutive poses agree.
AGREEMENT_PROBABILITY = 0.999


@dataclass(frozen=True)
class StartCandidate:
    """A per-epoch pose that passed: its stamp (s), pose and covariance (``[omega, v]``)."""

    stamp_s: float
    pose: gtsam.Pose3
    covariance: NDArray[np.float64]


class StartGate:
    """Offered the epochs before a tracker starts, in time order; gives the start (module
    docstring).

    Attributes
    ----------
    waited : int
        Epochs offered that did not start the tracker.
    """

    def __init__(self, receiver: ReceiverSpec, k: NDArray[np.float64],
                 robust: Robust | str = Robust.NONE,
                 motion: ConstantVelocityPrior | None = None,
                 agreeing: int = AGREEING_EPOCHS) -> None:
        self.receiver, self.k, self.robust = receiver, k, Robust(robust)
        self.motion = motion or ConstantVelocityPrior()
        self.agreeing = agreeing
        self.limit = float(chi2.ppf(AGREEMENT_PROBABILITY, 6))
        self.run: list[StartCandidate] = []
        self.waited = 0

    def _estimate(self, epoch: EpochObservation, stamp_ns: int) -> StartCandidate | None:
        if len(epoch) < MIN_TESTED_LEDS:
            return None
        intrinsics = Intrinsics.from_vector(self.k)
        if self.robust is not Robust.NONE or epoch.luminaires is not None:
            # the robust estimate runs its own outlier test and consistency check; luminaires:
            # the per-epoch estimate and its chi-square test (the epoch gate's statistic and
            # second minima model point sources)
            result = estimate_pose(epoch, self.receiver, intrinsics=intrinsics,
                                   robust=self.robust)
            if not result.ok or result.covariance is None:
                return None
            limit = consistency_limits([len(epoch)])[0]
            if (self.robust is Robust.NONE and epoch.noise_known
                    and not 2.0 * result.final_cost <= limit):
                return None
            if self.robust is Robust.NONE and self._second_minimum(epoch, result, limit):
                return None
            return StartCandidate(stamp_ns * 1e-9, result.world_T_rx, result.covariance)
        # one solve with every LED: a start needs the right basin and an honest covariance,
        # not the reweighted solves' freedom from bias (which drop LEDs near the dark rule)
        gated = gated_epoch_poses([epoch], np.array([stamp_ns]), self.receiver, intrinsics,
                                  solves=0, test=self._test())
        if gated.poses[0] is None or gated.ambiguous:
            return None
        return StartCandidate(stamp_ns * 1e-9, gated.poses[0], gated.covariances[0])

    def _second_minimum(self, epoch: EpochObservation, result, limit: float) -> bool:
        """Whether a closed-form candidate beyond the estimate's 99.9% ellipsoid converges to a
        second minimum that passes the consistency test and stays beyond it: the epoch gate's
        check, for the epochs it does not batch (luminaires). Without it an as-built receiver's
        tracker started in a planar flip, consistent with the next epochs too (a self-calibration
        study's log: 26 epochs with the attitude off by more than 0.5 rad, mean NEES 282)."""
        information = np.linalg.inv(result.covariance)

        def beyond(pose: gtsam.Pose3) -> bool:
            return distinct_minimum(result.world_T_rx, information, pose)

        image = normalized_image_points_of([epoch], self.k, self.receiver.aperture_radius)
        intrinsics = Intrinsics.from_vector(self.k)
        for candidate in closed_form_candidates(epoch, image):
            if not beyond(candidate):
                continue
            other = estimate_pose(epoch, self.receiver, intrinsics=intrinsics, initial=candidate)
            if not other.ok or (epoch.noise_known and not 2.0 * other.final_cost <= limit):
                continue
            if beyond(other.world_T_rx):
                return True
        return False

    def _test(self) -> OutlierTest | None:
        """The consistency test, or none after :data:`MISFIT_FALLBACK_EPOCHS` epochs without a
        start: a receiver whose parameters misfit every epoch (an uncalibrated one) fails the
        test everywhere, and the fit test, not the start, is where that is reported."""
        if self.waited < MISFIT_FALLBACK_EPOCHS:
            return None
        return OutlierTest(consistency_alpha=1e-300)

    def agree(self, earlier: StartCandidate, later: StartCandidate) -> bool:
        """Whether two consecutive candidates are one pose within their covariances and the
        motion allowed between them."""
        dt = max(later.stamp_s - earlier.stamp_s, 0.0)
        motion = np.zeros((6, 6))
        motion[:3, :3] = self.motion.rotation_density**2 * dt * np.eye(3)
        motion[3:, 3:] = (self.motion.initial_speed_std * dt) ** 2 * np.eye(3)
        difference = earlier.pose.localCoordinates(later.pose)
        total = earlier.covariance + later.covariance + motion
        return float(difference @ np.linalg.solve(total, difference)) <= self.limit

    def offer(self, epoch: EpochObservation, stamp_ns: int) -> StartCandidate | None:
        """The start when this epoch completes a run of agreeing candidates, else ``None``
        (counted in :attr:`waited`)."""
        candidate = self._estimate(epoch, stamp_ns)
        if candidate is None:
            self.run.clear()
        else:
            if self.run and not self.agree(self.run[-1], candidate):
                self.run.clear()
            self.run.append(candidate)
            if len(self.run) >= self.agreeing:
                self.run.clear()
                return candidate
        self.waited += 1
        return None
