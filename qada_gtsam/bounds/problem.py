"""The estimation problem a bound is computed for: poses, LEDs, which observations are used, and
the layout of the parameter vector ``Theta`` (intrinsics first when estimated, then 6 per pose in
GTSAM's tangent ``[omega, v]``)."""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
from numpy.typing import NDArray

from qada_gtsam.config import LedMap, ReceiverSpec
from qada_gtsam.model.channel import expected_rss_jacobians
from qada_gtsam.model.measurement import predict_mu


@dataclass(frozen=True)
class BoundProblem:
    """Observations of ``P`` poses of the LEDs in ``led_map``.

    Attributes
    ----------
    world_R_rx : ndarray, shape (P, 3, 3)
    world_t_rx : ndarray, shape (P, 3)
        Poses (true or pseudo-true), m.
    intrinsics : ndarray, shape (3,) or (7,)
        The model vector: ``[um, vm, h]`` (m) or the as-built ``theta`` (quadrant gains and dead
        cross too, :mod:`qada_gtsam.intrinsics`); when estimated, ``Theta`` starts with all of
        its entries (the gains and the gap as nuisance parameters of km and h, or of interest).
    led_map : LedMap
    receiver : ReceiverSpec
    usable : ndarray of bool, shape (P, N)
        Observations that enter the bound.
    estimate_intrinsics : bool
        Whether ``Theta`` holds the intrinsics (calibration) or only the poses.
    """

    world_R_rx: NDArray[np.float64]
    world_t_rx: NDArray[np.float64]
    intrinsics: NDArray[np.float64]
    led_map: LedMap
    receiver: ReceiverSpec
    usable: NDArray[np.bool_]
    estimate_intrinsics: bool

    @property
    def pose_count(self) -> int:
        return int(self.world_R_rx.shape[0])

    @property
    def offset(self) -> int:
        """Column of the first pose parameter."""
        return int(np.size(self.intrinsics)) if self.estimate_intrinsics else 0

    @property
    def size(self) -> int:
        """Number of parameters ``n``."""
        return self.offset + 6 * self.pose_count

    def jacobian_rows(self, d_pose: NDArray[np.float64],
                      d_k: NDArray[np.float64]) -> NDArray[np.float64]:
        """Dense Jacobian rows of the used observations, shape (J, m, n), from per-(pose, LED)
        derivatives ``d_pose`` (P, N, m, 6) and ``d_k`` (P, N, m, 3 or 7)."""
        pose_index, _ = np.nonzero(self.usable)
        used_pose = d_pose[self.usable]
        rows = np.zeros((used_pose.shape[0], used_pose.shape[1], self.size))
        if self.estimate_intrinsics:
            rows[:, :, :self.offset] = d_k[self.usable]
        columns = self.offset + 6 * pose_index[:, None] + np.arange(6)
        rows[np.arange(rows.shape[0])[:, None, None], np.arange(rows.shape[1])[None, :, None],
             columns[:, None, :]] = used_pose
        return rows

    def normdiff(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``mu`` of the used observations (J, 2) and their Jacobian rows (J, 2, n)."""
        prediction = predict_mu(self.world_R_rx, self.world_t_rx, self.led_map.positions,
                                self.intrinsics, self.receiver.aperture_radius, jacobians=True,
                                luminaires=self.led_map.luminaires)
        return (prediction.mu[self.usable],
                self.jacobian_rows(prediction.d_mu_d_pose, prediction.d_mu_d_intrinsics))

    def rss(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Noiseless RSS of the used observations (J, 4) and their Jacobian rows (J, 4, n)."""
        g, d_pose, d_k = expected_rss_jacobians(self.world_R_rx, self.world_t_rx, self.led_map,
                                                self.intrinsics, self.receiver)
        return g[self.usable], self.jacobian_rows(d_pose, d_k)

    def retract(self, delta: NDArray[np.float64]) -> BoundProblem:
        """The problem at ``Theta (+) delta`` (poses by ``T * Exp``, intrinsics by addition)."""
        rotations, translations = [], []
        for index in range(self.pose_count):
            pose = gtsam.Pose3(gtsam.Rot3(self.world_R_rx[index]),
                               gtsam.Point3(*self.world_t_rx[index]))
            start = self.offset + 6 * index
            moved = pose.retract(delta[start:start + 6])
            rotations.append(moved.rotation().matrix())
            translations.append(np.asarray(moved.translation()))
        k = (self.intrinsics + delta[:self.offset] if self.estimate_intrinsics
             else self.intrinsics)
        return BoundProblem(np.stack(rotations), np.stack(translations), k, self.led_map,
                            self.receiver, self.usable, self.estimate_intrinsics)


def quadratic_sum(rows: NDArray[np.float64], weights: NDArray[np.float64]) -> NDArray[np.float64]:
    """``sum_j rows_j^T weights_j rows_j`` for rows (J, m, n) and weights (J, m, m), (n, n)."""
    return np.einsum("jan,jab,jbm->nm", rows, weights, rows)
