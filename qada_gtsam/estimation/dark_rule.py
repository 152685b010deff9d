"""Keeping an estimator's observations clear of the importer's dark rule.

The importer drops an LED whose quadrant reads below :data:`DARK_QUADRANT_NOISE_STDS` noise std
(:mod:`qada_gtsam.rss_log`): a quadrant that the light spot nearly misses reads noise around a
small mean, and the rule keeps the readings that came out high. The kept normalized differences
of such an LED are biased toward zero, by a good part of their noise when the quadrant's mean is
within a few noise std of the rule: a selection the model does not know. One epoch hardly sees
it; a tracker that averages an LED over hundreds of epochs does. On 1 W office logs (the issue
18 study) the IMU trackers' pose NEES was 20-46 on 6 dof from it.

The cure is a selection the noise cannot bias: an LED is used when its weakest quadrant is
*expected* at least :data:`DARK_RULE_MARGIN_STDS` noise std above the rule, at a pose that does
not depend on this epoch's noise (an online tracker's prediction, or a first pass's estimate),
and with the LED's RSS sum from an earlier epoch for the scale (:class:`DarkRuleGuard`): this
epoch's own sum would select its noise again, since the whitened residual moves with it. Three
std above the rule, the rule drops 0.1% of the readings of such a quadrant and shifts the kept
mean by 0.004 std. On 30 s office logs at 1 W a constant pose offset fitted to the residuals at
the true poses was 9.7 and 8.7 of its std along the boresight with every LED kept, 2.5 and 1.9
with this epoch's sum for the scale, and 1.6 and 1.0 with the earlier sum (the same as with the
noise-free sum). The LEDs given up (about 30% at 1 W) were the biased ones: the trackers' error
fell with them.

Without a noise level (a log clipped at zero and no ``noise_std``) there is no rule to keep
clear of, and every LED is kept.
"""

from __future__ import annotations

from collections.abc import Sequence

import gtsam
import numpy as np
from numpy.typing import NDArray

from qada_gtsam.epoch import EpochObservation
from qada_gtsam.model.spot_model import predict_areas
from qada_gtsam.model.usability import DARK_QUADRANT_NOISE_STDS

#: Noise std above the importer's dark rule at which an LED's weakest quadrant must be expected
#: for the LED to be used (module docstring).
DARK_RULE_MARGIN_STDS = 3.0
#: Oldest earlier RSS sum of an LED that :class:`DarkRuleGuard` scales with, s (5 epochs at
#: 50 Hz; an LED's sum changes by a few percent in that time on the office circle).
EARLIER_SUM_MAX_AGE_S = 0.1


def expected_weakest_quadrant(areas: NDArray[np.float64],
                              rss_sums: NDArray[np.float64]) -> NDArray[np.float64]:
    """Expected RSS of each LED's weakest quadrant: its share of the predicted spot times the
    measured RSS sum.

    Parameters
    ----------
    areas : ndarray, shape (N, 4)
        Predicted quadrant areas (or gains times areas), any unit.
    rss_sums : ndarray, shape (N,)
        Measured RSS sums, in the log's unit.

    Returns
    -------
    ndarray, shape (N,)
        In the log's unit.
    """
    shares = areas / areas.sum(axis=1, keepdims=True)
    return np.min(shares * rss_sums[:, None], axis=1)


