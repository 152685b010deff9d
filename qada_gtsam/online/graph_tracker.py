"""Online tracking of a log, one update per epoch: ISAM2 holding the last
:data:`~qada_gtsam.online.incremental.ISAM2_HORIZON_S` seconds, or the fixed-lag smoother
holding ``lag_s`` seconds (older poses are marginalized; :mod:`~qada_gtsam.online.incremental`
has why, and why it changes no online estimate). Every factor reaches the solver linearized at
the prediction, once, at a cost per epoch that stays flat over an hour.

Both use the factors of :class:`~qada_gtsam.graphs.epoch_factors.EpochFactors` (QADA factor and
motion prior: constant velocity with a velocity variable per epoch, or a random walk), on the
LEDs clear of the importer's dark rule at the prediction and with ``Sigma`` evaluated there
(:mod:`~qada_gtsam.assessment.dark_rule`). The pose
reported for epoch ``k`` is the estimate right after its update (what a robot would use); ISAM2
also gives the final smoothed trajectory. Tracking starts at the first epoch with a closed-form
pose it can trust (:class:`~qada_gtsam.per_epoch.start_gate.StartGate`: consecutive per-epoch
estimates that pass their tests and agree); earlier epochs have none (counted in ``coverage``
and ``start_waited``). With a robust loss the candidates are the robust per-epoch estimates.

The start epoch's factor holds the LEDs the start gate's per-epoch estimate used, not those
clear of the dark rule at it: with fewer (3 at 0.5 W), the first update's single Gauss-Newton step
left a 0.8 m start 1.2 m off, in a second minimum (a receiver 0.9 m higher and tilted by 55
degrees) that held ISAM2 and the fixed-lag smoother there with a 10 cm std for 3 s (seed 2027's
0.5 W log 7 of the consistency study: mean NEES 181). For the first
:data:`~qada_gtsam.online.settle.SETTLE_S` seconds every update is also solved to
convergence (:mod:`~qada_gtsam.online.settle`).

The first pose starts from its closed-form solution, each later one from the previous estimate
(moved by its velocity under the constant-velocity prior), and a new velocity from the previous
one. Starting from the prediction rather than the epoch's own closed-form pose matters: at 1 W a
closed-form pose is off by decimetres, and ISAM2's single Gauss-Newton step per update did not
recover from it (online position RMSE 18 cm against 9 cm from the prediction, random walk, on a
10 s log with a blackout).

With a robust loss the tracker watches itself: when in
:data:`~qada_gtsam.assessment.outliers.DIVERGENCE_EPOCHS` consecutive epochs of 3 or more LEDs no
LED passes the per-LED outlier test at the updated estimate, it has lost the receiver, and from
then on its poses are withheld (``None``, counted in ``flagged_epochs``) until an epoch agrees
again: a diverged tracker never reports a pose as good.

:func:`track_online` is a loop over the streaming tracker
(:class:`~qada_gtsam.online.streaming.StreamingTracker`, which holds the start gate's wait and
the warm-up), fed the log's epochs in order; each epoch's update is
:class:`~qada_gtsam.online.graph_engine.GraphEngine`'s.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import gtsam
import numpy as np
from numpy.typing import NDArray

from qada_gtsam.assessment.consider import ParameterUncertainty
from qada_gtsam.config import LedMap, ReceiverSpec
from qada_gtsam.epoch import EpochObservation
from qada_gtsam.factors.level_floor import LevelFloor
from qada_gtsam.factors.motion import MotionPrior
from qada_gtsam.factors.normdiff import Robust, Weighting
from qada_gtsam.graphs.rss_graph import Measurement, RssSettings
from qada_gtsam.intrinsics import Intrinsics
from qada_gtsam.online.graph_engine import ONLINE_MODES, GraphOptions
from qada_gtsam.online.incremental import ISAM2_HORIZON_S
from qada_gtsam.online.stream_results import gathered_sensitivities
from qada_gtsam.online.streaming import StreamingTracker
from qada_gtsam.online.update_clock import UpdateClock

__all__ = ["ONLINE_MODES", "OnlineEstimate", "track_online"]


@dataclass(frozen=True)
class OnlineEstimate:
    """Result of :func:`track_online`.

    Attributes
    ----------
    mode : str
    stamps_ns : ndarray of int64, shape (K,)
    online_poses : list of gtsam.Pose3 or None
        Estimate of each epoch right after its update (None before tracking started).
    online_covariances : list of ndarray (6, 6) or None
        Their marginal covariances, when asked for (None where GTSAM finds the marginal
        indeterminate: an unbounded uncertainty, e.g. of a pose whose scale hangs on an
        unobservable h).
    final_poses : list of gtsam.Pose3 or None
        ISAM2's smoothed trajectory after the last update (None for fixed-lag).
    ms_per_epoch : ndarray, shape (K,)
        Wall time of each update, ms (NaN before tracking started), without the covariance query.
    cpu_ms_per_epoch : ndarray, shape (K,), optional
        The same updates' CPU time (:mod:`~qada_gtsam.online.update_clock`), ms.
    parameter_sensitivities : ndarray, shape (K, 6, E), optional
        With ``consider`` and covariances: ``S`` of each online pose for the uncertain
        parameters (NaN where none); ``online_covariances`` then hold ``C + S P S^T``.
    intrinsics : Intrinsics, optional
        The final estimate of uncertain intrinsics (None when they were fixed).
    flagged_epochs : int
        Epochs whose pose was withheld because the tracker had diverged (robust tracking only).
    restarts : int
        Times GTSAM found the system indeterminate (a tracker lost on bad data): the solver is
        started afresh at the next epoch with a start pose, the failed epoch has none.
    dark_rule_dropped : int
        LED observations left out as too close to the importer's dark rule at the prediction
        (:mod:`~qada_gtsam.assessment.dark_rule`).
    start_waited : int
        Epochs at which the tracker did not start (or restart) because no trusted start pose
        was found there (:mod:`~qada_gtsam.per_epoch.start_gate`).
    """

    mode: str
    stamps_ns: NDArray[np.int64]
    online_poses: list[gtsam.Pose3 | None]
    online_covariances: list[NDArray[np.float64] | None]
    final_poses: list[gtsam.Pose3 | None] | None
    ms_per_epoch: NDArray[np.float64]
    intrinsics: Intrinsics | None = None
    flagged_epochs: int = 0
    restarts: int = 0
    dark_rule_dropped: int = 0
    cpu_ms_per_epoch: NDArray[np.float64] | None = None
    start_waited: int = 0
    parameter_sensitivities: NDArray[np.float64] | None = None

    @property
    def coverage(self) -> float:
        """Fraction of epochs with a pose."""
        return float(np.mean([pose is not None for pose in self.online_poses]))


def track_online(epochs: Sequence[EpochObservation], stamps_ns: NDArray[np.int64],
                 receiver: ReceiverSpec, *, mode: str = "isam2", lag_s: float = 1.0,
                 intrinsics: Intrinsics | None = None, prior: MotionPrior | None = None,
                 weighting: Weighting | str = Weighting.SIGMA,
                 robust: Robust | str = Robust.NONE, covariances: bool = False,
                 intrinsics_covariance: NDArray[np.float64] | None = None,
                 measurement: Measurement | str = Measurement.NORMDIFF,
                 rss: RssSettings | None = None, led_map: LedMap | None = None,
                 horizon_s: float | None = ISAM2_HORIZON_S,
                 clock: UpdateClock | None = None,
                 consider: ParameterUncertainty | None = None,
                 level_floor: LevelFloor | None = None) -> OnlineEstimate:
    """Track a log epoch by epoch with ISAM2 or the fixed-lag smoother (module docstring).

    With ``intrinsics_covariance`` (3x3 over ``[um, vm, h]`` in m^2, e.g. a calibration's, or
    7x7 over the as-built ``theta``) the receiver's parameters are a variable
    under that Gaussian prior, estimated along (their key's timestamp is refreshed every update, so
    the fixed-lag smoother never marginalizes them), and their uncertainty enters the poses'.
    With ``measurement="rss"`` the RSS factors share one gain variable per LED, inserted when the
    LED is first seen (started from that epoch's fit) and, like the intrinsics, never
    marginalized by the fixed-lag smoother. An unknown noise level is estimated from the first
    epochs (:func:`~qada_gtsam.per_epoch.noise_level.absolute_epochs`, a warm-up).
    ``horizon_s`` is the history ISAM2 holds (``None``: the whole log, at a cost per epoch that
    grows with it). ``clock`` (of ``len(epochs)``) records the update times: a benchmark's, with
    a yardstick.

    ``consider`` (the receiver file's parameters and covariance) holds the parameters at the
    file's values and carries their covariance into the poses' as a nuisance (the consider form
    of :mod:`~qada_gtsam.assessment.consider`): the parameters are a variable pinned there, and
    each pose's covariance is ``C + S P S^T`` from its joint marginal with them.
    ``level_floor`` adds a prior on every pose's height and tilt (a ground robot's receiver).
    """
    if mode not in ONLINE_MODES:
        raise ValueError(f"mode must be one of {ONLINE_MODES}, got {mode!r}")
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    if stamps.size != len(epochs) or stamps.size < 1 or np.any(np.diff(stamps) <= 0):
        raise ValueError("need one strictly increasing timestamp per epoch")
    options = GraphOptions(lag_s, intrinsics, prior, weighting, robust, intrinsics_covariance,
                           measurement, rss, horizon_s, consider, level_floor)
    clock = clock or UpdateClock(len(epochs))
    tracker = StreamingTracker(led_map, receiver, mode, options=options,
                               covariances=covariances, keep_history=mode == "isam2",
                               clock=clock)
    results = []
    for stamp, epoch in zip(stamps.tolist(), epochs, strict=True):
        results += tracker.push_epoch(stamp, epoch)
    results += tracker.finish()
    sensitivities = gathered_sensitivities(
        results, len(epochs), consider.size if consider is not None and covariances else None)
    counts = tracker.counts
    return OnlineEstimate(mode, stamps, [result.world_T_rx for result in results],
                          [result.covariance for result in results], tracker.final_poses(),
                          clock.wall_ms, tracker.intrinsics(), counts.diverged, counts.restarts,
                          dark_rule_dropped=counts.dark_rule_dropped,
                          cpu_ms_per_epoch=clock.cpu_ms, start_waited=counts.start_waited,
                          parameter_sensitivities=sensitivities)
