"""The streaming tracker: one object fed one message at a time, as a driver delivers them, that
returns each epoch's estimate as soon as it can be computed (DESIGN section 3: streaming is the
primitive, a finished log a special case). :func:`~qada_gtsam.online.graph_tracker.track_online`
and :func:`~qada_gtsam.online.ekf.run_ekf` are loops over it.

A message is one epoch's RSS (:meth:`StreamingTracker.push_rss`: stamp, LED ids and their
quadrant RSS, the ``QuadRssArray`` of DESIGN section 4) or an epoch already built
(:meth:`StreamingTracker.push_epoch`). What happens to it, in order:

1. **Malformed** (a stamp that is not an integer, LED ids that are not a vector of integers, an
   RSS that is not 4 values per LED or not numbers): counted (``malformed_message``), dropped.
2. **Order**: messages are held for ``reorder_window_ns`` and processed in stamp order once a
   message that much newer has arrived (``finish`` processes the rest); with the default 0,
   in the order they arrive, as the bag importer reads a bag. A message whose stamp equals one
   processed or held is a duplicate (``duplicate_stamp``), one older than an epoch already
   processed arrived beyond the window (``non_monotonic_stamp``): counted, dropped. Gaps need
   nothing: the motion model predicts over them.
3. **Epoch**: the importer's rules (:func:`~qada_gtsam.rss_log.epochs_at_level`, the code of
   :func:`~qada_gtsam.rss_log.log_epochs`): rows of unknown LEDs, repeated LEDs, non-finite or
   negative RSS counted and left out, then the usability rules (dark quadrant, weak) counted.
   The noise level is the receiver file's ``noise_std``, else ``noise_level`` given to the
   tracker. Unlike the importer, the tracker cannot take a level from the whole log's dark
   quadrants (it has not seen them): a bag replayed through it matches ``qada track`` when it
   gets that level (:attr:`~qada_gtsam.rss_log.LogEpochs.noise_level`); without any level the
   epochs follow the importer's rules for a log of unknown level (a quadrant at or below zero is
   dark, a negative reading a fault) and step 4 sets their level.
4. **Warm-up** (only for epochs of unknown level): the epochs are held until
   :data:`~qada_gtsam.per_epoch.noise_level.NOISE_SAMPLE_EPOCHS` of them have
   :data:`~qada_gtsam.per_epoch.noise_level.MIN_SAMPLE_LEDS` LEDs (or :data:`MAX_WARMUP_EPOCHS`
   are held), whose per-epoch fits give the level
   (:func:`~qada_gtsam.per_epoch.noise_level.absolute_epochs` with ``causal=True``, the offline
   trackers' warm-up); then they are tracked, at that level.
5. **IMU** (an estimator that takes one: :meth:`StreamingTracker.push_imu`, built with
   ``engine``, e.g. the inertial EKF of :func:`~qada_gtsam.pipelines.track.streaming_tracker`):
   samples are kept by :func:`~qada_gtsam.imu.validation.validate_imu`'s rule (later than
   every kept one, finite; else counted as ``imu_duplicate``, ``imu_out_of_order``,
   ``imu_non_finite``, or ``imu_malformed``), and an epoch leaves the window only once a sample
   at or after its stamp (receiver clock) has arrived, as OpenVINS's ``VioManager`` waits for
   an IMU sample newer than a camera frame; so that the interval's samples are those of the
   finished log. When the IMU is silent for :data:`IMU_WAIT_NS` of RSS time the epoch goes on
   without them (counted ``imu_waits_exceeded``: the filter holds its state over the gap,
   where a finished log would interpolate across it if the IMU resumed).
6. **Tracking**: while the estimator holds no start, each epoch is offered to its start gate
   (:class:`~qada_gtsam.per_epoch.start_gate.StartGate`) and waits (counted) until it gives
   one; then ISAM2, the fixed-lag smoother (:class:`~qada_gtsam.online.graph_engine.
   GraphEngine`) or the EKF (:class:`~qada_gtsam.online.ekf_engine.EkfEngine`) updates.

Memory is bounded: the object holds the reorder window, the warm-up, the estimator's own window
and per-LED state, and counts; results are handed to the caller, never kept (``keep_history``
keeps ISAM2's smoothed poses, for a finished log).
"""

