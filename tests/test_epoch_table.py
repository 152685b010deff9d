"""The log's epochs as columns (issue 27): the table reads as the list of epochs it replaced,
slices share its columns, and the dark-rule guard and the padding read the columns."""

import gtsam
import numpy as np
import pytest

from qada_gtsam.assessment.dark_rule import CORRECTED_MARGIN_STDS, at_reference
from qada_gtsam.epoch import EpochObservation
from qada_gtsam.epoch_table import EpochTable, RaggedRows, stacked
from qada_gtsam.factors.normdiff import Weighting
from qada_gtsam.per_epoch.padding import pad_epochs
from qada_gtsam.rss_log import RssEpoch, RssEpochs, RssLog, log_epochs
from qada_gtsam.simulated_logs import office_circle_log


@pytest.fixture(scope="module")
def office():
    simulated = office_circle_log(np.random.default_rng(21), duration_s=4.0, power_w=1.0)
    return simulated, log_epochs(simulated.log, simulated.led_map, simulated.receiver)


def _same_epoch(a: EpochObservation, b: EpochObservation, rtol: float = 0.0) -> None:
    """Equal, or within ``rtol`` where the values come by other float operations."""
    for name in ("led_ids", "led_positions", "t", "snr"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=rtol, atol=0.0)
    assert a.noise_known == b.noise_known
    assert (a.raw is None) == (b.raw is None)
    if a.raw is not None:
        np.testing.assert_allclose(a.raw.rss, b.raw.rss, rtol=rtol, atol=0.0)
        np.testing.assert_array_equal(a.raw.normals, b.raw.normals)
        assert (a.raw.noise_std, a.raw.dark_rule_stds) == (b.raw.noise_std, b.raw.dark_rule_stds)


def test_the_table_reads_as_its_epochs_and_slices_share_its_columns(office):
    _, data = office
    table = data.epochs
    assert isinstance(table, EpochTable)
    epochs = list(table)
    assert len(epochs) == len(table) == data.stamps_ns.size
    for index in (0, 7, len(table) - 1, -1):
        _same_epoch(table[index], epochs[index])
    part = table[10:30]
    assert isinstance(part, EpochTable) and len(part) == 20
    assert np.shares_memory(part.t, table.t)
    for offset, epoch in enumerate(part):
        _same_epoch(epoch, epochs[10 + offset])
    assert [len(e) for e in table[::7]] == [len(e) for e in epochs[::7]]
    np.testing.assert_array_equal(table.sizes(), [len(e) for e in epochs])
    with pytest.raises(IndexError):
        table[len(table)]
    restacked = stacked(epochs)  # a list of epochs stacked gives the same columns
    np.testing.assert_array_equal(restacked.t, table.column("t"))
    np.testing.assert_array_equal(restacked.bounds, table.bounds)
    compact = part.compact()
    assert compact.led_ids.size == part.sizes().sum()
    for a, b in zip(compact, part, strict=True):
        _same_epoch(a, b)


def test_kept_rows_and_the_noise_level_act_per_epoch(office):
    _, data = office
    table = data.epochs[5:25]
    rng = np.random.default_rng(2)
    keep = rng.random(table.sizes().sum()) < 0.7
    kept = table.kept(keep)
    rows = np.concatenate([[0], np.cumsum(table.sizes())])
    for index, epoch in enumerate(table):
        mask = keep[rows[index]:rows[index + 1]]
        _same_epoch(kept[index], epoch.subset(np.flatnonzero(mask)))
    relative = EpochTable(table.bounds, table.led_ids, table.led_positions, table.t, table.snr,
                          False, table.rss, table.normals, table.lambertian_orders, None,
                          table.dark_rule_stds)
    absolute = relative.with_noise_std(2.0)
    for a, b in zip(absolute, relative, strict=True):
        _same_epoch(a, b.with_noise_std(2.0))


def test_the_dark_rule_guard_gives_the_same_epochs_and_weights_from_a_table_and_a_list(office):
    simulated, data = office
    table = data.epochs
    truth = simulated.log.ground_truth  # one pose per epoch (no epoch of the log is skipped)
    assert truth.stamps_ns.size == len(table)
    poses = [None if index % 9 == 4 else gtsam.Pose3(gtsam.Rot3(truth.world_R_rx[index]),
                                                     truth.world_t_rx[index])
             for index in range(len(table))]
    theta = simulated.true_intrinsics.model_vector()
    args = (data.stamps_ns, poses, theta, simulated.receiver.aperture_radius,
            simulated.receiver.noise_correlation, CORRECTED_MARGIN_STDS)
    from_table, weights_table, dropped_table = at_reference(table, *args)
    mixed = list(table)  # one epoch without raw RSS: the per-epoch guard, the reference
    mixed[3] = EpochObservation(mixed[3].led_ids, mixed[3].led_positions, mixed[3].t,
                                mixed[3].snr, mixed[3].noise_known)
    per_epoch, weights_list, dropped_list = at_reference(mixed, *args)
    assert isinstance(from_table, EpochTable) and isinstance(weights_table, RaggedRows)
    assert dropped_table > 0  # the epoch without raw RSS keeps its LEDs
    assert dropped_list == dropped_table - (len(table[3]) - len(from_table[3]))
    for index, (a, b) in enumerate(zip(from_table, per_epoch, strict=True)):
        if index == 3:
            continue
        _same_epoch(a, b, rtol=1e-12)  # the batched correction's float operations
        if weights_list[index] is None:
            assert weights_table[index] is None
        else:
            np.testing.assert_allclose(weights_table[index], weights_list[index], atol=1e-15)
    padded_table = pad_epochs(from_table, theta, simulated.receiver, Weighting.SIGMA,
                              weights_table)
    padded_list = pad_epochs(list(from_table), theta, simulated.receiver, Weighting.SIGMA,
                             list(weights_table))
    for name in ("led_positions", "t", "whiteners", "image", "mask"):
        np.testing.assert_array_equal(getattr(padded_table, name), getattr(padded_list, name))


