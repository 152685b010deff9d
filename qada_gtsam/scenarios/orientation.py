"""Orientation helpers for scenario generation (the paper's ZXZ Euler angles, DESIGN convention)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


def rot_z(angle: NDArray[np.float64] | float) -> NDArray[np.float64]:
    """Rotations about z, shape (..., 3, 3)."""
    c, s = np.cos(angle), np.sin(angle)
    zero, one = np.zeros_like(c), np.ones_like(c)
    return np.stack([np.stack([c, -s, zero], -1), np.stack([s, c, zero], -1),
                     np.stack([zero, zero, one], -1)], -2)


def rot_x(angle: NDArray[np.float64] | float) -> NDArray[np.float64]:
    """Rotations about x, shape (..., 3, 3)."""
    c, s = np.cos(angle), np.sin(angle)
    zero, one = np.zeros_like(c), np.ones_like(c)
    return np.stack([np.stack([one, zero, zero], -1), np.stack([zero, c, -s], -1),
                     np.stack([zero, s, c], -1)], -2)


def rot_y(angle: NDArray[np.float64] | float) -> NDArray[np.float64]:
    """Rotations about y, shape (..., 3, 3)."""
    c, s = np.cos(angle), np.sin(angle)
    zero, one = np.zeros_like(c), np.ones_like(c)
    return np.stack([np.stack([c, zero, s], -1), np.stack([zero, one, zero], -1),
                     np.stack([-s, zero, c], -1)], -2)


def zxz_rotation(azimuth: NDArray[np.float64] | float, tilt: NDArray[np.float64] | float,
                 roll: NDArray[np.float64] | float) -> NDArray[np.float64]:
    """``world_R_rx = Rz(azimuth) Rx(tilt) Rz(roll)``: the boresight ``R e3`` is tilted by ``tilt``
    (rad) from the world z axis toward the azimuth direction; shape (..., 3, 3).

    The paper's receiver z axis points from the aperture to the QPD; ours is the boresight (toward
    the LEDs), so the paper's elevation ``theta_beta`` is the tilt of our boresight from the normal
    of the LED plane that faces the receiver.
    """
    return rot_z(azimuth) @ rot_x(tilt) @ rot_z(roll)
