"""The IMU file (DESIGN section 4): Kalibr's ``imu.yaml`` keys plus the extrinsic and time offset.

``T_rx_imu`` maps points in the IMU frame into the receiver frame (``rx_T_imu``); ``time_offset``
is ``t_rx = t_imu + time_offset`` (s). The noise densities are continuous-time: white noise
``gyroscope_noise_density`` (rad/s/sqrt(Hz)) and ``accelerometer_noise_density``
(m/s^2/sqrt(Hz)), bias random walks ``gyroscope_random_walk`` (rad/s^2/sqrt(Hz)) and
``accelerometer_random_walk`` (m/s^3/sqrt(Hz)). Optional ``gravity`` (m/s^2, along world -z;
default 9.81) and the initial biases' std for the estimators' prior and the simulator's draw:
``gyroscope_bias_std`` (rad/s, default 0.01) and ``accelerometer_bias_std`` (m/s^2, default 0.1).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from qada_gtsam.config import ConfigError, read_yaml

_REQUIRED = ("update_rate", "gyroscope_noise_density", "accelerometer_noise_density",
             "gyroscope_random_walk", "accelerometer_random_walk")


@dataclass(frozen=True)
class ImuSpec:
    """An IMU's noise model, rate, extrinsic and time offset (module docstring)."""

    update_rate: float
    gyroscope_noise_density: float
    accelerometer_noise_density: float
    gyroscope_random_walk: float
    accelerometer_random_walk: float
    rx_T_imu: NDArray[np.float64] = field(default_factory=lambda: np.eye(4))
    time_offset: float = 0.0
    gravity: float = 9.81
    gyroscope_bias_std: float = 0.01
    accelerometer_bias_std: float = 0.1

    def __post_init__(self) -> None:
        for name in (*_REQUIRED, "gravity", "gyroscope_bias_std", "accelerometer_bias_std"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ConfigError(f"IMU file: {name} must be a positive number, got {value!r}")
        transform = np.asarray(self.rx_T_imu, dtype=np.float64)
        if transform.shape != (4, 4) or not np.all(np.isfinite(transform)):
            raise ConfigError("IMU file: T_rx_imu must be a finite 4x4 matrix")
        rotation = transform[:3, :3]
        if (not np.allclose(rotation.T @ rotation, np.eye(3), atol=1e-6)
                or np.linalg.det(rotation) < 0 or not np.allclose(transform[3], [0, 0, 0, 1])):
            raise ConfigError("IMU file: T_rx_imu must be a rigid transform (rotation, "
                              "translation, last row 0 0 0 1)")
        if not np.isfinite(self.time_offset) or abs(self.time_offset) > 1.0:
            raise ConfigError(f"IMU file: time_offset must be finite and within 1 s, got "
                              f"{self.time_offset!r}")
        object.__setattr__(self, "rx_T_imu", transform)

    @property
    def rx_R_imu(self) -> NDArray[np.float64]:
        return self.rx_T_imu[:3, :3]

    @property
    def rx_t_imu(self) -> NDArray[np.float64]:
        """The IMU's origin in the receiver frame, m (the lever arm)."""
        return self.rx_T_imu[:3, 3]

    def to_dict(self) -> dict[str, Any]:
        return {"T_rx_imu": self.rx_T_imu.tolist(), "time_offset": self.time_offset,
                **{name: float(getattr(self, name)) for name in _REQUIRED},
                "gravity": self.gravity, "gyroscope_bias_std": self.gyroscope_bias_std,
                "accelerometer_bias_std": self.accelerometer_bias_std}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str = "IMU file") -> ImuSpec:
        if not isinstance(data, Mapping):
            raise ConfigError(f"{source}: expected a mapping of Kalibr's imu.yaml keys")
        missing = [key for key in _REQUIRED if key not in data]
        if missing:
            raise ConfigError(f"{source}: missing {missing} (Kalibr's imu.yaml keys)")
        try:
            return cls(**{key: float(data[key]) for key in _REQUIRED},
                       rx_T_imu=np.array(data.get("T_rx_imu", np.eye(4)), dtype=float),
                       time_offset=float(data.get("time_offset", 0.0)),
                       gravity=float(data.get("gravity", 9.81)),
                       gyroscope_bias_std=float(data.get("gyroscope_bias_std", 0.01)),
                       accelerometer_bias_std=float(data.get("accelerometer_bias_std", 0.1)))
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"{source}: {exc}") from None


def load_imu(path: str | Path) -> ImuSpec:
    """Read an IMU YAML file (module docstring)."""
    try:
        return ImuSpec.from_dict(read_yaml(path), source=str(path))
    except ConfigError as exc:
        raise ConfigError(str(exc) if str(path) in str(exc) else f"{path}: {exc}") from None
