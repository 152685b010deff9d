"""Scenario parameters shipped as YAML in ``datasets/scenarios`` and their generators."""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from qada_gtsam.config import ConfigError, LedMap, ReceiverSpec, load_receiver, read_yaml
from qada_gtsam.intrinsics import Intrinsics
from qada_gtsam.model.observation import effective_snr, noise_std_for_effective_snr
from qada_gtsam.scenarios.bench import bench_led_map, bench_poses
from qada_gtsam.scenarios.office import office_led_map, office_path


def datasets_dir() -> Path:
    """Folder of the shipped data (``datasets/`` of the source tree)."""
    return Path(str(resources.files("qada_gtsam.datasets")))


@dataclass(frozen=True)
class BenchScenario:
    """The calibration bench (paper section 4.1); see ``datasets/scenarios/paper_bench.yaml``."""

    leds_per_side: int
    grid_side_m: float
    led_height_m: float
    power_w: float
    lambertian_order: float
    receiver: ReceiverSpec
    design_intrinsics: Intrinsics
    noise_psd: float
    bandwidth: float
    poses: int
    tilt_rad: float

    def led_map(self, leds_per_side: int | None = None) -> LedMap:
        """The LED grid (``leds_per_side`` overrides the scenario's)."""
        return bench_led_map(leds_per_side or self.leds_per_side, side_m=self.grid_side_m,
                             height_m=self.led_height_m, power_w=self.power_w,
                             lambertian_order=self.lambertian_order)

    def sample_poses(self, rng: np.random.Generator, count: int | None = None,
                     tilt_rad: float | None = None
                     ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Random poses aimed at the grid centre, arrays (P, 3, 3) and (P, 3)."""
        return bench_poses(count or self.poses, self.tilt_rad if tilt_rad is None else tilt_rad,
                           rng, vertical_distance_m=self.led_height_m)

    def effective_snr_db(self) -> float:
        """The paper's effective SNR of this scenario, dB (44.73 dB at 1 W)."""
        return 10.0 * np.log10(effective_snr(self.power_w, self.receiver.aperture_radius,
                                             self.receiver.responsivity, self.lambertian_order,
                                             self.noise_psd, self.bandwidth))

    def noise_std(self, snr_db: float | None = None) -> float:
        """Per-quadrant noise std ``sigma_eta`` (A) for an effective SNR (default: N0 and B)."""
        return noise_std_for_effective_snr(
            self.effective_snr_db() if snr_db is None else snr_db, self.power_w,
            self.receiver.aperture_radius, self.receiver.responsivity, self.lambertian_order,
            self.receiver.noise_correlation)


@dataclass(frozen=True)
class OfficeScenario:
    """The office (paper section 4.2); see ``datasets/scenarios/paper_office.yaml``."""

    room_m: NDArray[np.float64]
    leds_x: int
    leds_y: int
    power_w: float
    lambertian_order: float
    receiver: ReceiverSpec
    noise_psd: float
    bandwidth: float
    intrinsics_sigma_uv: float
    intrinsics_sigma_h: float
    path: dict[str, Any]
    grid: dict[str, Any]

    def led_map(self, power_w: float | None = None) -> LedMap:
        """The ceiling LEDs (``power_w`` overrides the scenario's)."""
        return office_led_map(self.leds_x, self.leds_y, room_m=self.room_m,
                              power_w=power_w or self.power_w,
                              lambertian_order=self.lambertian_order)

    def intrinsics_covariance(self) -> NDArray[np.float64]:
        """``diag(s_uv^2, s_uv^2, s_h^2)``, m^2: the calibrated-intrinsics uncertainty."""
        return np.diag([self.intrinsics_sigma_uv**2, self.intrinsics_sigma_uv**2,
                        self.intrinsics_sigma_h**2])

    def sample_true_intrinsics(self, rng: np.random.Generator) -> Intrinsics:
        """True intrinsics drawn around the design values (paper section 4.2)."""
        draw = rng.multivariate_normal(self.receiver.intrinsics.as_vector(),
                                       self.intrinsics_covariance())
        return Intrinsics.from_vector(draw)

    def path_poses(self, samples: int | None = None, tilt_max_rad: float = 0.0,
                   rng: np.random.Generator | None = None
                   ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """The circular path: travelled angle (P,), rotations (P, 3, 3), positions (P, 3)."""
        p = self.path
        return office_path(samples or int(p["samples"]), centre_m=tuple(p["centre_m"]),
                           radius_m=float(p["radius_m"]), z_amplitude_m=float(p["z_amplitude_m"]),
                           z_periods=int(p["z_periods"]), tilt_max_rad=tilt_max_rad, rng=rng)

    def noise_std(self) -> float:
        """Per-quadrant noise std ``sigma_eta`` (A) from ``N0 B``."""
        sigma_w3 = np.sqrt(self.noise_psd * self.bandwidth)
        return float(sigma_w3 / (2.0 * np.sqrt(1.0 + 3.0 * self.receiver.noise_correlation)))


def load_scenario(name_or_path: str | Path) -> BenchScenario | OfficeScenario:
    """Load ``paper_bench``, ``paper_office`` or a scenario YAML file of the same layout."""
    path = Path(name_or_path)
    if not path.suffix:
        path = datasets_dir() / "scenarios" / f"{name_or_path}.yaml"
    data = read_yaml(path)
    try:
        receiver = load_receiver(path.parent.parent / "receivers" / data["receiver"])
        common = {"power_w": float(data["power_w"]),
                  "lambertian_order": float(data["lambertian_order"]),
                  "receiver": receiver, "noise_psd": float(data["noise_psd_A2_per_Hz"]),
                  "bandwidth": float(data["bandwidth_Hz"])}
        if data["kind"] == "bench":
            k = data["design_intrinsics"]
            return BenchScenario(
                leds_per_side=int(data["leds_per_side"]), grid_side_m=float(data["grid_side_m"]),
                led_height_m=float(data["led_height_m"]),
                design_intrinsics=Intrinsics(float(k["um"]), float(k["vm"]), float(k["h"])),
                poses=int(data["poses"]), tilt_rad=float(np.radians(data["tilt_deg"])), **common)
        if data["kind"] == "office":
            return OfficeScenario(
                room_m=np.asarray(data["room_m"], float), leds_x=int(data["leds_x"]),
                leds_y=int(data["leds_y"]),
                intrinsics_sigma_uv=float(data["intrinsics_sigma_uv_m"]),
                intrinsics_sigma_h=float(data["intrinsics_sigma_h_m"]),
                path=dict(data["path"]), grid=dict(data["grid"]), **common)
    except (KeyError, TypeError) as exc:
        raise ConfigError(f"{path}: missing or malformed key {exc}") from None
    raise ConfigError(f"{path}: unknown scenario kind {data.get('kind')!r} (bench or office)")