from __future__ import annotations

import heapq
import itertools
import time
from collections import Counter

import gtsam
import numpy as np
from numpy.typing import NDArray

from qada_gtsam.config import LedMap, ReceiverSpec
from qada_gtsam.epoch import EpochObservation, NoiseLevel
from qada_gtsam.intrinsics import Intrinsics
from qada_gtsam.model.measurement import predict_mu
from qada_gtsam.model.observation import normdiff_whitener
from qada_gtsam.online.ekf_engine import EkfEngine, EkfOptions
from qada_gtsam.online.engine import Engine, EngineUpdate, ImuEngine
from qada_gtsam.online.graph_engine import ONLINE_MODES, GraphEngine, GraphOptions
from qada_gtsam.online.stream_messages import is_integer, parsed_imu, parsed_rss
from qada_gtsam.online.stream_results import MAX_UNKNOWN_IDS, StreamCounts, StreamEstimate
from qada_gtsam.online.update_clock import UpdateClock
from qada_gtsam.per_epoch.noise_level import (
    MIN_SAMPLE_LEDS,
    NOISE_SAMPLE_EPOCHS,
    estimated_noise_std,
)
from qada_gtsam.rss_log import RssEpoch, RssLog, Skip, epochs_at_level

#: The modes a streaming tracker runs.
STREAM_MODES = (*ONLINE_MODES, "ekf")
#: Most epochs of unknown noise level held for the warm-up (60 s at 50 Hz): past it the level
#: is estimated from the epochs with enough LEDs among them.
MAX_WARMUP_EPOCHS = 3000
#: RSS time an epoch waits for an IMU sample at or after it, ns (module docstring, step 5):
#: longer than any gap the bag importer bridges at 200 Hz, and a second of latency at most.
IMU_WAIT_NS = 1_000_000_000


