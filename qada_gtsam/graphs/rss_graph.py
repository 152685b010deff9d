"""Graphs on the raw RSS (:mod:`qada_gtsam.factors.rss`): which variables an RSS estimate has,
their start values, priors, and what is read back (gains, Lambertian orders, covariances).

The LED gains ``kappa_j = Rp Pt_j`` are shared by every epoch of a graph: across several poses
they are determined without knowing any LED's power, and the RSS sum they scale then informs the
pose and the intrinsics (the normalized differences discard it). Gains start from the linear
least-squares fit ``kappa_j = sum y.h / sum h.h`` at the start poses.
"""

from __future__ import annotations

from collections.abc import Collection, Sequence
from dataclasses import dataclass
from enum import StrEnum

import gtsam
import numpy as np
from numpy.typing import NDArray

from qada_gtsam.config import LedMap, ReceiverSpec
from qada_gtsam.epoch import EpochObservation
from qada_gtsam.factors.normdiff import Robust
from qada_gtsam.factors.rss import RssKeys, RssModel, gain_key, order_key, rss_factor
from qada_gtsam.graphs.solver import SolveReport, levenberg_marquardt
from qada_gtsam.model.channel import channel_gain_jacobians, led_gains


class Measurement(StrEnum):
    """What an estimator uses of each quad-tuple."""

    NORMDIFF = "normdiff"
    RSS = "rss"


def parse_choice(kind: type[StrEnum], value: str, option: str) -> StrEnum:
    """``kind(value)``, or a ``ValueError`` that names the option and its choices."""
    try:
        return kind(value)
    except ValueError:
        raise ValueError(f"{option} must be one of {[member.value for member in kind]}, "
                         f"got {value!r}") from None


class OrderMode(StrEnum):
    """How the Lambertian order enters an RSS estimate."""

    FIXED = "fixed"
    SHARED = "shared"
    PER_LED = "per-led"


@dataclass(frozen=True)
class RssSettings:
    """Options of the RSS measurement.

    Attributes
    ----------
    power_sigma : float
        ``sigma_kappa`` assumed for the per-epoch power fluctuation around each LED's gain
        (relative; 0: the gains are constant). Needs the noise level.
    lambertian_order : {"fixed", "shared", "per-led"}
        The map's orders, one order variable for all LEDs, or one per LED.
    gain_prior : float, optional
        Relative std of a prior on each gain around the map's ``Rp Pt`` (needs ``power_w`` for
        every LED); ``None``: gains free (no power knowledge at all).
    robust : Robust
        Per-LED m-estimator on the whitened quad-tuple residual.
    """

    power_sigma: float = 0.0
    lambertian_order: OrderMode = OrderMode.FIXED
    gain_prior: float | None = None
    robust: Robust = Robust.NONE

    def __post_init__(self) -> None:
        object.__setattr__(self, "lambertian_order",
                           parse_choice(OrderMode, self.lambertian_order, "--lambertian-order"))
        object.__setattr__(self, "robust", Robust(self.robust))
        if self.power_sigma < 0:
            raise ValueError(f"the modelled power fluctuation must be >= 0, got {self.power_sigma}")
        if self.gain_prior is not None and not self.gain_prior > 0:
            raise ValueError(f"--gain-prior must be a positive relative std, got {self.gain_prior}")

    def to_dict(self) -> dict:
        return {"power_sigma": self.power_sigma, "lambertian_order": str(self.lambertian_order),
                "gain_prior": self.gain_prior, "robust": str(self.robust)}


@dataclass(frozen=True)
class GainEstimate:
    """Estimated LED gains and (optionally) Lambertian orders.

    Attributes
    ----------
    led_ids : ndarray of int, shape (M,)
    gains : ndarray, shape (M,)
        ``kappa = Rp Pt`` in the RSS unit (A with a responsivity in A/W and powers in W).
    relative_std : ndarray, shape (M,)
        Marginal std of ``ln(kappa)`` (relative std of the gain); NaN when not computed.
    lambertian_orders : dict, optional
        ``{"shared": gamma}`` or ``{led_id: gamma}``; with their stds in ``order_std``.
    order_std : dict, optional
    """

    led_ids: NDArray[np.int64]
    gains: NDArray[np.float64]
    relative_std: NDArray[np.float64]
    lambertian_orders: dict | None = None
    order_std: dict | None = None

    def to_dict(self) -> dict:
        out = {"led_ids": self.led_ids.tolist(), "gains": self.gains.tolist(),
               "relative_std": self.relative_std.tolist()}
        if self.lambertian_orders is not None:
            out["lambertian_orders"] = {str(k): float(v) for k, v in self.lambertian_orders.items()}
            out["lambertian_order_std"] = {str(k): float(v) for k, v in self.order_std.items()}
        return out


