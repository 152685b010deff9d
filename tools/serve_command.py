"""``qada serve``: the streaming tracker on a live Zenoh transport, as ROS 2 sees it through
``zenoh-bridge-ros2dds``.

The loop around the streaming tracker (:class:`~qada_gtsam.online.streaming.StreamingTracker`,
built by :func:`~qada_gtsam.pipelines.track.streaming_tracker` with ``qada track``'s options):
each ``qada_msgs/QuadRssArray`` CDR payload received on the RSS topic's key expression is
decoded and pushed, and each pose is published at once as a
``geometry_msgs/PoseWithCovarianceStamped`` CDR payload on the pose topic's
(:mod:`~qada_gtsam.tools.zenoh_transport`: the key expressions and payloads of
``zenoh-bridge-ros2dds``). It runs until Ctrl-C (SIGINT) or SIGTERM: then the subscriber is
undeclared, the payloads already received are tracked, the epochs still held finished and
published, the session closed, the counts printed, exit 0. A payload that is no
``QuadRssArray`` is counted (``undecodable``) and the stream goes on; what the tracker drops
(duplicates, messages out of order beyond the window, non-finite RSS, unknown LED ids) it
counts.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Annotated

import typer

from qada_gtsam.tools import console
from qada_gtsam.tools import fault_options as faults_cli
from qada_gtsam.tools import measurement_options as measurement_cli
from qada_gtsam.tools.choices import (
    LambertianOrder,
    Measurement,
    Motion,
    Robust,
    TrackMode,
    Weighting,
    plain,
)
from qada_gtsam.tools.live_signals import stop_on_signals
from qada_gtsam.tools.log_commands import ImuOption, JsonOption, LedsOption, ReceiverOption

#: How long the loop waits for a payload before it looks at the signals again, s.
POLL_S = 0.05


def serve(
    leds: LedsOption,
    receiver: ReceiverOption,
    mode: Annotated[TrackMode, typer.Option(help="Online tracker: isam2, fixed-lag or ekf.")
                    ] = TrackMode.ISAM2,
    motion: Annotated[Motion, typer.Option(help="Motion prior of isam2 and fixed-lag."
                                           )] = Motion.CONSTANT_VELOCITY,
    lag_s: Annotated[float, typer.Option("--lag", help="Fixed-lag window, s.")] = 1.0,
    weighting: Annotated[Weighting, typer.Option(
        help="Weighting of the normalized differences.")] = Weighting.SIGMA,
    robust: faults_cli.RobustOption = Robust.NONE,
    measurement: measurement_cli.MeasurementOption = Measurement.NORMDIFF,
    lambertian_order: measurement_cli.LambertianOrderOption = LambertianOrder.FIXED,
    power_sigma: measurement_cli.ModelPowerSigmaOption = 0.0,
    gain_prior: measurement_cli.GainPriorOption = None,
    reorder_window_s: Annotated[float, typer.Option(
        "--reorder-window", help="Hold each message this long (s of stamps) to put late ones "
        "in order; 0: in the order they arrive.")] = 0.0,
    imu: ImuOption = None,
    connect: Annotated[list[str] | None, typer.Option(
        "--connect", help="Zenoh endpoint to connect to, e.g. tcp/ROBOT:7447 (a "
        "zenoh-bridge-ros2dds or a router); repeatable.")] = None,
    listen: Annotated[list[str] | None, typer.Option(
        "--listen", help="Zenoh endpoint to listen on, e.g. tcp/0.0.0.0:7448; repeatable.")
    ] = None,
    no_scouting: Annotated[bool, typer.Option(
        "--no-scouting", help="No multicast scouting: only the --connect and --listen "
        "endpoints.")] = False,
    zenoh_mode: Annotated[str, typer.Option("--zenoh-mode", help="peer or client.")] = "peer",
    zenoh_config: Annotated[Path | None, typer.Option(
        "--zenoh-config", help="Zenoh JSON5 configuration file, read first.")] = None,
    namespace: Annotated[str, typer.Option(
        help="ROS 2 namespace of the bridge (zenoh-bridge-ros2dds's namespace): prefixes the "
        "key expressions.")] = "/",
    rss_topic: Annotated[str, typer.Option(
        "--rss-topic", help="qada_msgs/QuadRssArray topic.")] = "/qada/rss",
    pose_topic: Annotated[str, typer.Option(
        "--pose-topic", help="geometry_msgs/PoseWithCovarianceStamped topic of the poses.")
    ] = "/qada/pose",
    imu_topic: Annotated[str, typer.Option(
        "--imu-topic", help="With --imu: the sensor_msgs/Imu topic.")] = "/imu",
    as_json: JsonOption = False,
) -> None:
    """Track the RSS of a live Zenoh stream and publish each pose at once (ROS 2 through
    zenoh-bridge-ros2dds: CDR payloads, a topic /a/b on key expression a/b, under the
    namespace NS on NS/a/b). Runs until Ctrl-C or SIGTERM; then the epochs still held are
    tracked and published and the counts printed (README, "Tracking live")."""
    from qada_gtsam.factors.motion import motion_prior
    from qada_gtsam.tools.zenoh_transport import ZenohSettings, key_expression

    mode, motion, weighting, robust, measurement, lambertian_order = plain(
        mode, motion, weighting, robust, measurement, lambertian_order)
    if imu is not None and (robust != "none" or measurement != "normdiff"
                            or weighting != "sigma"):
        raise ValueError("qada serve --imu runs the inertial trackers with the normalized "
                         "differences: give it without --robust, --measurement or --weighting")
    faults_cli.check_robust(robust)
    if not reorder_window_s >= 0:
        raise ValueError(f"--reorder-window must be >= 0 s, got {reorder_window_s}")
    keys = (key_expression(rss_topic, namespace), key_expression(pose_topic, namespace),
            None if imu is None else key_expression(imu_topic, namespace))
    if imu is not None:
        from qada_gtsam.imu.spec import load_imu

        options = {"mode": mode, "imu": load_imu(imu), "lag_s": lag_s,
                   "reorder_window_ns": round(reorder_window_s * 1e9)}
    else:
        options = {"mode": mode, "prior": motion_prior(motion), "lag_s": lag_s,
                   "weighting": weighting, "robust": robust, "measurement": measurement,
                   "rss": measurement_cli.rss_options(lambertian_order, power_sigma,
                                                      gain_prior),
                   "reorder_window_ns": round(reorder_window_s * 1e9)}
    settings = ZenohSettings(tuple(connect or ()), tuple(listen or ()), not no_scouting,
                             zenoh_config, zenoh_mode)
    run_serve(leds, receiver, settings, keys, options, as_json=as_json)


def run_serve(leds: Path, receiver: Path, settings, keys: tuple[str, str, str | None],
              tracker_options: dict, *, as_json: bool = False) -> None:
    """Run ``qada serve`` (module docstring).

    Parameters
    ----------
    leds, receiver : Path
        The LED map and receiver files.
    settings : ZenohSettings
    keys : tuple of str
        The RSS, pose and IMU key expressions (the IMU's ``None`` without ``--imu``).
    tracker_options : dict
        Keyword arguments of :func:`~qada_gtsam.pipelines.track.streaming_tracker`.
    as_json : bool
        Print the summary as JSON.

    Raises
    ------
    ValueError
        Bad options, or a Zenoh session that cannot be opened.
    """
    import numpy as np

    from qada_gtsam.config import load_led_map, load_receiver
    from qada_gtsam.pipelines.track import streaming_tracker
    from qada_gtsam.tools.bags import cdr
    from qada_gtsam.tools.zenoh_transport import IMU, ZenohLink, decode_rss

    tracker = streaming_tracker(load_led_map(leds), load_receiver(receiver), **tracker_options)
    mode = tracker_options.get("mode", "isam2")
    undecodable, updates = 0, []

    def track(kind: str, payload: bytes) -> None:
        nonlocal undecodable
        if kind == IMU:
            sample = cdr.imu(payload)
            if sample is None:
                undecodable += 1
                return
            emit(tracker.push_imu(*sample))
            return
        message = decode_rss(payload)
        if message is None:
            undecodable += 1
            return
        emit(tracker.push_rss(message.stamp_ns, message.led_ids, message.rss))

    def emit(estimates) -> None:
        for estimate in estimates:
            if np.isfinite(estimate.latency_s):
                updates.append(estimate.latency_s * 1e3)
            pose = estimate.world_T_rx
            if pose is not None:
                link.publish(estimate.stamp_ns, pose.rotation().matrix(),
                             np.asarray(pose.translation()), estimate.covariance)

    start = time.monotonic()
    with stop_on_signals() as stop:  # before the session opens: a signal then ends the run
        link = ZenohLink(settings, *keys)
        try:
            imu_note = "" if keys[2] is None else f", IMU from key {keys[2]!r}"
            console.note(f"serving {mode}: RSS from key {keys[0]!r}{imu_note}, poses to key "
                         f"{keys[1]!r}; ends at Ctrl-C or SIGTERM")
            while not stop["signal"]:
                received = link.receive(POLL_S)
                if received is not None:
                    track(*received)
            link.stop_receiving()
            for received in link.pending():
                track(*received)
            emit(tracker.finish())
        finally:
            link.close()
    _report(mode, keys, tracker.counts, undecodable, link, f"stopped by {stop['signal']}",
            time.monotonic() - start, updates, as_json)


def _report(mode: str, keys: tuple[str, str], counts, undecodable: int, link, ended: str,
            seconds: float, updates: list[float], as_json: bool) -> None:
    """The run's lines (or its JSON)."""
    import numpy as np

    latency = ({"median": float(np.median(updates)), "p99": float(np.percentile(updates, 99))}
               if updates else None)
    if as_json:
        print(json.dumps({"mode": mode, "rss_key": keys[0], "pose_key": keys[1],
                          "ended": ended, "seconds": seconds, "messages": counts.messages,
                          "undecodable": undecodable, "queue_dropped": link.dropped,
                          "epochs": counts.epochs, "poses": counts.poses,
                          "published": link.published, "skipped": counts.skipped,
                          "unusable": counts.unusable,
                          "unknown_led_ids": list(counts.unknown_led_ids),
                          "start_waited": counts.start_waited,
                          "dark_rule_dropped": counts.dark_rule_dropped,
                          "update_ms": latency}, indent=2))
        return
    damage = ", ".join(f"{count} {name}" for name, count in
                       (("undecodable payloads", undecodable),
                        ("dropped (queue full)", link.dropped)) if count)
    if damage:
        console.warning(f"{keys[0]}: {damage}")
    console.note(f"{keys[0]}: {counts.summary()}")
    if counts.messages == 0 and undecodable == 0:
        console.warning(f"no RSS message received on key {keys[0]} (is the publisher "
                        "reachable, on that topic and namespace?)")
    console.out(f"{mode} serve: {ended} after {seconds:.1f} s; {counts.messages} "
                f"messages, {undecodable} undecodable, {counts.epochs} epochs, "
                f"{link.published} poses published on {keys[1]}"
                + ("" if latency is None else
                   f" (update median {latency['median']:.2f} ms, p99 {latency['p99']:.2f} ms)"))
