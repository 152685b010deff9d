"""What the pipelines share: the tracking modes, the measurement option's check, and a log's
epochs at its noise level."""

from __future__ import annotations

from dataclasses import replace

from qada_gtsam.graphs.rss_graph import Measurement, parse_choice
from qada_gtsam.rss_log import LogEpochs

TRACK_MODES = ("epoch", "smooth", "isam2", "fixed-lag", "ekf")


def check_measurement(measurement: str, mode: str | None = None) -> Measurement:
    """The measurement, refused when unknown or when ``mode`` (a tracking mode) cannot use it."""
    parsed = parse_choice(Measurement, measurement, "--measurement")
    if mode is not None and mode not in TRACK_MODES:
        raise ValueError(f"mode must be one of {TRACK_MODES}, got {mode!r}")
    if parsed is Measurement.RSS and mode == "ekf":
        raise ValueError("the EKF tracks normalized differences only (its state has no LED "
                         "gains): use --mode isam2 or fixed-lag to stream the raw RSS")
    return parsed


def with_log_noise_level(data: LogEpochs) -> LogEpochs:
    """The log's epochs at its dark-quadrant noise level when the receiver file states none.

    The smoother, the online trackers and the EKF need an absolute level (their motion prior has
    units); without one they estimate it from per-epoch fits, whose variance factor absorbs any
    model error and which the fit test would not share (its leverage would then be off by the
    ratio of the two levels: chi2/dof 0.82 was seen on an ideal receiver). The dark quadrants'
    level, estimated from thousands of readings that no model enters, serves both.
    """
    level = data.noise_level
    if level is None or level.readings is None or all(e.noise_known for e in data.epochs):
        return data
    return replace(data, epochs=[epoch.with_noise_std(level.std) for epoch in data.epochs])
