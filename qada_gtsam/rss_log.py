"""Logged quadrant RSS, as a bag holds it, and its conversion into estimator epochs.

A log is a time-ordered sequence of :class:`RssEpoch` (stamp, LED ids, RSS quad-tuples), stored
stacked (:class:`RssEpochs`), with optional ground truth and IMU. :func:`log_epochs` validates it
against an LED map and turns it into an :class:`~qada_gtsam.epoch_table.EpochTable` of
:class:`~qada_gtsam.epoch.EpochObservation`. Nothing is dropped silently: every skipped
epoch or LED row is counted under a :class:`Skip` reason, and the usability rules of the receiver
(a dark quadrant, too weak) are counted as well.

A quadrant the light spot misses reads noise around zero. With the noise level known (the
receiver's ``noise_std``), a quadrant below :data:`DARK_QUADRANT_NOISE_STDS` noise std is dark (a
usability reason, like the simulator's geometric "quadrant unlit"), and one below
-:data:`NEGATIVE_NOISE_STDS` noise std is a fault (a skip reason). With the noise level unknown
the log's own dark quadrants give it: a reading below zero can only be noise (or a fault), so the
median magnitude of the negative readings, ``0.6745 sigma_eta`` for the half-normal and robust to a
few faulty values, estimates ``sigma_eta`` (:func:`dark_quadrant_noise_std`, from at least
:data:`MIN_NEGATIVE_READINGS`) for these two rules; the epochs keep their relative SNR. A log
without negative readings (clipped at zero) has no such estimate: a quadrant at or below zero (or
the receiver's ``rss_threshold``) is then dark, and any negative reading is a fault.
"""

from __future__ import annotations

import operator
from collections import Counter
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np
from numpy.typing import NDArray

from qada_gtsam.config import LedMap, ReceiverSpec
from qada_gtsam.epoch import NoiseLevel
from qada_gtsam.epoch_table import EpochTable, epochs_from_rss
from qada_gtsam.model.usability import DARK_QUADRANT_NOISE_STDS, Usability, count_reasons

#: A quadrant reading below ``-NEGATIVE_NOISE_STDS`` noise std is a fault, not noise on a dark
#: quadrant (with the noise level unknown, any negative reading is).
NEGATIVE_NOISE_STDS = 5.0


#: Fewest negative quadrant readings from which a log's noise level is estimated.
MIN_NEGATIVE_READINGS = 100
#: The median magnitude of a zero-mean normal: ``median(|x|) = 0.6745 sigma``.
_HALF_NORMAL_MEDIAN = 0.6744897501960817

#: Largest RSS magnitude taken as a reading in any linear unit: beyond it (a corrupt value) its
#: square, the SNR, would overflow.
MAX_ABS_RSS = 1e100

#: Logged epochs validated at once (the rows' rules on an hour's 4.5 million rows at once took
#: 560 MB of temporaries).
IMPORT_CHUNK_EPOCHS = 16384


class Skip(StrEnum):
    """Why a logged sample was not used (counted, never dropped silently)."""

    UNKNOWN_LED = "unknown_led"  # LED id not in the LED map (row skipped)
    DUPLICATE_LED = "duplicate_led"  # the same LED twice in one epoch (later row skipped)
    NON_FINITE = "non_finite_rss"  # NaN, inf or beyond MAX_ABS_RSS in a quad-tuple (row skipped)
    NEGATIVE = "negative_rss"  # a quadrant below -5 noise std, or any below 0 (row skipped)
    DUPLICATE_STAMP = "duplicate_stamp"  # an epoch with the stamp of an earlier one (skipped)
    NON_MONOTONIC = "non_monotonic_stamp"  # an epoch older than the one before (skipped)
    MALFORMED = "malformed_message"  # rss length is not 4 x the LED count (message skipped)
    UNDECODABLE = "undecodable_message"  # a corrupt message the bag's type cannot decode
    UNREADABLE = "unreadable_messages"  # messages lost to damage (a damaged chunk, a cut)


