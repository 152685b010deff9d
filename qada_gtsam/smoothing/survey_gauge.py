"""How well the survey fixes each similarity direction of the LED map (its gauge).

Bearings fix a map only up to a similarity (translation, rotation, scale): without pose priors
the LEDs' survey priors hold those seven directions, and with a few tight control points among
loosely surveyed LEDs, those points hold most of them. :func:`gauge_modes` reports, per direction,
the posterior std, the priors' std and the floor they set, and which LEDs hold it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.linalg
from numpy.typing import NDArray


@dataclass(frozen=True)
class GaugeMode:
    """How well one similarity direction of the LED map is fixed (m; for rotation and scale, the
    RMS LED displacement of one std).

    ``posterior_std`` and ``prior_std`` are the std of the direction's least-squares coefficient
    in the LEDs' posterior and in their priors alone; ``floor_std`` is the std at which the priors
    hold the direction once the data fix the map's shape (``1 / sqrt(g^T Lambda g)``, the
    priors' information along it: the best a survey can do there without other information;
    equal to ``prior_std`` when every LED has the same isotropic prior, far below it with a few
    tight control points). ``holders`` are the LEDs that give half of the priors' information
    along the direction when they are few (at most a quarter of the LEDs; control points), as
    ``(led id, share)``; empty when it is spread over the map.
    """

    name: str
    posterior_std: float
    prior_std: float
    floor_std: float | None = None
    holders: tuple[tuple[int, float], ...] = ()

    @property
    def held_by_priors(self) -> bool:
        """The data add less than 10% to the priors' information in this direction."""
        floor = self.prior_std if self.floor_std is None else self.floor_std
        return self.posterior_std > 0.95 * floor

    def to_dict(self) -> dict:
        return {"name": self.name, "posterior_std_m": self.posterior_std,
                "prior_std_m": self.prior_std, "floor_std_m": self.floor_std,
                "held_by_priors": self.held_by_priors,
                "held_by_leds": [{"id": led_id, "share": share} for led_id, share in self.holders]}


def gauge_modes(centred: NDArray[np.float64], posterior: NDArray[np.float64],
                 prior: NDArray[np.float64],
                 led_ids: Sequence[int] | None = None) -> list[GaugeMode]:
    """Posterior, prior and floor std (:class:`GaugeMode`) along the seven similarity directions
    of LEDs ``centred`` (M, 3, about their centroid), normalized to an RMS displacement of 1 m per
    LED; ``posterior`` and ``prior`` (3M, 3M) are the LEDs' covariances (the priors' block
    diagonal), ``led_ids`` (M,) name the LEDs that hold a direction."""
    count = centred.shape[0]
    blocks = np.array([prior[3 * m:3 * m + 3, 3 * m:3 * m + 3] for m in range(count)])
    information = np.linalg.inv(blocks)  # the priors' (M, 3, 3)
    result = []
    names, basis = _similarity_basis(centred)
    for name, column in zip(names, basis.T, strict=True):
        g = column * np.sqrt(count)  # one unit moves the LEDs by 1 m RMS
        direction = g.reshape(count, 3)
        per_led = np.einsum("mi,mij,mj->m", direction, information, direction)
        result.append(GaugeMode(name, float(np.sqrt(g @ posterior @ g) / count),
                                float(np.sqrt(g @ prior @ g) / count),
                                float(1.0 / np.sqrt(per_led.sum())),
                                _holders(direction, information, led_ids)))
    return result


#: A direction of the LED map is left to the priors where the log adds less than this fraction
#: to their information (:func:`weak_directions`).
WEAK_INFORMATION_GAIN = 0.1


@dataclass(frozen=True)
class WeakDirection:
    """A direction of the LED map the log leaves to the priors (:func:`weak_directions`).

    ``information_ratio`` is the posterior information along it over the priors' (1: the log
    adds nothing); ``posterior_rms_m`` the RMS LED displacement of one posterior std along it
    (m); ``similarity_share`` the share of it that a similarity of the map explains and
    ``closest_mode`` the similarity direction it is most like; ``holders`` as
    :class:`GaugeMode`'s.
    """

    information_ratio: float
    posterior_rms_m: float
    similarity_share: float
    closest_mode: str
    holders: tuple[tuple[int, float], ...] = ()

    def to_dict(self) -> dict:
        return {"information_ratio": self.information_ratio,
                "posterior_rms_m": self.posterior_rms_m,
                "similarity_share": self.similarity_share, "closest_mode": self.closest_mode,
                "held_by_leds": [{"id": led_id, "share": share} for led_id, share in self.holders]}


