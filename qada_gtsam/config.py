"""Receiver spec and LED map, and their YAML files (DESIGN section 4).

The YAML keys of DESIGN section 4 are the interface; optional keys documented here may follow.
Loading checks every value and names the file and key that is wrong.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from qada_gtsam.intrinsics import AS_BUILT_SIZE, PARAMETER_NAMES, Intrinsics
from qada_gtsam.model.spot_model import Luminaires, luminaires_or_none
from qada_gtsam.model.validation import as_finite_array, check_positive

FORMAT_VERSION = 1


class ConfigError(ValueError):
    """A LED map or receiver file is missing a key or holds a bad value."""


@dataclass(frozen=True)
class ReceiverSpec:
    """Construction and noise of a QADA receiver.

    Attributes
    ----------
    aperture_radius : float
        Radius ``l`` of the circular aperture and of the light spot, m.
    qpd_radius : float
        Radius of the circular QPD, m.
    responsivity : float
        ``Rp``, A/W.
    noise_correlation : float
        ``rho``, correlation of the noise between quadrants, in (-1/3, 1).
    intrinsics : Intrinsics
        Design or calibrated parameters: ``um, vm, h`` and, for a receiver as built, the quadrant
        gains and the dead cross (YAML ``quadrant_gains``, ``quadrant_gap``).
    intrinsics_covariance : ndarray, shape (3, 3), optional
        Covariance of ``[um, vm, h]`` (m^2), e.g. from a calibration.
    parameter_covariance : ndarray, shape (7, 7), optional
        Covariance of the whole parameter vector ``theta`` (YAML ``parameter_covariance`` with
        ``parameter_names``), from an as-built calibration.
    noise_std : float, optional
        Per-quadrant noise standard deviation ``sigma_eta`` in the unit of the RSS. When absent the
        noise level is taken from the residuals (a-posteriori variance factor).
    rss_threshold : float, optional
        Absolute minimum quadrant RSS (unit of the RSS) for an observation to be usable.
    min_relative_rss : float
        Minimum RSS sum of an LED relative to the strongest LED of the same epoch (0 disables it).
    fov_half_angle : float
        Receiver field-of-view half angle, rad (LEDs farther off boresight are not seen).
    """

    aperture_radius: float
    qpd_radius: float
    responsivity: float = 0.4
    noise_correlation: float = 0.7
    intrinsics: Intrinsics = field(default_factory=lambda: Intrinsics(0.0, 0.0, 3.0e-3))
    intrinsics_covariance: NDArray[np.float64] | None = None
    parameter_covariance: NDArray[np.float64] | None = None
    noise_std: float | None = None
    rss_threshold: float | None = None
    min_relative_rss: float = 0.0
    fov_half_angle: float = float(np.pi / 2)

    def __post_init__(self) -> None:
        check_positive(self.aperture_radius, "aperture_radius")
        check_positive(self.qpd_radius, "qpd_radius")
        check_positive(self.responsivity, "responsivity")
        if self.qpd_radius < self.aperture_radius:
            raise ConfigError(
                f"qpd_radius ({self.qpd_radius} m) is smaller than aperture_radius "
                f"({self.aperture_radius} m): the light spot could never lie on the QPD")
        if not -1.0 / 3.0 < float(self.noise_correlation) < 1.0:
            raise ConfigError(
                f"noise_correlation must lie in (-1/3, 1) for a valid 4x4 correlation matrix, "
                f"got {self.noise_correlation}")
        if self.intrinsics_covariance is not None:
            cov = as_finite_array(self.intrinsics_covariance, "intrinsics_covariance", ndim=2)
            if cov.shape != (3, 3) or not np.allclose(cov, cov.T):
                raise ConfigError("intrinsics_covariance must be a symmetric 3x3 matrix (m^2)")
            object.__setattr__(self, "intrinsics_covariance", cov)
        if self.parameter_covariance is not None:
            cov = as_finite_array(self.parameter_covariance, "parameter_covariance", ndim=2)
            if cov.shape != (AS_BUILT_SIZE, AS_BUILT_SIZE) or not np.allclose(cov, cov.T):
                raise ConfigError(f"parameter_covariance must be a symmetric {AS_BUILT_SIZE}x"
                                  f"{AS_BUILT_SIZE} matrix over {', '.join(PARAMETER_NAMES)}")
            object.__setattr__(self, "parameter_covariance", cov)
        if self.noise_std is not None:
            check_positive(self.noise_std, "noise_std")
        if not 0.0 <= float(self.min_relative_rss) < 1.0:
            raise ConfigError(f"min_relative_rss must lie in [0, 1), got {self.min_relative_rss}")
        if not 0.0 < float(self.fov_half_angle) <= np.pi / 2:
            raise ConfigError(f"fov_half_angle must lie in (0, pi/2] rad, got {self.fov_half_angle}")

    def with_intrinsics(self, intrinsics: Intrinsics,
                        covariance: NDArray[np.float64] | None = None,
                        parameter_covariance: NDArray[np.float64] | None = None) -> ReceiverSpec:
        """Return a copy with other parameters (and their covariance: ``covariance`` of
        ``[um, vm, h]``, or ``parameter_covariance`` of ``theta``, whose km/h block then serves as
        the former)."""
        values = {name: getattr(self, name) for name in self.__dataclass_fields__}
        if parameter_covariance is not None and covariance is None:
            covariance = np.asarray(parameter_covariance)[:3, :3]
        values.update(intrinsics=intrinsics, intrinsics_covariance=covariance,
                      parameter_covariance=parameter_covariance)
        return ReceiverSpec(**values)

    def to_dict(self) -> dict[str, Any]:
        """The ``receiver:`` mapping of the YAML format (optional keys only when set)."""
        body: dict[str, Any] = {
            "aperture_radius": float(self.aperture_radius),
            "qpd_radius": float(self.qpd_radius),
            "responsivity": float(self.responsivity),
            "noise_correlation": float(self.noise_correlation),
            "intrinsics": self.intrinsics.to_dict(),
        }
        if self.intrinsics_covariance is not None:
            body["intrinsics_covariance"] = np.asarray(self.intrinsics_covariance).tolist()
        if not self.intrinsics.is_ideal or self.parameter_covariance is not None:
            body["quadrant_gains"] = [float(g) for g in self.intrinsics.quadrant_gains]
            body["quadrant_gap"] = float(self.intrinsics.quadrant_gap)
        if self.parameter_covariance is not None:
            body["parameter_names"] = list(PARAMETER_NAMES)
            body["parameter_covariance"] = np.asarray(self.parameter_covariance).tolist()
        for key in ("noise_std", "rss_threshold"):
            if getattr(self, key) is not None:
                body[key] = float(getattr(self, key))
        if self.min_relative_rss:
            body["min_relative_rss"] = float(self.min_relative_rss)
        if self.fov_half_angle < np.pi / 2:
            body["fov_half_angle_deg"] = float(np.degrees(self.fov_half_angle))
        return {"version": FORMAT_VERSION, "receiver": body}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str = "receiver") -> ReceiverSpec:
        """Parse the YAML mapping; ``source`` names the file in error messages."""
        body = _require_mapping(data, "receiver", source)
        try:
            k = _require_mapping(body, "intrinsics", source)
            intrinsics = Intrinsics(float(k["um"]), float(k["vm"]), float(k["h"]),
                                    tuple(float(g) for g in body.get("quadrant_gains",
                                                                     [1.0, 1.0, 1.0, 1.0])),
                                    float(body.get("quadrant_gap", 0.0)))
            names = body.get("parameter_names", list(PARAMETER_NAMES))
            if list(names) != list(PARAMETER_NAMES):
                raise ConfigError(f"{source}: parameter_names {names} differ from this version's "
                                  f"{list(PARAMETER_NAMES)}; recalibrate or reorder the matrix")
            fov = body.get("fov_half_angle_deg")
            return cls(
                aperture_radius=float(body["aperture_radius"]),
                qpd_radius=float(body["qpd_radius"]),
                responsivity=float(body.get("responsivity", 0.4)),
                noise_correlation=float(body.get("noise_correlation", 0.7)),
                intrinsics=intrinsics,
                intrinsics_covariance=(None if body.get("intrinsics_covariance") is None
                                       else np.asarray(body["intrinsics_covariance"], float)),
                parameter_covariance=(None if body.get("parameter_covariance") is None
                                      else np.asarray(body["parameter_covariance"], float)),
                noise_std=_optional_float(body.get("noise_std")),
                rss_threshold=_optional_float(body.get("rss_threshold")),
                min_relative_rss=float(body.get("min_relative_rss", 0.0)),
                fov_half_angle=float(np.radians(fov)) if fov is not None else float(np.pi / 2),
            )
        except KeyError as exc:
            raise ConfigError(f"{source}: missing key {exc.args[0]!r} under 'receiver'") from None
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"{source}: {exc}") from None


@dataclass(frozen=True)
class LedMap:
    """Known LEDs in the world frame.

    Attributes
    ----------
    ids : ndarray of int, shape (N,)
        Identifiers, unique; they match ``led_ids`` in the bags.
    positions : ndarray, shape (N, 3)
        Positions in the world frame, m.
    normals : ndarray, shape (N, 3)
        Unit emission directions in the world frame.
    lambertian_orders : ndarray, shape (N,)
        Lambertian order ``gamma`` of each LED.
    powers_w : ndarray, shape (N,)
        Optical power, W; NaN where unknown.
    frame : str
        Name of the world frame.
    radii : ndarray, shape (N,)
        Radius of each LED's emitting disc in its own plane, m (0: a point source; YAML ``radius``).
    position_covariances : ndarray, shape (N, 3, 3), optional
        Survey uncertainty of each position, m^2 (YAML ``position_covariance``, or
        ``position_std`` for an isotropic one); NaN for an LED that states none, ``None`` when no
        LED does.
    """

    ids: NDArray[np.int64]
    positions: NDArray[np.float64]
    normals: NDArray[np.float64]
    lambertian_orders: NDArray[np.float64]
    powers_w: NDArray[np.float64]
    frame: str = "world"
    radii: NDArray[np.float64] | None = None
    position_covariances: NDArray[np.float64] | None = None

    def __post_init__(self) -> None:
        ids = np.asarray(self.ids, dtype=np.int64).reshape(-1)
        count = ids.size
        if count == 0:
            raise ConfigError("the LED map holds no LED")
        if np.unique(ids).size != count:
            values, counts = np.unique(ids, return_counts=True)
            raise ConfigError(f"duplicate LED ids in the map: {values[counts > 1].tolist()}")
        positions = as_finite_array(self.positions, "LED positions", ndim=2, last_dim=3)
        normals = as_finite_array(self.normals, "LED normals", ndim=2, last_dim=3)
        orders = as_finite_array(self.lambertian_orders, "Lambertian orders", ndim=1)
        powers = np.asarray(self.powers_w, dtype=np.float64).reshape(-1)
        radii = (np.zeros(count) if self.radii is None
                 else np.broadcast_to(as_finite_array(self.radii, "LED radii"), (count,)).copy())
        if np.any(radii < 0.0):
            raise ConfigError("LED map: a radius is negative (use 0 or leave it out for a point "
                              "source)")
        for name, array in (("positions", positions), ("normals", normals),
                            ("lambertian_orders", orders), ("powers_w", powers)):
            if array.shape[0] != count:
                raise ConfigError(f"LED map: {count} ids but {array.shape[0]} {name}")
        lengths = np.linalg.norm(normals, axis=1)
        if np.any(lengths < 1e-9):
            raise ConfigError("LED map: a normal has zero length")
        if np.any(orders < 0):
            raise ConfigError("LED map: Lambertian orders must be >= 0")
        if np.any(np.isinf(powers)) or np.any(powers[np.isfinite(powers)] <= 0):
            raise ConfigError("LED map: power_w must be positive (or absent when unknown)")
        object.__setattr__(self, "ids", ids)
        object.__setattr__(self, "positions", positions)
        object.__setattr__(self, "normals", normals / lengths[:, None])
        object.__setattr__(self, "lambertian_orders", orders)
        object.__setattr__(self, "powers_w", powers)
        object.__setattr__(self, "radii", radii)
        if self.position_covariances is not None:
            object.__setattr__(self, "position_covariances",
                               _checked_covariances(self.position_covariances, count))

    def __len__(self) -> int:
        return int(self.ids.size)

    def indices_of(self, led_ids: NDArray[np.int64]) -> NDArray[np.int64]:
        """Row indices of ``led_ids`` in this map; raises ``ValueError`` naming unknown ids."""
        lookup = {int(led): row for row, led in enumerate(self.ids)}
        unknown = sorted({int(led) for led in np.asarray(led_ids).reshape(-1)} - lookup.keys())
        if unknown:
            raise ValueError(f"LED ids {unknown} are not in the LED map (known: "
                             f"{self.ids.min()}..{self.ids.max()}, {len(self)} LEDs)")
        return np.array([lookup[int(led)] for led in np.asarray(led_ids).reshape(-1)], np.int64)

    def subset(self, rows: NDArray[np.int64]) -> LedMap:
        """The LEDs at the given row indices."""
        return LedMap(self.ids[rows], self.positions[rows], self.normals[rows],
                      self.lambertian_orders[rows], self.powers_w[rows], self.frame,
                      self.radii[rows], None if self.position_covariances is None
                      else self.position_covariances[rows])

    def with_powers(self, powers_w: NDArray[np.float64] | float) -> LedMap:
        """A copy with other optical powers (W)."""
        powers = np.broadcast_to(np.asarray(powers_w, dtype=np.float64), self.ids.shape).copy()
        return replace(self, powers_w=powers)

    def with_radii(self, radii: NDArray[np.float64] | float) -> LedMap:
        """A copy with other emitting-disc radii (m; 0 for point sources)."""
        return replace(self, radii=radii)

    def with_positions(self, positions: NDArray[np.float64],
                       covariances: NDArray[np.float64] | None = None) -> LedMap:
        """A copy with other positions (N, 3), m, and survey covariances (N, 3, 3), m^2."""
        return replace(self, positions=positions, position_covariances=covariances)

    def survey_covariances(self, default_std: float | None = None) -> NDArray[np.float64]:
        """Each LED's survey covariance (N, 3, 3), m^2; ``default_std`` (m, isotropic) for the
        LEDs that state none. Raises ``ValueError`` when one states none and no default is
        given."""
        covariances = (np.full((len(self), 3, 3), np.nan) if self.position_covariances is None
                       else self.position_covariances.copy())
        missing = np.isnan(covariances).any(axis=(1, 2))
        if missing.any():
            if default_std is None:
                raise ValueError(f"the LED map states no position_std for LEDs "
                                 f"{self.ids[missing].tolist()}: give --position-std M (the "
                                 "survey's uncertainty per axis)")
            covariances[missing] = default_std**2 * np.eye(3)
        return covariances

    @property
    def luminaires(self) -> Luminaires | None:
        """The emitting discs for the model, or ``None`` when every LED is a point source."""
        return luminaires_or_none(self.radii, self.normals)

    def to_dict(self) -> dict[str, Any]:
        """The YAML mapping of DESIGN section 4."""
        leds = []
        for row in range(len(self)):
            entry: dict[str, Any] = {
                "id": int(self.ids[row]),
                "position": [float(v) for v in self.positions[row]],
                "normal": [float(v) for v in self.normals[row]],
                "lambertian_order": float(self.lambertian_orders[row]),
            }
            if np.isfinite(self.powers_w[row]):
                entry["power_w"] = float(self.powers_w[row])
            if self.radii[row] > 0.0:
                entry["radius"] = float(self.radii[row])
            if (self.position_covariances is not None
                    and np.isfinite(self.position_covariances[row]).all()):
                entry["position_covariance"] = [[float(v) for v in line]
                                                for line in self.position_covariances[row]]
            leds.append(entry)
        return {"version": FORMAT_VERSION, "frame": self.frame, "leds": leds}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str = "LED map") -> LedMap:
        """Parse the YAML mapping; ``source`` names the file in error messages."""
        if not isinstance(data, Mapping) or not isinstance(data.get("leds"), list):
            raise ConfigError(f"{source}: expected a mapping with a list under 'leds'")
        rows = []
        for number, led in enumerate(data["leds"]):
            try:
                rows.append((int(led["id"]), [float(v) for v in led["position"]],
                             [float(v) for v in led.get("normal", [0.0, 0.0, -1.0])],
                             float(led.get("lambertian_order", 1.0)),
                             _optional_float(led.get("power_w")),
                             float(led.get("radius") or 0.0),
                             _survey_covariance(led)))
            except KeyError as exc:
                raise ConfigError(f"{source}: LED #{number} has no {exc.args[0]!r}") from None
            except (TypeError, ValueError) as exc:
                raise ConfigError(f"{source}: LED #{number}: {exc}") from None
        try:
            return cls(
                ids=np.array([r[0] for r in rows]),
                positions=np.array([r[1] for r in rows]),
                normals=np.array([r[2] for r in rows]),
                lambertian_orders=np.array([r[3] for r in rows]),
                powers_w=np.array([np.nan if r[4] is None else r[4] for r in rows]),
                frame=str(data.get("frame", "world")),
                radii=np.array([r[5] for r in rows]),
                position_covariances=(np.array([r[6] for r in rows])
                                      if any(np.isfinite(r[6]).all() for r in rows) else None),
            )
        except ValueError as exc:
            raise ConfigError(f"{source}: {exc}") from None


def _survey_covariance(led: Mapping[str, Any]) -> NDArray[np.float64]:
    """An LED entry's ``position_covariance`` (3x3, m^2) or ``position_std`` (m), NaN if none."""
    if "position_covariance" in led and "position_std" in led:
        raise ValueError("give position_std or position_covariance, not both")
    if "position_covariance" in led:
        covariance = np.array(led["position_covariance"], dtype=float)
        if covariance.shape != (3, 3):
            raise ValueError(f"position_covariance must be 3x3, got shape {covariance.shape}")
        return covariance
    if "position_std" in led:
        std = float(led["position_std"])
        if not std > 0.0:
            raise ValueError(f"position_std must be > 0 m, got {std}")
        return std**2 * np.eye(3)
    return np.full((3, 3), np.nan)


