"""A log's epochs as columns: every usable (epoch, LED) observation is one row of flat arrays, and
an epoch is a range of rows, viewed as an :class:`~qada_gtsam.epoch.EpochObservation` on demand.

An hour at 50 Hz is 180 000 epochs. Held as one ``EpochObservation`` each (nine small arrays and
three objects) they cost about 2 KB of Python objects per epoch, and the allocator kept the
importer's temporaries between them: 0.84 GB resident for 1.1 million observations. The table
holds the same rows in a dozen arrays; the per-epoch objects exist only while an estimator
reads them. Estimators that work on the whole log at once read the columns
(:func:`stacked`), the others see a sequence of epochs.
"""

from __future__ import annotations

import operator
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, replace
from itertools import pairwise
from typing import overload

import numpy as np
from numpy.typing import NDArray

from qada_gtsam.config import LedMap, ReceiverSpec
from qada_gtsam.epoch import EpochObservation, RawRss
from qada_gtsam.model.observation import DIFFERENCE_MATRIX, rss_sum_noise_variance
from qada_gtsam.model.spot_model import Luminaires
from qada_gtsam.model.usability import Usability, combine, rss_usability


@dataclass(frozen=True, eq=False)
class EpochTable(Sequence[EpochObservation]):
    """Epochs of usable observations, stacked (module docstring).

    Attributes
    ----------
    bounds : ndarray of int64, shape (E + 1,)
        Epoch ``e`` is rows ``bounds[e]:bounds[e + 1]`` of the columns (a slice of a table
        shares its columns: its rows start at ``bounds[0]``).
    led_ids : ndarray of int, shape (R,)
    led_positions : ndarray, shape (R, 3)
        World positions, m.
    t : ndarray, shape (R, 2)
        Normalized differences (eq. 16).
    snr : ndarray, shape (R,)
        Received SNR (eq. 20), absolute when ``noise_known``.
    noise_known : bool
    rss : ndarray, shape (R, 4), or None
        Quadrant RSS (``None``: the epochs carry no raw RSS).
    normals : ndarray, shape (R, 3), or None
        The LEDs' unit emission directions (with ``rss``).
    lambertian_orders : ndarray, shape (R,), or None
    noise_std : float or None
        Per-quadrant noise std of the raw RSS.
    dark_rule_stds : float
        The importer's dark rule the rows passed (:class:`~qada_gtsam.epoch.RawRss`).
    luminaires : Luminaires or None
        The LEDs' emitting discs per row (``None``: point sources).
    """

    bounds: NDArray[np.int64]
    led_ids: NDArray[np.int64]
    led_positions: NDArray[np.float64]
    t: NDArray[np.float64]
    snr: NDArray[np.float64]
    noise_known: bool
    rss: NDArray[np.float64] | None = None
    normals: NDArray[np.float64] | None = None
    lambertian_orders: NDArray[np.float64] | None = None
    noise_std: float | None = None
    dark_rule_stds: float = 0.0
    luminaires: Luminaires | None = None

    @classmethod
    def concatenate(cls, tables: Sequence[EpochTable]) -> EpochTable:
        """The epochs of ``tables`` one after the other (of one noise level and raw content:
        :func:`concatenated` takes any)."""
        first = tables[0]
        if not all(_same_kind(table, first) for table in tables):
            raise AssertionError("internal error: tables of different noise levels or content "
                                 "concatenated")
        if len(tables) == 1:
            return first.compact()
        sizes = np.concatenate([table.sizes() for table in tables])

        def joined(name: str):
            columns = [table.column(name) for table in tables]
            return None if columns[0] is None else np.concatenate(columns)

        luminaires = None if first.luminaires is None else Luminaires(
            np.concatenate([t.luminaires.radii[t.rows] for t in tables]),
            np.concatenate([t.luminaires.normals[t.rows] for t in tables]))
        return replace(first, bounds=np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64),
                       led_ids=joined("led_ids"), led_positions=joined("led_positions"),
                       t=joined("t"), snr=joined("snr"), rss=joined("rss"),
                       normals=joined("normals"), lambertian_orders=joined("lambertian_orders"),
                       luminaires=luminaires)

    def __len__(self) -> int:
        return int(self.bounds.size - 1)

    @overload
    def __getitem__(self, index: int) -> EpochObservation: ...

    @overload
    def __getitem__(self, index: slice) -> EpochTable | list[EpochObservation]: ...

    def __getitem__(self, index):
        """An epoch (views of the columns); a slice of step 1 is a table sharing the columns,
        any other slice a list."""
        if isinstance(index, slice):
            start, stop, step = index.indices(len(self))
            if step == 1:
                return replace(self, bounds=self.bounds[start:max(start, stop) + 1])
            return [self[position] for position in range(start, stop, step)]
        position = operator.index(index)
        if position < 0:
            position += len(self)
        if not 0 <= position < len(self):
            raise IndexError(f"epoch {index} of {len(self)}")
        return self._epoch(int(self.bounds[position]), int(self.bounds[position + 1]))

    def __iter__(self) -> Iterator[EpochObservation]:
        edges = self.bounds.tolist()
        for start, end in pairwise(edges):
            yield self._epoch(start, end)

    def _epoch(self, start: int, end: int) -> EpochObservation:
        rows = slice(start, end)
        raw = None if self.rss is None else RawRss(
            self.rss[rows], self.normals[rows], self.lambertian_orders[rows], self.noise_std,
            self.dark_rule_stds)
        luminaires = None if self.luminaires is None else Luminaires(
            self.luminaires.radii[rows], self.luminaires.normals[rows])
        return EpochObservation(self.led_ids[rows], self.led_positions[rows], self.t[rows],
                                self.snr[rows], self.noise_known, raw, luminaires)

    @property
    def rows(self) -> slice:
        """This table's rows of the columns."""
        return slice(int(self.bounds[0]), int(self.bounds[-1]))

    def sizes(self) -> NDArray[np.int64]:
        """LEDs per epoch, shape (E,)."""
        return np.diff(self.bounds)

    def column(self, name: str) -> NDArray | None:
        """This table's rows of column ``name`` (``None`` for a missing raw column)."""
        values = getattr(self, name)
        return None if values is None else values[self.rows]

    def compact(self) -> EpochTable:
        """The same epochs on columns of their own rows only (a slice of a big table, kept)."""
        rows = self.rows
        if rows.start == 0 and rows.stop == self.led_ids.size:
            return self
        return self._with_rows(np.arange(rows.start, rows.stop), self.bounds - rows.start)

    def with_noise_std(self, noise_std: float) -> EpochTable:
        """:meth:`EpochObservation.with_noise_std` for every epoch."""
        if self.noise_known:
            return self
        return replace(self, snr=self.snr / noise_std**2, noise_known=True,
                       noise_std=None if self.rss is None else noise_std)

    def kept(self, keep: NDArray[np.bool_], *, t: NDArray[np.float64] | None = None,
             rss: NDArray[np.float64] | None = None) -> EpochTable:
        """The rows ``keep`` (shape (R_table,), this table's rows) of every epoch, optionally with
        new ``t`` and ``rss`` for this table's rows."""
        rows = np.flatnonzero(keep) + self.rows.start
        epoch_of_row = np.repeat(np.arange(len(self)), self.sizes())
        counts = np.bincount(epoch_of_row[keep], minlength=len(self))
        bounds = np.concatenate([[0], np.cumsum(counts)])
        table = self._with_rows(rows, bounds)
        changes = {}
        if t is not None:
            changes["t"] = np.ascontiguousarray(t[keep])
        if rss is not None and table.rss is not None:
            changes["rss"] = np.ascontiguousarray(rss[keep])
        return replace(table, **changes) if changes else table

    def epochs_at(self, positions: Sequence[int] | NDArray[np.int64]) -> EpochTable:
        """The epochs at ``positions`` (increasing), as a table on their own rows."""
        positions = np.asarray(positions, dtype=np.int64)
        starts, sizes = self.bounds[positions], self.sizes()[positions]
        offsets = np.concatenate([[0], np.cumsum(sizes)])
        rows = np.repeat(starts - offsets[:-1], sizes) + np.arange(offsets[-1])
        return self._with_rows(rows, offsets)

    def _with_rows(self, rows: NDArray[np.int64], bounds: NDArray[np.int64]) -> EpochTable:
        def take(values):
            return None if values is None else values[rows]

        luminaires = None if self.luminaires is None else self.luminaires.subset(rows)
        return replace(self, bounds=np.asarray(bounds, np.int64), led_ids=self.led_ids[rows],
                       led_positions=self.led_positions[rows], t=self.t[rows],
                       snr=self.snr[rows], rss=take(self.rss), normals=take(self.normals),
                       lambertian_orders=take(self.lambertian_orders), luminaires=luminaires)


