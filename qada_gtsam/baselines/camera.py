"""The one mapping between QADA spot coordinates and an OpenCV pinhole image.

The QADA pinhole is ``s = km - h (x / z, y / z)`` (m, on the QPD). OpenCV's is
``u = fx x / z + cx``. With image coordinates in micrometres on the QPD, mirrored (the spot moves
opposite to the LED direction, as a camera image is inverted) and offset to keep them positive,

    u = OFFSET - s / UNIT,    fx = fy = h / UNIT,    (cx, cy) = OFFSET - km / UNIT,

and the receiver frame is the camera frame (z = boresight). The aspect ratio is 1 and there is no
distortion.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from qada_gtsam.intrinsics import Intrinsics

#: Size of one image unit ("pixel") on the QPD, m.
IMAGE_UNIT_M = 1e-6
#: Offset of the image coordinates, pixels (the QPD centre is at (OFFSET, OFFSET)).
IMAGE_OFFSET_PX = 10_000.0
#: Image size handed to OpenCV, pixels.
IMAGE_SIZE_PX = (int(2 * IMAGE_OFFSET_PX), int(2 * IMAGE_OFFSET_PX))


def spots_to_image(spots: NDArray[np.float64]) -> NDArray[np.float64]:
    """Image coordinates (px) of spot centres (m), shape (..., 2)."""
    return IMAGE_OFFSET_PX - np.asarray(spots, dtype=np.float64) / IMAGE_UNIT_M


def camera_matrix(intrinsics: Intrinsics) -> NDArray[np.float64]:
    """OpenCV camera matrix (3, 3) of QADA intrinsics."""
    focal = intrinsics.h / IMAGE_UNIT_M
    return np.array([[focal, 0.0, IMAGE_OFFSET_PX - intrinsics.um / IMAGE_UNIT_M],
                     [0.0, focal, IMAGE_OFFSET_PX - intrinsics.vm / IMAGE_UNIT_M],
                     [0.0, 0.0, 1.0]])


def intrinsics_from_camera_matrix(matrix: NDArray[np.float64]) -> Intrinsics:
    """QADA intrinsics of an OpenCV camera matrix (the mean of fx and fy gives h)."""
    focal = 0.5 * (matrix[0, 0] + matrix[1, 1])
    return Intrinsics(float((IMAGE_OFFSET_PX - matrix[0, 2]) * IMAGE_UNIT_M),
                      float((IMAGE_OFFSET_PX - matrix[1, 2]) * IMAGE_UNIT_M),
                      float(focal * IMAGE_UNIT_M))
