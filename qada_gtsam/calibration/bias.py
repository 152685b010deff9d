"""The bias of a moving-log self-calibration, estimated on a simulated copy of the log and removed.

A moving log determines ``h`` only along its weak direction (``h`` with the receiver's distance
to the LEDs: :class:`~qada_gtsam.assessment.observability.Observability`), through thousands of
poses that each enter the model nonlinearly. The maximum-likelihood estimate of the shared
parameters then gathers a bias from every pose's own uncertainty (the incidental-parameter
problem of Neyman and Scott, Econometrica 16, 1948): of the order of the noise variance per
epoch and summed over the epochs, so that it is deterministic (the law of large numbers), a fixed
share of ``h``'s std on a log of a given length, and that share grows as the root of the length.
Measured on the office circle at 5 W (20 s, 10 degrees of wobble, one trajectory, 12 noise draws:
8 of simulated RSS, 4 of Gaussian ``t`` at the same SNR): the converged ``h`` sat 0.65-0.79 of its
std below the Gauss-Newton step from the truth on every draw (mean 0.71, sd 0.045), while those
steps scattered as a standard normal (30 draws: mean -0.27, sd 1.09).

The estimate: at the solution, the log's normalized differences are simulated (the model's ``mu``
at the solution plus Gaussian noise of eq. 20's ``Sigma`` at each LED's SNR, one seeded draw); on
them the converged self-calibration, started at the solution, less the Gauss-Newton step from
the solution is the bias, with the draw's own noise cancelled (both see it to first order). It is
subtracted from the estimate; the covariance stays (the correction is a near-constant). On three
of the draws above it added 0.45-0.56 std to ``h``: two thirds to three quarters of the bias (the
bias at the biased solution and its noisy poses is smaller than at the truth).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import gtsam
import numpy as np
from numpy.typing import NDArray

from qada_gtsam.config import ReceiverSpec
from qada_gtsam.epoch import EpochObservation
from qada_gtsam.factors.motion import MotionPrior, pose_key, velocity_key
from qada_gtsam.factors.normdiff import Robust, Weighting
from qada_gtsam.graphs.epoch_factors import INTRINSICS_KEY, EpochFactors
from qada_gtsam.intrinsics import PARAMETERS_BY_NAME, ParameterSelection, ReceiverModel
from qada_gtsam.model.measurement import predict_mu
from qada_gtsam.model.observation import normdiff_covariance
from qada_gtsam.smoothing.trajectory import smooth_trajectory
from qada_gtsam.smoothing.trajectory_estimate import TrajectoryEstimate

#: Seed of the simulated copy (the correction is deterministic for a given log).
BIAS_SEED = 24
#: Weak prior (m; gains: unitless) that keeps the Gauss-Newton step computable along a direction
#: the log does not determine (the calibration then flags it and is not corrected).
_STEP_REGULARIZER = {"m": 1e-3, "1": 1.0}


def simulated_copy(epochs: Sequence[EpochObservation], poses: Sequence[gtsam.Pose3],
                   model_vector: NDArray[np.float64], receiver: ReceiverSpec,
                   rng: np.random.Generator) -> list[EpochObservation]:
    """The epochs with their normalized differences drawn at ``poses`` and ``model_vector``:
    ``mu + L z`` with ``L L^T`` eq. 20's ``Sigma`` at ``mu`` and each LED's SNR (an LED behind
    the receiver keeps its ``t``)."""
    out = []
    for epoch, pose in zip(epochs, poses, strict=True):
        if len(epoch) == 0:
            out.append(epoch)
            continue
        prediction = predict_mu(pose.rotation().matrix(), np.asarray(pose.translation()),
                                epoch.led_positions, model_vector, receiver.aperture_radius,
                                luminaires=epoch.luminaires)
        front = prediction.p_rx[:, 2] > 0.0
        mu = np.where(front[:, None], prediction.mu, epoch.t)
        root = np.linalg.cholesky(normdiff_covariance(mu, epoch.snr, receiver.noise_correlation))
        noise = np.einsum("nij,nj->ni", root, rng.standard_normal(mu.shape))
        out.append(replace(epoch, t=np.where(front[:, None], mu + noise, epoch.t)))
    return out


def gauss_newton_step(epochs: Sequence[EpochObservation], stamps_ns: NDArray[np.int64],
                      receiver: ReceiverSpec, estimate: TrajectoryEstimate, prior: MotionPrior,
                      selection: ParameterSelection, weighting: Weighting
                      ) -> NDArray[np.float64]:
    """The self-calibration's Gauss-Newton step for the estimated parameters from ``estimate``
    (poses, velocities and parameters) on ``epochs``, shape (E,)."""
    factory = EpochFactors(receiver, selection.fixed, prior, weighting, Robust.NONE, True, None,
                           selection)
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    for index, (epoch, pose) in enumerate(zip(epochs, estimate.poses, strict=True)):
        dt = (stamps_ns[index] - stamps_ns[index - 1]) * 1e-9 if index > 0 else None
        graph.push_back(factory.factors(index, epoch, dt))
        values.insert(pose_key(index), pose)
        if estimate.velocities is not None:
            values.insert(velocity_key(index), estimate.velocities[index])
    start = selection.start()
    values.insert(INTRINSICS_KEY, start)
    sigmas = np.array([_STEP_REGULARIZER[PARAMETERS_BY_NAME[name].unit]
                       for name in selection.names])
    graph.add(gtsam.PriorFactorVector(INTRINSICS_KEY, start,
                                      gtsam.noiseModel.Diagonal.Sigmas(sigmas)))
    return graph.linearize(values).optimize().at(INTRINSICS_KEY)


def self_calibration_bias(epochs: Sequence[EpochObservation], stamps_ns: NDArray[np.int64],
                          receiver: ReceiverSpec, estimate: TrajectoryEstimate,
                          prior: MotionPrior, *, weighting: Weighting | str = Weighting.SIGMA,
                          model: ReceiverModel | str = ReceiverModel.PAPER,
                          seed: int = BIAS_SEED) -> NDArray[np.float64]:
    """The bias of ``estimate``'s parameters (module docstring), in the order of
    ``estimate.observability.names``, shape (E,).

    Parameters
    ----------
    epochs, stamps_ns
        The log, at an absolute noise level (as the self-calibration saw it).
    receiver : ReceiverSpec
    estimate : TrajectoryEstimate
        The self-calibration (``smooth_trajectory(intrinsics_mode="free")``) of that log.
    prior : MotionPrior
        Its motion prior.
    weighting, model
        Its weighting and receiver model.
    seed : int
        Of the simulated copy's noise.
    """
    model = ReceiverModel(model)
    selection = ParameterSelection.of(estimate.intrinsics, model)
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    copy = simulated_copy(epochs, estimate.poses, selection.fixed, receiver,
                          np.random.default_rng(seed))
    step = gauss_newton_step(copy, stamps, receiver, estimate, prior, selection,
                             Weighting(weighting))
    solved = smooth_trajectory(copy, stamps, receiver, intrinsics=estimate.intrinsics,
                               prior=prior, weighting=weighting, intrinsics_mode="free",
                               model=model, initial_poses=estimate.poses)
    solved_vector = ParameterSelection.of(solved.intrinsics, model).start()
    return solved_vector - (selection.start() + step)
