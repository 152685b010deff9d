"""The per-epoch covariance that covers the likelihood-ratio region, where the Wald ellipsoid does
not.

An epoch of four LEDs at low power determines its pose weakly (a position std of 10-50 cm at
1 W on the office circle) and its cost is far from quadratic over the region its noise allows:
the estimates' errors have heavier tails than ``C = (J^T J)^-1`` claims. Measured on 20 s
office logs at 1 W (8 logs, seed 77, the epoch gate's poses): 0.89 of the epochs inside the
Wald 95% ellipsoid, mean NEES 7.3; with normalized differences drawn from the model's own
Gaussian at the true pose (no dark rule) still 0.91; neither the second-order bias nor the
second-order covariance flags the epochs outside (a correlation of 0.06-0.17 with their NEES).
The likelihood ratio at the truth, ``cost(truth) - cost(estimate)`` with the weights held, is in
the chi-square(6) 95% quantile on 0.94-0.95 of the epochs: the region ``{cost <= cost_min + q}``
is honest where the ellipsoid is not.

So each epoch's region is measured along :data:`PROFILE_DIRECTIONS` directions of the
estimate's whitened tangent ``x`` (``delta = L x``, ``L L^T = C``; the region is the unit-free
``{x : cost(T Exp(L x)) - cost(T) <= q}``): its support point in direction ``u``, the point of
the region farthest along ``u``, maximizes ``u^T x`` on the level ``q``, a profile of the cost
(a slice along ``u`` would leave a curved valley). It is found by Gauss-Newton on
``cost(x) - 2 lambda u^T x`` (stationary where ``J^T r = lambda u``), ``lambda`` rescaled until
the level is ``q`` (for a quadratic cost ``lambda = sqrt(q)`` and the support point is
``sqrt(q) u``). The reported covariance is the one whose ``q`` ellipsoid has the support points'
second moment (:func:`region_covariance`: for a quadratic cost, ``C`` itself), never smaller
than the covariance it starts from in any direction.

Epochs whose cost is quadratic to :data:`QUADRATIC_TOLERANCE` at the ``2 x 6`` points
``+-sqrt(q) e_j`` (most epochs with many LEDs) keep their covariance without the search.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.stats import chi2

from qada_gtsam.config import ReceiverSpec
from qada_gtsam.epoch import EpochObservation
from qada_gtsam.factors.normdiff import Weighting
from qada_gtsam.model.measurement import predict_mu
from qada_gtsam.per_epoch.batched_pose import retract_poses
from qada_gtsam.per_epoch.padding import PaddedEpochs, pad_epochs, take_rows

#: Probability of the region that the covariance's ellipsoid is to cover: the NEES band's.
REGION_PROBABILITY = 0.95
#: Directions of the profile: the whitened tangent's axes, both signs.
PROFILE_DIRECTIONS = 12
#: Largest relative departure of the cost from its quadratic ``|x|^2`` at ``+-sqrt(q) e_j`` for
#: which an epoch keeps its covariance without the search.
QUADRATIC_TOLERANCE = 0.2
#: Gauss-Newton steps per multiplier, and multiplier updates, of the support-point search: on
#: 1 W office epochs the level is then reached to 1% (tests/test_likelihood_region.py).
GAUSS_NEWTON_STEPS = 6
MULTIPLIER_UPDATES = 6
#: Largest Gauss-Newton step, in whitened units (stds of the starting covariance).
MAX_STEP = 2.0
#: Largest rise of the cost, in units of ``q``, at a point the search moves to: the support point
#: is on the level ``q``, and a step that climbs higher may have crossed a ridge into another
#: valley (seen on a 5 W epoch of four LEDs: the straight path rose to 14 q and fell to 8 q).
ACCEPTED_RISE = 1.5
#: Largest support distance, in units of ``sqrt(q)``: a region that reaches it along some
#: direction is unbounded for this purpose (a variance grown a hundredfold is no Gaussian
#: claim), and the caller withholds the epoch.
MAX_SUPPORT = 10.0
#: Forward-difference step of the residuals' Jacobian in whitened units.
DIFFERENCE_STEP = 1e-6
#: Region radius (rad, m) below which an epoch keeps its covariance unsearched: the model's
#: curvature is at millimetres and degrees, and steps of a millionth of a micrometre (a noise-free
#: log's) are below the poses' rounding.
RESOLVED_REGION = 1e-6


@dataclass(frozen=True)
class RegionCovariances:
    """Result of :func:`likelihood_region_covariances` for ``B`` epochs.

    Attributes
    ----------
    covariances : ndarray, shape (B, 6, 6)
        Covering the region (tangent ``[omega, v]``, rad and m).
    growth : ndarray, shape (B,)
        Largest eigenvalue of the new covariance in the whitened coordinates of the old one
        (1: unchanged).
    searched : ndarray of bool, shape (B,)
        Epochs whose cost was not quadratic enough to keep their covariance.
    bounded : ndarray of bool, shape (B,)
        False where the region reached :data:`MAX_SUPPORT` in some direction.
    """

    covariances: NDArray[np.float64]
    growth: NDArray[np.float64]
    searched: NDArray[np.bool_]
    bounded: NDArray[np.bool_]


def region_level(probability: float = REGION_PROBABILITY) -> float:
    """``q``: the chi-square(6) quantile of the region, unitless."""
    return float(chi2.ppf(probability, 6))


def _whitened_residuals(padded: PaddedEpochs, world_R_rx: NDArray[np.float64],
                        world_t_rx: NDArray[np.float64], factors: NDArray[np.float64],
                        k: NDArray[np.float64], aperture_radius: float
                        ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Residuals ``W (mu - t) / sqrt(factor)`` (M, 2N) at the poses (M, ...), zero on padding,
    and whether every LED is in front of the pose (M,)."""
    prediction = predict_mu(world_R_rx, world_t_rx, padded.led_positions, k, aperture_radius,
                            luminaires=padded.luminaires)
    residual = np.einsum("mnij,mnj->mni", padded.whiteners, prediction.mu - padded.t)
    residual = np.where(padded.mask[..., None], residual, 0.0) / np.sqrt(factors)[:, None, None]
    in_front = np.all((prediction.p_rx[..., 2] > 0.0) | ~padded.mask, axis=1)
    return residual.reshape(residual.shape[0], -1), in_front


