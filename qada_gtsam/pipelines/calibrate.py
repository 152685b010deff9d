"""Calibrate from a logged receiver: the library side of ``qada calibrate`` (the command only
reads files, calls these and writes).

``bench`` treats every epoch as an unknown pose and estimates them with the intrinsics
(:func:`~qada_gtsam.calibration.bench.calibrate`, the paper's method, weighted); ``moving``
smooths the whole log with a shared intrinsics variable and a motion prior
(:func:`~qada_gtsam.smoothing.trajectory.smooth_trajectory`, ``intrinsics_mode="free"``).
``auto`` picks ``moving`` for a log of at least :data:`MOVING_MIN_EPOCHS` epochs sampled faster
than 1 Hz, else ``bench``. ``model="as-built"`` estimates the quadrant gains and the dead cross
too (:class:`~qada_gtsam.intrinsics.ReceiverModel`). The fit test
(:mod:`~qada_gtsam.assessment.fit_test`) at the log's noise level is :func:`calibration_fit`, a
step of its own after the estimate (``with_fit=False`` leaves it out), so that the command writes
its outputs before any diagnostic runs.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import gtsam
import numpy as np
from numpy.typing import NDArray

from qada_gtsam.assessment.fit_test import FitTest, residual_fit
from qada_gtsam.assessment.observability import Observability
from qada_gtsam.calibration.bench import calibrate, implausible_intrinsics
from qada_gtsam.calibration.bias import self_calibration_bias
from qada_gtsam.calibration.parameter_prior import ParameterPrior
from qada_gtsam.config import ReceiverSpec
from qada_gtsam.graphs.rss_graph import GainEstimate, Measurement, RssSettings, parse_choice
from qada_gtsam.intrinsics import Intrinsics, ParameterSelection, ReceiverModel, full_covariance
from qada_gtsam.model.observation import normdiff_whitener
from qada_gtsam.model.spot_model import differences_of_areas, predict_areas
from qada_gtsam.pipelines.common import check_measurement, with_log_noise_level
from qada_gtsam.rss_log import LogEpochs
from qada_gtsam.smoothing.trajectory import SELF_CALIBRATION_PRIOR, smooth_trajectory

CALIBRATION_KINDS = ("auto", "bench", "moving")
MOVING_MIN_EPOCHS = 50


@dataclass(frozen=True)
class CalibrationResiduals:
    """Whitened residuals ``W_j (t_j - mu_j)`` of every used observation at the solution.

    Attributes
    ----------
    stamps_ns : ndarray of int64, shape (M,)
    led_ids : ndarray of int64, shape (M,)
    whitened : ndarray, shape (M, 2)
        Unitless; about standard normal when the noise level is right.
    spots : ndarray, shape (M, 2)
        Predicted spot centres on the QPD, m.
    quadrant : ndarray, shape (M, 4)
        Per-quadrant residual of the RSS shares, ``(y_i / sum y - a_i / sum a) sqrt(xi)``
        (``a`` the model's effective areas): unit-scale noise; a model error shows as structure
        against the spot position.
    """

    stamps_ns: NDArray[np.int64]
    led_ids: NDArray[np.int64]
    whitened: NDArray[np.float64]
    spots: NDArray[np.float64] | None = None
    quadrant: NDArray[np.float64] | None = None


def calibration_residuals(data: LogEpochs, indices: list[int], poses: list[gtsam.Pose3],
                          intrinsics: Intrinsics, receiver: ReceiverSpec) -> CalibrationResiduals:
    """Residuals of the epochs ``indices`` at ``poses`` (one per index) and ``intrinsics``."""
    stamps, ids, rows, spots, shares = [], [], [], [], []
    for index, pose in zip(indices, poses, strict=True):
        epoch = data.epochs[index]
        if len(epoch) == 0:
            continue
        areas = predict_areas(pose.rotation().matrix(), np.asarray(pose.translation()),
                              epoch.led_positions, intrinsics.model_vector(),
                              receiver.aperture_radius, luminaires=epoch.luminaires)
        mu = differences_of_areas(areas.areas)[0]  # the model's mu (eq. 21 for an ideal one)
        whitener = normdiff_whitener(epoch.t, epoch.snr, receiver.noise_correlation)
        rows.append(np.einsum("nij,nj->ni", whitener, epoch.t - mu))
        ids.append(epoch.led_ids)
        stamps.append(np.full(len(epoch), data.stamps_ns[index], dtype=np.int64))
        spots.append(areas.spots)
        if epoch.raw is not None:
            observed = epoch.raw.rss / epoch.raw.rss.sum(axis=1, keepdims=True)
            predicted = areas.areas / areas.areas.sum(axis=1, keepdims=True)
            shares.append((observed - predicted) * np.sqrt(epoch.snr)[:, None])
        else:
            shares.append(np.full((len(epoch), 4), np.nan))
    if not rows:
        return CalibrationResiduals(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 2)),
                                    np.zeros((0, 2)), np.zeros((0, 4)))
    return CalibrationResiduals(np.concatenate(stamps), np.concatenate(ids), np.vstack(rows),
                                np.vstack(spots), np.vstack(shares))


@dataclass(frozen=True)
class LogCalibration:
    """Intrinsics estimated from a log, with their covariance and diagnostic.

    ``poses``, ``used_epochs``, ``fit_covariances`` and ``fitted_intrinsics`` are what
    :func:`calibration_fit` needs (not serialised): the solution's poses, the log's epochs they
    belong to, for a moving log their covariances with the shared parameters held fixed, and the
    intrinsics they were solved with when ``intrinsics`` differs from them. For a moving log
    ``bias_correction`` is what was added to the estimate to remove its nonlinearity bias (by
    name, in the parameters' units; :mod:`~qada_gtsam.calibration.bias`).
    """

    kind: str
    intrinsics: Intrinsics
    covariance: NDArray[np.float64]
    observability: Observability
    converged: bool
    reason: str
    iterations: int
    epochs_used: int
    residuals: CalibrationResiduals
    measurement: str = "normdiff"
    gains: GainEstimate | None = None
    model: str = ReceiverModel.PAPER.value
    fit: FitTest | None = None
    poses: tuple[gtsam.Pose3, ...] = ()
    used_epochs: tuple[int, ...] = ()
    fit_covariances: tuple[NDArray[np.float64] | None, ...] | None = None
    bias_correction: dict[str, float] | None = None
    fitted_intrinsics: Intrinsics | None = None

    def to_dict(self) -> dict:
        return {"kind": self.kind, "measurement": self.measurement, "model": self.model,
                "bias_correction": self.bias_correction,
                "gains": None if self.gains is None else self.gains.to_dict(),
                "intrinsics": self.intrinsics.to_dict(),
                "parameters": self.intrinsics.parameters_dict(),
                "parameter_names": list(self.observability.names),
                "covariance": self.covariance.tolist(),
                "covariance_m2": self.covariance[:3, :3].tolist(),
                "fit": None if self.fit is None else self.fit.to_dict(),
                "observability": self.observability.to_dict(), "converged": self.converged,
                "reason": self.reason, "iterations": self.iterations,
                "epochs_used": self.epochs_used,
                "whitened_residual_rms": float(np.sqrt(np.mean(self.residuals.whitened**2)))
                if self.residuals.whitened.size else None}


def calibrated_receiver(design: ReceiverSpec, calibration: LogCalibration) -> ReceiverSpec:
    """The receiver file ``qada calibrate`` writes: ``design`` with the estimate and its
    covariance (3x3 ``intrinsics_covariance`` for the paper's model; for the as-built one the
    7x7 ``parameter_covariance``, zero rows for what it held)."""
    if calibration.model == ReceiverModel.PAPER.value:
        return design.with_intrinsics(calibration.intrinsics, calibration.covariance)
    return design.with_intrinsics(calibration.intrinsics, parameter_covariance=full_covariance(
        calibration.observability.names, calibration.covariance))


def calibration_kind(data: LogEpochs, kind: str = "auto") -> str:
    """The calibration a log gets (module docstring)."""
    if kind not in CALIBRATION_KINDS:
        raise ValueError(f"kind must be one of {CALIBRATION_KINDS}, got {kind!r}")
    if kind != "auto":
        return kind
    steady = data.stamps_ns.size >= MOVING_MIN_EPOCHS and np.median(np.diff(data.stamps_ns)) < 1e9
    return "moving" if steady else "bench"


def calibrate_log(data: LogEpochs, receiver: ReceiverSpec, *, kind: str = "auto",
                  weighting: str = "sigma", measurement: Measurement | str = Measurement.NORMDIFF,
                  rss: RssSettings | None = None,
                  model: ReceiverModel | str = ReceiverModel.PAPER,
                  parameter_prior: ParameterPrior | None = None,
                  with_fit: bool = True) -> LogCalibration:
    """Estimate the intrinsics from a log; ``receiver`` holds the design values they start from.

    ``model`` chooses the parameters (``as-built``: the quadrant gains and the dead cross too,
    with an optional ``parameter_prior``); the result carries the fit test unless
    ``with_fit=False`` (then :func:`calibration_fit` computes it, after the outputs are written).

    ``measurement="rss"`` estimates one gain per LED with them (``rss`` its options); the result
    then holds the gains, and the residuals stay the normalized differences' (a diagnostic).
    """
    kind = calibration_kind(data, kind)
    measurement = check_measurement(measurement)
    model = parse_choice(ReceiverModel, model, "--model")
    if kind == "bench":
        result = calibrate(data.epochs, receiver, weighting=weighting, measurement=measurement,
                           rss=rss, led_map=data.led_map, model=model,
                           parameter_prior=parameter_prior, fit_noise=data.noise_level,
                           fit_test=False)
        residuals = calibration_residuals(data, result.used_epochs, result.poses,
                                          result.intrinsics, receiver)
        calibration = LogCalibration(kind, result.intrinsics, result.covariance,
                                     result.observability, result.converged, result.reason,
                                     result.iterations, len(result.used_epochs), residuals,
                                     measurement.value, result.gains, model.value,
                                     poses=tuple(result.poses),
                                     used_epochs=tuple(result.used_epochs))
        return (replace(calibration, fit=_calibration_fit(data, receiver, calibration))
                if with_fit else calibration)
    if parameter_prior is not None:
        raise ValueError("parameter priors serve the bench calibration (--kind bench)")
    data = with_log_noise_level(data)
    result = smooth_trajectory(data.epochs, data.stamps_ns, receiver, intrinsics_mode="free",
                               prior=SELF_CALIBRATION_PRIOR, weighting=weighting,
                               measurement=measurement, rss=rss, led_map=data.led_map,
                               model=model, conditional_covariances=True)
    residuals = calibration_residuals(data, list(range(len(data.epochs))), result.poses,
                                      result.intrinsics, receiver)
    covariances = result.conditional_pose_covariances
    implausible = implausible_intrinsics(result.intrinsics.as_vector(), receiver,
                                         receiver.intrinsics)
    if result.converged and implausible is not None:  # ran off along the weak direction
        result = replace(result, converged=False, reason=implausible)
    intrinsics, correction = result.intrinsics, None
    if (measurement is Measurement.NORMDIFF and result.converged
            and not result.observability.poorly_observable):
        bias = self_calibration_bias(data.epochs, data.stamps_ns, receiver, result,
                                     SELF_CALIBRATION_PRIOR, weighting=weighting, model=model)
        selection = ParameterSelection.of(result.intrinsics, model)
        intrinsics = selection.intrinsics(selection.start() - bias)
        correction = dict(zip(result.observability.names, (-bias).tolist(), strict=True))
    calibration = LogCalibration(kind, intrinsics, result.intrinsics_covariance,
                                 result.observability, result.converged, result.reason,
                                 result.iterations, int(result.measured.sum()), residuals,
                                 measurement.value, result.gains, result.model,
                                 poses=tuple(result.poses),
                                 used_epochs=tuple(range(len(data.epochs))),
                                 fit_covariances=None if covariances is None
                                 else tuple(covariances),
                                 bias_correction=correction,
                                 fitted_intrinsics=result.intrinsics)
    return (replace(calibration, fit=_calibration_fit(data, receiver, calibration))
            if with_fit else calibration)


def calibration_fit(data: LogEpochs, receiver: ReceiverSpec,
                    calibration: LogCalibration) -> FitTest:
    """The fit test of a calibration of ``data`` (:func:`calibrate_log` with the same log and
    receiver file), computed on its own: the commands run it after writing the receiver file.

    Parameters
    ----------
    data : LogEpochs
        The log the calibration was estimated from.
    receiver : ReceiverSpec
        The receiver file it started from.
    calibration : LogCalibration

    Returns
    -------
    FitTest
    """
    if calibration.kind == "moving":
        data = with_log_noise_level(data)
    return _calibration_fit(data, receiver, calibration)


def _calibration_fit(data: LogEpochs, receiver: ReceiverSpec,
                     calibration: LogCalibration) -> FitTest:
    """:func:`calibration_fit` on the epochs the estimate used (a moving log's already at its
    noise level)."""
    names = calibration.observability.names
    epochs = [data.epochs[index] for index in calibration.used_epochs]
    if calibration.kind == "bench":  # every pose and every estimated parameter fitted
        return residual_fit(epochs, list(calibration.poses), None, calibration.intrinsics,
                            names, receiver.aperture_radius, receiver.noise_correlation,
                            data.noise_level,
                            parameters=6 * len(calibration.poses) + len(names))
    # The leverage with the intrinsics held fixed, plus one per shared parameter: freeing them
    # adds their number to the trace of the hat matrix (the poses' own marginals carry the shared
    # parameters' uncertainty and would count them once per epoch).
    return residual_fit(epochs, list(calibration.poses),
                        None if calibration.fit_covariances is None
                        else list(calibration.fit_covariances),
                        calibration.fitted_intrinsics or calibration.intrinsics, names,
                        receiver.aperture_radius, receiver.noise_correlation, data.noise_level,
                        parameters=len(names))
