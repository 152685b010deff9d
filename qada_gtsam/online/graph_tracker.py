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
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import gtsam
import numpy as np
from numpy.typing import NDArray

from qada_gtsam.assessment.consider import ParameterUncertainty, consider_covariance, split_joint
from qada_gtsam.assessment.dark_rule import DarkRuleGuard, weights_mu_at
from qada_gtsam.assessment.outliers import DivergenceMonitor, OutlierTest, led_distances
from qada_gtsam.config import LedMap, ReceiverSpec
from qada_gtsam.epoch import EpochObservation
from qada_gtsam.factors.motion import (
    ConstantVelocityPrior,
    MotionPrior,
    pose_key,
    velocity_key,
)
from qada_gtsam.factors.normdiff import Robust, Weighting
from qada_gtsam.graphs.epoch_factors import INTRINSICS_KEY, EpochFactors
from qada_gtsam.graphs.rss_graph import Measurement, RssSettings, RssVariables
from qada_gtsam.intrinsics import Intrinsics, ParameterSelection
from qada_gtsam.model.measurement import predict_mu
from qada_gtsam.online.incremental import ISAM2_HORIZON_S, AnchoredIsam2, FixedLag
from qada_gtsam.online.settle import Settling
from qada_gtsam.online.update_clock import UpdateClock
from qada_gtsam.per_epoch.noise_level import absolute_epochs
from qada_gtsam.per_epoch.start_gate import StartGate

ONLINE_MODES = ("isam2", "fixed-lag")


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


