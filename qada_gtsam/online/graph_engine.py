"""One epoch's update of ISAM2 or the fixed-lag smoother: the state a streaming tracker
(:class:`~qada_gtsam.online.streaming.StreamingTracker`) keeps between epochs and what it does
with each, once the start gate has given it a start (:mod:`~qada_gtsam.online.graph_tracker`
has the method and why; :func:`~qada_gtsam.online.graph_tracker.track_online` is a loop over
the streaming tracker).
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
from numpy.typing import NDArray

from qada_gtsam.assessment.consider import ParameterUncertainty, consider_covariance, split_joint
from qada_gtsam.assessment.dark_rule import DarkRuleGuard, weights_mu_at
from qada_gtsam.assessment.outliers import DivergenceMonitor, OutlierTest, led_distances
from qada_gtsam.config import LedMap, ReceiverSpec
from qada_gtsam.epoch import EpochObservation
from qada_gtsam.factors.level_floor import LevelFloor
from qada_gtsam.factors.motion import (
    ConstantVelocityPrior,
    MotionPrior,
    pose_key,
    velocity_key,
)
from qada_gtsam.factors.normdiff import Robust, Weighting
from qada_gtsam.graphs.epoch_factors import INTRINSICS_KEY, EpochFactors
from qada_gtsam.graphs.rss_graph import Measurement, RssSettings, RssVariables
from qada_gtsam.intrinsics import Intrinsics
from qada_gtsam.model.measurement import predict_mu
from qada_gtsam.online.engine import EngineUpdate, held_parameters
from qada_gtsam.online.incremental import ISAM2_HORIZON_S, AnchoredIsam2, FixedLag
from qada_gtsam.online.settle import Settling
from qada_gtsam.per_epoch.start_gate import StartCandidate, StartGate

ONLINE_MODES = ("isam2", "fixed-lag")


@dataclass(frozen=True)
class GraphOptions:
    """The options of ISAM2 and the fixed-lag smoother (those of
    :func:`~qada_gtsam.online.graph_tracker.track_online`, which documents them).

    Attributes
    ----------
    lag_s : float
        The fixed-lag smoother's window, s.
    intrinsics : Intrinsics, optional
        The receiver's parameters instead of the receiver file's.
    prior : MotionPrior, optional
        Default: the constant-velocity prior.
    weighting, robust : str
    intrinsics_covariance : ndarray (3, 3) or (7, 7), optional
        Parameters estimated along under this prior, m^2.
    measurement : str
        ``normdiff`` or ``rss``.
    rss : RssSettings, optional
    horizon_s : float or None
        History ISAM2 holds, s (``None``: all of it).
    consider : ParameterUncertainty, optional
        Parameters held at the file's values, their covariance carried into the poses'.
    level_floor : LevelFloor, optional
        A prior on every pose's height (and tilt): a receiver on a ground robot.
    """

    lag_s: float = 1.0
    intrinsics: Intrinsics | None = None
    prior: MotionPrior | None = None
    weighting: Weighting | str = Weighting.SIGMA
    robust: Robust | str = Robust.NONE
    intrinsics_covariance: NDArray[np.float64] | None = None
    measurement: Measurement | str = Measurement.NORMDIFF
    rss: RssSettings | None = None
    horizon_s: float | None = ISAM2_HORIZON_S
    consider: ParameterUncertainty | None = None
    level_floor: LevelFloor | None = None


def _predicted(pose: gtsam.Pose3, velocity: NDArray[np.float64] | None,
               dt_s: float) -> gtsam.Pose3:
    """``pose`` moved by ``velocity`` (world frame, m/s) over ``dt_s``; unmoved without one."""
    if velocity is None:
        return pose
    return gtsam.Pose3(pose.rotation(),
                       gtsam.Point3(*(np.asarray(pose.translation()) + velocity * dt_s)))


class GraphEngine:
    """ISAM2 (``isam2``) or the fixed-lag smoother (``fixed-lag``) between epochs.

    Parameters
    ----------
    receiver : ReceiverSpec
    mode : str
        One of :data:`ONLINE_MODES`.
    options : GraphOptions
    led_map : LedMap, optional
        Needed by ``measurement="rss"`` (its powers serve the gains' prior).
    keep_history : bool
        Keep every pose let go by the solver, for :meth:`final_poses` (memory grows with the
        stream; a live tracker leaves it off).

    Raises
    ------
    ValueError
        On options that do not go together.
    """

    def __init__(self, receiver: ReceiverSpec, mode: str, options: GraphOptions,
                 led_map: LedMap | None = None, keep_history: bool = False) -> None:
        if mode not in ONLINE_MODES:
            raise ValueError(f"mode must be one of {ONLINE_MODES}, got {mode!r}")
        if mode == "fixed-lag" and not options.lag_s > 0:
            raise ValueError(f"the lag must be positive, got {options.lag_s} s")
        consider, covariance = options.consider, options.intrinsics_covariance
        selection = held_parameters(receiver, options.intrinsics, covariance, consider)
        if consider is not None:
            covariance = consider.pinned_covariance()
            if (Measurement(options.measurement) is Measurement.RSS
                    and (selection.fixed.size != 3 or tuple(selection.estimated) != (0, 1, 2))):
                raise ValueError("the RSS trackers carry a 3x3 intrinsics covariance of um, vm, "
                                 "h with all three uncertain")
        self.receiver, self.mode, self.options, self.keep_history = (receiver, mode, options,
                                                                     keep_history)
        self.selection, self.intrinsics_covariance = selection, covariance
        self.consider = consider
        self.k = selection.fixed
        self.variable = covariance is not None
        self.variables = (RssVariables(options.rss or RssSettings(), receiver, led_map=led_map)
                          if Measurement(options.measurement) is Measurement.RSS else None)
        self.factory = EpochFactors(receiver, self.k, options.prior or ConstantVelocityPrior(),
                                    Weighting(options.weighting), Robust(options.robust),
                                    intrinsics_variable=self.variable, rss=self.variables,
                                    selection=selection if self.variable and self.variables is None
                                    else None)
        self.shared: set[int] = set()  # gain and order keys in the solver
        self.solver = self._new_solver()
        self.started: int | None = None  # index of the epoch the solver started at
        self.last: gtsam.Pose3 | None = None
        self.velocity: NDArray[np.float64] | None = None
        self.settling: Settling | None = None
        self.watch = Robust(options.robust) is not Robust.NONE
        self.monitor, self.threshold = DivergenceMonitor(), OutlierTest().led_threshold
        self.guard = DarkRuleGuard.corrected(self.k, receiver.aperture_radius,
                                             receiver.noise_correlation)
        self.gate = StartGate(receiver, self.k, options.robust, self.factory.prior if isinstance(
            self.factory.prior, ConstantVelocityPrior) else None)
        self.weighted = (Weighting(options.weighting) is Weighting.SIGMA
                         and self.variables is None)

    @property
    def tracking(self) -> bool:
        """Whether the solver holds a start (else the start gate is offered the next epoch)."""
        return self.started is not None

    def _new_solver(self) -> AnchoredIsam2 | FixedLag:
        if self.mode == "isam2":
            return AnchoredIsam2(self.options.horizon_s, keep_history=self.keep_history)
        return FixedLag(self.options.lag_s, keep_history=self.keep_history)

    def update(self, index: int, stamp_ns: int, dt_s: float | None, epoch: EpochObservation,
               start: StartCandidate | None) -> EngineUpdate:
        """Epoch ``index`` at ``stamp_ns`` (``dt_s`` after the epoch before it), from ``start``
        when the start gate has just accepted one (then the solver is new), else from the
        prediction."""
        factory, k, receiver = self.factory, self.k, self.receiver
        stamp_s = stamp_ns * 1e-9
        if start is not None:
            self.started, dt, start_pose = index, None, start.pose
            self.settling = Settling(stamp_s)
        else:
            dt = dt_s
            start_pose = _predicted(self.last, self.velocity, dt)
        values = factory.initial_values(index, start_pose)
        if self.velocity is not None:  # constant velocity: start from the last estimate
            values.update(velocity_key(index), self.velocity)
        # the LEDs and the weights at the prediction (at the start: its closed form)
        if dt is None:  # the start: the LEDs its per-epoch estimate used (module docstring)
            self.guard.clear(epoch, stamp_s, None)  # its RSS sums for later
            used = epoch
        else:
            used = self.guard.clear(epoch, stamp_s, start_pose)
        graph = factory.factors(index, used, dt,
                                weights_mu_at(used, start_pose, k, receiver.aperture_radius)
                                if self.weighted else None)
        if self.options.level_floor is not None:
            graph.add(self.options.level_floor.factor(pose_key(index)))
        if self.variable and dt is None:
            start_vector = self.selection.start() if self.variables is None else k
            values.insert(INTRINSICS_KEY, start_vector)
            graph.add(gtsam.PriorFactorVector(INTRINSICS_KEY, start_vector,
                                              gtsam.noiseModel.Gaussian.Covariance(
                np.asarray(self.intrinsics_covariance, dtype=np.float64))))
        if self.variables is not None:
            new_shared, gain_priors = self.variables.new_variables([used], [start_pose], k,
                                                                   self.shared)
            values.insert(new_shared)
            graph.push_back(gain_priors)
            self.shared |= {int(key) for key in new_shared.keys()}
        own = factory.prior.keys(index)
        try:
            settled = (None if self.settling is None else
                       self.settling.settled(graph, values, index, stamp_s, own,
                                             self._new_solver))
            if self.settling is not None and self.settling.done(stamp_s):
                self.settling = None
            if settled is None:
                self.solver.update(graph, values, index, stamp_s, own)
            else:
                self.solver = settled
        except RuntimeError:  # GTSAM found the system indeterminate: the tracker has lost it
            self.solver, self.started, self.velocity = self._new_solver(), None, None
            self.monitor.lost = 0
            self.shared, self.settling = set(), None
            return EngineUpdate(restarted=True)
        solver = self.solver
        self.last = solver.pose(pose_key(index))
        solver.linearizer.remember(pose_key(index), self.last)
        if isinstance(factory.prior, ConstantVelocityPrior):
            self.velocity = solver.vector(velocity_key(index))
            solver.linearizer.remember(velocity_key(index), self.velocity)
        if index > self.started:  # no later factor touches the previous epoch's variables
            solver.linearizer.forget(factory.prior.keys(index - 1))
        diverged = (self.watch and len(epoch) > 0
                    and _diverged(self.monitor, epoch, self.last, k, receiver, self.threshold))
        return EngineUpdate(None if diverged else self.last, self.velocity, timed=True,
                            diverged=bool(diverged))

    def covariance(self, index: int
                   ) -> tuple[NDArray[np.float64] | None, NDArray[np.float64] | None]:
        """Epoch ``index``'s marginal covariance (6x6, ``[omega, v]``) right after its update,
        with considered parameters ``C + S P S^T`` and its ``S`` (6xE); ``None`` where GTSAM
        finds the marginal indeterminate (e.g. h unobservable under a loose prior)."""
        try:
            if self.consider is None:
                return self.solver.covariance(pose_key(index)), None
            return considered(self.solver.joint_covariance([pose_key(index), INTRINSICS_KEY]),
                              self.consider)
        except RuntimeError:
            return None, None

    def final_poses(self, epochs: int) -> list[gtsam.Pose3 | None] | None:
        """ISAM2's smoothed trajectory over epochs ``0 .. epochs - 1`` (``None`` where it
        holds no pose); ``None`` for the fixed-lag smoother or before any start. Whole only
        with ``keep_history``."""
        if self.mode != "isam2" or self.started is None:
            return None
        smoothed = self.solver.smoothed_poses()
        return [smoothed.get(i) if i >= self.started else None for i in range(epochs)]

    def intrinsics(self) -> Intrinsics | None:
        """The estimate of parameters estimated along (``None`` when they were held)."""
        if not self.variable or self.started is None or self.consider is not None:
            return None
        vector = self.solver.vector(INTRINSICS_KEY)
        return (self.selection.intrinsics(vector) if self.variables is None
                else Intrinsics.from_vector(vector))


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
