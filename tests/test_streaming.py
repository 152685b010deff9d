"""The streaming tracker (issue 26, part 1): fed a log one message at a time it gives the poses of
``qada track --mode isam2|fixed-lag|ekf`` (one code path), and bad input in the stream
(reordering within the window, duplicates, out-of-order beyond it, non-finite RSS, unknown LED
ids, malformed messages) is counted, never raised."""

from __future__ import annotations

from dataclasses import replace
from functools import cache

import numpy as np
import pytest

from qada_gtsam.intrinsics import Intrinsics
from qada_gtsam.online.streaming import StreamingTracker
from qada_gtsam.pipelines.track import streaming_tracker, track_log
from qada_gtsam.rss_log import RssLog, Skip, log_epochs
from qada_gtsam.scenarios import load_scenario
from qada_gtsam.simulated_logs import office_circle_log

#: Poses and covariances of the stream and of ``qada track`` agree to this (m, rad; their
#: covariances' units).
SAME = 1e-9


@cache
def office(duration_s: float, seed: int = 5, power_w: float = 5.0):
    return office_circle_log(np.random.default_rng(seed), power_w=power_w,
                             duration_s=duration_s)


def streamed(tracker: StreamingTracker, messages) -> list:
    """Every estimate of ``messages`` (stamp, ids, rss) fed in turn, then the end."""
    out = []
    for stamp, ids, rss in messages:
        out += tracker.push_rss(stamp, ids, rss)
    return out + tracker.finish()


def messages_of(log: RssLog) -> list:
    return [(epoch.stamp_ns, epoch.led_ids, epoch.rss) for epoch in log.epochs]


def largest_difference(results, poses, covariances) -> tuple[float, float]:
    """Largest pose difference (of the 4x4 matrices: rotation entries, about rad, and
    translation, m) and covariance difference, with the same epochs posed on both sides."""
    assert len(results) == len(poses)
    pose_gap = covariance_gap = 0.0
    for result, pose, covariance in zip(results, poses, covariances, strict=True):
        assert (result.world_T_rx is None) == (pose is None)
        assert (result.covariance is None) == (covariance is None)
        if pose is not None:
            pose_gap = max(pose_gap, float(np.abs(pose.matrix() - result.world_T_rx.matrix()).max()))
        if covariance is not None:
            covariance_gap = max(covariance_gap, float(np.abs(result.covariance
                                                              - covariance).max()))
    return pose_gap, covariance_gap


@pytest.mark.parametrize("mode", ["isam2", "fixed-lag", "ekf"])
def test_the_stream_gives_the_poses_of_qada_track(mode):
    """20 s office log, 5 W: every message through ``push_rss`` in bag order, against
    ``track_log`` on the imported log (measured: 0 difference, the same arithmetic)."""
    simulated = office(20.0)
    data = log_epochs(simulated.log, simulated.led_map, simulated.receiver)
    track = track_log(data, simulated.receiver, mode=mode, with_fit=False)
    tracker = streaming_tracker(simulated.led_map, simulated.receiver, mode=mode)
    results = streamed(tracker, messages_of(simulated.log))
    assert [r.stamp_ns for r in results] == data.stamps_ns.tolist()
    pose_gap, covariance_gap = largest_difference(results, track.poses, track.covariances)
    assert pose_gap <= SAME and covariance_gap <= SAME
    counts = tracker.counts
    assert counts.start_waited == track.start_waited and counts.poses == sum(
        pose is not None for pose in track.poses)
    assert counts.dark_rule_dropped == track.dark_rule_dropped
    assert counts.skipped == data.skipped and counts.unusable == data.unusable
    assert counts.pending == 0 and counts.epochs == len(data.epochs)
    tracked = [r for r in results if r.world_T_rx is not None]
    assert all(np.isfinite(r.latency_s) and r.latency_s > 0 for r in tracked)
    assert all(r.velocity.shape == (3,) for r in tracked)
    if mode != "ekf":  # memory: no pose of the past kept by the solver
        assert tracker.engine.solver.left == {}


@pytest.mark.parametrize("mode", ["isam2", "fixed-lag", "ekf"])
def test_the_stream_carries_the_receiver_files_covariance_as_qada_track_does(mode):
    """A receiver file with a parameter covariance: the poses' covariances consider it (ISAM2
    and the fixed-lag smoother's pinned variable, the EKF's Schmidt update) in both."""
    receiver = load_scenario("paper_office").receiver.with_intrinsics(
        Intrinsics(1e-4, -5e-5, 3.0e-3), np.diag([1e-5, 1e-5, 2e-5]) ** 2)
    simulated = office_circle_log(np.random.default_rng(12), power_w=5.0, duration_s=4.0,
                                  receiver=receiver)
    data = log_epochs(simulated.log, simulated.led_map, simulated.receiver)
    track = track_log(data, simulated.receiver, mode=mode, with_fit=False)
    assert track.considered
    tracker = streaming_tracker(simulated.led_map, simulated.receiver, mode=mode)
    results = streamed(tracker, messages_of(simulated.log))
    assert max(largest_difference(results, track.poses, track.covariances)) <= SAME
    assert any(r.parameter_sensitivity is not None for r in results)


