"""Pose baselines: PnP (non-iterative) and BAS (iterative reprojection least squares).

Both see only spot centres recovered from ``t`` by eq. 29 (:func:`~qada_gtsam.mu_to_spot`), mapped to
an image by :mod:`qada_gtsam.baselines.camera`. A solution is a failure when an LED lands behind the
receiver or the RMS reprojection error fails the reprojection check: with a known noise level it
must stay below ``REPROJECTION_NOISE_FACTOR`` times the RMS spot noise predicted from eq. 20
(``sqrt(Sigma_jj) / (d mu_j / d s_j)`` per axis, floored at ``1e-4 l``); with an unknown one below
``0.2 l``. EPnP breaks down on planar targets: on a fronto-parallel ceiling grossly, on the tilted
bench by returning the mirror solution of the planar ambiguity, tens of micrometres of reprojection
error away, which only the noise-scaled check catches.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import gtsam
import numpy as np
from numpy.typing import NDArray

from qada_gtsam.baselines.camera import IMAGE_UNIT_M, camera_matrix, spots_to_image
from qada_gtsam.epoch import EpochObservation
from qada_gtsam.intrinsics import Intrinsics
from qada_gtsam.model.aperture import mu_of_spot, mu_to_spot
from qada_gtsam.model.observation import normdiff_covariance
from qada_gtsam.model.projection import points_in_receiver
from qada_gtsam.model.spot_model import spot_from_differences
from qada_gtsam.per_epoch.start import pose_from_camera, solve_pnp_candidates

PNP_SOLVERS = {"sqpnp": cv2.SOLVEPNP_SQPNP, "ippe": cv2.SOLVEPNP_IPPE, "epnp": cv2.SOLVEPNP_EPNP,
               "iterative": cv2.SOLVEPNP_ITERATIVE}
#: Failure threshold on the RMS reprojection error without a noise level, fraction of ``l``.
MAX_REPROJECTION_RMS_OF_RADIUS = 0.2
#: With a noise level: multiple of the predicted RMS spot noise, and the floor as a fraction of ``l``.
REPROJECTION_NOISE_FACTOR = 5.0
REPROJECTION_FLOOR_OF_RADIUS = 1e-4


@dataclass(frozen=True)
class BaselinePose:
    """Result of a pose baseline.

    Attributes
    ----------
    world_T_rx : gtsam.Pose3 or None
    ok : bool
    reason : str
    reprojection_rms : float
        RMS distance between observed and reprojected spot centres, m (NaN without a solution).
    """

    world_T_rx: gtsam.Pose3 | None
    ok: bool
    reason: str
    reprojection_rms: float


def reprojection_rms(pose: gtsam.Pose3, led_positions: NDArray[np.float64],
                     image: NDArray[np.float64], matrix: NDArray[np.float64]) -> float:
    """RMS reprojection error (m on the QPD) of ``pose``; inf when an LED is behind it."""
    p_rx = points_in_receiver(pose.rotation().matrix(), np.asarray(pose.translation()),
                              led_positions)
    if np.any(p_rx[:, 2] <= 0):
        return float("inf")
    projected = (p_rx @ matrix.T)[:, :2] / p_rx[:, 2:3]
    return float(np.sqrt(np.mean(np.sum((projected - image) ** 2, axis=1)))) * IMAGE_UNIT_M


def reprojection_threshold(epoch: EpochObservation, aperture_radius: float) -> float:
    """RMS reprojection error (m) above which a camera solution is a failure (module docstring)."""
    if not epoch.noise_known:
        return MAX_REPROJECTION_RMS_OF_RADIUS * aperture_radius
    spots = mu_to_spot(epoch.t, aperture_radius, clip=True)
    _, slope = mu_of_spot(spots, aperture_radius, derivative=True)
    variance = np.diagonal(normdiff_covariance(epoch.t, epoch.snr, 0.0), axis1=-2, axis2=-1)
    with np.errstate(divide="ignore"):
        spot_variance = variance / np.maximum(slope, 1e-12) ** 2
    predicted = float(np.sqrt(np.mean(np.sum(spot_variance, axis=1))))
    return max(REPROJECTION_NOISE_FACTOR * predicted, REPROJECTION_FLOOR_OF_RADIUS * aperture_radius)


def camera_pose(epoch: EpochObservation, intrinsics: Intrinsics, aperture_radius: float, *,
                solver: str = "sqpnp", refine: bool = False,
                max_reprojection_rms: float | None = None) -> BaselinePose:
    """Pose from spot centres by an OpenCV PnP solver, optionally refined by
    ``cv2.solvePnPRefineLM`` (reprojection least squares: the BAS pose of the paper).

    Parameters
    ----------
    epoch : EpochObservation
    intrinsics : Intrinsics
        Used for the camera matrix.
    aperture_radius : float
        ``l``, m (for eq. 29).
    solver : {"sqpnp", "ippe", "epnp", "iterative"}
    refine : bool
        Refine the best candidate with Levenberg-Marquardt on the reprojection error.
    max_reprojection_rms : float, optional
        Failure threshold, m; default :func:`reprojection_threshold`.
    """
    if solver not in PNP_SOLVERS:
        raise ValueError(f"solver must be one of {sorted(PNP_SOLVERS)}, got {solver!r}")
    threshold = max_reprojection_rms or reprojection_threshold(epoch, aperture_radius)
    minimum = 3 if solver == "sqpnp" else 4
    if len(epoch) < minimum:
        return BaselinePose(None, False, f"{len(epoch)} usable LED(s); {solver} needs {minimum}",
                            float("nan"))
    image = spots_to_image(spot_from_differences(epoch.t, intrinsics.model_vector(),
                                                 aperture_radius))
    matrix = camera_matrix(intrinsics)
    candidates = solve_pnp_candidates(epoch.led_positions, image, PNP_SOLVERS[solver], matrix)
    scored = [(reprojection_rms(pose, epoch.led_positions, image, matrix), pose)
              for pose in candidates]
    if not scored:
        return BaselinePose(None, False, f"{solver} found no solution", float("nan"))
    error, pose = min(scored, key=lambda item: item[0])
    if refine and np.isfinite(error):
        rotation = pose.rotation().matrix().T
        rvec, _ = cv2.Rodrigues(rotation)
        tvec = -rotation @ np.asarray(pose.translation())
        rvec, tvec = cv2.solvePnPRefineLM(np.ascontiguousarray(epoch.led_positions), image, matrix,
                                          None, rvec, tvec.reshape(3, 1))
        pose = pose_from_camera(rvec, tvec)
        error = reprojection_rms(pose, epoch.led_positions, image, matrix)
    if not np.isfinite(error):
        return BaselinePose(pose, False, f"{solver}: every solution puts an LED behind the receiver",
                            error)
    if not error <= threshold:
        return BaselinePose(pose, False, f"reprojection check failed: RMS {error * 1e6:.0f} um > "
                            f"{threshold * 1e6:.0f} um", error)
    return BaselinePose(pose, True, "ok", error)
