"""The CRB of the raw RSS with unknown LED gains (nuisance parameters), and optionally unknown
Lambertian orders and a per-epoch power fluctuation.

Per used observation ``j`` (pose ``i``, LED ``l``) the quad-tuple is Gaussian,
``y_j ~ N(kappa_l h_j(Theta, gamma), Sigma_j)`` with ``Sigma_j = sigma_eta^2 C + sigma_kappa^2 g_j
g_j^T`` (:func:`~qada_gtsam.model.channel.rss_covariance`; exact for ``kappa (1 + eps) g + eta``).
The Fisher information of ``[Theta, ln(kappa), gamma]`` is
``sum_j A_j^T Sigma_j^-1 A_j + F_j`` with ``A_j = d g_j / d(...)`` and, from the parameter-dependent
covariance, ``F_j[a, b] = sigma_kappa^4 ((g^T P a)(g^T P b) + (g^T P g)(a^T P b))``, ``P =
Sigma_j^-1``. The bound on ``Theta`` is the ``Theta`` block of its inverse: the nuisance
parameters are eliminated (Schur complement), not assumed known. ``Theta`` has the layout of
:class:`~qada_gtsam.bounds.problem.BoundProblem`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from qada_gtsam.bounds.problem import BoundProblem
from qada_gtsam.graphs.rss_graph import OrderMode
from qada_gtsam.model.channel import channel_gain_jacobians, led_gains, rss_covariance


def rss_information(problem: BoundProblem, noise_std: float, *, power_sigma: float = 0.0,
                    gains_known: bool = False,
                    lambertian_order: OrderMode | str = OrderMode.FIXED,
                    gain_prior: float | None = None) -> tuple[NDArray[np.float64], int]:
    """Fisher information of ``[Theta, nuisance]`` and the size ``n`` of ``Theta``.

    Nuisance columns: one log gain per LED seen (unless ``gains_known``), then one order (shared)
    or one per LED seen (``per-led``). The problem's LED map gives the true gains (``power_w``)
    and orders. ``gain_prior`` (relative std) adds its information ``1 / s^2`` to each log gain.
    """
    mode = OrderMode(lambertian_order)
    channel = channel_gain_jacobians(problem.world_R_rx, problem.world_t_rx, problem.led_map,
                                     problem.intrinsics, problem.receiver)
    gains = led_gains(problem.led_map, problem.receiver)
    g = (gains[:, None] * channel.h)[problem.usable]
    theta_rows = problem.jacobian_rows(gains[:, None, None] * channel.d_h_d_pose,
                                       gains[:, None, None] * channel.d_h_d_intrinsics)
    _, led_index = np.nonzero(problem.usable)
    seen = np.unique(led_index)
    column_of = {led: position for position, led in enumerate(seen)}
    nuisance = []
    observations = np.arange(g.shape[0])
    if not gains_known:
        block = np.zeros((g.shape[0], 4, seen.size))
        block[observations, :, [column_of[led] for led in led_index]] = g
        nuisance.append(block)
    d_order = (gains[:, None] * channel.d_h_d_order)[problem.usable]
    if mode is OrderMode.SHARED:
        nuisance.append(d_order[:, :, None])
    elif mode is OrderMode.PER_LED:
        block = np.zeros((g.shape[0], 4, seen.size))
        block[observations, :, [column_of[led] for led in led_index]] = d_order
        nuisance.append(block)
    rows = np.concatenate([theta_rows, *nuisance], axis=-1)
    precision = np.linalg.inv(rss_covariance(g, noise_std, problem.receiver.noise_correlation,
                                             power_sigma))
    information = np.einsum("jan,jab,jbm->nm", rows, precision, rows)
    if power_sigma > 0:
        p_g = np.einsum("jab,jb->ja", precision, g)  # P g
        g_p_rows = np.einsum("ja,jan->jn", p_g, rows)  # g^T P a
        g_p_g = np.einsum("ja,ja->j", p_g, g)
        information += power_sigma**4 * (np.einsum("jn,jm->nm", g_p_rows, g_p_rows)
                                         + np.einsum("j,jan,jab,jbm->nm", g_p_g, rows,
                                                     precision, rows))
    if gain_prior is not None and not gains_known:
        columns = problem.size + np.arange(seen.size)
        information[columns, columns] += 1.0 / gain_prior**2
    return information, problem.size


def rss_crb(problem: BoundProblem, noise_std: float, *, power_sigma: float = 0.0,
            gains_known: bool = False, lambertian_order: OrderMode | str = OrderMode.FIXED,
            gain_prior: float | None = None) -> NDArray[np.float64]:
    """CRB of ``Theta`` (n, n) from the raw RSS with the nuisance parameters eliminated.

    Parameters
    ----------
    problem : BoundProblem
        At the true parameters; its map holds the true powers and orders.
    noise_std : float
        ``sigma_eta``, A.
    power_sigma : float
        True ``sigma_kappa`` of the per-epoch power fluctuation.
    gains_known : bool
        Gains known (then this is the CRB of eq. 36, plus the fluctuation and order terms).
    lambertian_order : {"fixed", "shared", "per-led"}
        Orders known, or unknown: one shared or one per LED.
    gain_prior : float, optional
        Relative std of a prior on each gain.
    """
    information, size = rss_information(problem, noise_std, power_sigma=power_sigma,
                                        gains_known=gains_known, lambertian_order=lambertian_order,
                                        gain_prior=gain_prior)
    covariance = np.linalg.pinv(0.5 * (information + information.T), hermitian=True)
    return covariance[:size, :size]