@dataclass(frozen=True)
class RssEpoch:
    """Quadrant RSS of the LEDs seen at one sample time.

    Attributes
    ----------
    stamp_ns : int
        Sample time, ns.
    led_ids : ndarray of int64, shape (N,)
    rss : ndarray, shape (N, 4)
        ``[q1 q2 q3 q4]`` per LED, A (or any linear unit).
    """

    stamp_ns: int
    led_ids: NDArray[np.int64]
    rss: NDArray[np.float64]


@dataclass(frozen=True)
class PoseTrack:
    """Timed poses ``world_T_rx`` (ground truth).

    Attributes
    ----------
    stamps_ns : ndarray of int64, shape (K,)
    world_R_rx : ndarray, shape (K, 3, 3)
    world_t_rx : ndarray, shape (K, 3), m
    """

    stamps_ns: NDArray[np.int64]
    world_R_rx: NDArray[np.float64]
    world_t_rx: NDArray[np.float64]

    def __len__(self) -> int:
        return int(self.stamps_ns.size)


@dataclass(frozen=True)
class ImuTrack:
    """Timed IMU samples in the IMU frame (its own clock: ``t_rx = t_imu + time_offset``).

    Attributes
    ----------
    stamps_ns : ndarray of int64, shape (K,)
    angular_velocity : ndarray, shape (K, 3), rad/s
    linear_acceleration : ndarray, shape (K, 3), m/s^2
    """

    stamps_ns: NDArray[np.int64]
    angular_velocity: NDArray[np.float64]
    linear_acceleration: NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class RssEpochs(Sequence[RssEpoch]):
    """A log's RSS epochs stacked: one row per (epoch, LED) in flat arrays, an :class:`RssEpoch`
    built on demand (an hour at 50 Hz is 180 000 epochs; as objects with two arrays each they
    cost more than their 4.5 million rows).

    Attributes
    ----------
    stamps_ns : ndarray of int64, shape (E,)
        In the bag's order (not validated).
    bounds : ndarray of int64, shape (E + 1,)
        Epoch ``e`` is rows ``bounds[e]:bounds[e + 1]``.
    led_ids : ndarray of int64, shape (R,)
    rss : ndarray, shape (R, 4)
    """

    stamps_ns: NDArray[np.int64]
    bounds: NDArray[np.int64]
    led_ids: NDArray[np.int64]
    rss: NDArray[np.float64]

    @classmethod
    def of(cls, epochs: Iterable[RssEpoch]) -> RssEpochs:
        """Stack ``epochs``."""
        epochs = list(epochs)
        stamps = np.fromiter((e.stamp_ns for e in epochs), dtype=np.int64, count=len(epochs))
        counts = np.fromiter((np.asarray(e.led_ids).size for e in epochs), dtype=np.int64,
                             count=len(epochs))
        bounds = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        if not counts.sum():
            return cls(stamps, bounds, np.zeros(0, np.int64), np.zeros((0, 4)))
        return cls(stamps, bounds,
                   np.concatenate([np.asarray(e.led_ids) for e in epochs]).astype(np.int64),
                   np.concatenate([np.asarray(e.rss, dtype=np.float64).reshape(-1, 4)
                                   for e in epochs]))

    def __len__(self) -> int:
        return int(self.stamps_ns.size)

    def __getitem__(self, index):
        """An epoch (views of the rows); a slice of step 1 is an ``RssEpochs`` sharing them."""
        if isinstance(index, slice):
            start, stop, step = index.indices(len(self))
            if step != 1:
                return [self[position] for position in range(start, stop, step)]
            stop = max(start, stop)
            rows = slice(int(self.bounds[start]), int(self.bounds[stop]))
            return RssEpochs(self.stamps_ns[start:stop], self.bounds[start:stop + 1] - rows.start,
                             self.led_ids[rows], self.rss[rows])
        position = operator.index(index)
        if position < 0:
            position += len(self)
        if not 0 <= position < len(self):
            raise IndexError(f"epoch {index} of {len(self)}")
        rows = slice(int(self.bounds[position]), int(self.bounds[position + 1]))
        return RssEpoch(int(self.stamps_ns[position]), self.led_ids[rows], self.rss[rows])

    def __iter__(self) -> Iterator[RssEpoch]:
        edges, stamps = self.bounds.tolist(), self.stamps_ns.tolist()
        for stamp, start, end in zip(stamps, edges[:-1], edges[1:], strict=True):
            yield RssEpoch(stamp, self.led_ids[start:end], self.rss[start:end])

    def sizes(self) -> NDArray[np.int64]:
        """Rows per epoch, shape (E,)."""
        return np.diff(self.bounds)


