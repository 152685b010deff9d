"""Writing a reproduced figure: CSV of every curve's points, PNG in the paper's style, JSON summary."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from qada_gtsam.experiments.figures import FigureData

#: Line styles: bounds dashed, the paper's methods solid, this project's additions dotted.
_STYLES = {"rMCRB": "k--", "rMCRB-LS": "k:", "rCRB": "k-."}


def output_paths(out_dir: Path, name: str) -> dict[str, Path]:
    """The three files a figure writes."""
    return {suffix: out_dir / f"{name}.{suffix}" for suffix in ("csv", "png", "json")}


def check_writable(out_dir: Path, name: str, force: bool) -> None:
    """Refuse to replace existing outputs unless ``force``, and an ``out_dir`` that is a file."""
    if out_dir.exists() and not out_dir.is_dir():
        raise FileExistsError(f"--out {out_dir} is a file, not a folder; choose a folder")
    existing = [str(path) for path in output_paths(out_dir, name).values() if path.exists()]
    if existing and not force:
        raise FileExistsError(f"{', '.join(existing)} exist; choose another --out or pass --force")


def write_figure(data: FigureData, out_dir: Path) -> dict[str, Path]:
    """Write CSV, PNG and JSON of ``data`` into ``out_dir`` (created if needed)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = output_paths(out_dir, data.spec.name)
    with paths["csv"].open("w", newline="", encoding="utf-8") as stream:
        writer = csv.writer(stream)
        writer.writerow(["figure", "panel", "curve", "x", "y", "unit"])
        for panel, curves in data.curves.items():
            for curve, points in curves.items():
                for x, y in points:
                    writer.writerow([data.spec.name, panel, curve, repr(x), repr(y),
                                     data.spec.units[panel]])
    _plot(data, paths["png"])
    summary = {"figure": data.spec.name, "title": data.spec.title, "x_label": data.spec.x_label,
               "settings": data.settings, "rows": data.rows,
               "curves": {p: {c: [[x, y] for x, y in pts] for c, pts in cs.items()}
                          for p, cs in data.curves.items()}}
    paths["json"].write_text(json.dumps(summary, indent=2, default=_json_default))
    return paths


def _json_default(value):
    if isinstance(value, float) and math.isnan(value):
        return None
    raise TypeError(f"not serialisable: {type(value).__name__}")


def _plot(data: FigureData, path: Path) -> None:
    spec = data.spec
    figure, axes = plt.subplots(1, len(spec.panels), figsize=(5.5 * len(spec.panels), 4.2))
    for axis, panel in zip(axes, spec.panels, strict=True):
        for curve, points in data.curves[panel].items():
            finite = [(x, y) for x, y in points if math.isfinite(x) and math.isfinite(y)
                      and (y > 0 or not spec.y_log)]
            if not finite:
                continue
            xs, ys = zip(*finite, strict=True)
            dotted = "-W" in curve or "weighted" in curve or "(tilted)" in curve
            style = _STYLES.get(curve, "o:" if dotted else "o-")
            axis.plot(xs, ys, style, label=curve, markersize=4)
        if spec.y_log:
            axis.set_yscale("log")
        if spec.x_log:
            axis.set_xscale("log")
        axis.set_xlabel(spec.x_label)
        axis.set_ylabel(spec.y_label.format(panel=panel, unit=spec.units[panel]))
        axis.grid(True, which="both", alpha=0.3)
        axis.legend(fontsize=8)
    figure.suptitle(spec.title, fontsize=10)
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)
