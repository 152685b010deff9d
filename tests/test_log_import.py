"""The vectorized log importer against the rules read one epoch and one row at a time."""

from __future__ import annotations

from collections import Counter

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from qada_gtsam.epoch_table import epoch_from_rss
from qada_gtsam.model.usability import DARK_QUADRANT_NOISE_STDS, Usability, count_reasons
from qada_gtsam.rss_log import MAX_ABS_RSS, NEGATIVE_NOISE_STDS, RssEpoch, RssLog, Skip, log_epochs
from qada_gtsam.scenarios import load_scenario


def sequential_log_epochs(log, led_map, receiver, noise_std):
    """The importer as it was written before it was vectorized: the reference of its rules."""
    skipped: Counter[str] = Counter(log.skipped)
    unusable: Counter[str] = Counter()
    row_of = {int(led_id): row for row, led_id in enumerate(led_map.ids)}
    epochs, stamps = [], []
    for logged in log.epochs:
        if stamps and logged.stamp_ns == stamps[-1]:
            skipped[Skip.DUPLICATE_STAMP] += 1
            continue
        if stamps and logged.stamp_ns < stamps[-1]:
            skipped[Skip.NON_MONOTONIC] += 1
            continue
        rows, keep, seen = [], [], set()
        for index, led_id in enumerate(logged.led_ids.tolist()):
            quad = logged.rss[index]
            if led_id not in row_of:
                skipped[Skip.UNKNOWN_LED] += 1
            elif led_id in seen:
                skipped[Skip.DUPLICATE_LED] += 1
            elif not np.all(np.abs(quad) <= MAX_ABS_RSS):
                skipped[Skip.NON_FINITE] += 1
            elif np.any(quad < -NEGATIVE_NOISE_STDS * noise_std):
                skipped[Skip.NEGATIVE] += 1
            else:
                seen.add(led_id)
                rows.append(row_of[led_id])
                keep.append(index)
        rss = logged.rss[np.asarray(keep, dtype=np.int64)]
        dark = np.where(np.any(rss < DARK_QUADRANT_NOISE_STDS * noise_std, axis=-1),
                        Usability.DARK_QUADRANT, Usability.USABLE).astype(np.int8)
        epoch, reasons = epoch_from_rss(led_map, rss, receiver,
                                        led_rows=np.asarray(rows, dtype=np.int64),
                                        extra_reasons=dark)
        unusable.update({k: v for k, v in count_reasons(reasons).items() if v})
        epochs.append(epoch)
        stamps.append(logged.stamp_ns)
    unusable.pop("usable", None)
    return epochs, stamps, {k: v for k, v in skipped.items() if v}, dict(unusable)


OFFICE = load_scenario("paper_office")
LEDS = OFFICE.led_map(5.0)
RECEIVER = OFFICE.receiver

quads = st.lists(st.sampled_from([1e-6, 3e-7, 2e-9, 0.0, -1e-12, -1e-6, np.nan, np.inf, 1e200]),
                 min_size=4, max_size=4)
rows = st.tuples(st.sampled_from([*LEDS.ids[:6].tolist(), 999]), quads)
epochs = st.lists(st.tuples(st.integers(0, 6), st.lists(rows, max_size=6)), min_size=1,
                  max_size=12)


@given(epochs)
def test_the_vectorized_importer_keeps_every_rule_and_count(drawn):
    log = RssLog([RssEpoch(stamp, np.array([led for led, _ in content], dtype=np.int64),
                           np.array([quad for _, quad in content], dtype=np.float64).reshape(-1, 4))
                  for stamp, content in drawn], skipped={"malformed_message": 2})
    known = any(led in LEDS.ids for _, content in drawn for led, _ in content)
    try:
        data = log_epochs(log, LEDS, RECEIVER)
    except ValueError:
        assert not known
        return
    assert known
    level = data.noise_level.std if data.noise_level is not None else 0.0
    reference, stamps, skipped, unusable = sequential_log_epochs(log, LEDS, RECEIVER, level)
    assert data.stamps_ns.tolist() == stamps
    assert data.skipped == skipped
    assert data.unusable == unusable
    for got, expected in zip(data.epochs, reference, strict=True):
        np.testing.assert_array_equal(got.led_ids, expected.led_ids)
        np.testing.assert_array_equal(got.t, expected.t)
        np.testing.assert_array_equal(got.snr, expected.snr)
        np.testing.assert_array_equal(got.raw.rss, expected.raw.rss)
        np.testing.assert_array_equal(got.led_positions, expected.led_positions)