@dataclass(frozen=True, eq=False)
class RaggedRows(Sequence[NDArray[np.float64] | None]):
    """Per epoch an array of rows, or ``None``: one flat array and the epochs' bounds (for
    example each epoch's weights ``mu``, aligned with an :class:`EpochTable`'s rows).

    Attributes
    ----------
    values : ndarray, shape (R, ...)
    bounds : ndarray of int64, shape (E + 1,)
    present : ndarray of bool, shape (E,)
        ``False`` where the epoch has ``None``.
    """

    values: NDArray[np.float64]
    bounds: NDArray[np.int64]
    present: NDArray[np.bool_]

    def __len__(self) -> int:
        return int(self.present.size)

    def __getitem__(self, index):
        if isinstance(index, slice):
            return [self[position] for position in range(*index.indices(len(self)))]
        position = operator.index(index)
        if position < 0:
            position += len(self)
        if not self.present[position]:
            return None
        return self.values[self.bounds[position]:self.bounds[position + 1]]


def _same_kind(table: EpochTable, other: EpochTable) -> bool:
    """Whether two tables' epochs share the noise level, the dark rule and what they carry."""
    return (table.noise_known == other.noise_known and table.noise_std == other.noise_std
            and table.dark_rule_stds == other.dark_rule_stds
            and (table.rss is None) == (other.rss is None)
            and (table.luminaires is None) == (other.luminaires is None))


