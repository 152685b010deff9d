"""Lower bounds for the normalized-difference estimators (paper section 3.2).

All bounds are covariance matrices of ``Theta`` in the layout of
:class:`~qada_gtsam.bounds.problem.BoundProblem`:

- ``crb``: the CRB of the raw RSS with known LED powers (eq. 36), ``J = sum grad(g)^T
  (sigma_eta^2 C)^-1 grad(g)``;
- ``mcrb``: the misspecified CRB (eq. 30-34) of the estimator that is ML under the approximate
  Gaussian PDF of eq. 24, i.e. ``sigma``-weighted least squares (``lsm-weighted``); ``mcrb_lsm`` the
  same for the paper's unweighted least squares (``lsm``, the assumed PDF having an isotropic
  covariance). Both use Monte Carlo moments of ``t`` from the true RSS model, the pseudo-true
  parameters of eq. 31 (for a Gaussian assumed PDF with fixed covariance ``S``, the minimizer of
  ``sum |E[t_j] - mu_j(Theta)|^2_{S_j^-1}``), ``M1`` the Hessian of that objective at the pseudo-true
  parameters (computed by central differences of its analytic gradient), ``M2 = sum J_j^T S_j^-1 C_j
  S_j^-1 J_j`` with ``C_j = Cov[t_j]``, and the bias term ``eps eps^T`` of eq. 34;
- ``mcrb_high_snr``: eq. 35, ``(sum J_j^T Sigma_j^-1 J_j)^-1`` at the true parameters;
- ``sandwich``: the high-SNR covariance of unweighted least squares,
  ``(J^T J)^-1 J^T Sigma J (J^T J)^-1``.

``Sigma_j`` is eq. 20 at the true ``mu_j`` and SNR; the weighted estimator's ``S_j`` is eq. 20 at
``E[t_j]``, as it evaluates ``Sigma`` from the observation.
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
from numpy.typing import NDArray

from qada_gtsam.bounds.problem import BoundProblem, quadratic_sum
from qada_gtsam.epoch import EpochObservation
from qada_gtsam.model.channel import add_rss_noise
from qada_gtsam.model.observation import (
    DIFFERENCE_MATRIX,
    normdiff_covariance,
    rss_sum_noise_variance,
)

#: Central-difference steps of the Hessian: rad and m for poses, m (or gain units) for the
#: receiver's parameters.
_HESSIAN_STEP_POSE = 1e-6
_HESSIAN_STEP_INTRINSICS = 1e-9


@dataclass(frozen=True)
class Bounds:
    """Bounds of one problem (see the module docstring); ``None`` where not computed."""

    crb: NDArray[np.float64]
    mcrb_high_snr: NDArray[np.float64]
    sandwich: NDArray[np.float64]
    mcrb: NDArray[np.float64] | None
    mcrb_lsm: NDArray[np.float64] | None
    mean_snr: float
    crb_rss: NDArray[np.float64] | None = None
    mcrb_rss: NDArray[np.float64] | None = None

    def named(self) -> dict[str, NDArray[np.float64]]:
        """The computed bounds by their report names (``crb``, ``mcrb``, ``mcrb_lsm``, ...;
        ``crb_rss`` and ``mcrb_rss`` of :mod:`~qada_gtsam.bounds.rss_bounds` when added)."""
        matrices = {"crb": self.crb, "mcrb_high_snr": self.mcrb_high_snr,
                    "sandwich": self.sandwich, "mcrb": self.mcrb, "mcrb_lsm": self.mcrb_lsm,
                    "crb_rss": self.crb_rss, "mcrb_rss": self.mcrb_rss}
        return {name: matrix for name, matrix in matrices.items() if matrix is not None}


@dataclass(frozen=True)
class Moments:
    """Monte Carlo mean (J, 2) and covariance (J, 2, 2) of ``t`` per used observation."""

    mean: NDArray[np.float64]
    covariance: NDArray[np.float64]


def normdiff_moments(g: NDArray[np.float64], noise_std: float, noise_correlation: float,
                     rng: np.random.Generator, draws: int, *, power_sigma: float = 0.0) -> Moments:
    """Moments of ``t`` under the true RSS model (eq. 15) for noiseless RSS ``g`` (J, 4)."""
    samples = add_rss_noise(np.broadcast_to(g, (draws, *g.shape)), noise_std, noise_correlation,
                            rng, power_sigma=power_sigma)
    m = samples @ DIFFERENCE_MATRIX.T
    lit = m[..., 2] > 0  # draws with no light are not observations
    t = np.where(lit[..., None], m[..., :2] / np.where(lit, m[..., 2], 1.0)[..., None], np.nan)
    mean = np.nanmean(t, axis=0)
    centred = np.nan_to_num(t - mean)
    count = np.maximum(lit.sum(axis=0) - 1, 1)
    covariance = np.einsum("dja,djb->jab", centred, centred) / count[:, None, None]
    return Moments(mean, covariance)


def _inverse(matrix: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.linalg.pinv(0.5 * (matrix + matrix.T), hermitian=True)


def _gradient(problem: BoundProblem, target: NDArray[np.float64],
              weights: NDArray[np.float64]) -> NDArray[np.float64]:
    """Gradient of ``0.5 sum |mu_j - target_j|^2_{weights_j}``, shape (n,)."""
    mu, rows = problem.normdiff()
    return np.einsum("jan,jab,jb->n", rows, weights, mu - target)


def _hessian(problem: BoundProblem, target: NDArray[np.float64],
             weights: NDArray[np.float64]) -> NDArray[np.float64]:
    """Full Hessian (second-order terms included) by central differences of the gradient."""
    steps = np.full(problem.size, _HESSIAN_STEP_POSE)
    if problem.estimate_intrinsics:
        steps[:problem.offset] = _HESSIAN_STEP_INTRINSICS
    columns = []
    for index, step in enumerate(steps):
        delta = np.zeros(problem.size)
        delta[index] = step
        plus = _gradient(problem.retract(delta), target, weights)
        minus = _gradient(problem.retract(-delta), target, weights)
        columns.append((plus - minus) / (2 * step))
    hessian = np.column_stack(columns)
    return 0.5 * (hessian + hessian.T)


def _pseudo_true(problem: BoundProblem, moments: Moments, snr: NDArray[np.float64],
                 weighting: str) -> BoundProblem:
    """Parameters minimizing the KLD of eq. 31 for a Gaussian assumed PDF: the estimator run on
    ``E[t]`` from the true parameters (it converges in a few steps: the offset is small)."""
    from qada_gtsam.calibration.bench import calibrate
    from qada_gtsam.per_epoch.estimate import estimate_poses

    pose_index, led_index = np.nonzero(problem.usable)
    epochs, poses = [], []
    for index in range(problem.pose_count):
        rows = pose_index == index
        leds = led_index[rows]
        luminaires = problem.led_map.luminaires
        epochs.append(EpochObservation(problem.led_map.ids[leds], problem.led_map.positions[leds],
                                       moments.mean[rows], snr[rows], True,
                                       luminaires=None if luminaires is None
                                       else luminaires.subset(leds)))
        poses.append(gtsam.Pose3(gtsam.Rot3(problem.world_R_rx[index]),
                                 gtsam.Point3(*problem.world_t_rx[index])))
    receiver = problem.receiver
    from qada_gtsam.intrinsics import AS_BUILT_SIZE, Intrinsics

    k = Intrinsics.from_vector(problem.intrinsics)
    as_built = np.size(problem.intrinsics) == AS_BUILT_SIZE
    if problem.estimate_intrinsics:
        result = calibrate(epochs, receiver, initial_intrinsics=k, weighting=weighting,
                           initial_poses=poses, model="as-built" if as_built else "paper")
        if result.used_epochs != list(range(problem.pose_count)):
            raise ValueError("every pose of a calibration bound needs at least 4 usable LEDs")
        solved_poses = result.poses
        solved_k = (result.intrinsics.parameter_vector() if as_built
                    else result.intrinsics.as_vector())
    else:
        solved_poses = [estimate.world_T_rx for estimate in estimate_poses(
            epochs, receiver, intrinsics=k, weighting=weighting, initial=poses)]
        solved_k = problem.intrinsics
    return BoundProblem(np.stack([p.rotation().matrix() for p in solved_poses]),
                        np.stack([np.asarray(p.translation()) for p in solved_poses]),
                        solved_k, problem.led_map, receiver, problem.usable,
                        problem.estimate_intrinsics)


def tangent_offset(truth: BoundProblem, other: BoundProblem) -> NDArray[np.float64]:
    """``eps`` of eq. 34: ``other (-) truth`` in the tangent at the truth, shape (n,)."""
    eps = np.zeros(truth.size)
    if truth.estimate_intrinsics:
        eps[:truth.offset] = other.intrinsics - truth.intrinsics
    for index in range(truth.pose_count):
        pose = gtsam.Pose3(gtsam.Rot3(truth.world_R_rx[index]), gtsam.Point3(*truth.world_t_rx[index]))
        moved = gtsam.Pose3(gtsam.Rot3(other.world_R_rx[index]), gtsam.Point3(*other.world_t_rx[index]))
        start = truth.offset + 6 * index
        eps[start:start + 6] = pose.localCoordinates(moved)
    return eps


def exact_mcrb(problem: BoundProblem, moments: Moments, snr: NDArray[np.float64],
               weighting: str) -> NDArray[np.float64]:
    """The MCRB of eq. 30-34 for the ``sigma``-weighted or the ``unweighted`` estimator."""
    if weighting == "sigma":
        weights = np.linalg.inv(normdiff_covariance(moments.mean, snr,
                                                    problem.receiver.noise_correlation))
    else:
        weights = np.broadcast_to(np.eye(2), moments.covariance.shape)
    pseudo = _pseudo_true(problem, moments, snr, weighting)
    m1_inverse = _inverse(_hessian(pseudo, moments.mean, weights))
    _, rows = pseudo.normdiff()
    m2 = quadratic_sum(rows, weights @ moments.covariance @ weights)
    eps = tangent_offset(problem, pseudo)
    return m1_inverse @ m2 @ m1_inverse + np.outer(eps, eps)


def compute_bounds(problem: BoundProblem, noise_std: float, rng: np.random.Generator, *,
                   draws: int = 4000, power_sigma: float = 0.0, exact: bool = True) -> Bounds:
    """Every bound of the module docstring for one problem.

    Parameters
    ----------
    problem : BoundProblem
        At the true parameters.
    noise_std : float
        Per-quadrant noise std ``sigma_eta``, A.
    rng : numpy.random.Generator
        For the Monte Carlo moments.
    draws : int
        Noise draws per observation for the moments of ``t``.
    power_sigma : float
        LED power fluctuation of the true model (enters the exact MCRB only).
    exact : bool
        Also compute the exact MCRBs (the costly part).
    """
    rho = problem.receiver.noise_correlation
    g, rss_rows = problem.rss()
    mu, mu_rows = problem.normdiff()
    noise_covariance = noise_std**2 * (np.full((4, 4), rho) + (1.0 - rho) * np.eye(4))
    crb = _inverse(quadratic_sum(rss_rows, np.broadcast_to(np.linalg.inv(noise_covariance),
                                                           (g.shape[0], 4, 4))))
    snr = g.sum(axis=-1) ** 2 / rss_sum_noise_variance(noise_std, rho)
    sigma = normdiff_covariance(mu, snr, rho)
    high_snr = _inverse(quadratic_sum(mu_rows, np.linalg.inv(sigma)))
    bread = _inverse(quadratic_sum(mu_rows, np.broadcast_to(np.eye(2), sigma.shape)))
    sandwich = bread @ quadratic_sum(mu_rows, sigma) @ bread
    mcrb = mcrb_lsm = None
    if exact:
        moments = normdiff_moments(g, noise_std, rho, rng, draws, power_sigma=power_sigma)
        mcrb = exact_mcrb(problem, moments, snr, "sigma")
        mcrb_lsm = exact_mcrb(problem, moments, snr, "unweighted")
    return Bounds(crb, high_snr, sandwich, mcrb, mcrb_lsm, float(np.mean(snr)))