def region_covariance(support: NDArray[np.float64], level: float) -> NDArray[np.float64]:
    """The whitened covariance (..., 6, 6) whose ``level`` ellipsoid has the second moment of the
    support points ``support`` (..., P, 6) and their reflections: ``6 / level`` times their mean
    outer product, the identity when every point is at ``sqrt(level)`` along its axis, never
    below the identity in any direction."""
    moment = np.einsum("...pi,...pj->...ij", support, support) / support.shape[-2]
    eigenvalues, vectors = np.linalg.eigh(6.0 / level * moment)
    floored = np.maximum(eigenvalues, 1.0)
    return np.einsum("...ij,...j,...kj->...ik", vectors, floored, vectors)


def likelihood_region_covariances(epochs: Sequence[EpochObservation],
                                  weights_mu: Sequence[NDArray[np.float64] | None],
                                  world_R_rx: NDArray[np.float64],
                                  world_t_rx: NDArray[np.float64],
                                  covariances: NDArray[np.float64], receiver: ReceiverSpec,
                                  k: NDArray[np.float64],
                                  variance_factors: NDArray[np.float64] | None = None,
                                  probability: float = REGION_PROBABILITY) -> RegionCovariances:
    """Covariances of least-squares pose estimates grown to cover their likelihood-ratio region
    (module docstring).

    Parameters
    ----------
    epochs : sequence of EpochObservation
        The LEDs each estimate used, ``B`` epochs.
    weights_mu : sequence of ndarray (N_i, 2) or None
        Where each epoch's ``Sigma`` was evaluated (held fixed, as the estimate held it).
    world_R_rx : ndarray, shape (B, 3, 3)
    world_t_rx : ndarray, shape (B, 3), m
        The least-squares estimates (minima of the cost).
    covariances : ndarray, shape (B, 6, 6)
        Their covariances, positive definite (tangent ``[omega, v]``).
    receiver : ReceiverSpec
    k : ndarray, shape (3,) or (7,)
        The receiver parameters of the estimates.
    variance_factors : ndarray, shape (B,), optional
        The a-posteriori factors the covariances carry where the noise level is unknown (the
        cost is scaled by them; default 1).
    probability : float
        Of the region (:data:`REGION_PROBABILITY`).

    Returns
    -------
    RegionCovariances
    """
    count = len(epochs)
    factors = np.ones(count) if variance_factors is None else np.asarray(variance_factors, float)
    level = region_level(probability)
    unchanged = RegionCovariances(np.array(covariances, dtype=float), np.ones(count),
                                  np.zeros(count, bool), np.ones(count, bool))
    if not count:
        return unchanged
    padded = pad_epochs(epochs, k, receiver, Weighting.SIGMA, weights_mu)
    lower = np.linalg.cholesky(covariances)
    axes = np.concatenate([np.eye(6), -np.eye(6)])  # (12, 6)
    every = np.arange(count)
    base, _ = _Problems.of(padded, every, world_R_rx, world_t_rx, lower, factors, k,
                           receiver.aperture_radius).residuals(np.zeros((count, 6)))
    base_cost = np.sum(base**2, axis=1)
    rows = np.repeat(every, len(axes))
    probes = _Problems.of(padded, rows, world_R_rx, world_t_rx, lower, factors, k,
                          receiver.aperture_radius)
    probe, in_front = probes.residuals(np.sqrt(level) * np.tile(axes, (count, 1)))
    rise = (np.sum(probe**2, axis=1) - base_cost[rows]).reshape(count, len(axes))
    quadratic = np.all(np.abs(rise / level - 1.0) <= QUADRATIC_TOLERANCE, axis=1)
    quadratic &= np.all(in_front.reshape(count, len(axes)), axis=1)
    quadratic |= level * np.linalg.eigvalsh(covariances)[:, -1] < RESOLVED_REGION**2
    searched = np.flatnonzero(~quadratic)
    if not searched.size:
        return unchanged
    problems = _Problems.of(padded, np.repeat(searched, len(axes)), world_R_rx, world_t_rx,
                            lower, factors, k, receiver.aperture_radius)
    support, reached = _support_points(problems, base_cost[searched], axes, level)
    whitened = region_covariance(support, level)
    result = unchanged.covariances.copy()
    result[searched] = lower[searched] @ whitened @ np.swapaxes(lower[searched], 1, 2)
    growth = unchanged.growth.copy()
    growth[searched] = np.linalg.eigvalsh(whitened)[:, -1]
    bounded = unchanged.bounded.copy()
    bounded[searched] = ~reached
    return RegionCovariances(result, growth, ~quadratic, bounded)