@dataclass(frozen=True)
class RssLog:
    """A log: RSS epochs in time order, optional ground truth and IMU, and what reading skipped.

    ``epochs`` may be given as a list of :class:`RssEpoch`; it is stored stacked
    (:class:`RssEpochs`).
    """

    epochs: RssEpochs
    ground_truth: PoseTrack | None = None
    imu: ImuTrack | None = None
    skipped: dict[str, int] = field(default_factory=dict)
    broken_off: str = ""  # why reading stopped early ("" when the bag was read to its end)

    def __post_init__(self) -> None:
        if not isinstance(self.epochs, RssEpochs):
            object.__setattr__(self, "epochs", RssEpochs.of(self.epochs))

    def __len__(self) -> int:
        return len(self.epochs)


@dataclass(frozen=True)
class LogEpochs:
    """What the estimators consume from a log.

    Attributes
    ----------
    epochs : EpochTable
        Usable observations per kept epoch (possibly empty), a sequence of
        :class:`~qada_gtsam.epoch.EpochObservation`.
    stamps_ns : ndarray of int64, shape (K,)
        Their strictly increasing stamps.
    skipped : dict
        Count per :class:`Skip` reason (reading and validation).
    unusable : dict
        Count per usability reason (``dark_quadrant``, ``weak_relative``, ...).
    unknown_led_ids : list of int
        The LED ids that are not in the map.
    led_map : LedMap, optional
        The map the epochs were built with (its powers serve an RSS gain prior).
    noise_level : NoiseLevel, optional
        The absolute noise level for the fit test: the receiver file's ``noise_std``, else the
        log's dark-quadrant estimate (``None`` when neither exists).
    """

    epochs: EpochTable
    stamps_ns: NDArray[np.int64]
    skipped: dict[str, int]
    unusable: dict[str, int]
    unknown_led_ids: list[int]
    led_map: LedMap | None = None
    noise_level: NoiseLevel | None = None

    def summary(self) -> str:
        """One line: epochs kept and every count that is not zero."""
        parts = [f"{len(self.epochs)} epochs"]
        parts += [f"{count} {reason.replace('_', ' ')}" for reason, count in
                  sorted({**self.skipped, **self.unusable}.items()) if count]
        if self.unknown_led_ids:
            parts.append(f"unknown LED ids {self.unknown_led_ids[:10]}")
        return ", ".join(parts)


def log_epochs(log: RssLog, led_map: LedMap, receiver: ReceiverSpec) -> LogEpochs:
    """Validate a log against an LED map and build the estimators' epochs (module docstring).

    Vectorized over the whole log (an hour at 50 Hz is 180 000 epochs), with the rules of a
    sequential reading: an epoch is kept when its stamp is later than every earlier one (the
    latest kept); in a kept epoch, a row is skipped as an unknown LED, then as a duplicate of an
    LED already accepted in that epoch, then as non-finite, then as negative.

    Raises
    ------
    ValueError
        If no epoch survives, or none of the logged LED ids is in the map.
    """
    data = epochs_at_level(log, led_map, receiver, log_noise_level(log, receiver))
    logged = log.epochs.led_ids
    if not np.any(np.isin(logged, led_map.ids)):
        logged = np.unique(logged).tolist()
        raise ValueError(f"none of the logged LED ids {logged[:10]} is in the LED map "
                         f"(ids {led_map.ids.tolist()[:10]}...): check --leds")
    return data


