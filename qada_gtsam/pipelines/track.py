"""Track a logged receiver: the library side of ``qada track`` (the command only reads files,
calls these and writes). :func:`track_log` runs one of :data:`~qada_gtsam.pipelines.common.
TRACK_MODES` over a log's epochs, :func:`track_log_inertial` the trackers with an IMU; both end
with the fit test (:mod:`~qada_gtsam.assessment.fit_test`) at the log's noise level, or leave it
to :func:`track_fit` (``with_fit=False``), so that the command writes its outputs before any
diagnostic runs.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, fields, replace

import gtsam
import numpy as np
from numpy.typing import NDArray

from qada_gtsam.assessment.consider import (
    ParameterUncertainty,
    conditional_covariances,
    epoch_sensitivities,
    with_consider,
)
from qada_gtsam.assessment.fit_test import FitTest, residual_fit
from qada_gtsam.config import LedMap, ReceiverSpec
from qada_gtsam.epoch import NoiseLevel
from qada_gtsam.factors.level_floor import LevelFloor
from qada_gtsam.factors.motion import MotionPrior
from qada_gtsam.graphs.rss_graph import Measurement, RssSettings
from qada_gtsam.imu.spec import ImuSpec
from qada_gtsam.intrinsics import Intrinsics
from qada_gtsam.online.ekf import GATE_ALPHA, run_ekf
from qada_gtsam.online.ekf_engine import EkfOptions
from qada_gtsam.online.graph_engine import GraphOptions
from qada_gtsam.online.graph_tracker import track_online
from qada_gtsam.online.streaming import STREAM_MODES, StreamingTracker
from qada_gtsam.per_epoch.epoch_gate import gated_epoch_poses
from qada_gtsam.per_epoch.estimate import estimate_poses
from qada_gtsam.pipelines.common import check_measurement, with_log_noise_level
from qada_gtsam.rss_log import ImuTrack, LogEpochs, PoseTrack
from qada_gtsam.smoothing.trajectory import SOLVERS, smooth_trajectory


@dataclass(frozen=True)
class Latency:
    """Per-epoch update time of a streaming tracker (ms), where a long log shows any growth.

    Attributes
    ----------
    median, p99 : float
        Over every tracked epoch.
    first_minute_median, last_minute_median : float
        Over the epochs of the log's first and last 60 s (they overlap on a log shorter than
        2 minutes).
    cpu : Latency, optional
        The same of the updates' CPU time (:mod:`~qada_gtsam.online.update_clock`): the
        tracker's own cost, which another job on the machine does not lengthen.
    """

    median: float
    p99: float
    first_minute_median: float
    last_minute_median: float
    cpu: Latency | None = None

    @classmethod
    def of(cls, stamps_ns: NDArray[np.int64], ms_per_epoch: NDArray[np.float64],
           cpu_ms_per_epoch: NDArray[np.float64] | None = None) -> Latency | None:
        """From update times aligned with ``stamps_ns`` (NaN where an epoch had no update),
        wall and, when given, CPU."""
        tracked = np.isfinite(ms_per_epoch)
        if not tracked.any():
            return None
        seconds = (stamps_ns - stamps_ns[0]) * 1e-9
        first = tracked & (seconds <= LATENCY_WINDOW_S)
        last = tracked & (seconds >= seconds[-1] - LATENCY_WINDOW_S)
        cpu = None if cpu_ms_per_epoch is None else cls.of(stamps_ns, cpu_ms_per_epoch)
        return cls(float(np.median(ms_per_epoch[tracked])),
                   float(np.percentile(ms_per_epoch[tracked], 99)),
                   float(np.median(ms_per_epoch[first])), float(np.median(ms_per_epoch[last])),
                   cpu)

    def to_dict(self) -> dict:
        return asdict(self)


#: Length of the first and last windows of :class:`Latency`, s.
LATENCY_WINDOW_S = 60.0


@dataclass(frozen=True)
class LogTrack:
    """Poses of a log's epochs from one tracking mode.

    Attributes
    ----------
    mode : str
    stamps_ns : ndarray of int64, shape (K,)
        Every epoch of the log.
    poses : list of gtsam.Pose3 or None
        ``None`` where the mode gives no pose (per-epoch failures, before the trackers start).
    covariances : list of ndarray (6, 6) or None
        In GTSAM's tangent ``[omega, v]`` at each pose.
    seconds : float
        Wall time of the estimation.
    fit : FitTest, optional
        Goodness of fit of the normalized differences at the poses.
    latency : Latency, optional
        Per-epoch update times of the streaming modes (isam2, fixed-lag, ekf).
    warnings : tuple of str
        What the user should know about the run (one line each).
    dark_rule_dropped : int
        LED observations left out as too close to the importer's dark rule at a reference pose
        (:mod:`~qada_gtsam.assessment.dark_rule`).
    withheld : int
        Epochs whose pose was not reported because it failed a consistency test (the per-epoch
        estimator, :mod:`~qada_gtsam.per_epoch.epoch_gate`) or the tracker had diverged.
    ambiguous : int
        Per-epoch poses with a second minimum, reported with a covariance covering it.
    curved : int
        Of ``withheld``, the per-epoch poses whose second-order bias exceeded a std
        (:mod:`~qada_gtsam.per_epoch.second_order_bias`).
    start_waited : int
        Epochs an online tracker did not start at because their pose could not be trusted
        (:mod:`~qada_gtsam.per_epoch.start_gate`).
    considered : tuple of str
        The receiver file's parameters whose covariance the poses' covariances carry (the
        consider form, :mod:`~qada_gtsam.assessment.consider`); empty when it states none or
        the parameters were given as exact.
    conditional_covariances : list of ndarray (6, 6) or None, optional
        The poses' covariances with the parameters held exact (the ``C`` of ``C + S P S^T``):
        the fit test's leverage. ``None`` when they equal :attr:`covariances`.
    """

    mode: str
    stamps_ns: NDArray[np.int64]
    poses: list[gtsam.Pose3 | None]
    covariances: list[NDArray[np.float64] | None]
    seconds: float
    fit: FitTest | None = None
    latency: Latency | None = None
    warnings: tuple[str, ...] = ()
    dark_rule_dropped: int = 0
    withheld: int = 0
    ambiguous: int = 0
    curved: int = 0
    start_waited: int = 0
    considered: tuple[str, ...] = ()
    conditional_covariances: list[NDArray[np.float64] | None] | None = None

    @property
    def coverage(self) -> float:
        """Fraction of epochs with a pose."""
        return float(np.mean([pose is not None for pose in self.poses]))

    def track(self) -> PoseTrack:
        """The epochs with a pose as a :class:`PoseTrack`."""
        kept = [index for index, pose in enumerate(self.poses) if pose is not None]
        return PoseTrack(self.stamps_ns[kept],
                         np.array([self.poses[i].rotation().matrix() for i in kept]).reshape(-1, 3, 3),
                         np.array([np.asarray(self.poses[i].translation()) for i in kept]).reshape(-1, 3))

    def kept_covariances(self) -> list[NDArray[np.float64] | None]:
        """Covariances of the epochs with a pose (aligned with :meth:`track`)."""
        return [c for pose, c in zip(self.poses, self.covariances, strict=True) if pose is not None]


def check_solver(solver: str, mode: str, robust: str = "none",
                 measurement: str = "normdiff") -> str:
    """``solver`` if it names a smoother (:data:`~qada_gtsam.smoothing.trajectory.SOLVERS`)
    that can run with these options, else a ``ValueError`` saying so (before any work)."""
    if solver not in SOLVERS:
        raise ValueError(f"--solver must be one of {', '.join(SOLVERS)}, got {solver!r}")
    if solver != "auto" and mode != "smooth":
        raise ValueError(f"--solver chooses the smoother of --mode smooth, not of {mode}")
    if solver == "batched" and (robust != "none" or measurement != "normdiff"):
        raise ValueError("--solver batched takes neither --robust nor --measurement rss: "
                         "use --solver graph or auto")
    return solver


#: The modes that take ``--height`` (a prior on the poses across epochs).
FLOOR_MODES = ("smooth", "isam2", "fixed-lag")


def check_level_floor(level_floor: LevelFloor | None, mode: str) -> None:
    """Refuse ``--height`` where no estimator takes it (:data:`FLOOR_MODES`)."""
    if level_floor is not None and mode not in FLOOR_MODES:
        raise ValueError(f"--height is a prior of --mode {', '.join(FLOOR_MODES)}; --mode {mode} "
                         "does not take it: track with one of those")


def epoch_gate_applies(epochs, weighting: str, robust: str, measurement: Measurement) -> bool:
    """Whether ``--mode epoch`` reports the gated estimate
    (:func:`~qada_gtsam.per_epoch.epoch_gate.gated_epoch_poses`: reweighted, tested, second
    minima covered, second order): sigma weighting, normalized differences, no robust loss
    (whose exclusion runs its own test); point sources and luminaires alike (on 4 simulated
    20 s office logs at 1 W with 6 cm luminaires the plain estimate's mean NEES was 14.6, the
    gate's 7.2). Elsewhere it reports the per-epoch estimate
    (:func:`~qada_gtsam.per_epoch.estimate.estimate_poses`) where it is a good pose."""
    return weighting == "sigma" and measurement is Measurement.NORMDIFF and robust == "none"


def track_log(data: LogEpochs, receiver: ReceiverSpec, *, mode: str = "smooth",
              intrinsics: Intrinsics | None = None, weighting: str = "sigma",
              prior: MotionPrior | None = None, lag_s: float = 1.0,
              robust: str = "none", measurement: Measurement | str = Measurement.NORMDIFF,
              rss: RssSettings | None = None, solver: str = "auto",
              with_fit: bool = True, level_floor: LevelFloor | None = None) -> LogTrack:
    """Poses of every epoch of a log with ``mode`` (one of :data:`TRACK_MODES`).

    ``robust`` (``huber`` or ``cauchy``) is the per-LED loss of the factors and of the per-epoch
    estimator, which then runs its outlier test and drops flagged epochs; for the EKF it turns on
    innovation gating (:data:`~qada_gtsam.online.ekf.GATE_ALPHA`). ``measurement="rss"``
    uses the raw RSS with LED gain variables (shared by the whole log in smooth, isam2 and
    fixed-lag; per epoch in epoch mode); the EKF has no gains in its state and refuses it.
    ``solver`` chooses the smoother of ``smooth`` (:func:`smooth_trajectory`). The result
    carries the fit test unless ``with_fit=False`` (then :func:`track_fit` computes it).

    Unless ``intrinsics`` are given (then taken as exact), the receiver file's parameter
    covariance (``parameter_covariance``, else ``intrinsics_covariance``) enters every pose's
    covariance as a nuisance parameter held at the file's values: ``C + S P S^T`` with
    ``S = d(pose) / d(theta)`` (:mod:`~qada_gtsam.assessment.consider`; the Schmidt-Kalman
    filter in ``ekf``). The fit test's leverage takes the ``C``.

    ``level_floor`` (``--height``) is a prior on every pose's height and tilt in ``smooth``,
    ``isam2`` and ``fixed-lag`` (:mod:`~qada_gtsam.factors.level_floor`).
    """
    measurement = check_measurement(measurement, mode)
    check_level_floor(level_floor, mode)
    rss = replace(rss or RssSettings(), robust=robust) if robust != "none" else rss
    measured = {"measurement": measurement, "rss": rss, "led_map": data.led_map}
    data = with_log_noise_level(data)
    stamps = data.stamps_ns
    uncertainty, warnings = _parameter_uncertainty(receiver, intrinsics, mode, measurement)
    start = time.perf_counter()
    latency, counts, sensitivities, conditional = None, {}, None, None
    if mode == "epoch" and epoch_gate_applies(data.epochs, weighting, robust, measurement):
        gated = gated_epoch_poses(data.epochs, stamps, receiver, intrinsics)
        poses, covariances = gated.poses, gated.covariances
        counts = {"withheld": gated.withheld, "ambiguous": gated.ambiguous,
                  "dark_rule_dropped": gated.dark_rule_dropped, "curved": gated.curved}
    elif mode == "epoch":
        results = estimate_poses(data.epochs, receiver, intrinsics=intrinsics,
                                 weighting=weighting, robust=robust, **measured)
        poses = [r.world_T_rx if r.ok else None for r in results]
        covariances = [r.covariance if r.ok else None for r in results]
    elif mode == "smooth":
        result = smooth_trajectory(data.epochs, stamps, receiver, intrinsics=intrinsics,
                                   prior=prior, weighting=weighting, robust=robust,
                                   pose_covariances=True, solver=solver, consider=uncertainty,
                                   level_floor=level_floor, **measured)
        poses, covariances = list(result.poses), list(result.pose_covariances)
        counts = {"dark_rule_dropped": result.dark_rule_dropped}
        conditional = result.conditional_pose_covariances
    elif mode == "ekf":
        result = run_ekf(data.epochs, stamps, receiver, **_fields(_stream_options(
            mode, uncertainty, intrinsics, weighting, prior, lag_s, robust, measurement, rss)))
        poses, covariances = list(result.poses), list(result.covariances)
        sensitivities = result.parameter_sensitivities
        latency = Latency.of(stamps, result.ms_per_epoch, result.cpu_ms_per_epoch)
        counts = {"dark_rule_dropped": result.dark_rule_dropped,
                  "start_waited": result.start_waited}
    else:
        result = track_online(data.epochs, stamps, receiver, mode=mode, covariances=True,
                              led_map=data.led_map, **_fields(_stream_options(
                                  mode, uncertainty, intrinsics, weighting, prior, lag_s, robust,
                                  measurement, rss, level_floor)))
        poses, covariances = list(result.online_poses), list(result.online_covariances)
        sensitivities = result.parameter_sensitivities
        latency = Latency.of(stamps, result.ms_per_epoch, result.cpu_ms_per_epoch)
        counts = {"dark_rule_dropped": result.dark_rule_dropped,
                  "withheld": result.flagged_epochs, "start_waited": result.start_waited}
    if mode == "epoch" and uncertainty is not None:  # per epoch: C + S P S^T
        conditional = covariances
        covariances = with_consider(covariances, epoch_sensitivities(
            data.epochs, poses, uncertainty, receiver, weighting, robust), uncertainty.covariance)
    seconds = time.perf_counter() - start
    if conditional is None:
        conditional = conditional_covariances(
            covariances, sensitivities, None if uncertainty is None else uncertainty.covariance)
    fit = _pose_fit(data, receiver, poses, conditional, intrinsics) if with_fit else None
    return LogTrack(mode, stamps, poses, covariances, seconds, fit, latency,
                    warnings=tuple(warnings),
                    considered=() if uncertainty is None else tuple(uncertainty.names),
                    conditional_covariances=conditional, **counts)


def streaming_tracker(led_map: LedMap, receiver: ReceiverSpec, *, mode: str = "isam2",
                      intrinsics: Intrinsics | None = None, weighting: str = "sigma",
                      prior: MotionPrior | None = None, lag_s: float = 1.0,
                      robust: str = "none", measurement: Measurement | str = Measurement.NORMDIFF,
                      rss: RssSettings | None = None, reorder_window_ns: int = 0,
                      noise_level: NoiseLevel | float | None = None,
                      imu: ImuSpec | None = None, residuals: bool = False,
                      level_floor: LevelFloor | None = None) -> StreamingTracker:
    """The streaming tracker of ``qada track --mode MODE`` (``isam2``, ``fixed-lag``, ``ekf``)
    with :func:`track_log`'s options: the receiver file's parameter covariance considered
    unless ``intrinsics`` are given, innovation gating for the EKF with a robust loss. Fed a
    log's messages in order (``push_rss``), with the log's ``noise_level`` when the receiver
    file states none (:attr:`~qada_gtsam.rss_log.LogEpochs.noise_level`), it gives the poses
    and covariances of :func:`track_log` (they are one code path); ``reorder_window_ns`` and
    the rest as :class:`~qada_gtsam.online.streaming.StreamingTracker`'s. With ``imu`` (the IMU
    file), ``qada track --imu --mode MODE``: the inertial EKF
    (:class:`~qada_gtsam.inertial.ekf_engine.InertialEkfEngine`) or ISAM2 and the fixed-lag
    smoother on the inertial graph
    (:class:`~qada_gtsam.inertial.graph_engine.InertialGraphEngine`, whose warm-up holds the
    first 2 s of tracking), fed IMU samples by ``push_imu`` between the RSS messages; their
    poses are :func:`track_log_inertial`'s.
    ``residuals`` adds each pose's per-LED whitened residuals to its estimate (a live view's);
    ``level_floor`` a prior on every pose's height and tilt (isam2 and fixed-lag, no IMU).

    Raises
    ------
    ValueError
        For a mode that does not stream or options it cannot take.
    """
    check_level_floor(level_floor, mode)
    if imu is not None and level_floor is not None:
        raise ValueError("--height with --imu serves --mode smooth: track with it")
    if imu is not None:
        from qada_gtsam.inertial.ekf_engine import InertialEkfEngine
        from qada_gtsam.inertial.graph_engine import InertialGraphEngine

        if mode not in STREAM_MODES:
            raise ValueError(f"--mode must be one of {', '.join(STREAM_MODES)} to stream, "
                             f"got {mode!r}")
        uncertainty = None if intrinsics is not None else ParameterUncertainty.of(receiver)
        engine = (InertialEkfEngine(receiver, imu, intrinsics=intrinsics, consider=uncertainty)
                  if mode == "ekf" else
                  InertialGraphEngine(receiver, imu, mode, lag_s=lag_s, intrinsics=intrinsics,
                                      consider=uncertainty))
        return StreamingTracker(led_map, receiver, mode, reorder_window_ns=reorder_window_ns,
                                noise_level=noise_level, engine=engine, residuals=residuals)
    if mode not in STREAM_MODES:
        raise ValueError(f"--mode must be one of {', '.join(STREAM_MODES)} to stream, "
                         f"got {mode!r}")
    measurement = check_measurement(measurement, mode)
    rss = replace(rss or RssSettings(), robust=robust) if robust != "none" else rss
    uncertainty, _ = _parameter_uncertainty(receiver, intrinsics, mode, measurement)
    return StreamingTracker(led_map, receiver, mode, options=_stream_options(
        mode, uncertainty, intrinsics, weighting, prior, lag_s, robust, measurement, rss,
        level_floor), reorder_window_ns=reorder_window_ns, noise_level=noise_level, residuals=residuals)


def _parameter_uncertainty(receiver: ReceiverSpec, intrinsics: Intrinsics | None, mode: str,
                           measurement: Measurement
                           ) -> tuple[ParameterUncertainty | None, list[str]]:
    """The receiver file's parameter covariance the poses consider (``None``: none, or given
    ``intrinsics``, or one the mode cannot carry) and the warnings about it."""
    uncertainty = None if intrinsics is not None else ParameterUncertainty.of(receiver)
    warnings: list[str] = []
    if (uncertainty is not None and mode == "epoch"
            and measurement is Measurement.RSS):  # its per-epoch LED gains: no S here
        warnings.append("--mode epoch with --measurement rss: the poses' covariances do not "
                        "carry the receiver file's parameter covariance (the other modes do)")
        uncertainty = None
    if (uncertainty is not None and measurement is Measurement.RSS
            and (uncertainty.selection.fixed.size != 3
                 or tuple(uncertainty.selection.estimated) != (0, 1, 2))):
        warnings.append("--measurement rss carries a 3x3 covariance of um, vm, h only: the "
                        "poses' covariances do not carry this receiver file's")
        uncertainty = None
    return uncertainty, warnings


def _stream_options(mode: str, uncertainty: ParameterUncertainty | None,
                    intrinsics: Intrinsics | None, weighting: str, prior: MotionPrior | None,
                    lag_s: float, robust: str, measurement: Measurement,
                    rss: RssSettings | None, level_floor: LevelFloor | None = None
                    ) -> GraphOptions | EkfOptions:
    """The options ``qada track`` gives a streaming mode's estimator."""
    if mode == "ekf":
        return EkfOptions(intrinsics=intrinsics,
                          gate_alpha=GATE_ALPHA if robust != "none" else None,
                          consider=uncertainty)
    return GraphOptions(lag_s=lag_s, intrinsics=intrinsics, prior=prior, weighting=weighting,
                        robust=robust, measurement=measurement, rss=rss, consider=uncertainty,
                        level_floor=level_floor)


