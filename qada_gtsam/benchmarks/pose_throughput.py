"""Pose throughput: the per-epoch estimator's reference (one GTSAM graph per epoch,
:func:`~qada_gtsam.per_epoch.reference_graph.reference_pose_graph`, reported as ``ours``), the
batched estimator, and OpenCV's SQPnP and ITERATIVE, on the same epochs of the office path (5 W,
about 7 usable LEDs per epoch). OpenCV is timed on ``cv2.solvePnP`` alone, given the normalized
image points of eq. 29 (its conversion not counted: the hardest bar), and as our complete camera
baseline (:func:`~qada_gtsam.baselines.pnp.camera_pose`)."""

from __future__ import annotations

import cv2
import gtsam
import numpy as np

from qada_gtsam.baselines.pnp import camera_pose
from qada_gtsam.benchmarks.timing import timed
from qada_gtsam.per_epoch.batched_pose import estimate_poses_batched
from qada_gtsam.per_epoch.reference_graph import reference_pose_graph
from qada_gtsam.per_epoch.start import normalized_image_points
from qada_gtsam.scenarios import load_scenario
from qada_gtsam.simulation import simulate_observations, simulated_epochs


def office_path_epochs(samples: int, seed: int, power_w: float = 5.0):
    """Epochs of the office path (exact intrinsics) and the receiver."""
    office = load_scenario("paper_office")
    leds = office.led_map(power_w)
    _, rotation, translation = office.path_poses(samples=samples)
    sim = simulate_observations(rotation, translation, leds, office.receiver,
                                office.receiver.intrinsics, office.noise_std(),
                                np.random.default_rng(seed))
    epochs = simulated_epochs(sim, leds, office.receiver, office.noise_std())
    return [epoch for epoch in epochs if len(epoch) >= 4], office.receiver


def pose_throughput(samples: int = 4000, per_epoch_samples: int = 500, *, seed: int = 0) -> dict:
    """Poses per second of each method, and the largest difference between the batched estimates
    and the reference graph's (rad or m)."""
    epochs, receiver = office_path_epochs(samples, seed)
    k = receiver.intrinsics.as_vector()
    subset = epochs[:per_epoch_samples]
    ours, ours_s = timed(lambda: [reference_pose_graph(e, receiver) for e in subset])
    batched, batched_s = timed(lambda: estimate_poses_batched(epochs, receiver))
    prepared = [(np.ascontiguousarray(e.led_positions),
                 np.ascontiguousarray(normalized_image_points(e, k, receiver.aperture_radius)))
                for e in epochs]
    rates = {}
    for name, flag in (("sqpnp", cv2.SOLVEPNP_SQPNP), ("iterative", cv2.SOLVEPNP_ITERATIVE)):
        _, seconds = timed(lambda f=flag: [cv2.solvePnP(o, i, np.eye(3), None, flags=f)
                                           for o, i in prepared])
        rates[name] = len(prepared) / seconds
    _, pipeline_s = timed(lambda: [camera_pose(e, receiver.intrinsics, receiver.aperture_radius,
                                               solver="sqpnp") for e in subset])
    difference = 0.0
    for index, estimate in enumerate(ours):
        if estimate.ok and batched.ok[index]:
            other = gtsam.Pose3(gtsam.Rot3(batched.world_R_rx[index]),
                                gtsam.Point3(*batched.world_t_rx[index]))
            difference = max(difference, float(np.max(np.abs(
                estimate.world_T_rx.localCoordinates(other)))))
    return {"epochs": len(epochs), "mean_leds": float(np.mean([len(e) for e in epochs])),
            "ours_per_s": len(subset) / ours_s, "batched_per_s": len(epochs) / batched_s,
            "sqpnp_per_s": rates["sqpnp"], "iterative_per_s": rates["iterative"],
            "camera_pipeline_sqpnp_per_s": len(subset) / pipeline_s,
            "batched_converged": int(batched.ok.sum()),
            "batched_vs_ours_max_difference": difference,
            "batched_over_sqpnp": (len(epochs) / batched_s) / rates["sqpnp"]}
