"""GTSAM factors built on the QADA measurement model (installed as ``qada_gtsam.factors``)."""

from qada_gtsam.factors.normdiff import (
    NormDiffModel,
    Robust,
    Weighting,
    pose_factor,
    pose_intrinsics_factor,
)

__all__ = ["NormDiffModel", "Robust", "Weighting", "pose_factor", "pose_intrinsics_factor"]
