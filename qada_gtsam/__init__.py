"""qada-gtsam: pose estimation and self-calibration of QADA visible-light receivers on GTSAM.

Conventions (DESIGN.md): metres and radians; ``world_T_rx`` is a ``gtsam.Pose3`` with the receiver
z axis along the boresight and the QPD at z = -h; tangent vectors are ``[omega, v]`` with
``T.retract(xi) = T * Exp(xi)``.
"""

from qada_gtsam.config import (
    ConfigError,
    LedMap,
    ReceiverSpec,
    load_led_map,
    load_receiver,
    save_led_map,
    save_receiver,
)
from qada_gtsam.intrinsics import Intrinsics
from qada_gtsam.model.aperture import mu_to_spot, overlap_areas, spot_to_mu
from qada_gtsam.model.measurement import MuPrediction, predict_mu
from qada_gtsam.model.observation import (
    effective_snr,
    normalized_differences,
    normdiff_covariance,
    received_snr,
)
from qada_gtsam.model.projection import spot_centers
from qada_gtsam.model.usability import Usability

__all__ = [
    "ConfigError",
    "Intrinsics",
    "LedMap",
    "MuPrediction",
    "ReceiverSpec",
    "Usability",
    "effective_snr",
    "load_led_map",
    "load_receiver",
    "mu_to_spot",
    "normalized_differences",
    "normdiff_covariance",
    "overlap_areas",
    "predict_mu",
    "received_snr",
    "save_led_map",
    "save_receiver",
    "spot_centers",
    "spot_to_mu",
]
