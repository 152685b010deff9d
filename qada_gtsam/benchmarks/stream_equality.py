"""The streaming tracker against ``qada track`` on one long log, and its update time per second
of log (issue 26): ``python -m qada_gtsam.benchmarks.stream_equality [--duration-s 300]``.

One office log (:func:`~qada_gtsam.simulated_logs.office_circle_log`: 5 W, 50 Hz QADA, the
shipped 200 Hz MEMS IMU, a seeded generator), imported as a bag is
(:func:`~qada_gtsam.rss_log.log_epochs`). Per mode, the offline run
(:func:`~qada_gtsam.pipelines.track.track_log`, and
:func:`~qada_gtsam.pipelines.track.track_log_inertial` with the IMU) and the
streaming object (:func:`~qada_gtsam.pipelines.track.streaming_tracker`) fed the log message by
message (RSS only, or RSS and IMU interleaved in time order, as
:func:`~qada_gtsam.inertial.ekf.time_ordered` orders them): the largest position difference (m),
rotation difference (rad) and covariance entry difference, the epochs posed on each side, and
the stream's update time per second of log (its latencies summed over the log's duration; real
time needs under 1, the issue's margin 0.2) with the first and last minute's medians. OpenCV's
SQPnP rate is timed before and after (:func:`~qada_gtsam.benchmarks.timing.sqpnp_rate`).
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from qada_gtsam.benchmarks.inertial import sample_imu
from qada_gtsam.benchmarks.timing import sqpnp_rate
from qada_gtsam.inertial.ekf import IMU_MESSAGE, time_ordered
from qada_gtsam.online.streaming import STREAM_MODES
from qada_gtsam.pipelines.track import streaming_tracker, track_log, track_log_inertial
from qada_gtsam.rss_log import log_epochs
from qada_gtsam.simulated_logs import office_circle_log


def _differences(results, poses, covariances) -> dict:
    """Largest differences between a stream's estimates and an offline run's poses."""
    position = rotation = covariance = 0.0
    both = only = 0
    for result, pose, offline_covariance in zip(results, poses, covariances, strict=True):
        if (result.world_T_rx is None) != (pose is None):
            only += 1
            continue
        if pose is None:
            continue
        both += 1
        position = max(position, float(np.abs(np.asarray(result.world_T_rx.translation())
                                              - np.asarray(pose.translation())).max()))
        rotation = max(rotation, float(np.linalg.norm(
            pose.rotation().localCoordinates(result.world_T_rx.rotation()))))
        if result.covariance is not None and offline_covariance is not None:
            covariance = max(covariance, float(np.abs(result.covariance
                                                      - offline_covariance).max()))
    return {"posed_on_both": both, "posed_on_one_side_only": only,
            "largest_position_difference_m": position,
            "largest_rotation_difference_rad": rotation,
            "largest_covariance_difference": covariance}


#: Length of the blocks whose update time per second of log is stated apart (flat or not), s.
BLOCK_S = 600.0


def _update_time(latency: np.ndarray, stamps_ns: np.ndarray) -> dict:
    """The stream's update time per second of log (``latency`` (K,) s, NaN where untimed), its
    first and last minute's medians, and the update time per second of log of every whole
    :data:`BLOCK_S` block (the rest of the log joins the last)."""
    seconds = (stamps_ns - stamps_ns[0]) * 1e-9
    duration = float(seconds[-1] - seconds[0]) or 1.0
    first, last = seconds < 60.0, seconds >= seconds[-1] - 60.0
    timed = np.isfinite(latency)
    blocks = max(1, int(duration // BLOCK_S))
    block = np.minimum(seconds // BLOCK_S, blocks - 1).astype(int)
    return {"update_s_per_log_s": float(np.nansum(latency) / duration),
            "first_minute_median_ms": float(np.median(latency[first & timed]) * 1e3),
            "last_minute_median_ms": float(np.median(latency[last & timed]) * 1e3),
            "blocks_update_s_per_log_s": [
                float(np.nansum(latency[block == b]) / max(np.ptp(seconds[block == b]), 1e-9))
                for b in range(blocks)]}


class _Kept:
    """A stream's estimates (to compare with the offline run) or only their latencies (so
    that the resident memory measures the tracker, not the results)."""

    def __init__(self, estimates: bool) -> None:
        self.results: list = []
        self.latencies: list[float] = []
        self.estimates = estimates

    def add(self, estimates: list) -> None:
        if self.estimates:
            self.results += estimates
        else:
            self.latencies += [estimate.latency_s for estimate in estimates]

    def latency(self) -> np.ndarray:
        """Each epoch's update latency, s (NaN where untimed)."""
        if self.estimates:
            return np.array([estimate.latency_s for estimate in self.results])
        return np.array(self.latencies)


