"""A hall of an installation: 200 ceiling LEDs over 40 m x 20 m at 4 m, and receivers carried
along its aisles (the building-scale survey of issue 28).

The LEDs are the office grid's (:func:`~qada_gtsam.scenarios.office.office_led_map`) on a
20 x 10 grid, 2 m apart. A log goes once around a stadium of two aisles: straight along
``y_c - r`` and back along ``y_c + r`` (``r`` = 2 m, 36 m straights, half circles at the ends),
at a constant speed so that a lap takes :data:`LAP_S` (0.7 m/s), the receiver pointing up on a
ground robot at 0.30 m with its x axis along the path and a slow roll and pitch
(``wobble_deg``). Four stadiums cover the hall's width; the logs of one stadium start at
different points of it. The QADA's usable cone holds 3.6 of the grid's LEDs per epoch on
average from 3.7 m below (12% of the epochs fewer than 3: the smoother bridges them); from a
receiver at 1.2 m it held 2.5.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from qada_gtsam.config import LedMap
from qada_gtsam.scenarios.office import office_led_map
from qada_gtsam.scenarios.orientation import rot_x, rot_y, rot_z

#: The hall, m: length, width, the LEDs' height.
HALL_M = (40.0, 20.0, 4.0)
#: The LED grid.
HALL_LEDS = (20, 10)
#: The stadiums' centre lines (y, m) and half-width (m).
STADIUM_CENTRES_Y = (3.0, 7.5, 12.0, 16.5)
STADIUM_RADIUS_M = 2.0
#: The straights' half-length, m.
STADIUM_HALF_LENGTH_M = 18.0
#: One lap, s (2 minutes).
LAP_S = 120.0
_WOBBLE_HZ = (0.21, 0.13)


def hall_led_map(power_w: float = 5.0) -> LedMap:
    """The hall's 200 LEDs (module docstring)."""
    return office_led_map(*HALL_LEDS, room_m=np.array(HALL_M), power_w=power_w)


@dataclass(frozen=True)
class AisleLap:
    """One lap around the stadium about ``centre_y`` (module docstring), starting
    ``start_fraction`` of the way round; roll and pitch of ``wobble_deg`` with ``phases``."""

    centre_y: float
    start_fraction: float = 0.0
    height_m: float = 0.30
    wobble_deg: float = 1.4
    phases: tuple[float, float] = (0.0, 0.0)
    lap_s: float = LAP_S

    def poses(self, seconds: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``world_R_rx`` (K, 3, 3) and ``world_t_rx`` (K, 3), m, at ``seconds`` (K,)."""
        seconds = np.asarray(seconds, dtype=np.float64)
        half, radius = STADIUM_HALF_LENGTH_M, STADIUM_RADIUS_M
        straight, bend = 2 * half, np.pi * radius
        perimeter = 2 * straight + 2 * bend
        s = np.mod((seconds / self.lap_s + self.start_fraction) * perimeter, perimeter)
        centre_x = HALL_M[0] / 2
        x, y, heading = np.empty_like(s), np.empty_like(s), np.empty_like(s)
        legs = np.cumsum([straight, bend, straight])
        first = s < legs[0]  # along y_c - r, towards +x
        x[first], y[first], heading[first] = centre_x - half + s[first], self.centre_y - radius, 0.0
        turn = (s >= legs[0]) & (s < legs[1])  # the +x end, counterclockwise
        angle = (s[turn] - legs[0]) / radius - np.pi / 2
        x[turn] = centre_x + half + radius * np.cos(angle)
        y[turn] = self.centre_y + radius * np.sin(angle)
        heading[turn] = angle + np.pi / 2
        back = (s >= legs[1]) & (s < legs[2])  # along y_c + r, towards -x
        x[back], y[back], heading[back] = centre_x + half - (s[back] - legs[1]), \
            self.centre_y + radius, np.pi
        end = s >= legs[2]  # the -x end
        angle = (s[end] - legs[2]) / radius + np.pi / 2
        x[end] = centre_x - half + radius * np.cos(angle)
        y[end] = self.centre_y + radius * np.sin(angle)
        heading[end] = angle + np.pi / 2
        amplitude = np.radians(self.wobble_deg)
        roll = amplitude * np.sin(2 * np.pi * _WOBBLE_HZ[0] * seconds + self.phases[0])
        pitch = amplitude * np.sin(2 * np.pi * _WOBBLE_HZ[1] * seconds + self.phases[1])
        world_t_rx = np.column_stack([x, y, np.full(s.shape, self.height_m)])
        return rot_z(heading) @ rot_x(roll) @ rot_y(pitch), world_t_rx


def hall_lap(log: int, logs: int = 20) -> AisleLap:
    """The lap of log ``log`` of ``logs``: round-robin over the stadiums, each stadium's logs
    starting evenly spread over its lap (phases of the wobble from the log's index)."""
    stadium = log % len(STADIUM_CENTRES_Y)
    per_stadium = int(np.ceil(logs / len(STADIUM_CENTRES_Y)))
    rng = np.random.default_rng([28, log])
    return AisleLap(STADIUM_CENTRES_Y[stadium], (log // len(STADIUM_CENTRES_Y)) / per_stadium,
                    phases=tuple(float(p) for p in rng.uniform(0.0, 2 * np.pi, 2)))