def _fields(options: GraphOptions | EkfOptions) -> dict:
    """The options as keyword arguments of :func:`track_online` or :func:`run_ekf`."""
    return {item.name: getattr(options, item.name) for item in fields(options)}


def track_fit(data: LogEpochs, receiver: ReceiverSpec, track: LogTrack, *,
              intrinsics: Intrinsics | None = None) -> FitTest:
    """The fit test of a tracked log (:func:`track_log` or :func:`track_log_inertial` with the
    same log, receiver file and ``intrinsics``), computed on its own: the commands run it after
    writing the trajectory.

    Parameters
    ----------
    data : LogEpochs
        The log that was tracked.
    receiver : ReceiverSpec
    track : LogTrack
        Its poses and covariances.
    intrinsics : Intrinsics, optional
        Those the tracker used instead of the receiver file's.

    Returns
    -------
    FitTest
    """
    return _pose_fit(with_log_noise_level(data), receiver, track.poses,
                     track.conditional_covariances or track.covariances, intrinsics)


def _pose_fit(data: LogEpochs, receiver: ReceiverSpec, poses: list[gtsam.Pose3 | None],
              covariances: list[NDArray[np.float64] | None],
              intrinsics: Intrinsics | None) -> FitTest:
    """:func:`track_fit` of a log already at its noise level."""
    return residual_fit(data.epochs, poses, covariances, intrinsics or receiver.intrinsics, [],
                        receiver.aperture_radius, receiver.noise_correlation, data.noise_level,
                        parameter_covariance=None if intrinsics is not None
                        else receiver.parameter_covariance)


