"""The streaming tracker with an IMU (issue 26): fed RSS and IMU messages as a driver delivers
them (interleaved, RSS slightly out of order) it gives the poses of ``qada track --imu --mode
ekf`` (one code path); bad, duplicated and late IMU samples are counted as the bag importer's
validation counts them; an IMU that stops holds an epoch for at most a second; memory stays
bounded."""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest

from qada_gtsam.imu.validation import validate_imu
from qada_gtsam.inertial.ekf import IMU_MESSAGE, time_ordered
from qada_gtsam.inertial.ekf_engine import ImuBuffer
from qada_gtsam.inertial.graph import WARMUP_S
from qada_gtsam.online.streaming import IMU_WAIT_NS
from qada_gtsam.pipelines.track import streaming_tracker, track_log_inertial
from qada_gtsam.rss_log import ImuTrack, log_epochs
from qada_gtsam.simulated_logs import office_circle_log
from tests.test_imu import _spec
from tests.test_streaming import SAME, largest_difference


@cache
def office_with_imu(duration_s: float = 6.0, seed: int = 12):
    spec = _spec()
    simulated = office_circle_log(np.random.default_rng(seed), power_w=5.0,
                                  duration_s=duration_s, imu=spec)
    data = log_epochs(simulated.log, simulated.led_map, simulated.receiver)
    return spec, simulated, data


def driver_messages(simulated, imu: ImuTrack, spec, window_ns: int = 0,
                    rng: np.random.Generator | None = None) -> list:
    """The log's messages in receiver-clock order, RSS messages moved by up to ``window_ns``
    later (arrival jitter); each ``("rss", stamp, ids, rss)`` or ``("imu", stamp, gyro,
    accel)``."""
    rss = simulated.log.epochs
    rss_stamps = np.array([epoch.stamp_ns for epoch in rss], dtype=np.int64)
    arrival = rss_stamps + (0 if rng is None else rng.integers(0, window_ns + 1, rss_stamps.size))
    offset = round(spec.time_offset * 1e9)
    out = []
    for kind, row in time_ordered(arrival, np.asarray(imu.stamps_ns, np.int64) + offset):
        if kind == IMU_MESSAGE:
            out.append(("imu", int(imu.stamps_ns[row]), imu.angular_velocity[row],
                        imu.linear_acceleration[row]))
        else:
            out.append(("rss", rss[row].stamp_ns, rss[row].led_ids, rss[row].rss))
    return out


def fed(tracker, messages) -> list:
    results = []
    for kind, stamp, first, second in messages:
        push = tracker.push_imu if kind == "imu" else tracker.push_rss
        results += push(stamp, first, second)
    return results + tracker.finish()


def offline(spec, simulated, data, imu: ImuTrack, mode: str = "ekf"):
    return track_log_inertial(data, imu, simulated.receiver, spec, mode=mode, with_fit=False)


@pytest.mark.parametrize("mode", ["ekf", "isam2", "fixed-lag"])
def test_the_stream_with_an_imu_gives_the_poses_of_qada_track(mode):
    """RSS messages up to 40 ms late, held by a 40 ms window: the same poses and covariances as
    the finished log, every epoch posed in stamp order, nothing pending."""
    spec, simulated, data = office_with_imu()
    window = 40_000_000
    tracker = streaming_tracker(simulated.led_map, simulated.receiver, mode=mode, imu=spec,
                                reorder_window_ns=window)
    results = fed(tracker, driver_messages(simulated, simulated.log.imu, spec, window,
                                           np.random.default_rng(3)))
    track = offline(spec, simulated, data, simulated.log.imu, mode)
    pose_gap, covariance_gap = largest_difference(results, track.poses, track.covariances)
    assert pose_gap <= SAME and covariance_gap <= SAME
    assert [result.stamp_ns for result in results] == data.stamps_ns.tolist()
    counts = tracker.counts
    assert counts.pending == 0 and counts.imu_waits_exceeded == 0
    assert counts.imu_messages == len(simulated.log.imu.stamps_ns)
    assert all(result.imu_biases is not None for result in results if result.world_T_rx)


@pytest.mark.parametrize("mode", ["ekf", "isam2"])
def test_bad_imu_samples_are_counted_as_the_importer_counts_them(mode):
    """Duplicates, samples out of order, non-finite values: skipped and counted by
    ``validate_imu``'s reasons, and the poses are those of the log with them; a sample of the
    wrong shape is counted as malformed."""
    spec, simulated, data = office_with_imu()
    imu = simulated.log.imu
    stamps = np.asarray(imu.stamps_ns).copy()
    gyro, accel = np.array(imu.angular_velocity), np.array(imu.linear_acceleration)
    insert = [(100, stamps[100], gyro[100], accel[100]),  # a duplicate
              (300, stamps[250], gyro[250], accel[250]),  # out of order
              (500, stamps[500] + 1, np.array([np.nan, 0, 0]), accel[500])]  # non-finite
    for row, stamp, rate, force in sorted(insert, reverse=True, key=lambda item: item[0]):
        stamps = np.insert(stamps, row + 1, stamp)
        gyro, accel = np.insert(gyro, row + 1, rate, axis=0), np.insert(accel, row + 1, force, 0)
    damaged = ImuTrack(stamps, gyro, accel)
    tracker = streaming_tracker(simulated.led_map, simulated.receiver, mode=mode, imu=spec)
    messages = driver_messages(simulated, damaged, spec)
    messages.insert(50, ("imu", int(stamps[60]), np.zeros(2), np.zeros(3)))  # malformed
    results = fed(tracker, messages)
    skipped = tracker.counts.skipped
    expected = validate_imu(damaged, spec.update_rate).skipped
    assert skipped == {"imu_duplicate": expected["duplicate"],
                       "imu_out_of_order": expected["out of order"],
                       "imu_non_finite": expected["non-finite"], "imu_malformed": 1}
    assert expected == {"duplicate": 1, "out of order": 1, "non-finite": 1}
    track = offline(spec, simulated, data, damaged, mode)
    pose_gap, covariance_gap = largest_difference(results, track.poses, track.covariances)
    assert pose_gap <= SAME and covariance_gap <= SAME