def _checked_covariances(covariances: Any, count: int) -> NDArray[np.float64]:
    """Survey covariances (N, 3, 3): symmetric positive definite where stated, NaN elsewhere."""
    array = np.array(covariances, dtype=np.float64).reshape(-1, 3, 3)
    if array.shape[0] != count:
        raise ConfigError(f"LED map: {count} ids but {array.shape[0]} position covariances")
    stated = np.isfinite(array).all(axis=(1, 2))
    for row in np.flatnonzero(stated):
        block = array[row]
        if not np.allclose(block, block.T, atol=1e-15, rtol=1e-9) or np.any(
                np.linalg.eigvalsh(0.5 * (block + block.T)) <= 0.0):
            raise ConfigError(f"LED map: the position covariance of LED #{row} is not symmetric "
                              "positive definite")
    return array


def _require_mapping(data: Any, key: str, source: str) -> Mapping[str, Any]:
    value = data.get(key) if isinstance(data, Mapping) else None
    if not isinstance(value, Mapping):
        raise ConfigError(f"{source}: expected a mapping under {key!r}")
    return value


def _optional_float(value: Any) -> float | None:
    return None if value is None else float(value)


def read_yaml(path: str | Path) -> Any:
    """Read a YAML file; raise ``ConfigError`` with the path when it is missing or malformed."""
    file = Path(path)
    try:
        with file.open("r", encoding="utf-8") as stream:
            return yaml.safe_load(stream)
    except FileNotFoundError:
        raise ConfigError(f"{file}: no such file") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{file}: not valid YAML ({exc})") from None