@dataclass(frozen=True)
class _Problems:
    """``M`` points to evaluate, each in the whitened tangent of one estimate: one row per point
    of the padded epochs, the estimate, its ``L`` and its variance factor."""

    padded: PaddedEpochs
    world_R_rx: NDArray[np.float64]
    world_t_rx: NDArray[np.float64]
    lower: NDArray[np.float64]
    factors: NDArray[np.float64]
    k: NDArray[np.float64]
    aperture_radius: float

    @classmethod
    def of(cls, padded: PaddedEpochs, rows: NDArray[np.int64], world_R_rx, world_t_rx, lower,
           factors, k, aperture_radius: float) -> _Problems:
        # count -1: never the whole batch, even when the rows happen to be as many
        return cls(take_rows(padded, rows, -1), world_R_rx[rows], world_t_rx[rows], lower[rows],
                   factors[rows], k, aperture_radius)

    def residuals(self, points: NDArray[np.float64]
                  ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """Whitened residuals (M, 2N) at ``T Exp(L x)`` for the whitened points ``x`` (M, 6), and
        whether every LED is in front there (M,)."""
        steps = np.einsum("mij,mj->mi", self.lower, points)
        rotation, translation = retract_poses(self.world_R_rx, self.world_t_rx, steps)
        return _whitened_residuals(self.padded, rotation, translation, self.factors, self.k,
                                   self.aperture_radius)


def _support_points(problems: _Problems, base_cost: NDArray[np.float64],
                    axes: NDArray[np.float64], level: float
                    ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Support points (E, D, 6) of the region of each of ``E`` epochs along the ``D`` ``axes``
    (``problems`` holds ``E * D`` rows, epoch after epoch), and whether one reached
    :data:`MAX_SUPPORT` (E,)."""
    directions = len(axes)
    count = base_cost.size
    unit = np.tile(axes, (count, 1))  # (M, 6)
    start = np.repeat(base_cost, directions)
    points = np.zeros_like(unit)  # the minimum: a first step of sqrt(q) along u, or shorter
    multiplier = np.full(unit.shape[0], np.sqrt(level))
    radius = np.full(unit.shape[0], MAX_STEP)  # per problem: halved on a rejected step
    limit = MAX_SUPPORT * np.sqrt(level)
    identity = DIFFERENCE_STEP * np.eye(6)
    for _ in range(MULTIPLIER_UPDATES):
        radius[:] = MAX_STEP
        for _ in range(GAUSS_NEWTON_STEPS):
            residual, _ = problems.residuals(points)
            jacobian = np.stack([(problems.residuals(points + identity[axis])[0] - residual)
                                 / DIFFERENCE_STEP for axis in range(6)], axis=-1)
            normal = np.einsum("mri,mrj->mij", jacobian, jacobian) + 1e-12 * np.eye(6)
            gradient = multiplier[:, None] * unit - np.einsum("mri,mr->mi", jacobian, residual)
            step = np.linalg.solve(normal, gradient[..., None])[..., 0]
            length = np.linalg.norm(step, axis=1)
            step *= np.minimum(1.0, radius / np.maximum(length, 1e-300))[:, None]
            candidate = points + step
            candidate *= np.minimum(1.0, limit / np.maximum(
                np.linalg.norm(candidate, axis=1, keepdims=True), 1e-300))
            ahead, in_front = problems.residuals(candidate)
            # within the region's own valley: a step may not climb out of it (over a ridge
            # into another valley of the same level the straight path rises far above it)
            accept = in_front & (np.sum(ahead**2, axis=1) - start <= ACCEPTED_RISE * level)
            points = np.where(accept[:, None], candidate, points)
            radius = np.where(accept, np.minimum(2.0 * radius, MAX_STEP), 0.5 * radius)
        residual, _ = problems.residuals(points)
        rise = np.sum(residual**2, axis=1) - start
        multiplier *= np.sqrt(level / np.clip(rise, level / 100.0, 100.0 * level))
    reached = np.linalg.norm(points, axis=1) >= (1.0 - 1e-9) * limit
    return (points.reshape(count, directions, 6),
            np.any(reached.reshape(count, directions), axis=1))


def at_least(covariances: NDArray[np.float64], floor: NDArray[np.float64]) -> NDArray[np.float64]:
    """Each covariance (..., 6, 6) grown where it is below ``floor`` (..., 6, 6): its eigenvalues
    in the coordinates whitened by ``floor`` raised to at least 1, so that the result is at least
    ``floor`` and at least ``covariances`` in every direction's variance of those coordinates."""
    lower = np.linalg.cholesky(floor)
    inverse = np.linalg.inv(lower)
    whitened = inverse @ covariances @ np.swapaxes(inverse, -1, -2)
    eigenvalues, vectors = np.linalg.eigh(0.5 * (whitened + np.swapaxes(whitened, -1, -2)))
    raised = np.einsum("...ij,...j,...kj->...ik", vectors, np.maximum(eigenvalues, 1.0), vectors)
    return lower @ raised @ np.swapaxes(lower, -1, -2)