@pytest.mark.parametrize("mode", ["ekf", "isam2"])
def test_an_imu_that_stops_holds_an_epoch_at_most_a_second_and_the_stream_goes_on(mode):
    """No IMU sample between 2 s and 4.5 s: the epochs there wait up to ``IMU_WAIT_NS`` of RSS
    time and are then tracked without propagation (counted); when the IMU resumes the stream
    keeps up again. No epoch is lost and none is returned more than a second late."""
    spec, simulated, data = office_with_imu()
    imu = simulated.log.imu
    seconds = (np.asarray(imu.stamps_ns) - imu.stamps_ns[0]) * 1e-9
    keep = (seconds < 2.0) | (seconds >= 4.5)
    gap = ImuTrack(np.asarray(imu.stamps_ns)[keep], np.asarray(imu.angular_velocity)[keep],
                   np.asarray(imu.linear_acceleration)[keep])
    tracker = streaming_tracker(simulated.led_map, simulated.receiver, mode=mode, imu=spec)
    newest_rss, lateness, results = None, [], []
    for kind, stamp, first, second in driver_messages(simulated, gap, spec):
        if kind == "imu":
            out = tracker.push_imu(stamp, first, second)
        else:
            out = tracker.push_rss(stamp, first, second)
            newest_rss = stamp
        lateness += [newest_rss - result.stamp_ns for result in out]
        results += out
    results += tracker.finish()
    counts = tracker.counts
    assert len(results) == len(data.epochs) and counts.pending == 0
    assert counts.imu_waits_exceeded > 0
    if mode == "ekf":
        assert max(lateness) <= IMU_WAIT_NS
    else:  # the warm-up's window comes at its end (up to WARMUP_S late); then the wait
        window_end = results[0].stamp_ns + round(WARMUP_S * 1e9)
        after = [late for late, result in zip(lateness, results[:len(lateness)], strict=True)
                 if result.stamp_ns >= window_end]
        assert len(after) > len(results) // 2 and max(after) <= IMU_WAIT_NS
        assert max(lateness) <= round(WARMUP_S * 1e9) + IMU_WAIT_NS
        assert tracker.engine.uncovered > 0
    assert all(result.world_T_rx is not None for result in results[-50:])


@pytest.mark.parametrize("mode", ["ekf", "isam2"])
def test_the_imu_buffer_stays_bounded(mode):
    """Over a stream the buffer keeps only the samples the next interval needs (ISAM2: its
    warm-up window's too, then those); an RSS stream that stops while the IMU runs on fills it
    only to its limit, the rest counted."""
    spec, simulated, _ = office_with_imu()
    tracker = streaming_tracker(simulated.led_map, simulated.receiver, mode=mode, imu=spec)
    largest = largest_after_warm_up = 0
    for kind, stamp, first, second in driver_messages(simulated, simulated.log.imu, spec):
        (tracker.push_imu if kind == "imu" else tracker.push_rss)(stamp, first, second)
        largest = max(largest, len(tracker.engine.imu.arrays()[0]))
        if tracker.counts.poses:
            largest_after_warm_up = max(largest_after_warm_up,
                                        len(tracker.engine.imu.arrays()[0]))
    periods = 2 * spec.update_rate / 50.0 + 2  # two RSS periods of samples
    assert largest_after_warm_up <= periods
    assert largest <= (periods if mode == "ekf" else (WARMUP_S + 0.1) * spec.update_rate)
    buffer = ImuBuffer(spec)
    for step in range(buffer.limit + 10):
        assert buffer.push(step * 5_000_000, np.zeros(3), np.zeros(3)) is None
    assert len(buffer.arrays()[0]) == buffer.limit and buffer.dropped == 10


def test_an_imu_needs_a_tracker_that_takes_one():
    spec, simulated, _ = office_with_imu()
    plain = streaming_tracker(simulated.led_map, simulated.receiver, mode="ekf")
    with pytest.raises(ValueError, match="takes no IMU"):
        plain.push_imu(0, np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match="--mode must be one of"):
        streaming_tracker(simulated.led_map, simulated.receiver, mode="epoch", imu=spec)


def test_the_inertial_graph_warm_up_publishes_its_window_at_once():
    """ISAM2 with the IMU: nothing is returned for the first ``WARMUP_S`` of tracking; the
    message that closes the window returns every epoch of it, in order, posed, the last with
    its covariance and latency, the others without; then one estimate per epoch."""
    spec, simulated, _ = office_with_imu()
    tracker = streaming_tracker(simulated.led_map, simulated.receiver, mode="isam2", imu=spec)
    batches = []
    for kind, stamp, first, second in driver_messages(simulated, simulated.log.imu, spec):
        out = (tracker.push_imu if kind == "imu" else tracker.push_rss)(stamp, first, second)
        if out:
            batches.append(out)
    window = batches[0]
    seconds = (window[-1].stamp_ns - window[0].stamp_ns) * 1e-9
    assert WARMUP_S <= seconds < WARMUP_S + 0.05
    assert [r.index for r in window] == list(range(len(window)))
    assert all(r.world_T_rx is not None for r in window)
    assert all(r.covariance is None and np.isnan(r.latency_s) for r in window[:-1])
    assert window[-1].covariance is not None and np.isfinite(window[-1].latency_s)
    assert all(len(batch) == 1 for batch in batches[1:])