def concatenated(logs: Sequence[Sequence[EpochObservation]]) -> Sequence[EpochObservation]:
    """The epochs of several logs one after the other: one table when they are tables of one
    kind (:meth:`EpochTable.concatenate`), else a list."""
    if logs and all(isinstance(log, EpochTable) and _same_kind(log, logs[0]) for log in logs):
        return EpochTable.concatenate(list(logs))
    return [epoch for log in logs for epoch in log]


def epoch_sizes(epochs: Sequence[EpochObservation]) -> NDArray[np.int64]:
    """LEDs per epoch, shape (E,): a table's bounds, or each epoch's length (a table's epochs
    are not built for it: over an hour, each pass that built them took 0.4 s)."""
    if isinstance(epochs, EpochTable):
        return epochs.sizes()
    return np.fromiter((len(epoch) for epoch in epochs), np.int64, count=len(epochs))


def noise_known_flags(epochs: Sequence[EpochObservation]) -> NDArray[np.bool_]:
    """Whether each epoch's SNR is absolute, shape (E,)."""
    if isinstance(epochs, EpochTable):
        return np.full(len(epochs), epochs.noise_known)
    return np.fromiter((epoch.noise_known for epoch in epochs), bool, count=len(epochs))


def any_luminaires(epochs: Sequence[EpochObservation]) -> bool:
    """Whether any epoch has extended luminaires."""
    if isinstance(epochs, EpochTable):
        return epochs.luminaires is not None
    return any(epoch.luminaires is not None for epoch in epochs)


def stacked(epochs: Sequence[EpochObservation]) -> EpochTable | None:
    """``epochs`` as a table: itself if it is one, else its epochs' arrays stacked when they
    agree on the noise level and raw RSS (``None`` where they do not: a hand-built mixture)."""
    if isinstance(epochs, EpochTable):
        return epochs
    epochs = list(epochs)
    if not epochs:
        return None
    first = epochs[0]
    with_raw = first.raw is not None

    def same(epoch: EpochObservation) -> bool:
        if epoch.noise_known != first.noise_known or (epoch.raw is not None) != with_raw:
            return False
        if (epoch.luminaires is None) != (first.luminaires is None):
            return False
        return not with_raw or (epoch.raw.noise_std == first.raw.noise_std
                                and epoch.raw.dark_rule_stds == first.raw.dark_rule_stds)

    if not all(same(epoch) for epoch in epochs):
        return None
    sizes = epoch_sizes(epochs)

    def joined(arrays, width: tuple[int, ...] = ()):
        arrays = list(arrays)
        return np.concatenate(arrays) if arrays else np.zeros((0, *width))

    luminaires = None if first.luminaires is None else Luminaires(
        joined(e.luminaires.radii for e in epochs), joined((e.luminaires.normals
                                                             for e in epochs), (3,)))
    return EpochTable(np.concatenate([[0], np.cumsum(sizes)]),
                      joined(e.led_ids for e in epochs).astype(np.int64),
                      joined((e.led_positions for e in epochs), (3,)),
                      joined((e.t for e in epochs), (2,)), joined(e.snr for e in epochs),
                      first.noise_known,
                      joined((e.raw.rss for e in epochs), (4,)) if with_raw else None,
                      joined((e.raw.normals for e in epochs), (3,)) if with_raw else None,
                      joined(e.raw.lambertian_orders for e in epochs) if with_raw else None,
                      first.raw.noise_std if with_raw else None,
                      first.raw.dark_rule_stds if with_raw else 0.0, luminaires)


