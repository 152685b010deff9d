"""``qada track REC --follow``: track a recording that is still being written.

The loop around the streaming tracker (:class:`~qada_gtsam.online.streaming.StreamingTracker`,
built by :func:`~qada_gtsam.pipelines.track.streaming_tracker` with ``qada track``'s options):
every :data:`POLL_S` the recording is read on (:class:`~qada_gtsam.tools.bags.follow.
McapFollower`: every record that has become whole), each RSS message is pushed (and with
``--imu``, each IMU sample of ``--imu-topic``, to the inertial tracker), and each pose
goes to the TUM file and its covariance sidecar at once (:class:`~qada_gtsam.tools.
trajectory_files.TumStream`, one whole line per write). It ends when the recording's data end
record is read, after ``--idle-timeout`` seconds in which the file did not grow, or at Ctrl-C
(SIGINT) or SIGTERM: the epochs still held are tracked (``finish``), written, and the command
exits 0. The fit test of ``qada track`` needs the whole log and is not run.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from qada_gtsam.tools import console
from qada_gtsam.tools.bags.follow import ImuMessage
from qada_gtsam.tools.live_signals import stop_on_signals

#: How often the recording is looked at when nothing new was read, s.
POLL_S = 0.002


@dataclass(frozen=True)
class FollowSettings:
    """What ``--follow`` adds to ``qada track``'s options.

    Attributes
    ----------
    idle_timeout_s : float
        End after this long without the file growing, s (> 0).
    rss_topic : str
    out_bag : Path, optional
        The poses also as ``geometry_msgs/PoseWithCovarianceStamped`` on ``/qada/pose`` in
        this mcap (:class:`~qada_gtsam.tools.bags.pose_bag.PoseBag`), written as they come.
    foxglove : str, optional
        ``[HOST:]PORT`` of a Foxglove WebSocket server publishing each estimate
        (:mod:`~qada_gtsam.tools.live_view`).
    imu_topic : str
        The ``sensor_msgs/Imu`` topic, read when the tracker takes an IMU (``--imu``).
    """

    idle_timeout_s: float
    rss_topic: str = "/qada/rss"
    out_bag: Path | None = None
    foxglove: str | None = None
    imu_topic: str = "/imu"


def recording_file(recording: Path) -> Path:
    """The ``.mcap`` to follow: ``recording`` itself, or the one ``.mcap`` in a ROS 2 bag folder
    (which ``ros2 bag record`` creates first); it may not exist yet.

    Raises
    ------
    ValueError
        For a ``.db3`` (not followed), a ``.bag``, or a folder with several mcap files.
    """
    if recording.suffix == ".db3" or (recording.is_dir() and any(recording.glob("*.db3"))):
        raise ValueError(f"--follow reads an .mcap recording; {recording} is a ROS 2 sqlite3 "
                         "bag, which is not followed (record with -s mcap, or track it once "
                         "it is finished, without --follow)")
    if recording.is_dir():
        files = sorted(recording.glob("*.mcap"))
        if len(files) > 1:
            raise ValueError(f"--follow reads one .mcap; {recording} holds {len(files)}: give "
                             "the file")
        return files[0] if files else recording / f"{recording.name}_0.mcap"
    if recording.suffix != ".mcap":
        raise ValueError(f"--follow reads an .mcap recording (a file, or a ROS 2 bag folder "
                         f"holding one), not {recording}")
    return recording


def follow_track(recording: Path, leds: Path, receiver: Path, output: Path, settings:
                 FollowSettings, tracker_options: dict, *, force: bool = False,
                 as_json: bool = False) -> None:
    """Run ``qada track RECORDING --follow`` (module docstring).

    Parameters
    ----------
    recording : Path
        An ``.mcap`` (or a ROS 2 bag folder with one), possibly still being written or not
        yet created.
    leds, receiver : Path
        The LED map and receiver files.
    output : Path
        The TUM file; the sidecar is ``<name>.cov.csv``.
    settings : FollowSettings
    tracker_options : dict
        Keyword arguments of :func:`~qada_gtsam.pipelines.track.streaming_tracker` (``mode``
        and the rest).
    force, as_json : bool
        Replace existing outputs; print the summary as JSON.

    Raises
    ------
    ValueError, FileExistsError, BagError
        Bad options, an output that exists without ``force``, a file that is no mcap.
    """
    from qada_gtsam.config import load_led_map, load_receiver
    from qada_gtsam.pipelines.track import streaming_tracker
    from qada_gtsam.tools.bags.follow import McapFollower
    from qada_gtsam.tools.trajectory_files import TumStream, covariance_path

    if not settings.idle_timeout_s > 0:
        raise ValueError(f"--idle-timeout must be > 0 s, got {settings.idle_timeout_s}")
    path = recording_file(recording)
    if settings.out_bag is not None and settings.out_bag.suffix != ".mcap":
        raise ValueError(f"--out-bag writes an .mcap file, not {settings.out_bag}")
    address = None
    if settings.foxglove is not None:
        from qada_gtsam.tools.live_view import parse_address

        address = parse_address(settings.foxglove)
    for target in (output, covariance_path(output),
                   *([settings.out_bag] if settings.out_bag is not None else [])):
        if target.exists() and not force:
            raise FileExistsError(f"{target} exists; choose another output or pass --force")
    led_map = load_led_map(leds)
    tracker = streaming_tracker(led_map, load_receiver(receiver), **tracker_options,
                                residuals=address is not None)
    view = None
    if address is not None:  # before any output exists: a port in use leaves nothing behind
        from qada_gtsam.tools.live_view import LiveView

        view = LiveView(address, led_map.ids, led_map.positions, frame=led_map.frame)
        console.note(f"Foxglove live view at {view.url} (open it in Foxglove: Open "
                     "connection, Foxglove WebSocket)")
    follower = McapFollower(path, settings.rss_topic,
                            settings.imu_topic if tracker_options.get("imu") else None)
    mode = tracker_options.get("mode", "isam2")
    console.note(f"following {path} ({mode}): each pose written at once; ends at the "
                 f"recording's end, after {settings.idle_timeout_s:g} s without new data, or "
                 "at Ctrl-C")
    tum = TumStream(output, overwrite=force)
    bag = None
    if settings.out_bag is not None:
        from qada_gtsam.tools.bags.pose_bag import PoseBag

        bag = PoseBag(settings.out_bag, overwrite=force)
        tum.paths.append(settings.out_bag)
    updates: list[float] = []

    def emit(estimates) -> None:
        for estimate in estimates:
            if np.isfinite(estimate.latency_s):
                updates.append(estimate.latency_s * 1e3)
            pose = estimate.world_T_rx
            if pose is not None:
                rotation, translation = pose.rotation().matrix(), np.asarray(pose.translation())
                if bag is not None:
                    bag.write(estimate.stamp_ns, rotation, translation, estimate.covariance)
                tum.write(estimate.stamp_ns, rotation, translation, estimate.covariance)
            if view is not None:  # after the files: the TUM line is out first
                view.publish(estimate)

    ended, start = "", time.monotonic()
    try:
        with stop_on_signals() as stop:
            ended = _follow(follower, tracker, emit, settings.idle_timeout_s, stop)
        emit(_flushed(follower, tracker))
    finally:
        tum.close()
        follower.close()
        if bag is not None:
            bag.close()
        if view is not None:
            view.close()
        if tum.poses == 0:  # as qada track: no pose, no output (nor after an error)
            for target in tum.paths:
                target.unlink(missing_ok=True)
    if tum.poses == 0:
        read = tracker.counts.summary() if path.exists() else "no recording appeared there"
        raise ValueError(f"no pose from {path} ({read}; ended at {ended}): nothing written")
    _report(path, mode, tracker.counts, follower.counts.summary(), ended,
            time.monotonic() - start, updates, tum, as_json)


def _follow(follower, tracker, emit, idle_timeout_s: float, stop: dict) -> str:
    """The loop: read, push, write, until the end, the idle timeout or a signal; why it ended."""
    last_size, last_data = -1, time.monotonic()
    while True:
        if stop["signal"]:
            return f"stopped by {stop['signal']}"
        try:
            messages = follower.poll()
        except KeyboardInterrupt:
            return "interrupted"
        for message in messages:
            if isinstance(message, ImuMessage):
                emit(tracker.push_imu(message.stamp_ns, message.angular_velocity,
                                      message.linear_acceleration))
            else:
                emit(tracker.push_rss(message.stamp_ns, message.led_ids, message.rss))
            if stop["signal"]:
                return f"stopped by {stop['signal']}"
        if follower.ended:
            return "the recording's end"
        size, now = follower.size(), time.monotonic()
        if messages or size != last_size:
            last_size, last_data = size, now
        elif now - last_data >= idle_timeout_s:
            return f"{idle_timeout_s:g} s without new data"
        if not messages:
            time.sleep(POLL_S)


def _flushed(follower, tracker) -> list:
    """The last grouped epoch and the epochs the tracker still holds."""
    out = []
    for message in follower.flush():
        out += tracker.push_rss(message.stamp_ns, message.led_ids, message.rss)
    return out + tracker.finish()


def _report(path: Path, mode: str, counts, damage: str, ended: str, seconds: float,
            updates: list[float], tum, as_json: bool) -> None:
    """The run's lines (or its JSON)."""
    written = [str(item) for item in tum.paths]
    latency = ({"median": float(np.median(updates)), "p99": float(np.percentile(updates, 99))}
               if updates else None)
    if as_json:
        print(json.dumps({"mode": mode, "follow": str(path), "ended": ended,
                          "seconds": seconds, "messages": counts.messages,
                          "epochs": counts.epochs, "poses": counts.poses,
                          "skipped": counts.skipped, "unusable": counts.unusable,
                          "start_waited": counts.start_waited,
                          "dark_rule_dropped": counts.dark_rule_dropped,
                          "recording_damage": damage, "update_ms": latency,
                          "written": written}, indent=2))
        return
    console.note(f"{path}: {counts.summary()}")
    if damage:
        console.warning(f"{path}: {damage}")
    if counts.messages == 0:
        console.warning(f"no RSS message read from {path} (is it being recorded, on the topic "
                        "given with --rss-topic?)")
    console.out(f"{mode} --follow: ended at {ended} after {seconds:.1f} s; {counts.epochs} "
                f"epochs, {tum.poses} poses"
                + ("" if latency is None else
                   f" (update median {latency['median']:.2f} ms, p99 {latency['p99']:.2f} ms)")
                + "; wrote " + ", ".join(written))


