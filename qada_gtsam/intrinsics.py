"""Receiver intrinsics ``k = (um, vm, h)``: aperture misalignment and height."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from qada_gtsam._validation import as_finite_array, check_positive


@dataclass(frozen=True)
class Intrinsics:
    """Intrinsic parameters of a QADA receiver (DESIGN section 2).

    Attributes
    ----------
    um, vm : float
        Misalignment of the aperture centre over the QPD centre along the receiver x and y axes, m.
    h : float
        Aperture height above the QPD plane, m; must be > 0.
    """

    um: float
    vm: float
    h: float

    def __post_init__(self) -> None:
        as_finite_array([self.um, self.vm], "intrinsics (um, vm)")
        check_positive(self.h, "aperture height h")

    @classmethod
    def from_vector(cls, k: ArrayLike) -> Intrinsics:
        """Build from a 3-vector ``[um, vm, h]`` in metres."""
        vector = as_finite_array(k, "intrinsics vector", ndim=1, last_dim=3)
        return cls(float(vector[0]), float(vector[1]), float(vector[2]))

    def as_vector(self) -> NDArray[np.float64]:
        """Return ``[um, vm, h]`` in metres, shape (3,)."""
        return np.array([self.um, self.vm, self.h])

    @property
    def misalignment(self) -> NDArray[np.float64]:
        """``km = [um, vm]`` in metres, shape (2,)."""
        return np.array([self.um, self.vm])

    def to_dict(self) -> dict[str, float]:
        """Plain mapping ``{um, vm, h}`` (metres) for YAML and JSON."""
        return {key: float(value) for key, value in asdict(self).items()}
