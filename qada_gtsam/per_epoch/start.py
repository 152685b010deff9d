"""Closed-form initial poses without ground truth (paper section 3.1, eq. 29).

Spot centres come from ``t`` by :func:`~qada_gtsam.model.spot_model.spot_from_differences`; the pinhole model
``s = km - h (x/z, y/z)`` turns them into normalized image coordinates ``(km - s) / h = (x/z, y/z)``
in the receiver frame, which is then an OpenCV camera frame with an identity camera matrix (z
forward). Candidates come from SQPnP (a non-minimal, globally optimal solver that takes the place of
the DLT; 3 LEDs suffice) and, for 4 or more coplanar LEDs (a ceiling, a bench), from the planar
homography solution IPPE; the candidate with the smallest reprojection error that sees every LED in
front wins. OpenCV's IPPE silently assumes object points in the plane z = 0 (given ceiling LEDs at
z = 3 m it returns two wrong candidates): coplanar LEDs are mapped to their own plane frame for it
and the pose mapped back.

With ``robust`` (an epoch that may hold reflections) candidates are ranked by a truncated
reprojection error (each LED's squared error capped at ``ROBUST_REPROJECTION**2``) so that a few
wrong spots cannot choose the pose, and when the best of them leaves an LED beyond that cap,
OpenCV's RANSAC (``solvePnPRansac`` on minimal AP3P samples) adds its candidate. A clean epoch
thus starts where the plain estimator starts.
"""

from __future__ import annotations

import cv2
import gtsam
import numpy as np
from numpy.typing import NDArray

from qada_gtsam.epoch import EpochObservation
from qada_gtsam.model.projection import points_in_receiver
from qada_gtsam.model.spot_model import spot_from_differences

_COPLANAR_RATIO = 1e-6
#: Inlier threshold of the robust initialization, in normalized image coordinates (x/z, y/z): a
#: spot error of 1/20 of the aperture height, several noise std of a weak LED at 5 W, where a
#: reflection's spot is typically ten times further off.
ROBUST_REPROJECTION = 0.05


def normalized_image_points(epoch: EpochObservation, k: NDArray[np.float64],
                            aperture_radius: float) -> NDArray[np.float64]:
    """``(x/z, y/z)`` of each LED from its ``t`` (eq. 29, inverted on the as-built areas for a
    model vector ``theta``, and the pinhole model), shape (N, 2)."""
    spots = spot_from_differences(epoch.t, k, aperture_radius)
    return (k[:2] - spots) / k[2]


def is_coplanar(points: NDArray[np.float64], ratio: float = _COPLANAR_RATIO) -> bool:
    """Whether points of shape (N, 3) lie on one plane: the smallest singular value of the
    centred points at most ``ratio`` times the largest."""
    centred = points - points.mean(axis=0)
    singular = np.linalg.svd(centred, compute_uv=False)
    return bool(singular[-1] <= ratio * max(singular[0], 1e-300))


def pose_from_camera(rvec: NDArray[np.float64], tvec: NDArray[np.float64]) -> gtsam.Pose3:
    """``world_T_rx`` from OpenCV's ``p_rx = R p_W + t`` (``rvec``, ``tvec``)."""
    rx_R_world, _ = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64))
    world_R_rx = rx_R_world.T
    return gtsam.Pose3(gtsam.Rot3(world_R_rx), gtsam.Point3(*(-world_R_rx @ np.ravel(tvec))))


def plane_frame(points: NDArray[np.float64]) -> gtsam.Pose3:
    """``world_T_plane`` of coplanar points (N, 3): origin at their centroid, z along the normal."""
    centroid = points.mean(axis=0)
    _, _, rows = np.linalg.svd(points - centroid)
    axes = rows.T.copy()
    if np.linalg.det(axes) < 0:
        axes[:, 2] *= -1.0
    return gtsam.Pose3(gtsam.Rot3(axes), gtsam.Point3(*centroid))


