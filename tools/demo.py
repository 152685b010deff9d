"""``qada demo``: the main job on the sample bags shipped in ``datasets/bags``.

1. calibrate the receiver on the bench log (its poses unknown) from the design intrinsics;
2. track the office-circle log, recorded by the same (misaligned) receiver, with the calibrated
   intrinsics (batch smoothing and the EKF) and, for contrast, with the design intrinsics;
3. evaluate each trajectory against the bag's ground truth (evo's APE and RPE);
4. write a report (plots and Markdown) of the calibrated smoothing run.

The sample bags were made with ``make sample-bags`` (``qada simulate``, seeds in the Makefile).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from qada_gtsam.config import load_led_map, load_receiver, read_yaml
from qada_gtsam.intrinsics import Intrinsics
from qada_gtsam.pipelines.calibrate import calibrate_log
from qada_gtsam.pipelines.track import track_log
from qada_gtsam.rss_log import log_epochs
from qada_gtsam.scenarios.catalog import datasets_dir
from qada_gtsam.tools.bags import read_bag
from qada_gtsam.tools.calibration_files import residuals_path, save_calibration
from qada_gtsam.tools.report import write_report
from qada_gtsam.tools.trajectory_files import write_tum
from qada_gtsam.trajectory_metrics import evaluate_trajectory

BENCH_BAG, OFFICE_BAG = "bench_calibration", "office_circle"
#: (output name, intrinsics, mode) of the tracking runs.
RUNS = (("calibrated_smooth", "calibrated", "smooth"), ("calibrated_ekf", "calibrated", "ekf"),
        ("design_smooth", "design", "smooth"))


@dataclass(frozen=True)
class DemoOutcome:
    """What the demo found and wrote."""

    calibration: dict
    tracking: dict
    written: list[str]
    seconds: float

    def to_dict(self) -> dict:
        return {"calibration": self.calibration, "tracking": self.tracking,
                "written": self.written, "seconds": self.seconds}


def sample_bag(name: str) -> tuple[Path, Path, Path, Path]:
    """Bag, LED map, receiver and truth files of a shipped sample."""
    folder = datasets_dir() / "bags"
    return (folder / name, folder / f"{name}.leds.yaml", folder / f"{name}.receiver.yaml",
            folder / f"{name}.truth.yaml")


def run_demo(out_dir: Path, *, overwrite: bool = False, status=lambda message: None) -> DemoOutcome:
    """Run the demo (module docstring), writing into ``out_dir``."""
    start = time.perf_counter()
    out_dir.mkdir(parents=True, exist_ok=True)
    calibrated_path = out_dir / "calibrated_receiver.yaml"
    targets = [calibrated_path] + [out_dir / f"office_{name}.tum" for name, _, _ in RUNS]
    targets.append(residuals_path(calibrated_path))
    existing = [str(path) for path in targets if path.exists()]
    if existing and not overwrite:
        raise FileExistsError(f"{', '.join(existing)} exist; choose another --out or pass --force")
    bag, leds, receiver_path, truth_path = sample_bag(BENCH_BAG)
    status("calibrating on the bench log")
    design = load_receiver(receiver_path)
    bench = log_epochs(read_bag(bag), load_led_map(leds), design)
    calibration = calibrate_log(bench, design, kind="bench")
    truth = Intrinsics(**read_yaml(truth_path)["true_intrinsics"])
    calibrated = design.with_intrinsics(calibration.intrinsics, calibration.covariance)
    written = [str(p) for p in save_calibration(design, calibration, calibrated_path, BENCH_BAG,
                                                overwrite=overwrite)]
    error = calibration.intrinsics.as_vector() - truth.as_vector()
    summary = {"true": truth.to_dict(), "estimate": calibration.intrinsics.to_dict(),
               "std_m": calibration.observability.std.tolist(),
               "km_error_m": float(np.hypot(error[0], error[1])), "h_error_m": float(abs(error[2])),
               "converged": calibration.converged, "fit": calibration.fit.to_dict()}
    bag, leds, _, _ = sample_bag(OFFICE_BAG)
    office_log = read_bag(bag)
    led_map = load_led_map(leds)
    receivers = {"calibrated": calibrated, "design": design}
    data = log_epochs(office_log, led_map, design)
    tracking = {}
    for (name, which, mode), target in zip(RUNS, targets[1:-1], strict=True):
        status(f"tracking the office log: {mode}, {which} intrinsics")
        result = track_log(data, receivers[which], mode=mode)
        written += [str(p) for p in write_tum(target, result.track(),
                                              covariances=result.kept_covariances(),
                                              overwrite=overwrite)]
        evaluation = evaluate_trajectory(result.track(), office_log.ground_truth)
        tracking[name] = {"mode": mode, "intrinsics": which, "coverage": result.coverage,
                          "seconds": result.seconds, "fit": result.fit.to_dict(),
                          **evaluation.to_dict()}
    status("writing the report")
    calibration_yaml = read_yaml(calibrated_path)
    report_paths = write_report(out_dir / "report", targets[1], office_log, data, led_map,
                                calibrated,
                                calibration=(calibration_yaml, residuals_path(calibrated_path)),
                                overwrite=overwrite)
    written += [str(p) for p in report_paths]
    return DemoOutcome(summary, tracking, written, time.perf_counter() - start)
