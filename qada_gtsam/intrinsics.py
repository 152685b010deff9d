"""The receiver's parameters: the named set (DESIGN section 3) and the :class:`Intrinsics` values.

The paper's intrinsics are ``k = (um, vm, h)``. A receiver as built adds the relative gains of
quadrants 2-4 (to quadrant 1: the normalized differences see only ratios) and the width of the dead
cross between the quadrants. Together they form one parameter vector

``theta = [um, vm, h, gain_2, gain_3, gain_4, gap]``

defined in :data:`RECEIVER_PARAMETERS`; the ideal receiver has unit gains and no gap. The model takes
either the paper's 3-vector (the closed form of eq. 19-21) or the 7-vector (the as-built areas of
:mod:`qada_gtsam.model.spot_model`); which of them a run estimates is a :class:`ParameterSelection`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np
from numpy.typing import ArrayLike, NDArray

from qada_gtsam.model.validation import as_finite_array, check_positive


@dataclass(frozen=True)
class ReceiverParameter:
    """One parameter of the set: its name, unit, ideal value and scale.

    Attributes
    ----------
    name : str
    unit : str
        ``m`` or ``1`` (a gain ratio).
    ideal : float or None
        Value of the paper's ideal receiver (``None`` for ``h``: a design value).
    description : str
    scale : float
        The observability diagnostic's scale, in units of ``scale_of``: a change of this size
        has about the effect on ``t`` that a misalignment of ``l`` has.
    scale_of : str
        ``aperture`` (times ``l``), ``height`` (times ``h``) or ``unit`` (absolute).
    """

    name: str
    unit: str
    ideal: float | None
    description: str
    scale: float = 1.0
    scale_of: str = "unit"

    def diagnostic_scale(self, aperture_radius: float, height: float) -> float:
        """The scale of :attr:`scale` in the parameter's unit."""
        base = {"aperture": aperture_radius, "height": height, "unit": 1.0}[self.scale_of]
        return self.scale * base


#: The receiver's parameter set, in the order of the parameter vector ``theta``. The diagnostic
#: scales: km relative to ``l``, h to itself, a gain to 0.1 (10%), the dead cross to ``l / 10``
#: (a gap std above 5% of that, 12 um for the paper's aperture, is poorly observable next to the
#: 10-100 um of datasheets).
RECEIVER_PARAMETERS: tuple[ReceiverParameter, ...] = (
    ReceiverParameter("um", "m", 0.0, "aperture misalignment along x", 1.0, "aperture"),
    ReceiverParameter("vm", "m", 0.0, "aperture misalignment along y", 1.0, "aperture"),
    ReceiverParameter("h", "m", None, "aperture height over the QPD", 1.0, "height"),
    ReceiverParameter("gain_2", "1", 1.0, "gain of quadrant 2 relative to quadrant 1", 0.1),
    ReceiverParameter("gain_3", "1", 1.0, "gain of quadrant 3 relative to quadrant 1", 0.1),
    ReceiverParameter("gain_4", "1", 1.0, "gain of quadrant 4 relative to quadrant 1", 0.1),
    ReceiverParameter("gap", "m", 0.0, "full width of the dead cross between the quadrants",
                      0.1, "aperture"),
)
PARAMETER_NAMES: tuple[str, ...] = tuple(parameter.name for parameter in RECEIVER_PARAMETERS)
PARAMETERS_BY_NAME: dict[str, ReceiverParameter] = {p.name: p for p in RECEIVER_PARAMETERS}
PAPER_SIZE = 3
AS_BUILT_SIZE = len(RECEIVER_PARAMETERS)


class ReceiverModel(StrEnum):
    """Which of the receiver's parameters a calibration estimates.

    ``paper``: ``(um, vm, h)``, the rest held at the receiver file's values (ideal by default);
    ``as-built``: every parameter of the set. The aperture radius is never estimated: from the
    normalized differences it cannot be told apart from ``h`` and the gap.
    """

    PAPER = "paper"
    AS_BUILT = "as-built"

    @property
    def estimated(self) -> tuple[int, ...]:
        """Indices into ``theta`` of the estimated parameters."""
        return tuple(range(PAPER_SIZE if self is ReceiverModel.PAPER else AS_BUILT_SIZE))