class RssVariables:
    """The gain and order variables of an RSS graph and the factors that use them.

    Parameters
    ----------
    settings : RssSettings
    receiver : ReceiverSpec
    led_map : LedMap, optional
        Needed for ``gain_prior`` (the map's powers). Gains known exactly are a tight prior.
    """

    def __init__(self, settings: RssSettings, receiver: ReceiverSpec, *,
                 led_map: LedMap | None = None) -> None:
        self.settings = settings
        self.receiver = receiver
        self.map_gains: dict[int, float] = {}
        if settings.gain_prior is not None:
            if led_map is None or np.any(~np.isfinite(led_map.powers_w)):
                raise ValueError("a gain prior needs power_w for every LED of the map; without "
                                 "it leave the gains free (no --gain-prior)")
            self.map_gains = dict(zip(led_map.ids.tolist(), led_gains(led_map, receiver),
                                      strict=True))

    def order_keys(self, epoch: EpochObservation) -> list[int] | None:
        """The order key of each LED of ``epoch`` (``None`` with fixed orders)."""
        mode = self.settings.lambertian_order
        if mode is OrderMode.FIXED:
            return None
        if mode is OrderMode.SHARED:
            return [order_key()] * len(epoch)
        return [order_key(led) for led in epoch.led_ids]

    def factor(self, epoch: EpochObservation, pose: int, *, intrinsics_key: int | None = None,
               intrinsics: NDArray[np.float64] | None = None) -> gtsam.CustomFactor:
        """The RSS factor of ``epoch`` on pose key ``pose`` and the intrinsics key or values."""
        model = RssModel(epoch, self.receiver, self.settings.power_sigma, self.settings.robust)
        return rss_factor(model, RssKeys(pose, intrinsics_key, intrinsics,
                                         gains=[gain_key(led) for led in epoch.led_ids],
                                         orders=self.order_keys(epoch)))

    def new_variables(self, epochs: Sequence[EpochObservation], poses: Sequence[gtsam.Pose3],
                      k: NDArray[np.float64], existing: gtsam.Values | Collection[int] = ()
                      ) -> tuple[gtsam.Values, gtsam.NonlinearFactorGraph]:
        """Start values of the gain and order variables ``epochs`` use and ``existing`` (values,
        or a collection of keys) lacks, and the gain priors that go with them.

        Gains start from the linear fit at ``poses`` (one per epoch) with the assumed orders;
        orders from the map's (the mean of the epochs' LEDs for a shared order).
        """
        values, priors = gtsam.Values(), gtsam.NonlinearFactorGraph()
        known = ({int(key) for key in existing.keys()} if isinstance(existing, gtsam.Values)
                 else set(existing))
        for key, order in self._order_starts(epochs).items():
            if key not in known:
                values.insert(key, np.array([order]))
        fits = initial_gains(epochs, poses, k, self.receiver)
        for led, gain in fits.items():
            key = gain_key(led)
            if key in known:
                continue
            values.insert(key, np.array([np.log(gain)]))
            if self.settings.gain_prior is not None:
                priors.add(gtsam.PriorFactorVector(
                    key, np.array([np.log(self.map_gains[led])]),
                    gtsam.noiseModel.Isotropic.Sigma(1, self.settings.gain_prior)))
        return values, priors

    def _order_starts(self, epochs: Sequence[EpochObservation]) -> dict[int, float]:
        starts: dict[int, list[float]] = {}
        for epoch in epochs:
            keys = self.order_keys(epoch)
            if keys is None or epoch.raw is None:
                continue
            for key, order in zip(keys, epoch.raw.lambertian_orders, strict=True):
                starts.setdefault(key, []).append(float(order))
        return {key: float(np.mean(orders)) for key, orders in starts.items()}

    def read(self, values: gtsam.Values, led_ids: Sequence[int],
             marginals: gtsam.Marginals | None, variance_factor: float = 1.0) -> GainEstimate:
        """The gains of ``led_ids`` (and orders) at ``values`` with marginal stds when given."""
        ids = np.array(sorted({int(led) for led in led_ids}), dtype=np.int64)

        def std(key: int) -> float:
            if marginals is None:
                return float("nan")
            return float(np.sqrt(variance_factor * marginals.marginalCovariance(key)[0, 0]))

        gains = np.array([np.exp(values.atVector(gain_key(led))[0]) for led in ids])
        relative = np.array([std(gain_key(led)) for led in ids])
        mode = self.settings.lambertian_order
        if mode is OrderMode.FIXED:
            return GainEstimate(ids, gains, relative)
        keys = ({"shared": order_key()} if mode is OrderMode.SHARED
                else {int(led): order_key(led) for led in ids})
        return GainEstimate(ids, gains, relative,
                            {name: float(values.atVector(key)[0]) for name, key in keys.items()},
                            {name: std(key) for name, key in keys.items()})