def _predicted(pose: gtsam.Pose3, velocity: NDArray[np.float64] | None,
               dt_s: float) -> gtsam.Pose3:
    """``pose`` moved by ``velocity`` (world frame, m/s) over ``dt_s``; unmoved without one."""
    if velocity is None:
        return pose
    return gtsam.Pose3(pose.rotation(),
                       gtsam.Point3(*(np.asarray(pose.translation()) + velocity * dt_s)))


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
                 consider: ParameterUncertainty | None = None) -> OnlineEstimate:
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
    """
    if mode not in ONLINE_MODES:
        raise ValueError(f"mode must be one of {ONLINE_MODES}, got {mode!r}")
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    if stamps.size != len(epochs) or stamps.size < 1 or np.any(np.diff(stamps) <= 0):
        raise ValueError("need one strictly increasing timestamp per epoch")
    if mode == "fixed-lag" and not lag_s > 0:
        raise ValueError(f"the lag must be positive, got {lag_s} s")
    if consider is not None and intrinsics_covariance is not None:
        raise ValueError("give either intrinsics_covariance (estimated along) or consider "
                         "(held at the file's values), not both")
    selection = ParameterSelection.for_covariance(intrinsics or receiver.intrinsics,
                                                  intrinsics_covariance)
    if consider is not None:
        selection, intrinsics_covariance = consider.selection, consider.pinned_covariance()
        if (Measurement(measurement) is Measurement.RSS
                and (selection.fixed.size != 3 or tuple(selection.estimated) != (0, 1, 2))):
            raise ValueError("the RSS trackers carry a 3x3 intrinsics covariance of um, vm, h "
                             "with all three uncertain")
    k = selection.fixed
    variable = intrinsics_covariance is not None
    sensitivities = (np.full((len(epochs), 6, consider.size), np.nan)
                     if consider is not None and covariances else None)
    epochs = absolute_epochs(epochs, receiver, k, causal=True)
    variables = (RssVariables(rss or RssSettings(), receiver, led_map=led_map)
                 if Measurement(measurement) is Measurement.RSS else None)
    factory = EpochFactors(receiver, k, prior or ConstantVelocityPrior(), Weighting(weighting),
                           Robust(robust), intrinsics_variable=variable, rss=variables,
                           selection=selection if variable and variables is None else None)
    shared: set[int] = set()  # gain and order keys in the solver

    def new_solver() -> AnchoredIsam2 | FixedLag:
        return AnchoredIsam2(horizon_s) if mode == "isam2" else FixedLag(lag_s)

    solver = new_solver()
    online: list[gtsam.Pose3 | None] = [None] * len(epochs)
    online_cov: list[NDArray[np.float64] | None] = [None] * len(epochs)
    clock = clock or UpdateClock(len(epochs))
    started, last, velocity, settling = None, None, None, None
    watch = Robust(robust) is not Robust.NONE
    monitor, threshold, flagged, restarts = DivergenceMonitor(), OutlierTest().led_threshold, 0, 0
    guard = DarkRuleGuard.corrected(k, receiver.aperture_radius, receiver.noise_correlation)
    gate = StartGate(receiver, k, robust, factory.prior if isinstance(
        factory.prior, ConstantVelocityPrior) else None)
    weighted = Weighting(weighting) is Weighting.SIGMA and variables is None
    for index, epoch in enumerate(epochs):
        clock.start()
        if started is None:
            start = gate.offer(epoch, int(stamps[index]))
            if start is None:
                guard.clear(epoch, stamps[index] * 1e-9, None)  # its RSS sums for later
                continue
            started, dt, start_pose = index, None, start.pose
            settling = Settling(stamps[index] * 1e-9)
        else:
            dt = (stamps[index] - stamps[index - 1]) * 1e-9
            start_pose = _predicted(last, velocity, dt)
        values = factory.initial_values(index, start_pose)
        if velocity is not None:  # constant velocity: start from the last estimate
            values.update(velocity_key(index), velocity)
        # the LEDs and the weights at the prediction (at the start: its closed form)
        if dt is None:  # the start: the LEDs its per-epoch estimate used (module docstring)
            guard.clear(epoch, stamps[index] * 1e-9, None)  # its RSS sums for later
            used = epoch
        else:
            used = guard.clear(epoch, stamps[index] * 1e-9, start_pose)
        graph = factory.factors(index, used, dt,
                                weights_mu_at(used, start_pose, k, receiver.aperture_radius)
                                if weighted else None)
        if variable and dt is None:
            start_vector = selection.start() if variables is None else k
            values.insert(INTRINSICS_KEY, start_vector)
            graph.add(gtsam.PriorFactorVector(INTRINSICS_KEY, start_vector,
                                              gtsam.noiseModel.Gaussian.Covariance(
                np.asarray(intrinsics_covariance, dtype=np.float64))))
        if variables is not None:
            new_shared, gain_priors = variables.new_variables([used], [start_pose], k, shared)
            values.insert(new_shared)
            graph.push_back(gain_priors)
            shared |= {int(key) for key in new_shared.keys()}
        stamp_s, own = stamps[index] * 1e-9, factory.prior.keys(index)
        try:
            settled = (None if settling is None else
                       settling.settled(graph, values, index, stamp_s, own, new_solver))
            if settling is not None and settling.done(stamp_s):
                settling = None
            if settled is None:
                solver.update(graph, values, index, stamp_s, own)
            else:
                solver = settled
        except RuntimeError:  # GTSAM found the system indeterminate: the tracker has lost it
            solver, started, velocity, restarts = new_solver(), None, None, restarts + 1
            monitor.lost = 0
            shared, settling = set(), None
            continue
        last = solver.pose(pose_key(index))
        solver.linearizer.remember(pose_key(index), last)
        if isinstance(factory.prior, ConstantVelocityPrior):
            velocity = solver.vector(velocity_key(index))
            solver.linearizer.remember(velocity_key(index), velocity)
        if index > started:  # no later factor touches the previous epoch's variables
            solver.linearizer.forget(factory.prior.keys(index - 1))
        online[index] = last
        if watch and len(epoch) and _diverged(monitor, epoch, last, k, receiver, threshold):
            online[index] = None
            flagged += 1
        clock.stop(index)
        if covariances:  # not timed: a robot that wants them pays this on top
            try:
                if sensitivities is None:
                    online_cov[index] = solver.covariance(pose_key(index))
                else:
                    online_cov[index], sensitivities[index] = considered(
                        solver.joint_covariance([pose_key(index), INTRINSICS_KEY]), consider)
            except RuntimeError:  # indeterminate: e.g. h unobservable under a loose prior
                online_cov[index] = None
    final = None
    if mode == "isam2" and started is not None:
        smoothed = solver.smoothed_poses()
        final = [smoothed.get(i) if i >= started else None for i in range(len(epochs))]
    estimated = None
    if variable and started is not None and consider is None:
        vector = solver.vector(INTRINSICS_KEY)
        estimated = (selection.intrinsics(vector) if variables is None
                     else Intrinsics.from_vector(vector))
    return OnlineEstimate(mode, stamps, online, online_cov, final, clock.wall_ms, estimated,
                          flagged, restarts, dark_rule_dropped=guard.dropped,
                          cpu_ms_per_epoch=clock.cpu_ms, start_waited=gate.waited,
                          parameter_sensitivities=sensitivities)


def considered(joint: NDArray[np.float64], consider: ParameterUncertainty
               ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """A pose's consider covariance ``C + S P S^T`` and its ``S`` from its joint marginal with
    the pinned parameters (:func:`~qada_gtsam.assessment.consider.split_joint`)."""
    conditional, sensitivity = split_joint(joint)
    return consider_covariance(conditional, sensitivity, consider.covariance), sensitivity


def _diverged(monitor: DivergenceMonitor, epoch: EpochObservation, pose: gtsam.Pose3,
              k: NDArray[np.float64], receiver: ReceiverSpec, threshold: float) -> bool:
    """Count the epoch's LEDs that agree with ``pose``; whether the tracker has diverged."""
    mu = predict_mu(pose.rotation().matrix(), np.asarray(pose.translation()),
                    epoch.led_positions, k, receiver.aperture_radius,
                    luminaires=epoch.luminaires).mu
    agreeing = int(np.count_nonzero(led_distances(epoch, mu, receiver.noise_correlation)
                                    <= threshold))
    return monitor.update(agreeing, len(epoch))
