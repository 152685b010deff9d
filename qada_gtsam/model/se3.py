"""Poses in batches (numpy): the exponential map of SE(3) and its right Jacobian, as GTSAM's
``Pose3.Expmap`` and ``Pose3.ExpmapDerivative`` for one pose (tested against them). Tangent
``[omega, v]`` (rad, m); stacks of shape (B, 6)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from qada_gtsam.model import so3

#: Below this angle (rad) the series of ``Q``'s coefficients are used (their closed forms
#: cancel: at 1e-3 rad the last one has 1% error).
_SMALL_ANGLE = 0.02


def exp(xi: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``Pose3.Expmap`` of a stack of tangents (B, 6): rotations (B, 3, 3) and translations
    (B, 3), ``t = J_l(omega) v``."""
    omega, v = xi[:, :3], xi[:, 3:]
    rotation = so3.exp(omega)
    left = np.swapaxes(so3.exp_derivative(omega), 1, 2)  # J_l(omega) = J_r(omega)^T
    return rotation, (left @ v[..., None])[..., 0]


def exp_derivative(xi: NDArray[np.float64]) -> NDArray[np.float64]:
    """The right Jacobian ``[[J_r, 0], [Q, J_r]]`` of ``Pose3.Expmap`` (GTSAM's
    ``Pose3.ExpmapDerivative``, Barfoot's ``Q`` for the right Jacobian), shape (B, 6, 6)."""
    omega, v = xi[:, :3], xi[:, 3:]
    right = so3.exp_derivative(omega)
    w, u = so3.skew(omega), so3.skew(v)
    wuw = w @ u @ w
    angle = np.linalg.norm(omega, axis=-1)
    small = angle < _SMALL_ANGLE
    phi = np.where(small, 1.0, angle)
    a = np.where(small, 1.0 / 6.0 - angle**2 / 120.0 + angle**4 / 5040.0,
                 (phi - np.sin(phi)) / phi**3)
    b = np.where(small, -1.0 / 24.0 + angle**2 / 720.0 - angle**4 / 40320.0,
                 (1.0 - phi**2 / 2.0 - np.cos(phi)) / phi**4)
    c = np.where(small, -1.0 / 120.0 + angle**2 / 5040.0 - angle**4 / 362880.0,
                 (phi - np.sin(phi) - phi**3 / 6.0) / phi**5)
    q = (-0.5 * u + a[:, None, None] * (w @ u + u @ w - wuw)
         + b[:, None, None] * (w @ w @ u + u @ w @ w - 3.0 * wuw)
         - 0.5 * (b - 3.0 * c)[:, None, None] * (wuw @ w + w @ wuw))
    jacobian = np.zeros((xi.shape[0], 6, 6))
    jacobian[:, :3, :3] = jacobian[:, 3:, 3:] = right
    jacobian[:, 3:, :3] = q
    return jacobian