def clear_of_dark_rule(epoch: EpochObservation, world_T_rx: gtsam.Pose3,
                       theta: NDArray[np.float64], aperture_radius: float,
                       margin_stds: float = DARK_RULE_MARGIN_STDS,
                       rss_sums: NDArray[np.float64] | None = None) -> NDArray[np.bool_]:
    """Which LEDs of ``epoch`` have their weakest quadrant expected at least ``margin_stds``
    noise std above the dark rule at ``world_T_rx`` (module docstring).

    Parameters
    ----------
    epoch : EpochObservation
        Needs its raw RSS; without them or without a noise level every LED is kept.
    world_T_rx : gtsam.Pose3
        The pose to expect at: one that does not depend on this epoch's noise.
    theta : ndarray, shape (3,) or (7,)
        The receiver's parameters (as the estimator holds them).
    aperture_radius : float
        ``l``, m.
    margin_stds : float
    rss_sums : ndarray, shape (N,), optional
        The LEDs' RSS sums to scale the shares with (default: this epoch's, which the selection
        then biases a little; :class:`DarkRuleGuard` gives earlier ones).

    Returns
    -------
    ndarray of bool, shape (N,)
    """
    keep = np.ones(len(epoch), dtype=bool)
    if not len(epoch) or epoch.raw is None or epoch.raw.noise_std is None:
        return keep
    rotation = world_T_rx.rotation().matrix()
    position = np.asarray(world_T_rx.translation())
    in_front = (epoch.led_positions - position) @ rotation[:, 2] > 0.0
    if not in_front.any():
        return keep
    areas = predict_areas(rotation, position, epoch.led_positions[in_front], theta,
                          aperture_radius, luminaires=None if epoch.luminaires is None
                          else epoch.luminaires.subset(np.flatnonzero(in_front))).areas
    sums = epoch.raw.rss.sum(axis=1) if rss_sums is None else np.asarray(rss_sums, float)
    weakest = expected_weakest_quadrant(areas, sums[in_front])
    level = (DARK_QUADRANT_NOISE_STDS + margin_stds) * epoch.raw.noise_std
    keep[in_front] = weakest >= level
    return keep


class DarkRuleGuard:
    """Selects the LEDs clear of the dark rule, epoch after epoch in time order, each scaled by
    its RSS sum at its latest earlier epoch within :data:`EARLIER_SUM_MAX_AGE_S` (module
    docstring), or by this epoch's when there is none.

    Attributes
    ----------
    dropped : int
        LED observations left out so far.
    """

    def __init__(self, theta: NDArray[np.float64], aperture_radius: float,
                 margin_stds: float = DARK_RULE_MARGIN_STDS) -> None:
        self.theta, self.aperture_radius, self.margin_stds = theta, aperture_radius, margin_stds
        self.dropped = 0
        self._earlier: dict[int, tuple[float, float]] = {}  # LED id -> (stamp s, RSS sum)

    def clear(self, epoch: EpochObservation, stamp_s: float,
              world_T_rx: gtsam.Pose3 | None) -> EpochObservation:
        """``epoch`` with only its LEDs clear of the rule at ``world_T_rx`` (``None``: all)."""
        if not len(epoch) or epoch.raw is None:
            return epoch
        current = epoch.raw.rss.sum(axis=1)
        sums = current.copy()
        for row, led in enumerate(epoch.led_ids.tolist()):
            earlier = self._earlier.get(led)
            if earlier is not None and stamp_s - earlier[0] <= EARLIER_SUM_MAX_AGE_S:
                sums[row] = earlier[1]
            self._earlier[led] = (stamp_s, float(current[row]))
        if world_T_rx is None:
            return epoch
        mask = clear_of_dark_rule(epoch, world_T_rx, self.theta, self.aperture_radius,
                                  self.margin_stds, sums)
        self.dropped += int(np.count_nonzero(~mask))
        return epoch if mask.all() else epoch.subset(np.flatnonzero(mask))


def clear_epochs(epochs: Sequence[EpochObservation], stamps_ns: NDArray[np.int64],
                 poses: Sequence[gtsam.Pose3 | None], theta: NDArray[np.float64],
                 aperture_radius: float, margin_stds: float = DARK_RULE_MARGIN_STDS
                 ) -> tuple[list[EpochObservation], int]:
    """Every epoch with only its LEDs clear of the dark rule at its pose (``None``: all kept),
    by a :class:`DarkRuleGuard` in time order.

    Returns
    -------
    epochs : list of EpochObservation
    dropped : int
        LED observations left out.
    """
    guard = DarkRuleGuard(theta, aperture_radius, margin_stds)
    kept = [guard.clear(epoch, stamp * 1e-9, pose)
            for epoch, stamp, pose in zip(epochs, np.asarray(stamps_ns), poses, strict=True)]
    return kept, guard.dropped
