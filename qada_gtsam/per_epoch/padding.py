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
from qada_gtsam.factors.normdiff import Weighting
from qada_gtsam.model.observation import normdiff_whitener
from qada_gtsam.model.spot_model import Luminaires, spot_from_differences


@dataclass(frozen=True)
class PaddedEpochs:
    """Epochs padded to the largest LED count; padded rows have zero weight (``mask`` false)."""

    led_positions: NDArray[np.float64]  # (B, N, 3)
    t: NDArray[np.float64]  # (B, N, 2)
    whiteners: NDArray[np.float64]  # (B, N, 2, 2), the weighting's; zero on padding
    image: NDArray[np.float64]  # (B, N, 2) normalized image points
    mask: NDArray[np.bool_]  # (B, N)
    sigma_whiteners: NDArray[np.float64]  # (B, N, 2, 2), eq. 20's W_j whatever the weighting
    luminaires: Luminaires | None = None  # (B, N) discs (radius 0 on padding), or point sources

    @property
    def sizes(self) -> NDArray[np.int64]:
        """LEDs per epoch, shape (B,)."""
        return self.mask.sum(axis=1)


def led_counts(epochs: Sequence[EpochObservation]) -> NDArray[np.int64]:
    """LEDs of each epoch, shape (B,), read from the epochs' arrays once."""
    return np.fromiter((epoch.led_ids.size for epoch in epochs), dtype=np.int64,
                       count=len(epochs))


def pad_epochs(epochs: Sequence[EpochObservation], k: NDArray[np.float64], receiver: ReceiverSpec,
               weighting: Weighting,
               weights_mu: Sequence[NDArray[np.float64] | None] | None = None) -> PaddedEpochs:
    """The epochs padded to one LED count, with their whiteners: eq. 20's ``Sigma`` at the
    measured ``t``, or at ``weights_mu`` where given (one (N_i, 2) array or ``None`` per epoch:
    a reference that does not depend on the epoch's noise,
    :func:`~qada_gtsam.assessment.dark_rule.weights_mu_at`)."""
    count = len(epochs)
    sizes = led_counts(epochs)
    width = max(1, int(sizes.max(initial=0)))
    mask = np.arange(width) < sizes[:, None]
    positions = np.zeros((count, width, 3))
    positions[..., 2] = 1.0
    t, image = np.zeros((count, width, 2)), np.zeros((count, width, 2))
    whiteners = np.zeros((count, width, 2, 2))
    sigma_whiteners = np.zeros((count, width, 2, 2))
    if sizes.sum():
        kept = [e for e, size in zip(epochs, sizes, strict=True) if size]
        flat_t = np.concatenate([e.t for e in kept])
        positions[mask] = np.concatenate([e.led_positions for e in kept])
        t[mask] = flat_t
        image[mask] = (k[:2] - spot_from_differences(flat_t, k, receiver.aperture_radius)) / k[2]
        at = flat_t
        if weights_mu is not None:
            at = np.concatenate([e.t if mu is None else mu
                                 for e, mu, size in zip(epochs, weights_mu, sizes, strict=True)
                                 if size])
        sigma_whiteners[mask] = normdiff_whitener(at, np.concatenate([e.snr for e in kept]),
                                                  receiver.noise_correlation)
        if weighting is Weighting.SIGMA:  # one array (no copy: nothing writes into them)
            whiteners = sigma_whiteners
        else:
            whiteners[mask] = np.eye(2)
        padding = ~mask & (sizes[:, None] > 0)  # a copy of the epoch's first LED, weight 0
        positions[padding] = np.broadcast_to(positions[:, :1], positions.shape)[padding]
    return PaddedEpochs(positions, t, whiteners, image, mask, sigma_whiteners,
                        _padded_luminaires(epochs, mask))


def _padded_luminaires(epochs: Sequence[EpochObservation],
                       mask: NDArray[np.bool_]) -> Luminaires | None:
    """The epochs' emitting discs padded as their LEDs (point sources where an epoch has none,
    and on padding), or ``None`` when every epoch has point sources."""
    if all(epoch.luminaires is None for epoch in epochs):
        return None
    radii = np.zeros(mask.shape)
    normals = np.zeros((*mask.shape, 3))
    normals[..., 2] = -1.0
    for row, epoch in enumerate(epochs):
        if epoch.luminaires is not None:
            radii[row, :len(epoch)] = epoch.luminaires.radii
            normals[row, :len(epoch)] = epoch.luminaires.normals
    return Luminaires(radii, normals)


def take_rows(padded: PaddedEpochs, rows: NDArray[np.int64], count: int) -> PaddedEpochs:
    """The epochs ``rows`` of a batch of ``count`` (the batch itself when it is all of them)."""
    if rows.size == count:
        return padded
    return PaddedEpochs(*(getattr(padded, name)[rows] for name in
                          ("led_positions", "t", "whiteners", "image", "mask", "sigma_whiteners")),
                        None if padded.luminaires is None else padded.luminaires.subset(rows))
