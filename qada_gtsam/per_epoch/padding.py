"""Epochs padded into arrays for the batched solvers: every epoch's LEDs, normalized differences,
image points and whiteners in (B, N, ...) arrays padded to the largest LED count, padded rows of
zero weight (the per-epoch estimator, :mod:`~qada_gtsam.per_epoch.batched_pose`, and the banded
smoother, :mod:`~qada_gtsam.smoothing.batch_smoother`, solve on them)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from qada_gtsam.config import ReceiverSpec
from qada_gtsam.epoch import EpochObservation
from qada_gtsam.epoch_table import EpochTable, RaggedRows, epoch_sizes
from qada_gtsam.factors.normdiff import Weighting
from qada_gtsam.model.observation import normdiff_whitener
from qada_gtsam.model.spot_model import Luminaires, spot_from_differences


@dataclass(frozen=True)
class PaddedEpochs:
    """Epochs padded to the largest LED count; padded rows have zero weight (``mask`` false)."""

    led_positions: NDArray[np.float64]  # (B, N, 3)
    t: NDArray[np.float64]  # (B, N, 2)
    whiteners: NDArray[np.float64]  # (B, N, 2, 2), the weighting's; zero on padding
    image: NDArray[np.float64] | None  # (B, N, 2) normalized image points (None: not asked)
    mask: NDArray[np.bool_]  # (B, N)
    sigma_whiteners: NDArray[np.float64]  # (B, N, 2, 2), eq. 20's W_j whatever the weighting
    luminaires: Luminaires | None = None  # (B, N) discs (radius 0 on padding), or point sources

    @property
    def sizes(self) -> NDArray[np.int64]:
        """LEDs per epoch, shape (B,)."""
        return self.mask.sum(axis=1)


def pad_epochs(epochs: Sequence[EpochObservation], k: NDArray[np.float64], receiver: ReceiverSpec,
               weighting: Weighting,
               weights_mu: Sequence[NDArray[np.float64] | None] | None = None, *,
               image_points: bool = True) -> PaddedEpochs:
    """The epochs padded to one LED count, with their whiteners: eq. 20's ``Sigma`` at the
    measured ``t``, or at ``weights_mu`` where given (one (N_i, 2) array or ``None`` per epoch:
    a reference that does not depend on the epoch's noise,
    :func:`~qada_gtsam.assessment.dark_rule.weights_mu_at`; or a
    :class:`~qada_gtsam.epoch_table.RaggedRows` aligned with an
    :class:`~qada_gtsam.epoch_table.EpochTable`'s rows). ``image_points`` ``False`` leaves the
    image points out (the closed-form starts need them, the smoothers do not: 26 MB an hour)."""
    count = len(epochs)
    sizes = epoch_sizes(epochs)
    width = max(1, int(sizes.max(initial=0)))
    mask = np.arange(width) < sizes[:, None]
    positions = np.zeros((count, width, 3))
    positions[..., 2] = 1.0
    t = np.zeros((count, width, 2))
    image = np.zeros((count, width, 2)) if image_points else None
    whiteners = np.zeros((count, width, 2, 2))
    sigma_whiteners = np.zeros((count, width, 2, 2))
    if sizes.sum():
        flat_positions, flat_t, flat_snr = _columns(epochs)
        positions[mask] = flat_positions
        t[mask] = flat_t
        if image is not None:
            image[mask] = (k[:2] - spot_from_differences(flat_t, k, receiver.aperture_radius)
                           ) / k[2]
        sigma_whiteners[mask] = normdiff_whitener(_weights_at(weights_mu, epochs, sizes, flat_t),
                                                  flat_snr, receiver.noise_correlation)
        if weighting is Weighting.SIGMA:  # one array (no copy: nothing writes into them)
            whiteners = sigma_whiteners
        else:
            whiteners[mask] = np.eye(2)
        padding = ~mask & (sizes[:, None] > 0)  # a copy of the epoch's first LED, weight 0
        positions[padding] = np.broadcast_to(positions[:, :1], positions.shape)[padding]
    return PaddedEpochs(positions, t, whiteners, image, mask, sigma_whiteners,
                        _padded_luminaires(epochs, mask))


def _columns(epochs: Sequence[EpochObservation]) -> tuple[NDArray[np.float64], ...]:
    """The epochs' LED positions (R, 3), ``t`` (R, 2) and SNR (R,), row after row."""
    if isinstance(epochs, EpochTable):
        return epochs.column("led_positions"), epochs.column("t"), epochs.column("snr")
    kept = [epoch for epoch in epochs if len(epoch)]
    return tuple(np.concatenate([getattr(epoch, name) for epoch in kept])
                 for name in ("led_positions", "t", "snr"))


def _weights_at(weights_mu: Sequence[NDArray[np.float64] | None] | None,
                epochs: Sequence[EpochObservation], sizes: NDArray[np.int64],
                flat_t: NDArray[np.float64]) -> NDArray[np.float64]:
    """Where eq. 20's ``Sigma`` is evaluated, row by row: ``weights_mu``, else the measured ``t``."""
    if weights_mu is None:
        return flat_t
    if isinstance(weights_mu, RaggedRows) and isinstance(epochs, EpochTable):
        return np.where(np.repeat(weights_mu.present, sizes)[:, None], weights_mu.values, flat_t)
    bounds = np.concatenate([[0], np.cumsum(sizes)])
    at = flat_t.copy()
    for index, mu in enumerate(weights_mu):
        if mu is not None and sizes[index]:
            at[bounds[index]:bounds[index + 1]] = mu
    return at


def _padded_luminaires(epochs: Sequence[EpochObservation],
                       mask: NDArray[np.bool_]) -> Luminaires | None:
    """The epochs' emitting discs padded as their LEDs (point sources where an epoch has none,
    and on padding), or ``None`` when every epoch has point sources."""
    table = epochs if isinstance(epochs, EpochTable) else None
    point_sources = (table.luminaires is None if table is not None
                     else all(epoch.luminaires is None for epoch in epochs))
    if point_sources:
        return None
    radii = np.zeros(mask.shape)
    normals = np.zeros((*mask.shape, 3))
    normals[..., 2] = -1.0
    if table is not None:
        radii[mask] = table.luminaires.radii[table.rows]
        normals[mask] = table.luminaires.normals[table.rows]
        return Luminaires(radii, normals)
    for row, epoch in enumerate(epochs):
        if epoch.luminaires is not None:
            radii[row, :len(epoch)] = epoch.luminaires.radii
            normals[row, :len(epoch)] = epoch.luminaires.normals
    return Luminaires(radii, normals)


def take_rows(padded: PaddedEpochs, rows: NDArray[np.int64], count: int) -> PaddedEpochs:
    """The epochs ``rows`` of a batch of ``count`` (the batch itself when it is all of them)."""
    if rows.size == count:
        return padded
    def take(values):
        return None if values is None else values[rows]

    return PaddedEpochs(*(take(getattr(padded, name)) for name in
                          ("led_positions", "t", "whiteners", "image", "mask", "sigma_whiteners")),
                        None if padded.luminaires is None else padded.luminaires.subset(rows))