def solve_pnp_candidates(world_points: NDArray[np.float64], image_points: NDArray[np.float64],
                         flag: int, camera_matrix: NDArray[np.float64] | None = None
                         ) -> list[gtsam.Pose3]:
    """All solutions of ``cv2.solvePnPGeneric`` as ``world_T_rx`` poses.

    ``image_points`` (N, 2) are normalized coordinates unless ``camera_matrix`` (3, 3) is given;
    they are normalized here in any case (OpenCV's IPPE was seen to return NaN poses for a
    symmetric LED patch with a pixel camera matrix, and exact ones with normalized coordinates).
    For ``cv2.SOLVEPNP_IPPE`` the (coplanar) points are solved in their plane frame.
    """
    image = np.asarray(image_points, dtype=np.float64)
    if camera_matrix is not None:
        homogeneous = np.column_stack([image, np.ones(len(image))]) @ np.linalg.inv(camera_matrix).T
        image = homogeneous[:, :2] / homogeneous[:, 2:3]
    world_T_object = (plane_frame(world_points) if flag == cv2.SOLVEPNP_IPPE
                      else gtsam.Pose3())
    object_points = np.asarray(world_T_object.transformTo(
        np.ascontiguousarray(np.asarray(world_points, dtype=np.float64).T))).T
    try:
        count, rvecs, tvecs, _ = cv2.solvePnPGeneric(
            np.ascontiguousarray(object_points), np.ascontiguousarray(image), np.eye(3), None,
            flags=flag)
    except cv2.error:
        return []
    return [world_T_object.compose(pose_from_camera(rvecs[i], tvecs[i])) for i in range(int(count))]


def initial_pose(epoch: EpochObservation, k: NDArray[np.float64], aperture_radius: float, *,
                 robust: bool = False, image: NDArray[np.float64] | None = None
                 ) -> tuple[gtsam.Pose3 | None, str]:
    """Closed-form pose from the epoch's normalized differences and intrinsics ``k`` (m).

    ``robust`` adds RANSAC candidates and ranks by the truncated error (module docstring).
    ``image`` (N, 2) gives :func:`normalized_image_points` when the caller has them.

    Returns
    -------
    pose : gtsam.Pose3 or None
        The candidate with the smallest (truncated) reprojection error that sees every LED in front.
    reason : str
        Which solver gave it, or why none did.
    """
    if len(epoch) < 3:
        return None, f"{len(epoch)} usable LED(s); a pose needs at least 3"
    if image is None:
        image = normalized_image_points(epoch, k, aperture_radius)
    solvers = {"sqpnp": cv2.SOLVEPNP_SQPNP}
    if len(epoch) >= 4 and is_coplanar(epoch.led_positions):
        solvers["ippe"] = cv2.SOLVEPNP_IPPE
    candidates = [(name, pose) for name, flag in solvers.items()
                  for pose in solve_pnp_candidates(epoch.led_positions, image, flag)]
    cap = ROBUST_REPROJECTION**2 if robust else np.inf
    best, worst_led, best_name = _best_candidate(candidates, epoch.led_positions, image, cap)
    if robust and len(epoch) >= 4 and worst_led > cap:
        candidates += [("ransac", pose) for pose in _ransac_candidates(epoch.led_positions, image)]
        best, _, best_name = _best_candidate(candidates, epoch.led_positions, image, cap)
    if best is None:
        return None, "no closed-form solution with every LED in front of the receiver"
    return best, best_name


def _best_candidate(candidates: list[tuple[str, gtsam.Pose3]], world_points: NDArray[np.float64],
                    image: NDArray[np.float64], cap: float
                    ) -> tuple[gtsam.Pose3 | None, float, str]:
    """The candidate with the smallest capped reprojection error that sees every LED in front,
    its largest squared LED error, and its solver's name."""
    best, best_error, worst_led, best_name = None, np.inf, np.inf, ""
    for name, pose in candidates:
        p_rx = points_in_receiver(pose.rotation().matrix(), np.asarray(pose.translation()),
                                  world_points)
        if np.any(p_rx[:, 2] <= 0):
            continue
        squared = np.sum((p_rx[:, :2] / p_rx[:, 2:3] - image) ** 2, axis=1)
        error = float(np.sum(np.minimum(squared, cap)))
        if error < best_error:
            best, best_error, worst_led, best_name = pose, error, float(squared.max()), name
    return best, worst_led, best_name


def _ransac_candidates(world_points: NDArray[np.float64], image_points: NDArray[np.float64]
                       ) -> list[gtsam.Pose3]:
    """OpenCV's RANSAC PnP on normalized coordinates (a fixed seed: reproducible; its SQPnP
    variant was seen to fail where AP3P samples succeed)."""
    cv2.setRNGSeed(0)
    try:
        found, rvec, tvec, inliers = cv2.solvePnPRansac(
            np.ascontiguousarray(world_points, dtype=np.float64),
            np.ascontiguousarray(image_points, dtype=np.float64), np.eye(3), None,
            iterationsCount=200, reprojectionError=ROBUST_REPROJECTION, confidence=0.999,
            flags=cv2.SOLVEPNP_AP3P)
    except cv2.error:
        return []
    if not found or inliers is None or len(inliers) < 3:
        return []
    return [pose_from_camera(rvec, tvec)]
