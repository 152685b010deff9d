"""The paper's office (section 4.2): 25 ceiling LEDs in a 5 m x 5 m x 3 m room, a path and grids."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from qada_gtsam.config import LedMap
from qada_gtsam.scenarios.orientation import rot_z, zxz_rotation

ROOM_M = np.array([5.0, 5.0, 3.0])


def office_led_map(leds_x: int = 5, leds_y: int = 5, *, room_m: NDArray[np.float64] = ROOM_M,
                   power_w: float = 5.0, lambertian_order: float = 1.0) -> LedMap:
    """Ceiling LEDs at ``(b1 (2i-1) / (2 NLx), b2 (2j-1) / (2 NLy), b3)``, facing down."""
    xs = room_m[0] * (2 * np.arange(1, leds_x + 1) - 1) / (2 * leds_x)
    ys = room_m[1] * (2 * np.arange(1, leds_y + 1) - 1) / (2 * leds_y)
    grid_x, grid_y = np.meshgrid(xs, ys, indexing="ij")
    count = leds_x * leds_y
    positions = np.column_stack([grid_x.ravel(), grid_y.ravel(), np.full(count, room_m[2])])
    return LedMap(ids=np.arange(1, count + 1), positions=positions,
                  normals=np.tile([0.0, 0.0, -1.0], (count, 1)),
                  lambertian_orders=np.full(count, float(lambertian_order)),
                  powers_w=np.full(count, float(power_w)))


def random_tilt(count: int, tilt_max_rad: float,
                rng: np.random.Generator | None) -> NDArray[np.float64]:
    """Rotations tilting the boresight by ``U[0, tilt_max]`` toward a uniform azimuth, (count, 3, 3).

    The tilt is about a horizontal axis, so the heading is kept; identity when ``tilt_max`` is 0.
    """
    if tilt_max_rad == 0.0:
        return np.broadcast_to(np.eye(3), (count, 3, 3)).copy()
    if rng is None:
        raise ValueError("a random generator is needed for tilted orientations")
    azimuth = rng.uniform(0.0, 2 * np.pi, count)
    tilt = rng.uniform(0.0, tilt_max_rad, count)
    return zxz_rotation(azimuth, tilt, -azimuth)


def office_path(samples: int = 100, *, centre_m: tuple[float, float, float] = (2.5, 2.5, 1.2),
                radius_m: float = 1.5, z_amplitude_m: float = 0.2, z_periods: int = 3,
                tilt_max_rad: float = 0.0, rng: np.random.Generator | None = None
                ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """The circular path of Fig. 6: start at ``centre + (radius, 0, 0)``, sinusoid in z.

    The receiver points up (boresight +z) with its x axis along the direction of travel; with
    ``tilt_max_rad > 0`` each sample is tilted by ``U[0, tilt_max]`` toward a random azimuth.

    Returns
    -------
    travelled_angle : ndarray, shape (samples,)
        ``theta_r`` of Fig. 6, rad, uniformly spaced on [0, 2 pi).
    world_R_rx : ndarray, shape (samples, 3, 3)
    world_t_rx : ndarray, shape (samples, 3), m
    """
    if samples < 1:
        raise ValueError(f"samples must be >= 1, got {samples}")
    angle = np.linspace(0.0, 2 * np.pi, samples, endpoint=False)
    centre = np.asarray(centre_m, dtype=np.float64)
    world_t_rx = np.column_stack([centre[0] + radius_m * np.cos(angle),
                                  centre[1] + radius_m * np.sin(angle),
                                  centre[2] + z_amplitude_m * np.sin(z_periods * angle)])
    heading = rot_z(angle + np.pi / 2)
    world_R_rx = random_tilt(samples, tilt_max_rad, rng) @ heading
    return angle, world_R_rx, world_t_rx


def office_grid(vertical_distance_m: float, *, spacing_m: float = 0.2,
                tilt_max_rad: float = 0.0, room_m: NDArray[np.float64] = ROOM_M,
                rng: np.random.Generator | None = None
                ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Sample poses on the horizontal grid of Fig. 10/11, ``vertical_distance_m`` below the LEDs.

    Grid points sit at the centres of ``spacing_m`` cells covering the room; orientations are
    ``Rz(a) Rx(b) Rz(g)`` with ``a, g ~ U[0, 2 pi)`` and ``b ~ U[0, tilt_max]``.

    Returns
    -------
    world_R_rx : ndarray, shape (P, 3, 3)
    world_t_rx : ndarray, shape (P, 3), m
    """
    if rng is None:
        raise ValueError("office_grid needs a random generator for the sample orientations")
    xs = np.arange(spacing_m / 2, room_m[0], spacing_m)
    ys = np.arange(spacing_m / 2, room_m[1], spacing_m)
    grid_x, grid_y = np.meshgrid(xs, ys, indexing="ij")
    count = grid_x.size
    world_t_rx = np.column_stack([grid_x.ravel(), grid_y.ravel(),
                                  np.full(count, room_m[2] - vertical_distance_m)])
    world_R_rx = zxz_rotation(rng.uniform(0, 2 * np.pi, count),
                              rng.uniform(0, tilt_max_rad, count),
                              rng.uniform(0, 2 * np.pi, count))
    return world_R_rx, world_t_rx