def _resident_mb() -> float:
    """This process's resident memory now, MB (Linux; NaN elsewhere)."""
    try:
        with open("/proc/self/status", encoding="ascii") as status:
            for line in status:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


def stream_equality(duration_s: float = 300.0, seed: int = 0,
                    modes: tuple[str, ...] = ("isam2", "fixed-lag", "ekf"),
                    imu_modes: tuple[str, ...] = ("isam2", "fixed-lag", "ekf"),
                    offline: bool = True) -> dict:
    """Every mode of ``modes`` without the IMU and of ``imu_modes`` with it (module
    docstring); without ``offline`` only the stream runs (an hour's update time and memory:
    the resident memory before and after each stream, MB)."""
    spec = sample_imu()
    simulated = office_circle_log(np.random.default_rng(seed), power_w=5.0,
                                  duration_s=duration_s, imu=spec)
    data = log_epochs(simulated.log, simulated.led_map, simulated.receiver)
    receiver, rss = simulated.receiver, simulated.log.epochs
    out: dict = {"duration_s": duration_s, "epochs": len(data.epochs), "seed": seed,
                 "sqpnp_per_s_before": sqpnp_rate()}
    for mode in modes:
        tracker = streaming_tracker(simulated.led_map, receiver, mode=mode,
                                    noise_level=data.noise_level)
        kept, before = _Kept(offline), _resident_mb()
        for message in rss:
            kept.add(tracker.push_rss(message.stamp_ns, message.led_ids, message.rss))
        kept.add(tracker.finish())
        results = kept.results
        out[mode] = {**_update_time(kept.latency(), data.stamps_ns),
                     "resident_mb_before_after": [before, _resident_mb()]}
        if offline:
            track = track_log(data, receiver, mode=mode, with_fit=False)
            out[mode].update(_differences(results, track.poses, track.covariances))
    imu = simulated.log.imu
    rss_stamps = np.array([message.stamp_ns for message in rss], dtype=np.int64)
    offset = round(spec.time_offset * 1e9)
    order = time_ordered(rss_stamps, np.asarray(imu.stamps_ns, np.int64) + offset)
    for mode in imu_modes:
        tracker = streaming_tracker(simulated.led_map, receiver, mode=mode, imu=spec,
                                    noise_level=data.noise_level)
        kept, before = _Kept(offline), _resident_mb()
        for kind, row in order:
            if kind == IMU_MESSAGE:
                kept.add(tracker.push_imu(int(imu.stamps_ns[row]), imu.angular_velocity[row],
                                          imu.linear_acceleration[row]))
            else:
                kept.add(tracker.push_rss(rss[row].stamp_ns, rss[row].led_ids, rss[row].rss))
        kept.add(tracker.finish())
        results = kept.results
        out[f"{mode} --imu"] = {**_update_time(kept.latency(), data.stamps_ns),
                                "resident_mb_before_after": [before, _resident_mb()],
                                "imu_samples": len(imu.stamps_ns),
                                "summary": tracker.counts.summary()}
        if offline:
            track = track_log_inertial(data, imu, receiver, spec, mode=mode, with_fit=False)
            out[f"{mode} --imu"].update(_differences(results, track.poses, track.covariances))
    out["sqpnp_per_s_after"] = sqpnp_rate()
    return out


def main(argv: list[str] | None = None) -> None:
    """The command line (module docstring)."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration-s", type=float, default=300.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--modes", default="isam2,fixed-lag,ekf", type=_modes,
                        help="modes without the IMU (comma-separated; empty: none)")
    parser.add_argument("--imu-modes", default="isam2,fixed-lag,ekf", type=_modes,
                        help="modes with the IMU (comma-separated; empty: none)")
    parser.add_argument("--stream-only", action="store_true",
                        help="run only the streams (an hour's update time and memory)")
    args = parser.parse_args(argv)
    print(json.dumps(stream_equality(args.duration_s, args.seed, args.modes, args.imu_modes,
                                     not args.stream_only), indent=2))


def _modes(text: str) -> tuple[str, ...]:
    """Comma-separated streaming modes (empty: none)."""
    modes = tuple(mode for mode in text.split(",") if mode)
    unknown = sorted(set(modes) - set(STREAM_MODES))
    if unknown:
        raise argparse.ArgumentTypeError(f"unknown mode(s) {', '.join(unknown)}: give "
                                         f"{', '.join(STREAM_MODES)}")
    return modes


if __name__ == "__main__":
    main()