def test_a_log_is_stored_as_columns_and_reads_as_its_epochs():
    epochs = [RssEpoch(10, np.array([1, 2]), np.arange(8.0).reshape(2, 4)),
              RssEpoch(20, np.zeros(0, np.int64), np.zeros((0, 4))),
              RssEpoch(30, np.array([3]), np.ones((1, 4)))]
    log = RssLog(epochs)
    assert isinstance(log.epochs, RssEpochs) and len(log) == 3
    for a, b in zip(log.epochs, epochs, strict=True):
        assert a.stamp_ns == b.stamp_ns
        np.testing.assert_array_equal(a.led_ids, b.led_ids)
        np.testing.assert_array_equal(a.rss, b.rss)
    tail = log.epochs[1:]
    assert isinstance(tail, RssEpochs) and [e.stamp_ns for e in tail] == [20, 30]
    np.testing.assert_array_equal(tail[1].rss, np.ones((1, 4)))
    assert log.epochs[-1].stamp_ns == 30


def test_the_import_in_chunks_gives_the_log_read_at_once(office, monkeypatch):
    import qada_gtsam.rss_log as rss_log

    simulated, whole = office
    epochs = list(simulated.log.epochs)
    epochs[5] = RssEpoch(epochs[4].stamp_ns, epochs[5].led_ids, epochs[5].rss)  # a repeated stamp
    epochs[9] = RssEpoch(epochs[9].stamp_ns, np.append(epochs[9].led_ids, 999),
                         np.vstack([epochs[9].rss, np.ones((1, 4))]))  # an unknown LED
    log = RssLog(epochs)
    once = log_epochs(log, simulated.led_map, simulated.receiver)
    monkeypatch.setattr(rss_log, "IMPORT_CHUNK_EPOCHS", 7)
    chunked = log_epochs(log, simulated.led_map, simulated.receiver)
    assert (chunked.skipped, chunked.unusable, chunked.unknown_led_ids) == (
        once.skipped, once.unusable, once.unknown_led_ids)
    assert once.skipped["duplicate_stamp"] == 1 and once.unknown_led_ids == [999]
    np.testing.assert_array_equal(chunked.stamps_ns, once.stamps_ns)
    np.testing.assert_array_equal(chunked.epochs.bounds, once.epochs.bounds)
    for name in ("led_ids", "led_positions", "t", "snr", "rss", "normals", "lambertian_orders"):
        np.testing.assert_array_equal(chunked.epochs.column(name), once.epochs.column(name))
    assert len(whole.epochs) == len(once.epochs) + 1


def test_the_smoother_on_a_table_returns_its_covariances_as_a_list(office):
    from qada_gtsam.smoothing.trajectory import smooth_trajectory

    simulated, data = office
    result = smooth_trajectory(data.epochs, data.stamps_ns, simulated.receiver,
                               pose_covariances=True)
    assert isinstance(result.pose_covariances, list)  # the studies test it for truth
    assert len(result.pose_covariances or []) == len(data.epochs)
    assert result.pose_covariances[0].shape == (6, 6)


def test_epochs_at_and_the_fit_test_read_the_columns_as_the_list(office):
    from qada_gtsam.assessment.fit_test import residual_fit
    from qada_gtsam.epoch_table import epoch_sizes, noise_known_flags

    simulated, data = office
    table, epochs = data.epochs, list(data.epochs)
    positions = [0, 3, 4, 9, len(table) - 1]
    for a, b in zip(table.epochs_at(positions), [epochs[i] for i in positions], strict=True):
        _same_epoch(a, b)
    np.testing.assert_array_equal(epoch_sizes(table), epoch_sizes(epochs))
    np.testing.assert_array_equal(noise_known_flags(table), noise_known_flags(epochs))
    truth = simulated.log.ground_truth  # the log's stamps are the truth's
    poses = [gtsam.Pose3(gtsam.Rot3(r), t) if index % 5 else None for index, (r, t) in
             enumerate(zip(truth.world_R_rx, truth.world_t_rx, strict=True))]
    receiver = simulated.receiver
    fits = [residual_fit(epochs_, poses, None, receiver.intrinsics, [], receiver.aperture_radius,
                         receiver.noise_correlation, None) for epochs_ in (table, epochs)]
    assert fits[0].to_dict() == fits[1].to_dict()
    assert fits[0].model_test is not None and fits[0].model_test.computable
