"""A calibration's files: the receiver YAML with the calibrated intrinsics, their covariance and a
``calibration:`` block (how they were found, with the fit test), and ``<name>.residuals.csv`` of
its whitened residuals for ``qada report``: ``stamp_ns,led_id,r_x,r_y`` and, per observation, the
predicted spot centre ``s_x,s_y`` (m) and the per-quadrant share residuals ``q1..q4``."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from qada_gtsam.config import ReceiverSpec, save_receiver
from qada_gtsam.pipelines.calibrate import LogCalibration, calibrated_receiver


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
    _save_receiver_file(design, calibration, path, source, overwrite=overwrite)
    residuals = calibration.residuals
    count = residuals.stamps_ns.size
    spots = residuals.spots if residuals.spots is not None else np.full((count, 2), np.nan)
    shares = residuals.quadrant if residuals.quadrant is not None else np.full((count, 4), np.nan)
    rows = ["stamp_ns,led_id,r_x,r_y,s_x,s_y,q1,q2,q3,q4"] + [
        f"{stamp},{led_id},{r[0]:.6e},{r[1]:.6e},{s[0]:.6e},{s[1]:.6e},"
        + ",".join(f"{value:.6e}" for value in q)
        for stamp, led_id, r, s, q in zip(residuals.stamps_ns, residuals.led_ids,
                                          residuals.whitened, spots, shares, strict=True)]
    targets[1].write_text("\n".join(rows) + "\n")
    return targets


def record_fit(design: ReceiverSpec, calibration: LogCalibration, path: str | Path, source: str,
               fit: dict | None = None) -> Path:
    """Rewrite the receiver file that :func:`save_calibration` wrote with the fit test, computed
    after it (``calibration.fit``, or ``fit``: ``{"error": ...}`` when it could not be).

    The file is replaced at once (written beside it, then renamed): an interruption leaves the
    earlier file, never a part of one.
    """
    path = Path(path)
    partial = path.with_name(path.name + ".partial")
    _save_receiver_file(design, calibration, partial, source, overwrite=True, fit=fit)
    os.replace(partial, path)
    return path


def _save_receiver_file(design: ReceiverSpec, calibration: LogCalibration, path: Path,
                        source: str, *, overwrite: bool, fit: dict | None = None) -> None:
    """The receiver YAML of a calibration, with its ``calibration:`` block."""
    if fit is None and calibration.fit is not None:
        fit = calibration.fit.to_dict()
    info = {"bag": source, "kind": calibration.kind, "converged": calibration.converged,
            "iterations": calibration.iterations, "epochs_used": calibration.epochs_used,
            "observability": calibration.observability.to_dict(),
            "measurement": calibration.measurement, "model": calibration.model, "fit": fit,
            "bias_correction": calibration.bias_correction}
    if calibration.gains is not None:
        info["led_gains"] = calibration.gains.to_dict()
    save_receiver(calibrated_receiver(design, calibration), path, overwrite=overwrite,
                  extra={"calibration": info})
