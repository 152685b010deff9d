"""A calibration's files: the receiver YAML with the calibrated intrinsics, their covariance and a
``calibration:`` block (how they were found), and ``<name>.residuals.csv`` of its whitened
residuals (``stamp_ns,led_id,r_x,r_y``) for ``qada report``."""

from __future__ import annotations

from pathlib import Path

from qada_gtsam.config import ReceiverSpec, save_receiver
from qada_gtsam.log_pipeline import LogCalibration


def residuals_path(receiver_path: str | Path) -> Path:
    """The residual CSV beside a calibrated receiver file."""
    path = Path(receiver_path)
    return path.with_name(path.stem + ".residuals.csv")


def save_calibration(design: ReceiverSpec, calibration: LogCalibration, path: str | Path,
                     source: str, *, overwrite: bool = False) -> list[Path]:
    """Write the calibrated receiver (``design`` with the estimate) and the residual CSV; refuse
    to replace either unless ``overwrite``. Returns the written paths."""
    path = Path(path)
    targets = [path, residuals_path(path)]
    for target in targets:
        if target.exists() and not overwrite:
            raise FileExistsError(f"{target} exists; choose another output or pass --force")
    info = {"bag": source, "kind": calibration.kind, "converged": calibration.converged,
            "iterations": calibration.iterations, "epochs_used": calibration.epochs_used,
            "observability": calibration.observability.to_dict(),
            "measurement": calibration.measurement}
    if calibration.gains is not None:
        info["led_gains"] = calibration.gains.to_dict()
    save_receiver(design.with_intrinsics(calibration.intrinsics, calibration.covariance), path,
                  overwrite=overwrite, extra={"calibration": info})
    residuals = calibration.residuals
    rows = ["stamp_ns,led_id,r_x,r_y"] + [
        f"{stamp},{led_id},{r[0]:.6e},{r[1]:.6e}"
        for stamp, led_id, r in zip(residuals.stamps_ns, residuals.led_ids, residuals.whitened,
                                    strict=True)]
    targets[1].write_text("\n".join(rows) + "\n")
    return targets
