"""``qada report``: PNG plots and a Markdown summary of a tracking run on a log.

Plots: ``trajectory.png`` (top view and height against ground truth), ``errors.png`` (position and
orientation error over time with the reported 3-sigma, when the bag has ground truth),
``rss_snr.png`` (RSS sum and received SNR per LED over time), ``map.png`` (with a map refined by
``qada survey``: the surveyed and refined LED positions from above, with the refined ones' error
ellipses, both exaggerated by the same factor), ``calibration_residuals.png``
(whitened calibration residuals against the standard normal, their RMS per LED and, per quadrant,
the mean share residual over the spot position: a model error shows there as structure, noise as
a flat grey).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from qada_gtsam.config import LedMap, ReceiverSpec
from qada_gtsam.rss_log import LogEpochs, PoseTrack, RssLog
from qada_gtsam.tools.trajectory_files import covariance_path, read_covariances, read_tum
from qada_gtsam.trajectory_metrics import associate, evaluate_trajectory

REPORT_FILES = ("report.md", "trajectory.png", "errors.png", "rss_snr.png", "map.png",
                "calibration_residuals.png")
#: Probability inside the error ellipses of ``map.png`` (2-D, the refined LEDs' x-y marginals).
ELLIPSE_PROBABILITY = 0.95


def write_report(out_dir: Path, trajectory_path: Path, log: RssLog, data: LogEpochs,
                 led_map: LedMap, receiver: ReceiverSpec, *,
                 calibration: tuple[dict, Path | None] | None = None,
                 map_document: dict | None = None, overwrite: bool = False) -> list[Path]:
    """Write the report files into ``out_dir`` (refusing to replace any unless ``overwrite``);
    ``map_document`` is the LED map file as read (a refined one gains ``map.png``)."""
    if out_dir.exists() and not out_dir.is_dir():
        raise FileExistsError(f"{out_dir} is a file, not a folder; choose a folder")
    existing = [str(out_dir / name) for name in REPORT_FILES if (out_dir / name).exists()]
    if existing and not overwrite:
        raise FileExistsError(f"{', '.join(existing)} exist; choose another output or pass --force")
    out_dir.mkdir(parents=True, exist_ok=True)
    estimate = read_tum(trajectory_path)
    sidecar = covariance_path(trajectory_path)
    covariances = read_covariances(sidecar) if sidecar.exists() else None
    truth = log.ground_truth
    written = [_plot_trajectory(out_dir / "trajectory.png", estimate, truth)]
    lines = [f"# Tracking report: {trajectory_path.name}", "",
             f"Log: {data.summary()}.", "",
             f"Estimated poses: {len(estimate)} of {data.stamps_ns.size} epochs "
             f"(coverage {len(estimate) / data.stamps_ns.size:.3f}).", ""]
    if truth is not None:
        evaluation = evaluate_trajectory(estimate, truth)
        written.append(_plot_errors(out_dir / "errors.png", estimate, truth, covariances))
        lines += ["## Errors against ground truth (evo's APE and RPE, not aligned)", "",
                  "| | RMSE | mean | median | max |", "|---|---|---|---|---|"]
        for label, stats in (("APE position (m)", evaluation.ape_position),
                             ("APE orientation (rad)", evaluation.ape_orientation),
                             ("RPE position (m)", evaluation.rpe_position),
                             ("RPE orientation (rad)", evaluation.rpe_orientation)):
            lines.append(f"| {label} | {stats.rmse:.5f} | {stats.mean:.5f} | {stats.median:.5f} "
                         f"| {stats.max:.5f} |")
        lines += ["", "![errors](errors.png)", ""]
    else:
        lines += ["The bag has no ground truth: no errors.", ""]
    lines += ["![trajectory](trajectory.png)", ""]
    written.append(_plot_rss(out_dir / "rss_snr.png", log, data))
    lines += ["## RSS and SNR per LED", "", "![rss](rss_snr.png)", ""]
    surveyed = _survey_entries(map_document)
    if surveyed:
        written.append(_plot_map(out_dir / "map.png", surveyed))
        lines += _survey_lines(surveyed)
    if calibration is not None:
        receiver_yaml, residual_csv = calibration
        lines += _calibration_lines(receiver_yaml)
        if residual_csv is not None:
            written.append(_plot_residuals(out_dir / "calibration_residuals.png", residual_csv))
            lines += ["![residuals](calibration_residuals.png)", ""]
    report = out_dir / "report.md"
    report.write_text("\n".join(lines))
    return [report, *written]


def _seconds(stamps_ns: np.ndarray, origin_ns: int) -> np.ndarray:
    return (np.asarray(stamps_ns) - origin_ns) * 1e-9


def _plot_trajectory(path: Path, estimate: PoseTrack, truth: PoseTrack | None) -> Path:
    figure, (top, height) = plt.subplots(1, 2, figsize=(11, 4.5))
    origin = int(estimate.stamps_ns[0])
    if truth is not None:
        top.plot(truth.world_t_rx[:, 0], truth.world_t_rx[:, 1], "k-", lw=1, label="ground truth")
        height.plot(_seconds(truth.stamps_ns, origin), truth.world_t_rx[:, 2], "k-", lw=1,
                    label="ground truth")
    top.plot(estimate.world_t_rx[:, 0], estimate.world_t_rx[:, 1], ".", ms=2, label="estimate")
    height.plot(_seconds(estimate.stamps_ns, origin), estimate.world_t_rx[:, 2], ".", ms=2,
                label="estimate")
    top.set(xlabel="x (m)", ylabel="y (m)", title="top view", aspect="equal")
    height.set(xlabel="time (s)", ylabel="z (m)", title="height")
    top.legend()
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)
    return path


def _plot_errors(path: Path, estimate: PoseTrack, truth: PoseTrack,
                 covariances: list | None) -> Path:
    est_index, true_index = associate(estimate.stamps_ns, truth.stamps_ns)
    seconds = _seconds(estimate.stamps_ns[est_index], int(estimate.stamps_ns[0]))
    position = np.linalg.norm(estimate.world_t_rx[est_index] - truth.world_t_rx[true_index], axis=1)
    relative = np.swapaxes(truth.world_R_rx[true_index], -1, -2) @ estimate.world_R_rx[est_index]
    angle = np.arccos(np.clip((np.trace(relative, axis1=1, axis2=2) - 1) / 2, -1, 1))
    figure, (upper, lower) = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    upper.plot(seconds, position * 100, lw=0.8, label="position error")
    lower.plot(seconds, np.degrees(angle), lw=0.8, label="orientation error")
    if covariances is not None:
        chosen = [covariances[i] for i in est_index]
        ok = np.array([c is not None for c in chosen])
        sigma_pos = np.array([np.sqrt(np.trace(c[3:, 3:])) if c is not None else np.nan
                              for c in chosen])
        sigma_rot = np.array([np.sqrt(np.trace(c[:3, :3])) if c is not None else np.nan
                              for c in chosen])
        if ok.any():
            upper.plot(seconds, 3 * sigma_pos * 100, "k:", lw=0.8, label="3 sigma (reported)")
            lower.plot(seconds, np.degrees(3 * sigma_rot), "k:", lw=0.8, label="3 sigma (reported)")
    upper.set(ylabel="cm", title="error against ground truth")
    lower.set(xlabel="time (s)", ylabel="degrees")
    upper.legend(loc="upper right")
    lower.legend(loc="upper right")
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)
    return path


def _plot_rss(path: Path, log: RssLog, data: LogEpochs) -> Path:
    origin = int(data.stamps_ns[0])
    figure, (upper, lower) = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    series: dict[int, list[tuple[float, float]]] = {}
    for epoch in log.epochs:
        for led_id, quad in zip(epoch.led_ids.tolist(), epoch.rss, strict=True):
            series.setdefault(led_id, []).append(((epoch.stamp_ns - origin) * 1e-9,
                                                  float(np.sum(quad))))
    for led_id, points in sorted(series.items()):
        t, value = np.array(points).T
        upper.semilogy(t, np.clip(value, 1e-15, None), lw=0.6, label=str(led_id))
    snr: dict[int, list[tuple[float, float]]] = {}
    for stamp, epoch in zip(data.stamps_ns, data.epochs, strict=True):
        for led_id, value in zip(epoch.led_ids.tolist(), epoch.snr, strict=True):
            snr.setdefault(led_id, []).append(((stamp - origin) * 1e-9, 10 * np.log10(value)))
    for led_id, points in sorted(snr.items()):
        t, value = np.array(points).T
        lower.plot(t, value, ".", ms=1.5, label=str(led_id))
    upper.set(ylabel="RSS sum (A)", title="RSS sum per LED (every logged LED)")
    lower.set(xlabel="time (s)", ylabel="received SNR (dB)" if data.epochs[0].noise_known
              else "relative SNR (dB)", title="received SNR per usable LED (eq. 20)")
    if len(series) <= 30:
        upper.legend(ncol=10, fontsize=6, loc="lower left")
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)
    return path


#: Bins per axis of the per-quadrant residual maps over the spot position.
_SPOT_BINS = 12


def _plot_residuals(path: Path, residual_csv: Path) -> Path:
    table = np.loadtxt(residual_csv, delimiter=",", skiprows=1, ndmin=2)
    led_ids, whitened = table[:, 1].astype(int), table[:, 2:4]
    maps = table.shape[1] >= 10 and np.any(np.isfinite(table[:, 6:10]))
    figure = plt.figure(figsize=(11, 8 if maps else 4), layout="constrained")
    histogram = figure.add_subplot(2 if maps else 1, 2, 1)
    per_led = figure.add_subplot(2 if maps else 1, 2, 2)
    edges = np.linspace(-4, 4, 41)
    histogram.hist(whitened.ravel(), bins=edges, density=True, alpha=0.7, label="whitened residual")
    grid = np.linspace(-4, 4, 200)
    histogram.plot(grid, np.exp(-grid**2 / 2) / np.sqrt(2 * np.pi), "k-", label="N(0, 1)")
    histogram.set(xlabel="whitened residual", ylabel="density", title="calibration residuals")
    histogram.legend()
    ids = np.unique(led_ids)
    rms = [np.sqrt(np.mean(whitened[led_ids == led_id] ** 2)) for led_id in ids]
    per_led.bar([str(i) for i in ids], rms)
    per_led.axhline(1.0, color="k", ls=":")
    per_led.set(xlabel="LED id", ylabel="RMS", title="RMS per LED (1 when the noise is right)")
    per_led.tick_params(axis="x", labelsize=6)
    if maps:
        _plot_quadrant_maps(figure, table[:, 4:6], table[:, 6:10])
    figure.savefig(path, dpi=120)
    plt.close(figure)
    return path


def _plot_quadrant_maps(figure: plt.Figure, spots: np.ndarray, shares: np.ndarray) -> None:
    """Four maps, one per quadrant: the mean share residual in bins of the spot position, in
    units of its standard error (so that pure noise stays within about +-2 everywhere)."""
    finite = np.all(np.isfinite(spots), axis=1) & np.all(np.isfinite(shares), axis=1)
    spots, shares = spots[finite] * 1e3, shares[finite]
    if not spots.size:
        return
    x_edges = np.linspace(spots[:, 0].min(), spots[:, 0].max() + 1e-9, _SPOT_BINS + 1)
    y_edges = np.linspace(spots[:, 1].min(), spots[:, 1].max() + 1e-9, _SPOT_BINS + 1)
    counts, _, _ = np.histogram2d(spots[:, 0], spots[:, 1], bins=(x_edges, y_edges))
    scores = []
    for quadrant in range(4):
        sums, _, _ = np.histogram2d(spots[:, 0], spots[:, 1], bins=(x_edges, y_edges),
                                    weights=shares[:, quadrant])
        squares, _, _ = np.histogram2d(spots[:, 0], spots[:, 1], bins=(x_edges, y_edges),
                                       weights=shares[:, quadrant] ** 2)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = sums / counts
            spread = np.sqrt(np.maximum(squares / counts - mean**2, 0.0) / counts)
            scores.append(np.where(counts >= 3, mean / spread, np.nan))
    finite_scores = np.abs(np.concatenate([score[np.isfinite(score)] for score in scores]))
    limit = max(4.0, float(np.percentile(finite_scores, 98))) if finite_scores.size else 4.0
    extent = (x_edges[0], x_edges[-1], y_edges[0], y_edges[-1])
    for quadrant, score in enumerate(scores):
        axis = figure.add_subplot(2, 4, 5 + quadrant)
        image = axis.imshow(score.T, origin="lower", extent=extent, aspect="auto",
                            cmap="coolwarm", vmin=-limit, vmax=limit)
        axis.set(title=f"q{quadrant + 1} share residual", xlabel="s_x (mm)",
                 ylabel="s_y (mm)" if quadrant == 0 else None)
        axis.tick_params(labelsize=6)
    figure.colorbar(image, ax=figure.axes[-4:], shrink=0.8,
                    label="mean / standard error (noise: within +-2)")


def _calibration_lines(receiver_yaml: dict) -> list[str]:
    k = receiver_yaml.get("receiver", {}).get("intrinsics", {})
    info = receiver_yaml.get("calibration", {})
    std = info.get("observability", {}).get("std_m", [float("nan")] * 3)
    weak = info.get("observability", {}).get("poorly_observable", [])
    lines = ["## Calibration", "", "| | um (mm) | vm (mm) | h (mm) |", "|---|---|---|---|",
             "| estimate | " + " | ".join(f"{k.get(n, float('nan')) * 1e3:.4f}"
                                         for n in ("um", "vm", "h")) + " |",
             "| 1-sigma | " + " | ".join(f"{s * 1e3:.4f}" for s in std) + " |", "",
             f"From {info.get('bag', '?')} ({info.get('kind', '?')}, "
             f"{info.get('epochs_used', '?')} epochs, model {info.get('model', 'paper')})."
             + (f" Poorly observable: {', '.join(weak)}." if weak else ""), ""]
    body = receiver_yaml.get("receiver", {})
    if "quadrant_gains" in body:
        lines += [f"Quadrant gains {body['quadrant_gains']}, dead cross "
                  f"{float(body.get('quadrant_gap', 0.0)) * 1e6:.1f} um.", ""]
    fit = info.get("fit")
    if fit and "error" in fit:
        lines += [f"Fit test not computed: {fit['error']}.", ""]
    elif fit and fit.get("noise_source") != "unknown":
        verdict = "**fails**" if fit.get("flagged") else "passes"
        lines += [f"Fit test {verdict}: chi2/dof = {fit['chi2_per_dof']:.3f} over "
                  f"{fit['dof']:.0f} degrees of freedom, p = {fit['p_value']:.2g} (noise level "
                  f"from the {fit['noise_source']})"
                  + (f"; {', '.join(fit['model_test']['parameters'])} held fixed: score "
                     f"{fit['model_test']['statistic']:.1f} on {fit['model_test']['dof']} dof, "
                     f"p = {fit['model_test']['p_value']:.2g}" if fit.get("model_test") else "")
                  + ".", ""]
    return lines


def _survey_entries(document: dict | None) -> list[dict]:
    """The LEDs of a refined map file that carry their surveyed position (``qada survey``)."""
    if not isinstance(document, dict) or not isinstance(document.get("leds"), list):
        return []
    return [led for led in document["leds"] if isinstance(led, dict)
            and "surveyed_position" in led and "position" in led]


def _plot_map(path: Path, leds: list[dict]) -> Path:
    """Top view: surveyed (x) and refined (o) LED positions, the correction as an arrow and the
    refined position's error ellipse, both exaggerated so the largest is visible."""
    from scipy.stats import chi2

    surveyed = np.array([led["surveyed_position"] for led in leds], dtype=float)
    refined = np.array([led["position"] for led in leds], dtype=float)
    corrections = refined - surveyed
    spread = max(float(np.ptp(surveyed[:, :2], axis=0).max()), 1e-3)
    largest = max(float(np.abs(corrections[:, :2]).max()), 1e-6)
    scale = 0.05 * spread / largest
    radius = np.sqrt(chi2.ppf(ELLIPSE_PROBABILITY, 2))
    figure, axes = plt.subplots(figsize=(7, 6.5))
    angles = np.linspace(0.0, 2.0 * np.pi, 60)
    for led, start, correction in zip(leds, surveyed, corrections, strict=True):
        axes.plot(*start[:2], "kx", ms=5)
        end = start[:2] + scale * correction[:2]
        axes.annotate("", xy=end, xytext=start[:2],
                      arrowprops={"arrowstyle": "->", "color": "tab:blue", "lw": 1})
        colour = "tab:blue" if led.get("refined", True) else "tab:grey"
        axes.plot(*end, "o", color=colour, ms=4)
        covariance = np.asarray(led.get("position_covariance", np.zeros((3, 3))), float)[:2, :2]
        values, vectors = np.linalg.eigh(covariance)
        outline = vectors @ (np.sqrt(np.maximum(values, 0.0))[:, None]
                             * np.array([np.cos(angles), np.sin(angles)])) * radius * scale
        axes.plot(end[0] + outline[0], end[1] + outline[1], "-", color=colour, lw=0.8)
        axes.annotate(str(led.get("id", "")), start[:2], textcoords="offset points",
                      xytext=(4, 4), fontsize=7)
    axes.set(xlabel="x (m)", ylabel="y (m)", aspect="equal",
             title=f"LED map: surveyed (x) and refined (o), corrections and "
                   f"{ELLIPSE_PROBABILITY:.0%} ellipses x{scale:.0f}")
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)
    return path


def _survey_lines(leds: list[dict]) -> list[str]:
    """The survey's table for report.md: correction and std per LED (mm)."""
    lines = ["## LED map survey", "",
             "Corrections (refined - surveyed) and their 1-sigma, mm; kept LEDs were seen in too "
             "few epochs to refine.", "",
             "| id | dx | dy | dz | std x | std y | std z | epochs | |",
             "|---|---|---|---|---|---|---|---|---|"]
    for led in leds:
        correction = (np.asarray(led["position"], float)
                      - np.asarray(led["surveyed_position"], float)) * 1e3
        std = np.sqrt(np.diag(np.asarray(led.get("position_covariance", np.full((3, 3), np.nan)),
                                         float))) * 1e3
        lines.append(f"| {led.get('id')} | " + " | ".join(f"{v:.2f}" for v in correction)
                     + " | " + " | ".join(f"{v:.2f}" for v in std)
                     + f" | {led.get('epochs_seen', '')} | "
                     + ("" if led.get("refined", True) else "kept") + " |")
    return [*lines, "", "![map](map.png)", ""]