@pytest.mark.parametrize(("mode", "options"), [("isam2", {"measurement": "rss"}),
                                               ("fixed-lag", {"robust": "huber"}),
                                               ("ekf", {"robust": "huber"})])
def test_the_stream_takes_qada_tracks_options(mode, options):
    """The raw RSS with LED gains, a robust loss, the EKF's innovation gate: still one path."""
    simulated = office(3.0, seed=13)
    data = log_epochs(simulated.log, simulated.led_map, simulated.receiver)
    track = track_log(data, simulated.receiver, mode=mode, with_fit=False, **options)
    tracker = streaming_tracker(simulated.led_map, simulated.receiver, mode=mode, **options)
    results = streamed(tracker, messages_of(simulated.log))
    assert max(largest_difference(results, track.poses, track.covariances)) <= SAME


def test_with_the_logs_noise_level_the_stream_gives_qada_tracks_poses():
    """A receiver file without ``noise_std``: ``qada track`` takes the level from the whole
    log's dark quadrants, which a stream has not seen; given that level, the stream agrees."""
    simulated = office(6.0, seed=6)
    receiver = replace(simulated.receiver, noise_std=None)
    data = log_epochs(simulated.log, simulated.led_map, receiver)
    assert data.noise_level is not None and data.noise_level.source == "dark quadrants"
    track = track_log(data, receiver, mode="ekf", with_fit=False)
    tracker = streaming_tracker(simulated.led_map, receiver, mode="ekf",
                                noise_level=data.noise_level)
    results = streamed(tracker, messages_of(simulated.log))
    assert max(largest_difference(results, track.poses, track.covariances)) <= SAME


def test_without_a_noise_level_the_stream_warms_up_on_its_first_epochs():
    """No level anywhere: the epochs wait for the warm-up's fits
    (``absolute_epochs(..., causal=True)``), then are all tracked."""
    simulated = office(3.0, seed=7)
    receiver = replace(simulated.receiver, noise_std=None)
    tracker = StreamingTracker(simulated.led_map, receiver, "ekf")
    messages = messages_of(simulated.log)
    early = []
    for stamp, ids, rss in messages[:30]:
        early += tracker.push_rss(stamp, ids, rss)
    assert early == [] and tracker.counts.pending == 30  # fewer than 40 rich epochs yet
    results = streamed(tracker, messages[30:])
    assert [r.stamp_ns for r in results] == [stamp for stamp, _, _ in messages]
    assert tracker.counts.epochs == len(messages) and tracker.counts.poses > 0.9 * len(messages)


def shuffled_within(messages, window_ns: int, rng: np.random.Generator) -> list:
    """The messages in an arrival order where each is late by less than ``window_ns``."""
    stamps = np.array([stamp for stamp, _, _ in messages])
    arrival = stamps + rng.uniform(0, window_ns, size=stamps.size)
    return [messages[i] for i in np.argsort(arrival, kind="stable")]


@pytest.mark.parametrize("mode", ["isam2", "ekf"])
def test_reordering_within_the_window_gives_the_answer_in_order(mode):
    simulated = office(4.0, seed=8)
    messages = messages_of(simulated.log)
    window_ns = 100_000_000  # 5 epochs at 50 Hz
    arrived = shuffled_within(messages, window_ns, np.random.default_rng(1))
    assert arrived != messages
    in_order = streamed(StreamingTracker(simulated.led_map, simulated.receiver, mode), messages)
    tracker = StreamingTracker(simulated.led_map, simulated.receiver, mode,
                               reorder_window_ns=window_ns)
    results, newest = [], 0
    for stamp, ids, rss in arrived:
        newest = max(newest, stamp)
        out = tracker.push_rss(stamp, ids, rss)
        assert all(r.stamp_ns <= newest - window_ns for r in out)  # released a window later
        results += out
    assert tracker.counts.pending > 0  # the last window waits for the end
    results += tracker.finish()
    assert [r.stamp_ns for r in results] == [stamp for stamp, _, _ in messages]
    assert tracker.counts.skipped == {}
    assert largest_difference(results, [r.world_T_rx for r in in_order],
                              [r.covariance for r in in_order]) == (0.0, 0.0)