def track_log_inertial(data: LogEpochs, imu: ImuTrack, receiver: ReceiverSpec, spec: ImuSpec, *,
                       mode: str = "smooth", lag_s: float = 1.0,
                       intrinsics: Intrinsics | None = None, with_fit: bool = True,
                       solver: str = "auto", level_floor: LevelFloor | None = None) -> LogTrack:
    """``qada track --imu``: the IMU replaces the motion prior. ``smooth``: the batch smoother
    with GTSAM's preintegrated IMU factors
    (:func:`~qada_gtsam.inertial.graph.smooth_inertial`, its ``solver``); ``isam2`` and
    ``fixed-lag``: the same graph tracked online; ``ekf``: the inertial error-state EKF. Then
    the fit test (unless ``with_fit=False``). The receiver file's parameter covariance enters
    the poses' as in :func:`track_log`. The stream is validated once, here; the trackers plan
    its integration intervals (the smoother drops their steps once integrated). Intervals it
    does not cover get the constant-velocity prior (the EKF holds its state there; its gaps are
    in the validation's line), and a warning says how many; skipped IMU samples are counted in
    another. ``level_floor`` (``--height``) serves ``smooth`` on the banded path."""
    from qada_gtsam.imu.validation import validate_imu
    from qada_gtsam.inertial.ekf import run_inertial_ekf
    from qada_gtsam.inertial.graph import smooth_inertial
    from qada_gtsam.inertial.online import track_online_inertial
    from qada_gtsam.inertial.preintegration import MAX_IMU_GAP_SAMPLES

    if mode not in ("smooth", "isam2", "fixed-lag", "ekf"):
        raise ValueError(f"--imu serves smooth, isam2, fixed-lag and ekf, not {mode!r}")
    if level_floor is not None and mode != "smooth":
        raise ValueError("--height with --imu serves --mode smooth: track with it")
    data = with_log_noise_level(data)
    uncertainty = None if intrinsics is not None else ParameterUncertainty.of(receiver)
    validation = validate_imu(imu, spec.update_rate, MAX_IMU_GAP_SAMPLES)
    uncovered = 0  # the EKF holds its state over a gap; the graphs plan their own intervals
    start = time.perf_counter()
    latency = None
    if mode == "smooth":  # on the validated stream (its skips are counted once, here)
        result = smooth_inertial(data.epochs, data.stamps_ns, receiver, validation.track, spec,
                                 intrinsics=intrinsics, consider=uncertainty, solver=solver,
                                 level_floor=level_floor)
        poses, covariances = list(result.poses), list(result.pose_covariances)
        stopped = None if result.converged else result.reason
        uncovered = result.uncovered_intervals
    elif mode == "ekf":
        result = run_inertial_ekf(data.epochs, data.stamps_ns, receiver, validation.track, spec,
                                  intrinsics=intrinsics, consider=uncertainty)
        poses, covariances, stopped = list(result.poses), list(result.covariances), None
        latency = Latency.of(data.stamps_ns, result.ms_per_epoch, result.cpu_ms_per_epoch)
    else:
        result = track_online_inertial(data.epochs, data.stamps_ns, receiver, validation.track,
                                       spec, mode=mode, lag_s=lag_s, intrinsics=intrinsics,
                                       covariances=True, consider=uncertainty)
        poses, covariances = list(result.online_poses), list(result.online_covariances)
        stopped, uncovered = None, result.uncovered_intervals
        latency = Latency.of(data.stamps_ns, result.ms_per_epoch, result.cpu_ms_per_epoch)
    seconds = time.perf_counter() - start
    conditional = conditional_covariances(
        covariances, result.parameter_sensitivities,
        None if uncertainty is None else uncertainty.covariance)
    warnings = [line for line in [validation.summary()] if line]
    if uncovered:
        warnings.append(f"the IMU stream does not cover {uncovered} of "
                        f"{len(data.epochs) - 1} intervals between epochs (a gap or the stream "
                        "stopped): they use the constant-velocity prior")
    if stopped:
        warnings.append(f"the inertial smoother stopped: {stopped}")
    fit = _pose_fit(data, receiver, poses, conditional, intrinsics) if with_fit else None
    return LogTrack(mode, data.stamps_ns, poses, covariances, seconds, fit, latency,
                    warnings=tuple(warnings), dark_rule_dropped=result.dark_rule_dropped,
                    considered=() if uncertainty is None else tuple(uncertainty.names))