@dataclass(frozen=True)
class Intrinsics:
    """Parameters of a QADA receiver (DESIGN sections 2 and 4).

    Attributes
    ----------
    um, vm : float
        Misalignment of the aperture centre over the QPD centre along the receiver x and y axes, m.
    h : float
        Aperture height above the QPD plane, m; must be > 0.
    quadrant_gains : tuple of 4 float
        Relative gains of quadrants 1-4 (only ratios matter; stored as given).
    quadrant_gap : float
        Full width of the dead cross between the quadrants, m; physically >= 0, an estimate may
        fall below 0 where the data cannot tell a thin cross from none (the model extends
        smoothly: overlapping quadrants).
    """

    um: float
    vm: float
    h: float
    quadrant_gains: tuple[float, float, float, float] = field(default=(1.0, 1.0, 1.0, 1.0))
    quadrant_gap: float = 0.0

    def __post_init__(self) -> None:
        as_finite_array([self.um, self.vm], "intrinsics (um, vm)")
        check_positive(self.h, "aperture height h")
        gains = as_finite_array(self.quadrant_gains, "quadrant_gains", ndim=1, last_dim=4)
        if np.any(gains <= 0.0):
            raise ValueError(f"quadrant_gains must be positive, got {gains.tolist()}")
        object.__setattr__(self, "quadrant_gains", tuple(float(g) for g in gains))
        object.__setattr__(self, "quadrant_gap", float(as_finite_array(self.quadrant_gap,
                                                                      "quadrant_gap")))

    @classmethod
    def from_vector(cls, k: ArrayLike) -> Intrinsics:
        """Build from ``[um, vm, h]`` (paper) or the full parameter vector ``theta`` (7,)."""
        vector = as_finite_array(k, "intrinsics vector", ndim=1)
        if vector.size == PAPER_SIZE:
            return cls(float(vector[0]), float(vector[1]), float(vector[2]))
        if vector.size != AS_BUILT_SIZE:
            raise ValueError(f"an intrinsics vector has {PAPER_SIZE} or {AS_BUILT_SIZE} entries "
                             f"({', '.join(PARAMETER_NAMES)}), got {vector.size}")
        return cls(float(vector[0]), float(vector[1]), float(vector[2]),
                   (1.0, float(vector[3]), float(vector[4]), float(vector[5])), float(vector[6]))

    def as_vector(self) -> NDArray[np.float64]:
        """Return the paper's ``k = [um, vm, h]`` in metres, shape (3,)."""
        return np.array([self.um, self.vm, self.h])

    def parameter_vector(self) -> NDArray[np.float64]:
        """The full ``theta`` of :data:`RECEIVER_PARAMETERS`, shape (7,) (gains relative to q1)."""
        gains = np.asarray(self.quadrant_gains) / self.quadrant_gains[0]
        return np.array([self.um, self.vm, self.h, *gains[1:], self.quadrant_gap])

    @property
    def is_ideal(self) -> bool:
        """Equal quadrant gains and no dead cross: the paper's receiver."""
        return self.quadrant_gap == 0.0 and len(set(self.quadrant_gains)) == 1

    def model_vector(self) -> NDArray[np.float64]:
        """What the measurement model takes: ``k`` (3,) for an ideal receiver (the paper's closed
        form), else ``theta`` (7,)."""
        return self.as_vector() if self.is_ideal else self.parameter_vector()

    @property
    def misalignment(self) -> NDArray[np.float64]:
        """``km = [um, vm]`` in metres, shape (2,)."""
        return np.array([self.um, self.vm])

    def to_dict(self) -> dict[str, float]:
        """Plain mapping ``{um, vm, h}`` (metres) for YAML and JSON (the receiver file's
        ``intrinsics:``; gains and gap are receiver keys of their own)."""
        return {"um": float(self.um), "vm": float(self.vm), "h": float(self.h)}

    def parameters_dict(self) -> dict[str, float]:
        """Every parameter of the set by name (gains relative to quadrant 1)."""
        return {name: float(value)
                for name, value in zip(PARAMETER_NAMES, self.parameter_vector(), strict=True)}

    def with_build(self, quadrant_gains: ArrayLike | None = None,
                   quadrant_gap: float | None = None) -> Intrinsics:
        """A copy with other quadrant gains and/or dead-cross width."""
        gains = self.quadrant_gains if quadrant_gains is None else tuple(np.asarray(quadrant_gains,
                                                                                    float))
        gap = self.quadrant_gap if quadrant_gap is None else quadrant_gap
        return Intrinsics(self.um, self.vm, self.h, gains, gap)