def test_duplicates_and_late_messages_are_counted_and_dropped():
    simulated = office(3.0, seed=9)
    messages = messages_of(simulated.log)
    clean = streamed(StreamingTracker(simulated.led_map, simulated.receiver, "ekf"), messages)
    stamp, ids, rss = messages[10]
    damaged = [*messages[:11], (stamp, ids, rss * 2.0), (stamp, ids, rss),  # duplicates
               *messages[11:20], messages[5], *messages[20:]]  # beyond the window (0)
    tracker = StreamingTracker(simulated.led_map, simulated.receiver, "ekf")
    results = streamed(tracker, damaged)
    assert tracker.counts.skipped == {Skip.DUPLICATE_STAMP: 2, Skip.NON_MONOTONIC: 1}
    assert tracker.counts.messages == len(damaged)
    assert largest_difference(results, [r.world_T_rx for r in clean],
                              [r.covariance for r in clean]) == (0.0, 0.0)
    # a held message's stamp is a duplicate too
    windowed = StreamingTracker(simulated.led_map, simulated.receiver, "ekf",
                                reorder_window_ns=50_000_000)
    assert windowed.push_rss(*messages[0]) == []
    assert windowed.push_rss(*messages[0]) == []
    assert windowed.counts.skipped == {Skip.DUPLICATE_STAMP: 1}


def test_bad_rows_are_counted_as_the_importer_counts_them_and_the_stream_goes_on():
    """A non-finite RSS, an unknown LED id and a repeated LED in a message: the row is left
    out (counted as :func:`~qada_gtsam.rss_log.log_epochs` counts it), the epoch tracked with
    the others; a message of unknown LEDs only is an empty epoch."""
    simulated = office(3.0, seed=10)
    messages = messages_of(simulated.log)
    bad = list(messages)
    stamp, ids, rss = bad[40]
    nan_rss = rss.copy()
    nan_rss[0, 2] = np.nan
    bad[40] = (stamp, ids, nan_rss)
    stamp, ids, rss = bad[41]
    bad[41] = (stamp, np.append(ids, 999), np.vstack([rss, [1.0, 1.0, 1.0, 1.0]]))
    stamp, ids, rss = bad[42]
    bad[42] = (stamp, np.append(ids, ids[0]), np.vstack([rss, rss[:1]]))
    stamp, ids, rss = bad[43]
    bad[43] = (stamp, np.array([997, 998]), np.full((2, 4), np.inf))
    stamp, ids, rss = bad[44]
    inf_rss = rss.copy()
    inf_rss[1] = np.inf
    bad[44] = (stamp, ids, inf_rss)
    tracker = StreamingTracker(simulated.led_map, simulated.receiver, "ekf")
    results = streamed(tracker, bad)
    log = RssLog([replace(epoch, led_ids=np.asarray(ids), rss=np.asarray(rss))
                  for epoch, (_, ids, rss) in zip(simulated.log.epochs, bad, strict=True)])
    imported = log_epochs(log, simulated.led_map, simulated.receiver)
    counts = tracker.counts
    assert counts.skipped == imported.skipped == {Skip.NON_FINITE: 2, Skip.UNKNOWN_LED: 3,
                                                  Skip.DUPLICATE_LED: 1}
    assert counts.unknown_led_ids == (997, 998, 999)
    assert counts.unusable == imported.unusable
    assert len(results) == len(messages) and results[43].world_T_rx is not None  # predicted
    # the stream of the same messages without the bad rows gives the same poses
    cleaned = list(messages)
    for index, row in ((40, 0), (44, 1)):
        stamp, ids, rss = messages[index]
        cleaned[index] = (stamp, np.delete(ids, row), np.delete(rss, row, axis=0))
    cleaned[43] = (messages[43][0], np.zeros(0, np.int64), np.zeros((0, 4)))
    clean = streamed(StreamingTracker(simulated.led_map, simulated.receiver, "ekf"), cleaned)
    assert largest_difference(results, [r.world_T_rx for r in clean],
                              [r.covariance for r in clean]) == (0.0, 0.0)
    assert "unknown LED ids [997, 998, 999]" in counts.summary()


def test_malformed_messages_are_counted_not_raised():
    simulated = office(3.0, seed=11)
    messages = messages_of(simulated.log)
    stamp, ids, rss = messages[0]
    tracker = StreamingTracker(simulated.led_map, simulated.receiver, "ekf")
    for args in [(stamp, ids, rss.ravel()[:-1]),  # not 4 values per LED
                 (float(stamp), ids, rss),  # a stamp that is not an integer
                 (stamp, ids.astype(float) + 0.5, rss),  # ids that are not integers
                 (stamp, ids.reshape(1, -1), rss),  # ids not a vector
                 (stamp, ids, "not numbers"),
                 (stamp, ids, rss[None]),  # (1, N, 4)
                 (stamp, ids, np.hstack([rss, rss])),
                 (2**64, ids, rss),  # beyond int64 ns
                 (True, ids, rss)]:
        assert tracker.push_rss(*args) == []
    assert tracker.counts.skipped == {Skip.MALFORMED: 9}
    results = streamed(tracker, messages)
    assert len(results) == len(messages)  # nothing of the malformed ones reached the stream
    assert tracker.counts.messages == len(messages) + 9
    flat = tracker.push_rss(messages[-1][0] + 20_000_000, ids, rss.ravel())  # ROS's layout
    assert len(flat) == 1