def epoch_from_rss(led_map: LedMap, rss: NDArray[np.float64], receiver: ReceiverSpec, *,
                   led_rows: NDArray[np.int64] | None = None,
                   extra_reasons: NDArray[np.int8] | None = None,
                   noise_std: float | None = None) -> tuple[EpochObservation, NDArray[np.int8]]:
    """Build an :class:`~qada_gtsam.epoch.EpochObservation` from the RSS of one epoch.

    Parameters
    ----------
    led_map : LedMap
        The LEDs.
    rss : ndarray, shape (N, 4)
        Quadrant RSS of the LEDs at ``led_rows`` (default: every LED of the map, in order).
    receiver : ReceiverSpec
        Noise correlation, thresholds, and ``noise_std`` when the receiver file states it.
    led_rows : ndarray of int, shape (N,), optional
        Rows of ``led_map`` the RSS belong to.
    extra_reasons : ndarray of int8, shape (N,), optional
        Reasons found elsewhere (e.g. a simulator's geometry); merged before the RSS rules.
    noise_std : float, optional
        Per-quadrant noise std (RSS unit); overrides the receiver's.

    Returns
    -------
    epoch : EpochObservation
        The usable observations.
    reasons : ndarray of int8, shape (N,)
        :class:`~qada_gtsam.model.usability.Usability` code of every input row.
    """
    rss = np.asarray(rss, dtype=np.float64)
    rows = np.arange(len(led_map)) if led_rows is None else np.asarray(led_rows, np.int64)
    if rss.shape != (rows.size, 4):
        raise ValueError(f"rss must have shape ({rows.size}, 4), got {rss.shape}")
    epochs, reasons = epochs_from_rss(led_map, rss, receiver, rows, np.array([0, rows.size]),
                                      extra_reasons=extra_reasons, noise_std=noise_std)
    return epochs[0], reasons


def epochs_from_rss(led_map: LedMap, rss: NDArray[np.float64], receiver: ReceiverSpec,
                    led_rows: NDArray[np.int64], bounds: NDArray[np.int64], *,
                    extra_reasons: NDArray[np.int8] | None = None,
                    noise_std: float | None = None, dark_rule_stds: float = 0.0
                    ) -> tuple[EpochTable, NDArray[np.int8]]:
    """:func:`epoch_from_rss` for many epochs at once, their rows stacked; ``dark_rule_stds``
    states the dark rule ``extra_reasons`` applied (:class:`~qada_gtsam.epoch.RawRss`).

    Parameters
    ----------
    rss : ndarray, shape (R, 4)
        Quadrant RSS of every epoch's LEDs, epoch after epoch.
    led_rows : ndarray of int, shape (R,)
        Their rows in ``led_map``.
    bounds : ndarray of int, shape (E + 1,)
        Epoch ``e`` holds the rows ``bounds[e]:bounds[e + 1]``.
    extra_reasons, noise_std
        As for :func:`epoch_from_rss`.

    Returns
    -------
    epochs : EpochTable, length E
    reasons : ndarray of int8, shape (R,)
    """
    reasons = rss_usability(rss, receiver, bounds)
    if extra_reasons is not None:
        reasons = combine(np.asarray(extra_reasons, np.int8), reasons)
    usable = reasons == Usability.USABLE
    kept_bounds = np.concatenate([[0], np.cumsum(usable)])[bounds]
    y = rss[usable]
    rows = led_rows[usable]
    m = y @ DIFFERENCE_MATRIX.T
    sigma = noise_std if noise_std is not None else receiver.noise_std
    variance = rss_sum_noise_variance(1.0 if sigma is None else sigma, receiver.noise_correlation)
    luminaires = None if led_map.luminaires is None else led_map.luminaires.subset(rows)
    table = EpochTable(kept_bounds.astype(np.int64), led_map.ids[rows].astype(np.int64),
                       led_map.positions[rows], m[:, :2] / m[:, 2:3], m[:, 2] ** 2 / variance,
                       sigma is not None, y, led_map.normals[rows],
                       led_map.lambertian_orders[rows], sigma, dark_rule_stds, luminaires)
    return table, reasons