def epochs_at_level(log: RssLog, led_map: LedMap, receiver: ReceiverSpec,
                    level: NoiseLevel | None) -> LogEpochs:
    """:func:`log_epochs` at a given noise ``level`` (``None``: unknown, the rules of a log
    without negative readings), whichever LED ids the log holds: a streaming tracker's epoch of
    one message (:class:`~qada_gtsam.online.streaming.StreamingTracker`) is built here, by the
    importer's rules.

    Raises
    ------
    ValueError
        If the log has no epochs.
    """
    skipped: Counter[str] = Counter(log.skipped)
    flat = log.epochs
    if flat.stamps_ns.size == 0:
        raise ValueError("the log has no RSS epochs to use")
    latest = np.maximum.accumulate(flat.stamps_ns)
    before = np.concatenate([[np.iinfo(np.int64).min], latest[:-1]])
    kept = flat.stamps_ns > before
    skipped[Skip.DUPLICATE_STAMP] += int(np.count_nonzero(flat.stamps_ns == before))
    skipped[Skip.NON_MONOTONIC] += int(np.count_nonzero(flat.stamps_ns < before))
    parts, reasons, unknown = [], Counter(), set()
    for start in range(0, len(flat), IMPORT_CHUNK_EPOCHS):  # the rows' rules in bounded memory
        part = slice(start, start + IMPORT_CHUNK_EPOCHS)
        table, part_reasons, part_unknown = _usable_rows(flat[part], kept[part], led_map,
                                                         receiver, level, skipped)
        parts.append(table)
        reasons.update(count_reasons(part_reasons))
        unknown |= part_unknown
    epochs = EpochTable.concatenate(parts)
    unusable = _nonzero(dict(reasons))
    unusable.pop("usable", None)
    counted = {**log.skipped, **_nonzero(dict(skipped))}
    return LogEpochs(epochs, flat.stamps_ns[kept], counted, unusable, sorted(unknown), led_map,
                     level)


def _usable_rows(flat: RssEpochs, kept: NDArray[np.bool_], led_map: LedMap,
                 receiver: ReceiverSpec, level: NoiseLevel | None, skipped: Counter[str]
                 ) -> tuple[EpochTable, NDArray[np.int8], set[int]]:
    """:func:`epochs_at_level`'s rules for the rows of ``flat``'s ``kept`` epochs: their table,
    every accepted row's usability reason and the unknown LED ids; ``skipped`` counts the rest."""
    noise_std = level.std if level is not None else 0.0
    in_kept = np.repeat(kept, flat.sizes())
    epoch_of_row = np.repeat(np.arange(len(flat)), flat.sizes())[in_kept]
    ids, rss = ((flat.led_ids, flat.rss) if kept.all()
                else (flat.led_ids[in_kept], flat.rss[in_kept]))
    map_rows, known = _map_rows(ids, led_map.ids)
    finite = np.all(np.abs(rss) <= MAX_ABS_RSS, axis=1)  # NaN fails this too
    positive = ~np.any(rss < -NEGATIVE_NOISE_STDS * noise_std, axis=1)
    duplicate = known & _follows_an_accepted_row(epoch_of_row, ids, known & finite & positive)
    accepted = known & ~duplicate & finite & positive
    skipped[Skip.UNKNOWN_LED] += int(np.count_nonzero(~known))
    skipped[Skip.DUPLICATE_LED] += int(np.count_nonzero(duplicate))
    skipped[Skip.NON_FINITE] += int(np.count_nonzero(known & ~duplicate & ~finite))
    skipped[Skip.NEGATIVE] += int(np.count_nonzero(known & ~duplicate & finite & ~positive))
    kept_index = np.cumsum(kept) - 1  # position of each kept epoch among the kept ones
    rows_per_epoch = np.bincount(kept_index[epoch_of_row[accepted]],
                                 minlength=int(kept.sum()))
    bounds = np.concatenate([[0], np.cumsum(rows_per_epoch)])
    accepted_rss = rss[accepted]
    dark = np.where(np.any(accepted_rss < DARK_QUADRANT_NOISE_STDS * noise_std, axis=-1),
                    Usability.DARK_QUADRANT, Usability.USABLE).astype(np.int8)
    table, reasons = epochs_from_rss(led_map, accepted_rss, receiver, map_rows[accepted], bounds,
                                     extra_reasons=dark,
                                     dark_rule_stds=DARK_QUADRANT_NOISE_STDS
                                     if level is not None else 0.0)
    return table, reasons, {int(led_id) for led_id in np.unique(ids[~known])}