class StreamingTracker:
    """ISAM2, the fixed-lag smoother or the EKF fed one message at a time (module docstring).

    Parameters
    ----------
    led_map : LedMap or None
        The LEDs (:meth:`push_rss` needs it; ``None`` for epochs already built).
    receiver : ReceiverSpec
    mode : str
        One of :data:`STREAM_MODES`.
    options : GraphOptions or EkfOptions, optional
        The mode's options (default: its defaults).
    reorder_window_ns : int
        How long a message is held for older ones to arrive, ns of stamp time (0: processed in
        the order pushed).
    noise_level : NoiseLevel or float, optional
        The per-quadrant noise std in the RSS unit when the receiver file states none (module
        docstring, step 3).
    covariances : bool
        Query each pose's covariance after its update (not in its latency).
    keep_history : bool
        Keep ISAM2's smoothed poses for :meth:`final_poses` (memory grows with the stream).
    clock : UpdateClock, optional
        Also records each update's times by epoch index (a benchmark's, with a yardstick).
    residuals : bool
        Also return each posed epoch's per-LED whitened residuals at its pose
        (:attr:`StreamEstimate.whitened_residuals`; not in the latency).
    engine : Engine, optional
        The estimator, built by the caller (one from a higher layer, such as the inertial EKF,
        :class:`~qada_gtsam.inertial.ekf_engine.InertialEkfEngine`); ``mode`` and ``options``
        are then only its name and ignored.

    Raises
    ------
    ValueError
        On an unknown mode or options that do not go together.
    """

    def __init__(self, led_map: LedMap | None, receiver: ReceiverSpec, mode: str = "isam2", *,
                 options: GraphOptions | EkfOptions | None = None, reorder_window_ns: int = 0,
                 noise_level: NoiseLevel | float | None = None, covariances: bool = True,
                 keep_history: bool = False, clock: UpdateClock | None = None,
                 engine: Engine | None = None, residuals: bool = False) -> None:
        if mode not in STREAM_MODES:
            raise ValueError(f"mode must be one of {STREAM_MODES}, got {mode!r}")
        if engine is not None:
            self.engine = engine
        elif mode == "ekf":
            if not isinstance(options or EkfOptions(), EkfOptions):
                raise ValueError("the EKF takes EkfOptions")
            self.engine: Engine = EkfEngine(receiver, options or EkfOptions())
        else:
            if not isinstance(options or GraphOptions(), GraphOptions):
                raise ValueError(f"{mode} takes GraphOptions")
            self.engine = GraphEngine(receiver, mode, options or GraphOptions(), led_map,
                                      keep_history)
        if not reorder_window_ns >= 0:
            raise ValueError(f"the reordering window must be >= 0 ns, got {reorder_window_ns}")
        self.led_map, self.receiver, self.mode = led_map, receiver, mode
        self.reorder_window_ns = int(reorder_window_ns)
        self.covariances, self.clock, self.residuals = covariances, clock, residuals
        if receiver.noise_std is not None:
            noise_level = NoiseLevel(float(receiver.noise_std), "receiver file")
        elif noise_level is not None and not isinstance(noise_level, NoiseLevel):
            noise_level = NoiseLevel(float(noise_level), "given")
        self.noise_level: NoiseLevel | None = noise_level
        self._held: list[tuple[int, int, EpochObservation]] = []  # heap: stamp, order, epoch
        self._held_stamps: set[int] = set()
        self._order = itertools.count()
        self._newest_ns: int | None = None
        self._released_ns: int | None = None  # stamp of the last epoch out of the window
        self._warmup: list[tuple[int, EpochObservation]] = []
        self._engine_held: dict[int, tuple[int, EpochObservation]] = {}  # index: stamp, epoch
        self._warmup_rich = 0
        self._noise_std: float | None = None  # the warm-up's estimate
        self._warmed = False
        self._index = 0
        self._previous_ns: int | None = None
        self._skipped: Counter[str] = Counter()
        self._unusable: Counter[str] = Counter()
        self._unknown: set[int] = set()
        self._totals: Counter[str] = Counter()

    # -- intake ---------------------------------------------------------------------------------

    def push_rss(self, stamp_ns: int, led_ids: NDArray[np.int64],
                 quadrant_rss: NDArray[np.float64]) -> list[StreamEstimate]:
        """One message: the RSS of the LEDs seen at ``stamp_ns``.

        Parameters
        ----------
        stamp_ns : int
            Sample time, ns.
        led_ids : array_like of int, shape (N,)
            LED identifiers (the map's).
        quadrant_rss : array_like, shape (N, 4) or (4 N,)
            ``[q1 q2 q3 q4]`` per LED, row-major, in any linear unit.

        Returns
        -------
        list of StreamEstimate
            The estimates this message made computable (oldest first; often one, none while
            it is held, several when it releases held ones).

        Raises
        ------
        ValueError
            If the tracker was built without an LED map (a bad message never raises), or as
            :meth:`_end_warmup`.
        """
        if self.led_map is None:
            raise ValueError("this tracker was built without an LED map: push epochs")
        self._totals["messages"] += 1
        message = parsed_rss(stamp_ns, led_ids, quadrant_rss)
        if message is None:
            self._skipped[Skip.MALFORMED] += 1
            return []
        stamp, ids, rss = message
        if not self._admissible(stamp):
            return []
        data = epochs_at_level(RssLog([RssEpoch(stamp, ids, rss)]), self.led_map,
                               self.receiver, self.noise_level)
        self._skipped.update(data.skipped)
        self._unusable.update(data.unusable)
        for led in data.unknown_led_ids:
            if len(self._unknown) < MAX_UNKNOWN_IDS:
                self._unknown.add(led)
        epoch = data.epochs[0]
        if self.noise_level is not None:  # a level estimated elsewhere (with_log_noise_level)
            epoch = epoch.with_noise_std(self.noise_level.std)
        return self._hold(stamp, epoch)

    def push_epoch(self, stamp_ns: int, epoch: EpochObservation) -> list[StreamEstimate]:
        """One epoch already built (e.g. by :func:`~qada_gtsam.rss_log.log_epochs`); as
        :meth:`push_rss` from step 2 of the module docstring on."""
        self._totals["messages"] += 1
        if not is_integer(stamp_ns):
            self._skipped[Skip.MALFORMED] += 1
            return []
        stamp = int(stamp_ns)
        if not self._admissible(stamp):
            return []
        return self._hold(stamp, epoch)

    def push_imu(self, stamp_ns: int, angular_velocity: NDArray[np.float64],
                 linear_acceleration: NDArray[np.float64]) -> list[StreamEstimate]:
        """One IMU sample: stamp (IMU clock, ns), gyroscope (3, rad/s), accelerometer (3,
        m/s^2).

        Returns
        -------
        list of StreamEstimate
            The estimates of the held epochs it releases (module docstring, step 5).

        Raises
        ------
        ValueError
            If the tracker's estimator takes no IMU (a bad sample never raises).
        """
        if not hasattr(self.engine, "push_imu"):
            raise ValueError(f"the {self.mode} tracker takes no IMU: build it with an IMU "
                             "engine (streaming_tracker(..., imu=SPEC))")
        engine: ImuEngine = self.engine  # type: ignore[assignment]
        self._totals["imu_messages"] += 1
        sample = parsed_imu(stamp_ns, angular_velocity, linear_acceleration)
        if sample is None:
            self._skipped["imu_malformed"] += 1
            return []
        skipped = engine.push_imu(*sample)
        if skipped is not None:
            self._skipped["imu_" + skipped.replace(" ", "_").replace("-", "_")] += 1
            return []
        if self._newest_ns is None:
            return []
        return self._release(self._newest_ns - self.reorder_window_ns)

    def finish(self) -> list[StreamEstimate]:
        """The end of the stream: every epoch still held, tracked (the warm-up ends with the
        epochs it has). The tracker may be fed on afterwards."""
        out = self._release(None)
        if self._warmup:
            out += self._end_warmup()
        flush = getattr(self.engine, "flush", None)  # an estimator's window (its warm-up)
        if flush is not None:
            dropped, wall, cpu = self._update_started()
            held = flush()
            if held is not None:
                index, update = held
                stamp, epoch = self._engine_held.pop(index)
                out += self._estimates(index, stamp, epoch, update, wall, cpu, dropped)
        return out

    def _admissible(self, stamp: int) -> bool:
        """Whether a message at ``stamp`` can still be processed in order (else counted)."""
        if stamp in self._held_stamps or stamp == self._released_ns:
            self._skipped[Skip.DUPLICATE_STAMP] += 1
            return False
        if self._released_ns is not None and stamp < self._released_ns:
            self._skipped[Skip.NON_MONOTONIC] += 1
            return False
        return True

    def _hold(self, stamp: int, epoch: EpochObservation) -> list[StreamEstimate]:
        heapq.heappush(self._held, (stamp, next(self._order), epoch))
        self._held_stamps.add(stamp)
        self._newest_ns = stamp if self._newest_ns is None else max(self._newest_ns, stamp)
        return self._release(self._newest_ns - self.reorder_window_ns)

    def _release(self, until_ns: int | None) -> list[StreamEstimate]:
        """Process the held epochs up to ``until_ns`` (``None``: all), oldest first, each once
        the IMU covers it (module docstring, step 5)."""
        out: list[StreamEstimate] = []
        while self._held and (until_ns is None or (self._held[0][0] <= until_ns
                                                   and self._imu_ready(self._held[0][0]))):
            stamp, _, epoch = heapq.heappop(self._held)
            self._held_stamps.discard(stamp)
            self._released_ns = stamp
            out += self._leveled(stamp, epoch)
        return out

    def _imu_ready(self, stamp: int) -> bool:
        """Whether an epoch at ``stamp`` may be tracked now: its estimator takes no IMU, a
        sample at or after it has arrived, or it has waited :data:`IMU_WAIT_NS` (counted)."""
        if not hasattr(self.engine, "push_imu"):
            return True
        newest = self.engine.imu_newest_ns  # type: ignore[attr-defined]
        if newest is not None and newest >= stamp:
            return True
        if self._newest_ns is not None and self._newest_ns - stamp >= IMU_WAIT_NS:
            self._totals["imu_waits_exceeded"] += 1
            return True
        return False

    def _leveled(self, stamp: int, epoch: EpochObservation) -> list[StreamEstimate]:
        """The warm-up (module docstring, step 4), then tracking."""
        if not self._warmed and (self._warmup or not epoch.noise_known):
            self._warmup.append((stamp, epoch))
            self._warmup_rich += len(epoch) >= MIN_SAMPLE_LEDS
            if (self._warmup_rich >= NOISE_SAMPLE_EPOCHS
                    or len(self._warmup) >= MAX_WARMUP_EPOCHS):
                return self._end_warmup()
            return []
        if self._noise_std is not None:
            epoch = epoch.with_noise_std(self._noise_std)
        return self._track(stamp, epoch)

    def _end_warmup(self) -> list[StreamEstimate]:
        """The level from the warm-up's epochs; those epochs tracked at it.

        Raises
        ------
        ValueError
            When no epoch of the warm-up gives a level: state ``noise_std``.
        """
        held, self._warmup, self._warmup_rich = self._warmup, [], 0
        self._noise_std = estimated_noise_std([epoch for _, epoch in held], self.receiver,
                                              self.engine.k, causal=True)
        self._warmed = True
        return [estimate for stamp, epoch in held
                for estimate in self._track(stamp, epoch if self._noise_std is None
                                            else epoch.with_noise_std(self._noise_std))]

    # -- tracking -------------------------------------------------------------------------------

    def _update_started(self) -> tuple[int, float, float]:
        """The dark-rule drops so far, the wall and CPU clocks at an update's start."""
        if self.clock is not None:
            self.clock.start()
        return self.engine.guard.dropped, time.perf_counter(), time.process_time()

    def _track(self, stamp: int, epoch: EpochObservation) -> list[StreamEstimate]:
        """One epoch through the start gate or the estimator's update: its estimate, after
        those of the epochs the estimator held and now releases (none while it holds this
        one)."""
        engine, index = self.engine, self._index
        self._index += 1
        dt_s = None if self._previous_ns is None else (stamp - self._previous_ns) * 1e-9
        self._previous_ns = stamp
        dropped, wall, cpu = self._update_started()
        start = None
        if not engine.tracking:
            start = engine.gate.offer(epoch, stamp)
            if start is None:
                engine.guard.clear(epoch, stamp * 1e-9, None)  # its RSS sums for later
                return [self._counted(StreamEstimate(stamp, index, start_waited=True,
                                                     dark_rule_dropped=engine.guard.dropped
                                                     - dropped))]
        update = engine.update(index, stamp, dt_s, epoch, start)
        if update.held:
            self._engine_held[index] = (stamp, epoch)
            return []
        return self._estimates(index, stamp, epoch, update, wall, cpu, dropped)

    def _estimates(self, index: int, stamp: int, epoch: EpochObservation, update: EngineUpdate,
                   wall: float, cpu: float, dropped: int) -> list[StreamEstimate]:
        """The released epochs' estimates (a pose, no covariance or latency: computed with
        this update), then this epoch's."""
        engine = self.engine
        out = []
        for earlier, released in update.released:
            held_stamp, held_epoch = self._engine_held.pop(earlier)
            out.append(self._counted(StreamEstimate(
                held_stamp, earlier, released.world_T_rx, velocity=released.velocity,
                imu_biases=released.imu_biases, restarted=released.restarted,
                **self._residuals(held_epoch, released.world_T_rx))))
        latency_s = cpu_s = float("nan")
        covariance = sensitivity = None
        if update.timed:
            cpu_s, latency_s = time.process_time() - cpu, time.perf_counter() - wall
            if self.clock is not None:
                self.clock.stop(index)
            if self.covariances:
                covariance, sensitivity = engine.covariance(index)
        velocity = None if update.velocity is None else np.array(update.velocity, dtype=float)
        out.append(self._counted(StreamEstimate(
            stamp, index, update.world_T_rx, covariance, velocity, sensitivity,
            diverged=update.diverged, restarted=update.restarted,
            leds_excluded=update.leds_excluded, dark_rule_dropped=engine.guard.dropped - dropped,
            imu_biases=update.imu_biases, latency_s=latency_s, cpu_s=cpu_s,
            **self._residuals(epoch, update.world_T_rx))))
        return out

    def _residuals(self, epoch: EpochObservation, world_T_rx: gtsam.Pose3 | None) -> dict:
        """``led_ids`` and ``whitened_residuals`` of a posed epoch when asked for."""
        if not (self.residuals and world_T_rx is not None and len(epoch)):
            return {}
        return {"led_ids": epoch.led_ids.copy(),
                "whitened_residuals": whitened_residuals(epoch, world_T_rx, self.engine.k,
                                                         self.receiver)}

    def _counted(self, estimate: StreamEstimate) -> StreamEstimate:
        totals = self._totals
        totals["epochs"] += 1
        totals["poses"] += estimate.world_T_rx is not None
        totals["start_waited"] += estimate.start_waited
        totals["diverged"] += estimate.diverged
        totals["restarts"] += estimate.restarted
        totals["leds_excluded"] += estimate.leds_excluded
        totals["dark_rule_dropped"] += estimate.dark_rule_dropped
        return estimate

    # -- state ----------------------------------------------------------------------------------

    @property
    def counts(self) -> StreamCounts:
        """The counts so far (a snapshot)."""
        totals = self._totals
        return StreamCounts(
            totals["messages"], totals["epochs"], totals["poses"],
            len(self._held) + len(self._warmup) + len(self._engine_held),
            {k: v for k, v in self._skipped.items() if v},
            {k: v for k, v in self._unusable.items() if v}, tuple(sorted(self._unknown)),
            totals["start_waited"], totals["diverged"], totals["restarts"],
            totals["leds_excluded"], totals["dark_rule_dropped"], totals["imu_messages"],
            totals["imu_waits_exceeded"])

    def final_poses(self) -> list[gtsam.Pose3 | None] | None:
        """ISAM2's smoothed trajectory by epoch index (``keep_history``; ``None`` for the
        other modes or before a start)."""
        final_poses = getattr(self.engine, "final_poses", None)
        return None if final_poses is None else final_poses(self._index)

    def intrinsics(self) -> Intrinsics | None:
        """The receiver's parameters at the end when they were estimated along (the EKF: its
        parameters whichever they were)."""
        return self.engine.intrinsics()


def whitened_residuals(epoch: EpochObservation, world_T_rx: gtsam.Pose3, k: NDArray[np.float64],
                       receiver: ReceiverSpec) -> NDArray[np.float64]:
    """``W_j (t_j - mu_j)`` of every LED of ``epoch`` at ``world_T_rx`` (N, 2), ``Sigma`` of eq.
    20 at that ``mu``; NaN for an LED behind the receiver there."""
    rotation, position = world_T_rx.rotation().matrix(), np.asarray(world_T_rx.translation())
    in_front = (epoch.led_positions - position) @ rotation[:, 2] > 0.0
    out = np.full((len(epoch), 2), np.nan)
    if not in_front.any():
        return out
    seen = epoch if in_front.all() else epoch.subset(np.flatnonzero(in_front))
    mu = predict_mu(rotation, position, seen.led_positions, k, receiver.aperture_radius,
                    luminaires=seen.luminaires).mu
    whitener = normdiff_whitener(mu, seen.snr, receiver.noise_correlation)
    out[in_front] = np.einsum("nij,nj->ni", whitener, seen.t - mu)
    return out