def _similarity_basis(centred: NDArray[np.float64]) -> tuple[list[str], NDArray[np.float64]]:
    """The seven similarity directions' names and their orthonormal-per-mode columns (3M, 7)."""
    count = centred.shape[0]
    names, columns = [], []
    for axis, name in enumerate("xyz"):
        direction = np.zeros((count, 3))
        direction[:, axis] = 1.0
        names.append(f"translation {name}")
        columns.append(direction.reshape(-1))
    for axis, name in enumerate("xyz"):
        names.append(f"rotation about {name}")
        columns.append(np.cross(np.eye(3)[axis], centred).reshape(-1))
    names.append("scale")
    columns.append(centred.reshape(-1))
    basis = np.stack(columns, axis=1)
    norms = np.linalg.norm(basis, axis=0)
    keep = norms > 1e-12
    return [n for n, k in zip(names, keep, strict=True) if k], basis[:, keep] / norms[keep]


def _holders(direction: NDArray[np.float64], information: NDArray[np.float64],
             led_ids: Sequence[int] | None) -> tuple[tuple[int, float], ...]:
    """The few LEDs (at most a quarter) giving half of the priors' information along
    ``direction`` (M, 3), with their shares; empty when it is spread over the map."""
    if led_ids is None:
        return ()
    per_led = np.einsum("mi,mij,mj->m", direction, information, direction)
    order = np.argsort(per_led)[::-1]
    share = per_led[order] / per_led.sum()
    needed = int(np.searchsorted(np.cumsum(share), 0.5)) + 1
    if needed > direction.shape[0] // 4:
        return ()
    return tuple((int(led_ids[m]), float(s))
                 for m, s in zip(order[:needed], share[:needed], strict=True))


def weak_directions(centred: NDArray[np.float64], posterior: NDArray[np.float64],
                    prior: NDArray[np.float64], led_ids: Sequence[int] | None = None,
                    gain: float = WEAK_INFORMATION_GAIN) -> list[WeakDirection]:
    """The eigen-directions of the LED map the log leaves to the priors: the generalized
    eigenvectors ``S v = lambda Lambda v`` of the posterior information ``S`` (the inverse of
    ``posterior``, (3M, 3M)) and the priors' ``Lambda`` (the inverse of ``prior``) with
    ``lambda < 1 + gain``, weakest first; ``centred`` (M, 3) are the LEDs about their centroid."""
    count = centred.shape[0]
    information = np.linalg.inv(posterior)
    prior_information = np.linalg.inv(prior)
    ratios, vectors = scipy.linalg.eigh(0.5 * (information + information.T),
                                        0.5 * (prior_information + prior_information.T))
    names, basis = _similarity_basis(centred)
    orthonormal, _ = np.linalg.qr(basis)  # the similarities' subspace, for the share
    blocks = prior_information.reshape(count, 3, count, 3)[np.arange(count), :, np.arange(count)]
    weak = []
    for ratio, vector in zip(ratios, vectors.T, strict=True):
        if ratio >= 1.0 + gain:
            break
        unit = vector / np.linalg.norm(vector)
        coefficients = basis.T @ unit
        weak.append(WeakDirection(float(ratio),
                                  float(np.linalg.norm(vector) / np.sqrt(count * ratio)),
                                  float(np.sum((orthonormal.T @ unit) ** 2)),
                                  names[int(np.argmax(np.abs(coefficients)))],
                                  _holders(unit.reshape(count, 3), blocks, led_ids)))
    return weak


def gauge_report(positions: NDArray[np.float64], led_covariance: NDArray[np.float64],
                 survey_covariances: NDArray[np.float64], led_ids: Sequence[int],
                 with_gauge: bool = True) -> tuple[list[GaugeMode], list[WeakDirection]]:
    """What a survey (or its bound) reports of its map: :func:`gauge_modes` (unless
    ``with_gauge`` is false: pose priors fix the gauge) and :func:`weak_directions` of the LEDs
    at ``positions`` (M, 3), m, with their joint posterior ``led_covariance`` (3M, 3M) and their
    survey's ``survey_covariances`` (M, 3, 3), m^2; none for fewer than 3 LEDs."""
    if positions.shape[0] < 3:
        return [], []
    centred = positions - positions.mean(axis=0)
    prior = scipy.linalg.block_diag(*survey_covariances)
    gauge = gauge_modes(centred, led_covariance, prior, led_ids) if with_gauge else []
    return gauge, weak_directions(centred, led_covariance, prior, led_ids)
