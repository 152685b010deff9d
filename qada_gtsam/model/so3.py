"""Rotations in batches (numpy): the exponential and logarithm maps of SO(3) and the derivative
of the logarithm, as GTSAM's ``Rot3.Expmap``, ``Rot3.Logmap`` and ``Rot3.LogmapDerivative`` for
one rotation (tested against them). Angles in rad; stacks of shape (B, 3) or (B, 3, 3)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

#: Below this angle (rad) the series of the log derivative's coefficient is used.
_SMALL_ANGLE = 1e-4


def skew(omega: NDArray[np.float64]) -> NDArray[np.float64]:
    """``[omega]x`` of every row, shape (B, 3, 3)."""
    x, y, z = np.moveaxis(np.asarray(omega, dtype=np.float64), -1, 0)
    zero = np.zeros_like(x)
    return np.stack([zero, -z, y, z, zero, -x, -y, x, zero], axis=-1).reshape(*x.shape, 3, 3)


def exp(omega: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rodrigues' formula for a stack of rotation vectors (B, 3), shape (B, 3, 3)."""
    angle = np.linalg.norm(omega, axis=-1)
    axis = omega / np.maximum(angle, 1e-300)[..., None]
    w = skew(axis)
    s, c = np.sin(angle)[..., None, None], (1.0 - np.cos(angle))[..., None, None]
    return np.eye(3) + s * w + c * w @ w


#: Beyond this angle (rad) the log goes through scipy's quaternion (its skew part vanishes at pi).
_NEAR_PI = np.pi - 1e-3


def log(rotations: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rotation vectors of a stack of rotation matrices (B, 3, 3), shape (B, 3), rad.

    ``theta / (2 sin theta)`` times the skew part's vector, with the angle from ``atan2`` of
    its norm and the trace (accurate at small angles); near pi, scipy's ``Rotation`` (which
    costs about 50x more per call: the motion factors call this once per linearization).
    """
    rotations = np.asarray(rotations, dtype=np.float64)
    vee = np.stack([rotations[..., 2, 1] - rotations[..., 1, 2],
                    rotations[..., 0, 2] - rotations[..., 2, 0],
                    rotations[..., 1, 0] - rotations[..., 0, 1]], axis=-1)
    sine = 0.5 * np.linalg.norm(vee, axis=-1)
    cosine = 0.5 * (np.trace(rotations, axis1=-2, axis2=-1) - 1.0)
    angle = np.arctan2(sine, cosine)
    small = angle < _SMALL_ANGLE
    factor = np.where(small, 0.5 + angle**2 / 12.0, angle / (2.0 * np.where(small, 1.0, sine)))
    omega = factor[..., None] * vee
    near_pi = angle > _NEAR_PI
    if np.any(near_pi):
        omega[near_pi] = Rotation.from_matrix(rotations[near_pi]).as_rotvec()
    return omega


def log_derivative(omega: NDArray[np.float64]) -> NDArray[np.float64]:
    """The inverse right Jacobian ``J_r^-1(omega)`` (GTSAM's ``Rot3.LogmapDerivative``),
    shape (B, 3, 3)."""
    angle = np.linalg.norm(omega, axis=-1)
    w = skew(omega)
    small = angle < _SMALL_ANGLE
    safe = np.where(small, 1.0, angle)
    coefficient = np.where(small, 1.0 / 12.0 + angle**2 / 720.0,
                           1.0 / safe**2 - (1.0 + np.cos(safe)) / (2.0 * safe * np.sin(safe)))
    return np.eye(3) + 0.5 * w + coefficient[..., None, None] * (w @ w)


def exp_derivative(omega: NDArray[np.float64]) -> NDArray[np.float64]:
    """The right Jacobian ``J_r(omega)`` of the exponential (GTSAM's ``Rot3.ExpmapDerivative``):
    ``Exp(omega + d) = Exp(omega) Exp(J_r d)`` to first order, shape (B, 3, 3)."""
    angle = np.linalg.norm(omega, axis=-1)
    w = skew(omega)
    small = angle < _SMALL_ANGLE
    safe = np.where(small, 1.0, angle)
    first = np.where(small, 0.5 - angle**2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    second = np.where(small, 1.0 / 6.0 - angle**2 / 120.0, (safe - np.sin(safe)) / safe**3)
    return np.eye(3) - first[..., None, None] * w + second[..., None, None] * (w @ w)
