"""qada-gtsam: pose estimation and self-calibration of QADA visible-light receivers on GTSAM.

Conventions (DESIGN.md): metres and radians; ``world_T_rx`` is a ``gtsam.Pose3`` with the receiver
z axis along the boresight and the QPD at z = -h; tangent vectors are ``[omega, v]`` with
``T.retract(xi) = T * Exp(xi)``.

The names below are imported when first used (``qada --help`` need not load GTSAM or SciPy).
"""

from importlib import import_module

_EXPORTS = {
    "ConfigError": "config",
    "LedMap": "config",
    "ReceiverSpec": "config",
    "load_led_map": "config",
    "load_receiver": "config",
    "save_led_map": "config",
    "save_receiver": "config",
    "Intrinsics": "intrinsics",
    "mu_to_spot": "model.aperture",
    "overlap_areas": "model.aperture",
    "spot_to_mu": "model.aperture",
    "MuPrediction": "model.measurement",
    "predict_mu": "model.measurement",
    "effective_snr": "model.observation",
    "normalized_differences": "model.observation",
    "normdiff_covariance": "model.observation",
    "received_snr": "model.observation",
    "spot_centers": "model.projection",
    "Usability": "model.usability",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(import_module(f"qada_gtsam.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
