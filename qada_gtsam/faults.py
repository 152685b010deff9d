"""Faults a real QADA log meets, injected into simulated RSS: the inputs of the robustness study.

Every fault is drawn from its own generator (:func:`fault_generator`), so a faulty run and its
clean reference share the quadrant noise draw by draw (common random numbers) and a difference
between them is the fault's, not the Monte Carlo noise's.

- **Outage** (``outage_fraction``): that fraction of the LEDs (drawn per run) goes dark from
  ``outage_start`` (fraction of the run) on. The log then holds noise only for them, which the RSS
  usability rules catch (dark quadrant) or which enters with the tiny SNR of noise.
- **Power fluctuation** is not here: it is part of the paper's noise model (``power_sigma`` of
  :func:`~qada_gtsam.simulation.simulate_observations`, Fig. 8).
- **Reflections** (``outlier_fraction``): that fraction of the lit observations is replaced by
  light from a wrong direction: the spot is drawn uniformly in ``|s_x|, |s_y| < 0.8 l`` (all four
  quadrants lit, so no RSS rule can tell) with the same RSS sum.
- **Partial aperture blocking** (``aperture_block``): an opaque straight edge (dirt, a finger, a
  mount) covers that fraction of the aperture's area, on a side drawn per run and fixed in the
  receiver frame. Every spot loses the same circular segment: a systematic bias no per-LED test
  can see (:func:`blocked_overlap_areas`).
- **Timestamp jitter and gaps** (``stamp_jitter_ms``, ``gaps`` x ``gap_s``): logged stamps are the
  sample times plus white noise; gaps are stretches with no message at all (trajectories only).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import numpy as np
from numpy.typing import NDArray

from qada_gtsam.model.aperture import overlap_areas, segment_area

#: Reflected spots are drawn inside ``|s_x|, |s_y| < REFLECTION_EXTENT * l``.
REFLECTION_EXTENT = 0.8
#: Chords of the numerical integral over the blocked segment (area errors about 1e-6 of pi l^2).
_BLOCK_SLICES = 256


@dataclass(frozen=True)
class FaultSettings:
    """Which faults to inject (all off by default); see the module docstring.

    Attributes
    ----------
    outage_fraction : float
        Fraction of the LEDs that go dark, in [0, 1].
    outage_start : float
        When, as a fraction of the run (of the path samples or of the duration), in [0, 1).
    outlier_fraction : float
        Fraction of the lit (epoch, LED) observations replaced by a reflection, in [0, 1).
    aperture_block : float
        Fraction of the aperture area blocked by a straight edge, in [0, 0.5].
    stamp_jitter_ms : float
        Std of the white noise on logged timestamps, ms.
    gaps : int
        Number of gaps (no messages) in a trajectory log.
    gap_s : float
        Length of each gap, s.
    """

    outage_fraction: float = 0.0
    outage_start: float = 0.5
    outlier_fraction: float = 0.0
    aperture_block: float = 0.0
    stamp_jitter_ms: float = 0.0
    gaps: int = 0
    gap_s: float = 1.0

    def __post_init__(self) -> None:
        checks = [(0.0 <= self.outage_fraction <= 1.0, "outage fraction must lie in [0, 1]"),
                  (0.0 <= self.outage_start < 1.0, "outage start must lie in [0, 1)"),
                  (0.0 <= self.outlier_fraction < 1.0, "outlier fraction must lie in [0, 1)"),
                  (0.0 <= self.aperture_block <= 0.5, "aperture block must lie in [0, 0.5]"),
                  (self.stamp_jitter_ms >= 0.0, "stamp jitter must be >= 0 ms"),
                  (self.gaps >= 0 and self.gap_s > 0.0, "need gaps >= 0 and gap length > 0 s")]
        for ok, message in checks:
            if not ok:
                raise ValueError(message)

    @property
    def active(self) -> bool:
        """Whether any fault is injected."""
        return self != FaultSettings(outage_start=self.outage_start, gap_s=self.gap_s)

    def rss_faults(self) -> FaultSettings:
        """Only the faults that change the RSS (not the timestamps)."""
        return replace(self, stamp_jitter_ms=0.0, gaps=0)

    def to_dict(self) -> dict:
        return asdict(self)


def fault_generator(seed: int, trial: int) -> np.random.Generator:
    """The faults' own stream of one trial (independent of the noise streams)."""
    return np.random.default_rng([seed, trial, 2])