@dataclass(frozen=True)
class ParameterSelection:
    """The model's parameter vector with the entries a run estimates (a mask over the set).

    Attributes
    ----------
    fixed : ndarray, shape (3,) or (7,)
        The model vector (:meth:`Intrinsics.model_vector`, or ``theta`` when the as-built
        parameters are estimated); estimated entries hold their start.
    estimated : tuple of int
        Indices into ``fixed`` carried by the graph's intrinsics variable.
    """

    fixed: NDArray[np.float64]
    estimated: tuple[int, ...]

    @classmethod
    def of(cls, intrinsics: Intrinsics, model: ReceiverModel | str = ReceiverModel.PAPER
           ) -> ParameterSelection:
        """The selection for ``model`` around ``intrinsics`` (today's 3-vector for the paper
        model of an ideal receiver)."""
        model = ReceiverModel(model)
        vector = (intrinsics.model_vector() if model is ReceiverModel.PAPER
                  else intrinsics.parameter_vector())
        return cls(vector, model.estimated)

    @classmethod
    def for_covariance(cls, intrinsics: Intrinsics,
                       covariance: ArrayLike | None) -> ParameterSelection:
        """The selection a tracker estimates under a prior ``covariance`` on its leading entries:
        3x3 over ``[um, vm, h]`` or 7x7 over ``theta`` (``None``: nothing estimated)."""
        count = 0 if covariance is None else int(np.shape(covariance)[0])
        vector = (intrinsics.parameter_vector() if count == AS_BUILT_SIZE
                  else intrinsics.model_vector())
        return cls(vector, tuple(range(count)))

    @property
    def names(self) -> list[str]:
        """Names of the estimated parameters."""
        return [PARAMETER_NAMES[index] for index in self.estimated]

    def start(self) -> NDArray[np.float64]:
        """The estimated entries' values, shape (E,)."""
        return self.fixed[list(self.estimated)].copy()

    def full(self, estimated: NDArray[np.float64]) -> NDArray[np.float64]:
        """The model vector with the estimated entries replaced."""
        vector = self.fixed.copy()
        vector[list(self.estimated)] = estimated
        return vector

    def columns(self, jacobian: NDArray[np.float64]) -> NDArray[np.float64]:
        """The Jacobian columns (last axis) of the estimated entries."""
        if len(self.estimated) == jacobian.shape[-1]:
            return jacobian
        return jacobian[..., list(self.estimated)]

    def intrinsics(self, estimated: NDArray[np.float64]) -> Intrinsics:
        """The :class:`Intrinsics` with the estimated entries replaced (``|h|``)."""
        vector = self.full(estimated)
        vector[2] = abs(vector[2]) or 1e-12
        return Intrinsics.from_vector(vector)


def full_covariance(names: list[str], covariance: NDArray[np.float64]) -> NDArray[np.float64]:
    """A covariance over the estimated parameters ``names`` embedded in the whole ``theta``
    (7x7, zero rows and columns for the fixed entries)."""
    full = np.zeros((AS_BUILT_SIZE, AS_BUILT_SIZE))
    rows = [PARAMETER_NAMES.index(name) for name in names]
    full[np.ix_(rows, rows)] = covariance
    return full