def write_yaml(data: Mapping[str, Any], path: str | Path, *, overwrite: bool = False) -> Path:
    """Write ``data`` as YAML; refuse to replace an existing file unless ``overwrite``."""
    file = Path(path)
    if file.exists() and not overwrite:
        raise FileExistsError(f"{file} exists; choose another path or allow overwriting (--force)")
    file.parent.mkdir(parents=True, exist_ok=True)
    with file.open("w", encoding="utf-8") as stream:
        yaml.safe_dump(dict(data), stream, sort_keys=False, default_flow_style=None)
    return file


def load_led_map(path: str | Path) -> LedMap:
    """Read a LED map YAML file (DESIGN section 4)."""
    return LedMap.from_dict(read_yaml(path), source=str(path))


def save_led_map(led_map: LedMap, path: str | Path, *, overwrite: bool = False) -> Path:
    """Write a LED map YAML file; refuses to overwrite unless ``overwrite``."""
    return write_yaml(led_map.to_dict(), path, overwrite=overwrite)


def load_receiver(path: str | Path) -> ReceiverSpec:
    """Read a receiver YAML file (DESIGN section 4)."""
    return ReceiverSpec.from_dict(read_yaml(path), source=str(path))


def save_receiver(receiver: ReceiverSpec, path: str | Path, *, overwrite: bool = False,
                  extra: Mapping[str, Any] | None = None) -> Path:
    """Write a receiver YAML file (intrinsics with their covariance when known); ``extra`` adds
    top-level keys (e.g. how the intrinsics were calibrated), which readers ignore."""
    return write_yaml({**receiver.to_dict(), **(extra or {})}, path, overwrite=overwrite)
