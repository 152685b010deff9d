"""An unknown noise level estimated from a log, for the estimators in which priors (motion,
LED gains) weigh against the observations at the absolute scale.

A log without ``noise_std`` has relative SNRs (computed with ``sigma_eta = 1`` in the RSS unit,
DESIGN section 2). Per-epoch estimates and the bench calibration are scale-free (their
covariances take the a-posteriori variance factor), but a motion prior has physical units: the
smoother, the online trackers and the EKF would follow it and all but ignore the light (seen:
30 cm against 3.3 cm on the office circle at 1 W). They first give such epochs an estimated level,
the median variance factor of per-epoch normalized-difference fits
(:func:`~qada_gtsam.graphs.rss_graph.noise_std_estimate`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from qada_gtsam.config import ReceiverSpec
from qada_gtsam.epoch import EpochObservation
from qada_gtsam.epoch_table import EpochTable
from qada_gtsam.graphs.rss_graph import noise_std_estimate
from qada_gtsam.intrinsics import Intrinsics
from qada_gtsam.per_epoch.estimate import estimate_poses

#: Epochs whose per-epoch fits estimate the level.
NOISE_SAMPLE_EPOCHS = 40
#: Fewest usable LEDs of an epoch that enters the estimate (some redundancy over the pose).
MIN_SAMPLE_LEDS = 5


def absolute_epochs(epochs: Sequence[EpochObservation], receiver: ReceiverSpec,
                    k: NDArray[np.float64], *, causal: bool = False) -> Sequence[EpochObservation]:
    """The epochs with an absolute noise level: unchanged when they have one, else rescaled by
    the level estimated from up to :data:`NOISE_SAMPLE_EPOCHS` epochs with at least
    :data:`MIN_SAMPLE_LEDS` LEDs, spread over the log, or with ``causal`` the first ones (a
    streaming tracker's warm-up)."""
    if isinstance(epochs, EpochTable):
        if epochs.noise_known:
            return epochs
        return epochs.with_noise_std(estimated_noise_std(epochs, receiver, k, causal=causal))
    if all(epoch.noise_known for epoch in epochs):
        return list(epochs)
    noise_std = estimated_noise_std(epochs, receiver, k, causal=causal)
    return [epoch.with_noise_std(noise_std) for epoch in epochs]


def estimated_noise_std(epochs: Sequence[EpochObservation], receiver: ReceiverSpec,
                        k: NDArray[np.float64], *, causal: bool = False) -> float | None:
    """The level :func:`absolute_epochs` gives epochs of unknown level: ``sigma_eta`` in the
    RSS unit (``None`` when every epoch's level is known). A streaming tracker calls it once
    :data:`NOISE_SAMPLE_EPOCHS` epochs with :data:`MIN_SAMPLE_LEDS` LEDs have arrived, with
    ``causal`` (the first ones).

    Raises
    ------
    ValueError
        When no per-epoch fit gives a variance factor
        (:func:`~qada_gtsam.graphs.rss_graph.noise_std_estimate`).
    """
    rich = [epoch for epoch in epochs if len(epoch) >= MIN_SAMPLE_LEDS]
    step = 1 if causal else max(1, len(rich) // NOISE_SAMPLE_EPOCHS)
    fits = estimate_poses(rich[::step][:NOISE_SAMPLE_EPOCHS], receiver,
                          intrinsics=Intrinsics.from_vector(k))
    factors = [fit.variance_factor for fit in fits if fit.ok]
    return noise_std_estimate(epochs, float(np.median(factors)) if factors else np.nan)
