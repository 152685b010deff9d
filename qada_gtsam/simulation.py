"""Simulated QADA observations: RSS quad-tuples per (pose, LED) with the usability of each."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from qada_gtsam.config import LedMap, ReceiverSpec
from qada_gtsam.epoch import EpochObservation
from qada_gtsam.epoch_table import epoch_from_rss
from qada_gtsam.faults import FaultSettings, InjectedFaults, inject_rss_faults
from qada_gtsam.intrinsics import Intrinsics
from qada_gtsam.model.channel import add_rss_noise, channel_gains, channel_geometry, expected_rss
from qada_gtsam.model.observation import received_snr
from qada_gtsam.model.usability import (
    DARK_QUADRANT_NOISE_STDS,
    Usability,
    combine,
    geometric_usability,
    rss_usability,
)


@dataclass(frozen=True)
class AsBuiltTruth:
    """How a simulated receiver and its luminaires differ from the paper's ideal ones.

    Attributes
    ----------
    quadrant_gains : tuple of 4 float
        Relative gains of quadrants 1-4 of the simulated receiver.
    quadrant_gap : float
        Full width of its dead cross, m.
    led_radius : float
        Radius of every luminaire's emitting disc, m (0: point sources).
    """

    quadrant_gains: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    quadrant_gap: float = 0.0
    led_radius: float = 0.0

    def __post_init__(self) -> None:
        gains = np.asarray(self.quadrant_gains, dtype=np.float64)
        if gains.shape != (4,) or not np.all(np.isfinite(gains)) or np.any(gains <= 0.0):
            raise ValueError(f"--quadrant-gains takes four positive gains, got {gains.tolist()}")
        if not (np.isfinite(self.quadrant_gap) and self.quadrant_gap >= 0.0):
            raise ValueError(f"--quadrant-gap must be >= 0 m, got {self.quadrant_gap}")
        if not (np.isfinite(self.led_radius) and self.led_radius >= 0.0):
            raise ValueError(f"--led-radius must be >= 0 m, got {self.led_radius}")
        object.__setattr__(self, "quadrant_gains", tuple(float(g) for g in gains))

    def receiver_intrinsics(self, intrinsics: Intrinsics) -> Intrinsics:
        """``intrinsics`` (km, h) with this build's gains and dead cross."""
        return intrinsics.with_build(self.quadrant_gains, self.quadrant_gap)

    def luminaires(self, led_map: LedMap) -> LedMap:
        """``led_map`` with this build's luminaire radius (unchanged when 0)."""
        return led_map.with_radii(self.led_radius) if self.led_radius > 0.0 else led_map

    def to_dict(self) -> dict:
        return {"quadrant_gains": list(self.quadrant_gains), "quadrant_gap": self.quadrant_gap,
                "led_radius": self.led_radius}


@dataclass(frozen=True)
class SimulatedObservations:
    """Observations of ``P`` poses of ``N`` LEDs.

    Attributes
    ----------
    rss : ndarray, shape (P, N, 4)
        Noisy quadrant RSS, A.
    mean_rss : ndarray, shape (P, N, 4)
        Noiseless RSS ``g``, A.
    spots : ndarray, shape (P, N, 2)
        True spot centres, m (NaN behind the receiver).
    reasons : ndarray of int8, shape (P, N)
        :class:`~qada_gtsam.model.usability.Usability` code per observation (geometry of the true
        pose first, then the RSS rules on the noisy RSS).
    snr : ndarray, shape (P, N)
        Received SNR ``xi`` of each link (linear, from the noiseless RSS sum).
    faults : InjectedFaults or None
        What was injected (``mean_rss`` is then the fault-free RSS).
    """

    rss: NDArray[np.float64]
    mean_rss: NDArray[np.float64]
    spots: NDArray[np.float64]
    reasons: NDArray[np.int8]
    snr: NDArray[np.float64]
    faults: InjectedFaults | None = None

    @property
    def usable(self) -> NDArray[np.bool_]:
        """Mask of usable observations, shape (P, N)."""
        return self.reasons == Usability.USABLE