def blocking_offset(fraction: float, aperture_radius: float) -> float:
    """Distance from the aperture centre of the edge that blocks ``fraction`` of its area, m."""
    if fraction <= 0.0:
        return aperture_radius
    from scipy.optimize import brentq  # here: scipy.optimize alone costs 0.3 s to import

    area = fraction * np.pi * aperture_radius**2
    return float(brentq(lambda b: segment_area(np.array(b), aperture_radius) - area,
                        -aperture_radius, aperture_radius, xtol=1e-15))


def blocked_overlap_areas(spots: NDArray[np.float64], aperture_radius: float, fraction: float,
                          direction_rad: float) -> NDArray[np.float64]:
    """Quadrant areas of a spot whose aperture has ``fraction`` of its area blocked.

    The aperture loses the segment ``q . n > b`` (``n`` at ``direction_rad`` in the receiver's
    x-y plane, ``b`` from :func:`blocking_offset`); the lit region is the rest, translated to the
    spot centre. Exact areas (eq. 10) minus the blocked segment's share of each quadrant, which is
    integrated over chords parallel to the edge (each chord's part in a quadrant is exact).

    Parameters
    ----------
    spots : ndarray, shape (..., 2)
        Spot centres, m.
    aperture_radius : float
        ``l``, m.
    fraction : float
        Blocked fraction of the aperture area, in [0, 0.5].
    direction_rad : float
        Direction of the blocked side, rad from the receiver's x axis.

    Returns
    -------
    ndarray, shape (..., 4)
        Areas ``[A1, A2, A3, A4]``, m^2, summing to ``(1 - fraction) pi l^2``.
    """
    areas = overlap_areas(spots, aperture_radius)
    if fraction <= 0.0:
        return areas
    radius = aperture_radius
    offset = blocking_offset(fraction, radius)
    normal = np.array([np.cos(direction_rad), np.sin(direction_rad)])
    along = np.array([-normal[1], normal[0]])
    # Chords at u = l cos(theta) along the normal, half-length l sin(theta), du = l sin(theta):
    # smooth in theta, where it has a square-root end point in u.
    step = np.arccos(np.clip(offset / radius, -1.0, 1.0)) / _BLOCK_SLICES
    theta = step * (np.arange(_BLOCK_SLICES) + 0.5)
    u, half = radius * np.cos(theta), radius * np.sin(theta)
    width = half * step
    spots = np.asarray(spots, dtype=np.float64)
    centre = spots[..., None, :] + u[:, None] * normal  # chord centres, shape (..., S, 2)
    lower, upper = np.broadcast_to(-half, centre.shape[:-1]), np.broadcast_to(half, centre.shape[:-1])
    blocked = []
    for sign_x, sign_y in ((1, 1), (-1, 1), (-1, -1), (1, -1)):
        lo, hi = lower, upper
        for axis, sign in ((0, sign_x), (1, sign_y)):
            lo, hi = _half_line(lo, hi, sign * centre[..., axis], sign * along[axis])
        blocked.append(np.sum(np.clip(hi - lo, 0.0, None) * width, axis=-1))
    return np.clip(areas - np.stack(blocked, axis=-1), 0.0, None)