def noise_std_estimate(epochs: Sequence[EpochObservation],
                       normdiff_variance_factor: float) -> float | None:
    """``sigma_eta`` for epochs of unknown noise level (``None`` when it is known).

    Their relative SNR was computed with ``sigma_eta = 1`` in the RSS unit, so the a-posteriori
    variance factor of a normalized-difference fit to them estimates ``sigma_eta^2``; with it
    (:meth:`~qada_gtsam.epoch.EpochObservation.with_noise_std`) the factors weigh against
    priors (gains, motion) at the right scale, as DESIGN section 2 asks of anything that depends
    on the absolute scale.
    """
    if all(epoch.raw is None or epoch.raw.noise_std is not None for epoch in epochs):
        return None
    if not (np.isfinite(normdiff_variance_factor) and normdiff_variance_factor > 0):
        raise ValueError("the noise level is unknown and the normalized-difference fit gave no "
                         "usable variance factor to estimate it: state noise_std in the "
                         "receiver file")
    return float(np.sqrt(normdiff_variance_factor))


def initial_gains(epochs: Sequence[EpochObservation], poses: Sequence[gtsam.Pose3],
                  k: NDArray[np.float64], receiver: ReceiverSpec) -> dict[int, float]:
    """Linear least-squares gain of every LED seen: ``sum_e y.h / sum_e h.h`` (A).

    LEDs whose predicted channel gain vanishes at every start pose fall back to the ratio of
    RSS sums to the largest channel gain seen in the epoch (a rough but positive start).
    """
    numerator: dict[int, float] = {}
    denominator: dict[int, float] = {}
    for epoch, pose in zip(epochs, poses, strict=True):
        if len(epoch) == 0:
            continue
        h = channel_gain_jacobians(pose.rotation().matrix(), np.asarray(pose.translation()),
                                   epoch.led_map(), k, receiver).h
        y = epoch.raw.rss
        fallback = np.max(h.sum(-1)) or 1.0
        for led, y_led, h_led in zip(epoch.led_ids.tolist(), y, h, strict=True):
            if not h_led.any():
                h_led = np.full(4, fallback / 4.0)
            numerator[led] = numerator.get(led, 0.0) + float(y_led @ h_led)
            denominator[led] = denominator.get(led, 0.0) + float(h_led @ h_led)
    return {led: max(numerator[led] / denominator[led], 1e-300) for led in numerator}


@dataclass(frozen=True)
class RssSolution:
    """An RSS graph solved: the solver's report, the variance factor, the marginals (None if
    GTSAM found the system indeterminate)."""

    report: SolveReport
    variance_factor: float
    marginals: gtsam.Marginals | None


def solve_rss_graph(variables: RssVariables, graph: gtsam.NonlinearFactorGraph,
                    values: gtsam.Values, epochs: Sequence[EpochObservation],
                    poses: Sequence[gtsam.Pose3], k: NDArray[np.float64],
                    max_iterations: int) -> RssSolution:
    """Add the gain and order variables (started at ``poses``, ``k``) and their priors to a graph
    of RSS factors, solve it, and compute what the covariances need."""
    new_values, priors = variables.new_variables(epochs, poses, k, values)
    values = gtsam.Values(values)
    values.insert(new_values)
    graph = gtsam.NonlinearFactorGraph(graph)
    graph.push_back(priors)
    report = levenberg_marquardt(graph, values, max_iterations=max_iterations)
    noise_known = all(epoch.raw.noise_std is not None for epoch in epochs if epoch.raw is not None)
    return RssSolution(report, variance_factor_of(graph, report.values, noise_known),
                       marginals_of(graph, report.values))


def variance_factor_of(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values,
                       noise_known: bool) -> float:
    """A-posteriori variance factor ``2 cost / (m - n)`` (1 when the noise level is known)."""
    if noise_known:
        return 1.0
    rows = sum(graph.at(index).dim() for index in range(graph.size()))
    redundancy = rows - values.dim()
    return float(2.0 * graph.error(values) / redundancy) if redundancy > 0 else 1.0


def marginals_of(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values) -> gtsam.Marginals | None:
    """Marginals from one linearization (None if GTSAM finds the system indeterminate)."""
    try:
        return gtsam.Marginals(graph.linearize(values), values)
    except RuntimeError:  # gtsam.IndeterminateSystemException
        return None