def _map_rows(ids: NDArray[np.int64], map_ids: NDArray[np.int64]
              ) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
    """Row of every id in the map (0 where unknown) and whether it is known."""
    order = np.argsort(map_ids, kind="stable")
    position = np.clip(np.searchsorted(map_ids[order], ids), 0, max(map_ids.size - 1, 0))
    rows = order[position] if map_ids.size else np.zeros(ids.size, np.int64)
    known = map_ids[rows] == ids if map_ids.size else np.zeros(ids.size, bool)
    return rows.astype(np.int64), known


def _follows_an_accepted_row(epoch_of_row: NDArray[np.int64], ids: NDArray[np.int64],
                             acceptable: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """Whether an earlier row of the same epoch and LED id passed every rule (so that this one
    is the duplicate): a row is accepted only when no earlier acceptable row of its id was."""
    order = np.lexsort((np.arange(ids.size), ids, epoch_of_row))
    group_start = np.ones(ids.size, dtype=bool)
    group_start[1:] = (np.diff(epoch_of_row[order]) != 0) | (np.diff(ids[order]) != 0)
    count = np.cumsum(acceptable[order])
    before_group = np.maximum.accumulate(np.where(group_start, count - acceptable[order], 0))
    earlier = count - acceptable[order] - before_group
    out = np.empty(ids.size, dtype=bool)
    out[order] = earlier > 0
    return out


def log_noise_level(log: RssLog, receiver: ReceiverSpec) -> NoiseLevel | None:
    """The receiver file's ``noise_std`` or, without one, the dark-quadrant estimate."""
    if receiver.noise_std is not None:
        return NoiseLevel(float(receiver.noise_std), "receiver file")
    return _dark_quadrant_level(log)


def _dark_quadrant_level(log: RssLog) -> NoiseLevel | None:
    """``sigma_eta`` from the log's negative readings with their count (module docstring), or
    ``None`` with fewer than :data:`MIN_NEGATIVE_READINGS` of them."""
    readings = log.epochs.rss.reshape(-1)
    negative = readings[np.isfinite(readings) & (readings < 0.0)]
    if negative.size < MIN_NEGATIVE_READINGS:
        return None
    return NoiseLevel(float(np.median(-negative) / _HALF_NORMAL_MEDIAN), "dark quadrants",
                      int(negative.size))


def dark_quadrant_noise_std(log: RssLog) -> float | None:
    """``sigma_eta`` estimated from a log's negative quadrant readings (module docstring), or
    ``None`` with fewer than :data:`MIN_NEGATIVE_READINGS` of them."""
    level = _dark_quadrant_level(log)
    return None if level is None else level.std


def _nonzero(counts: dict[str, int]) -> dict[str, int]:
    return {key: value for key, value in counts.items() if value}
