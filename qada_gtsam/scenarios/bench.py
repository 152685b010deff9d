"""The paper's calibration bench (section 4.1): a square LED grid above a receiver that aims at it."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from qada_gtsam.config import LedMap
from qada_gtsam.scenarios.orientation import zxz_rotation


def bench_led_map(leds_per_side: int = 5, *, side_m: float = 0.20, height_m: float = 0.65,
                  power_w: float = 1.0, lambertian_order: float = 1.0) -> LedMap:
    """``NL = leds_per_side^2`` LEDs on a square grid of ``side_m`` at height ``height_m``, facing down.

    The grid is centred on the world z axis (the paper's LED plane origin moved up by
    ``height_m``); LED ``(i, j)`` (row-major, 1-based ids) sits at
    ``(side/(n-1) (i-1) - side/2, side/(n-1) (j-1) - side/2, height)``.
    """
    if leds_per_side < 2:
        raise ValueError(f"leds_per_side must be >= 2, got {leds_per_side}")
    axis = np.linspace(-side_m / 2, side_m / 2, leds_per_side)
    grid_x, grid_y = np.meshgrid(axis, axis, indexing="ij")
    count = leds_per_side**2
    positions = np.column_stack([grid_x.ravel(), grid_y.ravel(), np.full(count, height_m)])
    return LedMap(ids=np.arange(1, count + 1), positions=positions,
                  normals=np.tile([0.0, 0.0, -1.0], (count, 1)),
                  lambertian_orders=np.full(count, float(lambertian_order)),
                  powers_w=np.full(count, float(power_w)))


def bench_poses(count: int, tilt_rad: float, rng: np.random.Generator, *,
                centre: NDArray[np.float64] | None = None, vertical_distance_m: float = 0.65
                ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Random receiver poses aimed at the LED grid centre (paper section 4.1).

    Orientation ``Rz(a) Rx(tilt) Rz(g)`` with azimuth ``a`` and roll ``g`` uniform on [0, 2 pi);
    position on the boresight line through the grid centre, ``vertical_distance_m`` below it
    (the paper's ``r = z R e3 / (e3^T R e3)``).

    Returns
    -------
    world_R_rx : ndarray, shape (count, 3, 3)
    world_t_rx : ndarray, shape (count, 3), m
    """
    if count < 1:
        raise ValueError(f"count must be >= 1, got {count}")
    if not 0.0 <= tilt_rad < np.pi / 2:
        raise ValueError(f"tilt must lie in [0, pi/2) rad, got {tilt_rad}")
    centre = np.array([0.0, 0.0, vertical_distance_m]) if centre is None else np.asarray(centre)
    azimuth = rng.uniform(0.0, 2 * np.pi, count)
    roll = rng.uniform(0.0, 2 * np.pi, count)
    world_R_rx = zxz_rotation(azimuth, np.full(count, tilt_rad), roll)
    boresight = world_R_rx[:, :, 2]
    world_t_rx = centre - vertical_distance_m * boresight / boresight[:, 2:3]
    return world_R_rx, world_t_rx