def simulate_observations(world_R_rx: NDArray[np.float64], world_t_rx: NDArray[np.float64],
                          led_map: LedMap, receiver: ReceiverSpec, true_intrinsics: Intrinsics,
                          noise_std: float, rng: np.random.Generator, *,
                          power_sigma: float = 0.0, faults: FaultSettings | None = None,
                          fault_rng: np.random.Generator | None = None) -> SimulatedObservations:
    """Simulate RSS of every LED at every pose (paper eq. 15).

    Parameters
    ----------
    world_R_rx : ndarray, shape (P, 3, 3)
    world_t_rx : ndarray, shape (P, 3)
        True poses, m.
    led_map : LedMap
        LEDs with known powers.
    receiver : ReceiverSpec
        Aperture, QPD, responsivity, noise correlation and thresholds (its intrinsics are ignored).
    true_intrinsics : Intrinsics
        Intrinsics of the simulated receiver.
    noise_std : float
        Per-quadrant noise std ``sigma_eta``, A.
    rng : numpy.random.Generator
    power_sigma : float
        LED power fluctuation ``sigma_kappa`` (0: none).
    faults : FaultSettings, optional
        Reflections, outages and aperture blocking (:mod:`qada_gtsam.faults`), drawn from
        ``fault_rng`` so that the noise draws from ``rng`` are those of the clean run. The
        geometric usability stays that of the true geometry: a reflection or a blocked aperture is
        invisible to it; a dark LED is caught by the RSS rules or not at all.
    fault_rng : numpy.random.Generator, optional
        Required with ``faults``.
    """
    world_R_rx = np.asarray(world_R_rx, dtype=np.float64).reshape(-1, 3, 3)
    world_t_rx = np.asarray(world_t_rx, dtype=np.float64).reshape(-1, 3)
    geometry = channel_geometry(world_R_rx, world_t_rx, led_map, true_intrinsics.model_vector(),
                                receiver.aperture_radius)
    mean = expected_rss(channel_gains(geometry, led_map, receiver), led_map, receiver)
    geometric = geometric_usability(geometry, receiver)
    faulty, injected = mean, None
    if faults is not None and faults.rss_faults().active:
        if fault_rng is None:
            raise ValueError("faults need their own generator (fault_rng)")
        faulty, injected = inject_rss_faults(mean, geometry.spots, geometric == Usability.USABLE,
                                             receiver.aperture_radius, faults, fault_rng)
    rss = add_rss_noise(faulty, noise_std, receiver.noise_correlation, rng,
                        power_sigma=power_sigma)
    reasons = combine(geometric, rss_usability(rss, receiver))
    if injected is not None:  # an LED in outage reports noise; the importer's dark-quadrant rule
        dark = injected.dark & np.any(rss < DARK_QUADRANT_NOISE_STDS * noise_std, axis=-1)
        reasons[dark & (reasons == Usability.USABLE)] = Usability.DARK_QUADRANT
    snr = received_snr(faulty.sum(axis=-1), noise_std, receiver.noise_correlation)
    return SimulatedObservations(rss, mean, geometry.spots, reasons, snr, injected)


def simulated_epochs(observations: SimulatedObservations, led_map: LedMap, receiver: ReceiverSpec,
                     noise_std: float | None) -> list[EpochObservation]:
    """One :class:`~qada_gtsam.epoch.EpochObservation` per simulated pose.

    The simulator's reasons (geometry of the true pose and RSS rules) decide usability;
    ``noise_std`` makes the SNR absolute (``None``: relative, as for a log of unknown noise level).
    """
    return [epoch_from_rss(led_map, observations.rss[index], receiver,
                           extra_reasons=observations.reasons[index], noise_std=noise_std)[0]
            for index in range(observations.rss.shape[0])]


def apply_outages(epochs: list[EpochObservation], stamps_ns: NDArray[np.int64],
                  rng: np.random.Generator, *, dropout_fraction: float = 0.0,
                  blackout_s: tuple[float, float] | None = None,
                  blackout_keep: int = 2) -> tuple[list[EpochObservation], dict[str, int]]:
    """Remove observations as a real log loses them, and count what was removed.

    Parameters
    ----------
    epochs : list of EpochObservation
    stamps_ns : ndarray of int64, shape (K,)
    rng : numpy.random.Generator
    dropout_fraction : float
        Probability that any (epoch, LED) observation is lost, independently.
    blackout_s : (start, end), optional
        Seconds from the first stamp during which at most ``blackout_keep`` LEDs remain (the
        strongest by SNR): a stretch with fewer than 3 usable LEDs.
    blackout_keep : int

    Returns
    -------
    epochs : list of EpochObservation
    removed : dict
        ``{"dropout": n, "blackout": n}`` observations removed.
    """
    if not 0.0 <= dropout_fraction < 1.0:
        raise ValueError(f"dropout_fraction must lie in [0, 1), got {dropout_fraction}")
    seconds = (np.asarray(stamps_ns) - stamps_ns[0]) * 1e-9
    removed = {"dropout": 0, "blackout": 0}
    out = []
    for epoch, second in zip(epochs, seconds, strict=True):
        keep = rng.uniform(size=len(epoch)) >= dropout_fraction
        removed["dropout"] += int(np.count_nonzero(~keep))
        epoch = epoch.subset(np.flatnonzero(keep))
        if blackout_s is not None and blackout_s[0] <= second < blackout_s[1]:
            strongest = np.argsort(epoch.snr)[::-1][:blackout_keep]
            removed["blackout"] += len(epoch) - strongest.size
            epoch = epoch.subset(np.sort(strongest))
        out.append(epoch)
    return out, removed