def _half_line(lo: NDArray[np.float64], hi: NDArray[np.float64], c: NDArray[np.float64],
               d: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Intersect ``[lo, hi]`` with ``{w : c + w d > 0}``."""
    if d > 0:
        return np.maximum(lo, -c / d), hi
    if d < 0:
        return lo, np.minimum(hi, -c / d)
    return lo, np.where(c > 0, hi, lo)


@dataclass(frozen=True)
class InjectedFaults:
    """What was injected into one run: masks of shape (P, N) and the blocked side.

    Attributes
    ----------
    outliers : ndarray of bool, shape (P, N)
        Observations replaced by a reflection.
    dark : ndarray of bool, shape (P, N)
        Observations of LEDs in outage.
    block_direction_rad : float or None
        Side of the blocked aperture edge.
    """

    outliers: NDArray[np.bool_]
    dark: NDArray[np.bool_]
    block_direction_rad: float | None

    def counts(self) -> dict[str, int]:
        return {"reflections": int(self.outliers.sum()), "dark": int(self.dark.sum())}


def inject_rss_faults(mean_rss: NDArray[np.float64], spots: NDArray[np.float64],
                      lit: NDArray[np.bool_], aperture_radius: float, faults: FaultSettings,
                      rng: np.random.Generator) -> tuple[NDArray[np.float64], InjectedFaults]:
    """Apply aperture blocking, reflections and outages to noiseless RSS.

    Parameters
    ----------
    mean_rss : ndarray, shape (P, N, 4)
        Noiseless RSS of ``P`` epochs (in time order) and ``N`` LEDs.
    spots : ndarray, shape (P, N, 2)
        True spot centres, m (NaN where the LED is behind).
    lit : ndarray of bool, shape (P, N)
        Observations whose true geometry is usable (reflections are drawn among them).
    aperture_radius : float
        ``l``, m.
    faults : FaultSettings
    rng : numpy.random.Generator
        The faults' own stream (:func:`fault_generator`).

    Returns
    -------
    rss : ndarray, shape (P, N, 4)
        Noiseless RSS with the faults.
    injected : InjectedFaults
    """
    rss = np.array(mean_rss, dtype=np.float64, copy=True)
    epochs, leds = rss.shape[:2]
    direction = None
    if faults.aperture_block > 0.0:
        direction = float(rng.uniform(0.0, 2.0 * np.pi))
        safe = np.where(lit[..., None], spots, 0.0)
        areas = overlap_areas(safe, aperture_radius)
        blocked = blocked_overlap_areas(safe, aperture_radius, faults.aperture_block, direction)
        ratio = np.divide(blocked, areas, out=np.zeros_like(areas), where=areas > 0)
        rss = np.where(lit[..., None], rss * ratio, rss)
    outliers = lit & (rng.uniform(size=lit.shape) < faults.outlier_fraction)
    if outliers.any():
        extent = REFLECTION_EXTENT * aperture_radius
        wrong = rng.uniform(-extent, extent, size=(int(outliers.sum()), 2))
        share = overlap_areas(wrong, aperture_radius) / (np.pi * aperture_radius**2)
        rss[outliers] = rss[outliers].sum(axis=-1, keepdims=True) * share
    dark = np.zeros((epochs, leds), dtype=bool)
    count = round(faults.outage_fraction * leds)
    if count:
        vanished = rng.choice(leds, size=count, replace=False)
        dark[int(np.ceil(faults.outage_start * epochs)):, vanished] = True
        rss[dark] = 0.0
    return rss, InjectedFaults(outliers, dark, direction)


def logged_stamps(stamps_ns: NDArray[np.int64], faults: FaultSettings, rng: np.random.Generator,
                  *, drop_out_of_order: bool = True
                  ) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
    """Timestamps as a log records them, and which epochs the log holds at all.

    Jitter is added to every stamp; epochs inside a gap (``gaps`` windows of ``gap_s`` placed at
    random in the run) are removed, and with ``drop_out_of_order`` so are epochs whose jittered
    stamp is not after the previous kept one (as the bag importer drops them; a simulated bag
    keeps them for the importer to find).

    Returns
    -------
    stamps_ns : ndarray of int64, shape (K,)
        Logged stamps (meaningful where ``kept``).
    kept : ndarray of bool, shape (K,)
    """
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    jitter = rng.standard_normal(stamps.size) * faults.stamp_jitter_ms * 1e6
    logged = stamps + np.round(jitter).astype(np.int64)
    kept = np.ones(stamps.size, dtype=bool)
    seconds = (stamps - stamps[0]) * 1e-9
    span = seconds[-1] - faults.gap_s
    for start in rng.uniform(0.0, max(span, 0.0), size=faults.gaps):
        kept &= ~((seconds >= start) & (seconds < start + faults.gap_s))
    last = None
    for index in np.flatnonzero(kept) if drop_out_of_order else ():
        if last is not None and logged[index] <= last:
            kept[index] = False
        else:
            last = logged[index]
    return logged, kept
