"""The camera-calibration baseline (BAS, the paper's reference [33]): Zhang's planar method.

``cv2.calibrateCamera`` on spot centres from eq. 29, mapped by :mod:`qada_gtsam.baselines.camera`,
with the LEDs in their plane's frame (z = 0), the design intrinsics as the initial guess, the aspect
ratio fixed at 1 and no distortion: it estimates ``h`` and ``(um, vm)`` with the NT poses.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import gtsam
import numpy as np

from qada_gtsam.baselines.camera import (
    IMAGE_SIZE_PX,
    IMAGE_UNIT_M,
    camera_matrix,
    intrinsics_from_camera_matrix,
    spots_to_image,
)
from qada_gtsam.baselines.pnp import MAX_REPROJECTION_RMS_OF_RADIUS
from qada_gtsam.calibration.bench import implausible_intrinsics
from qada_gtsam.config import ReceiverSpec
from qada_gtsam.epoch import EpochObservation
from qada_gtsam.intrinsics import Intrinsics
from qada_gtsam.model.spot_model import spot_from_differences
from qada_gtsam.per_epoch.start import is_coplanar, plane_frame, pose_from_camera

CALIBRATION_FLAGS = (cv2.CALIB_USE_INTRINSIC_GUESS | cv2.CALIB_FIX_ASPECT_RATIO
                     | cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_K1 | cv2.CALIB_FIX_K2
                     | cv2.CALIB_FIX_K3)
MIN_LEDS_PER_VIEW = 4
MIN_VIEWS = 2


@dataclass(frozen=True)
class BaselineCalibration:
    """Result of :func:`bas_calibrate`.

    Attributes
    ----------
    intrinsics : Intrinsics or None
    poses : list of gtsam.Pose3
        ``world_T_rx`` per used epoch.
    used_epochs : list of int
    ok : bool
    reason : str
    reprojection_rms : float
        OpenCV's RMS reprojection error, m on the QPD.
    """

    intrinsics: Intrinsics | None
    poses: list[gtsam.Pose3] = field(default_factory=list)
    used_epochs: list[int] = field(default_factory=list)
    ok: bool = False
    reason: str = ""
    reprojection_rms: float = float("nan")


def bas_calibrate(epochs: Sequence[EpochObservation], receiver: ReceiverSpec, *,
                  initial_intrinsics: Intrinsics | None = None,
                  max_reprojection_rms: float | None = None) -> BaselineCalibration:
    """Calibrate with ``cv2.calibrateCamera`` from the epochs' spot centres.

    Epochs with fewer than 4 usable LEDs are skipped; the LEDs of all epochs must be coplanar.
    Failures (OpenCV errors, a reprojection RMS above ``max_reprojection_rms``, default ``0.2 l``,
    a non-positive focal length, intrinsics outside the plausible region of
    :func:`~qada_gtsam.calibration.bench.implausible_intrinsics`, the same check as for the
    proposed calibration) are returned with ``ok`` False and the reason.
    """
    start = initial_intrinsics or receiver.intrinsics
    used = [index for index, epoch in enumerate(epochs) if len(epoch) >= MIN_LEDS_PER_VIEW]
    if len(used) < MIN_VIEWS:
        return BaselineCalibration(None, reason=f"needs {MIN_VIEWS} views of >= "
                                                f"{MIN_LEDS_PER_VIEW} LEDs, has {len(used)}")
    all_leds = np.concatenate([epochs[index].led_positions for index in used])
    if not is_coplanar(all_leds):
        return BaselineCalibration(None, reason="Zhang's method needs coplanar LEDs")
    world_T_plane = plane_frame(all_leds)
    objects, images = [], []
    for index in used:
        epoch = epochs[index]
        points = np.asarray(world_T_plane.transformTo(np.ascontiguousarray(epoch.led_positions.T))).T
        points[:, 2] = 0.0
        objects.append(np.ascontiguousarray(points, dtype=np.float64))
        spots = spot_from_differences(epoch.t, receiver.intrinsics.model_vector(),
                                      receiver.aperture_radius)
        images.append(np.ascontiguousarray(spots_to_image(spots), dtype=np.float64))
    criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-15)
    try:
        rms, matrix, _, rvecs, tvecs = cv2.calibrateCamera(
            objects, images, IMAGE_SIZE_PX, camera_matrix(start), np.zeros(5),
            flags=CALIBRATION_FLAGS, criteria=criteria)
    except cv2.error as exc:
        return BaselineCalibration(None, used_epochs=used,
                                   reason=f"cv2.calibrateCamera failed: {exc.err}")
    rms_m = float(rms) * IMAGE_UNIT_M
    threshold = max_reprojection_rms or MAX_REPROJECTION_RMS_OF_RADIUS * receiver.aperture_radius
    if matrix[0, 0] <= 0:
        return BaselineCalibration(None, used_epochs=used, reason="non-positive focal length",
                                   reprojection_rms=rms_m)
    intrinsics = intrinsics_from_camera_matrix(matrix)
    implausible = implausible_intrinsics(intrinsics.as_vector(), receiver, start)
    if implausible:
        return BaselineCalibration(intrinsics, [], used, False, implausible, rms_m)
    poses = [world_T_plane.compose(pose_from_camera(r, t)) for r, t in zip(rvecs, tvecs, strict=True)]
    if not rms_m <= threshold:
        return BaselineCalibration(intrinsics, poses, used, False,
                                   f"reprojection check failed: RMS {rms_m * 1e6:.0f} um",
                                   rms_m)
    return BaselineCalibration(intrinsics, poses, used, True, "ok", rms_m)