def track_following(bag: Path, leds: Path, receiver: Path, output: Path, follow: bool,
                    idle_timeout_s: float | None, rss_topic: str, force: bool, as_json: bool,
                    *, out_bag: Path | None, imu: Path | None, refine_map: bool, solver: str,
                    mode: str, foxglove: str | None = None, imu_topic: str = "/imu",
                    **options) -> None:
    """``qada track --follow`` (:mod:`~qada_gtsam.tools.follow_command`), its options checked."""
    from qada_gtsam.factors.motion import motion_prior

    if not follow:
        raise ValueError("--idle-timeout and --out-bag go with --follow" if foxglove is None
                         else "--foxglove goes with --follow (a live view of a recording "
                         "being tracked)")
    if imu is not None and (options["robust"] != "none" or options["measurement"] != "normdiff"
                            or options["weighting"] != "sigma"):
        raise ValueError("--follow --imu runs the inertial trackers (GTSAM's preintegrated IMU "
                         "factors, the inertial EKF) with the normalized differences: give it "
                         "without --robust, --measurement or --weighting")
    if mode not in ("isam2", "fixed-lag", "ekf") or refine_map or solver != "auto":
        raise ValueError(f"--follow runs the online trackers: give --mode isam2, fixed-lag "
                         f"or ekf (not {mode}), without --refine-map or --solver")
    options["prior"] = motion_prior(options.pop("motion"))
    if imu is not None:
        from qada_gtsam.imu.spec import load_imu

        options = {"imu": load_imu(imu), "lag_s": options["lag_s"],  # none of the others
                   "level_floor": options.get("level_floor")}  # (refused with the IMU)
    follow_track(bag, leds, receiver, output, FollowSettings(
        5.0 if idle_timeout_s is None else idle_timeout_s, rss_topic, out_bag, foxglove,
        imu_topic), {"mode": mode, **options},
        force=force, as_json=as_json)
