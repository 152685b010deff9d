"""A level floor: a prior on each pose's height, and optionally a bound on its tilt, for a
receiver carried by a ground robot.

A receiver on a ground robot moves at a known height over a level floor, its boresight (the
receiver's z axis, ``DESIGN.md``) close to the world's up. Per pose ``world_T_rx = (R, t)`` the
prior's whitened error is

    e = [(t_z - z0) / s_z,  max(0, |(R e3)_xy| - sin(B)) / (W sin(B))]

``(R e3)_xy`` is the boresight's horizontal part, of length ``sin(tilt)``: the second row is zero
while the tilt is within the bound ``B`` (no pull on a pose that keeps it) and grows steeply
beyond it (a wall of width ``W`` = :data:`TILT_WALL_FRACTION` of the bound), so that a mirror
or flipped pose far outside it is not a minimum. It is a bound, not a Gaussian prior on the tilt:
a receiver's tilt varies slowly, and a per-pose Gaussian on it weighs the same slow error once
per epoch (measured on a 20 s ground-robot log at 5 W, a 1 degree std on a tilt of 1.4 degrees
amplitude took the position APE from 1.45 to 3.5 cm, the fit test's chi2/dof to 1.033). The
height's ``s_z`` is per pose too: the floor's unevenness and the robot's suspension about a
height ``z0`` known better than ``s_z / sqrt(epochs)``, which the prior takes as exact.

Jacobians are for GTSAM's right perturbation ``[omega, v]`` (``R Exp(omega)``, ``t + R v``):

    d t_z / d v = e3^T R,    d (R e3) / d omega = -R [e3]x = [-R e2, R e1, 0]

One function (:func:`level_floor_errors`) serves the batched smoother, the survey and its bound
(for all epochs at once) and the GTSAM graphs (:meth:`LevelFloor.factor`, a batch of one).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import gtsam
import numpy as np
from numpy.typing import NDArray

_NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_HEIGHT_PATTERN = re.compile(rf"^\s*({_NUMBER})\s*(?:\+-|\+/-|±)\s*({_NUMBER})\s*$")
#: Width of the tilt bound's wall, as a fraction of the bound (module docstring).
TILT_WALL_FRACTION = 0.1


@dataclass(frozen=True)
class LevelFloor:
    """The prior of the module docstring: the receiver's height ``height_m`` +- ``height_std_m``
    (world z, m, per pose) and, with ``tilt_max_rad``, a bound on the boresight's tilt from the
    world's up (rad, in ``(0, pi/2)``)."""

    height_m: float
    height_std_m: float
    tilt_max_rad: float | None = None

    def __post_init__(self) -> None:
        if not np.isfinite(self.height_m):
            raise ValueError(f"the floor's height must be finite, got {self.height_m!r}")
        if not (np.isfinite(self.height_std_m) and self.height_std_m > 0):
            raise ValueError(f"the height's std must be > 0 m, got {self.height_std_m!r}")
        if self.tilt_max_rad is not None and not 0 < self.tilt_max_rad < np.pi / 2:
            raise ValueError(f"the tilt bound must be in (0, 90) degrees, got "
                             f"{np.degrees(self.tilt_max_rad)!r}")

    @classmethod
    def parse(cls, text: str, tilt_max_deg: float | None = None) -> LevelFloor:
        """From ``"Z+-S"`` (also ``Z+/-S``, ``Z±S``; m) and a tilt bound in degrees."""
        match = _HEIGHT_PATTERN.match(text)
        if match is None:
            raise ValueError(f"--height takes the receiver's height and its std as Z+-S in "
                             f"metres, e.g. 0.30+-0.005; got {text!r}")
        return cls(float(match.group(1)), float(match.group(2)),
                   None if tilt_max_deg is None else float(np.radians(tilt_max_deg)))

    @property
    def rows(self) -> int:
        """Rows of the error per pose: 1 (height) or 2 (height and the tilt bound)."""
        return 1 if self.tilt_max_rad is None else 2

    def errors(self, world_R_rx: NDArray[np.float64], world_t_rx: NDArray[np.float64],
               jacobians: bool = True
               ) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
        """:func:`level_floor_errors` with this floor."""
        return level_floor_errors(self, world_R_rx, world_t_rx, jacobians)

    def factor(self, key: int) -> gtsam.CustomFactor:
        """The prior on the ``Pose3`` at ``key`` (whitened errors, unit noise model)."""

        def residual(factor: gtsam.CustomFactor, values: gtsam.Values,
                     jacobians: list[NDArray[np.float64]] | None) -> NDArray[np.float64]:
            pose = values.atPose3(factor.keys()[0])
            error, jacobian = self.errors(pose.rotation().matrix()[None],
                                          np.asarray(pose.translation())[None],
                                          jacobians is not None)
            if jacobians is not None:
                jacobians[0] = jacobian[0]
            return error[0]

        return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(self.rows), [key], residual)

    def to_dict(self) -> dict:
        return {"height_m": self.height_m, "height_std_m": self.height_std_m,
                "tilt_max_deg": None if self.tilt_max_rad is None
                else float(np.degrees(self.tilt_max_rad))}


def level_floor_errors(floor: LevelFloor, world_R_rx: NDArray[np.float64],
                       world_t_rx: NDArray[np.float64], jacobians: bool = True
                       ) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
    """Whitened errors (B, r) of B poses (rotations (B, 3, 3), positions (B, 3), m) and, with
    ``jacobians``, their derivatives (B, r, 6) for ``[omega, v]`` (module docstring)."""
    count = world_t_rx.shape[0]
    height = (world_t_rx[:, 2] - floor.height_m) / floor.height_std_m
    if floor.tilt_max_rad is None:
        errors = height[:, None]
    else:
        horizontal = world_R_rx[:, :2, 2]  # (B, 2): the boresight's horizontal part
        length = np.linalg.norm(horizontal, axis=1)
        limit = np.sin(floor.tilt_max_rad)
        wall = TILT_WALL_FRACTION * limit
        errors = np.column_stack([height, np.maximum(length - limit, 0.0) / wall])
    if not jacobians:
        return errors, None
    jacobian = np.zeros((count, floor.rows, 6))
    jacobian[:, 0, 3:6] = world_R_rx[:, 2, :] / floor.height_std_m
    if floor.tilt_max_rad is not None:
        beyond = length > limit
        d_horizontal = np.zeros((count, 2, 3))  # d (R e3)_xy / d omega
        d_horizontal[:, :, 0] = -world_R_rx[:, :2, 1]
        d_horizontal[:, :, 1] = world_R_rx[:, :2, 0]
        unit = np.where(beyond[:, None], horizontal / np.where(length > 0, length, 1.0)[:, None],
                        0.0)
        jacobian[:, 1, 0:3] = np.einsum("bi,bij->bj", unit, d_horizontal) / wall
    return errors, jacobian
