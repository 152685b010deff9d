"""The one per-epoch estimator (issue 25): :func:`estimate_poses` against its reference, the GTSAM
graph of one epoch (:func:`reference_pose_graph`), on what the graph handles (weightings, robust
losses without the exclusion, extended luminaires, an as-built receiver, an unknown noise level,
given starts); a batch of one is the batch's estimate."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from qada_gtsam.benchmarks.pose_throughput import office_path_epochs
from qada_gtsam.epoch import EpochObservation
from qada_gtsam.intrinsics import Intrinsics
from qada_gtsam.per_epoch.estimate import estimate_pose, estimate_poses
from qada_gtsam.per_epoch.reference_graph import reference_pose_graph
from qada_gtsam.per_epoch.result import AMBIGUOUS
from qada_gtsam.scenarios import load_scenario
from qada_gtsam.simulation import AsBuiltTruth, simulate_observations, simulated_epochs


def _agree(estimate, reference, *, tangent=1e-8, covariance=1e-6):
    assert (estimate.ok, estimate.flag, estimate.leds_used) == (reference.ok, reference.flag,
                                                                reference.leds_used)
    if reference.world_T_rx is None:
        return
    assert np.max(np.abs(reference.world_T_rx.localCoordinates(estimate.world_T_rx))) < tangent
    np.testing.assert_allclose(estimate.covariance, reference.covariance, rtol=covariance,
                               atol=covariance * np.max(np.diag(reference.covariance)))
    assert estimate.final_cost == pytest.approx(reference.final_cost, rel=1e-6, abs=1e-20)
    assert estimate.variance_factor == pytest.approx(reference.variance_factor, rel=1e-6)
    assert estimate.saturated_leds == reference.saturated_leds
    assert estimate.initializer == reference.initializer


@pytest.mark.parametrize("weighting", ["sigma", "unweighted"])
def test_the_estimates_are_the_reference_graphs(weighting):
    epochs, receiver = office_path_epochs(40, seed=3)
    epochs = [*epochs, epochs[0].subset(np.arange(3)), epochs[1].subset(np.arange(2))]
    for estimate, epoch in zip(estimate_poses(epochs, receiver, weighting=weighting), epochs,
                               strict=True):
        _agree(estimate, reference_pose_graph(epoch, receiver, weighting=weighting))
    assert estimate_pose(epochs[-2], receiver).flag == AMBIGUOUS
    assert "at least 3" in estimate_pose(epochs[-1], receiver).reason


@pytest.mark.parametrize("robust", ["huber", "cauchy"])
def test_the_robust_solve_is_the_reference_graphs_on_the_kept_leds(robust):
    """The exclusion search chooses the LEDs; on them the batched robust solve and the graph's,
    from the same start, agree."""
    epochs, receiver = office_path_epochs(30, seed=4)
    for estimate, epoch in zip(estimate_poses(epochs, receiver, robust=robust), epochs,
                               strict=True):
        kept = epoch.subset(np.flatnonzero(~np.isin(epoch.led_ids, estimate.excluded_led_ids)))
        reference = reference_pose_graph(kept, receiver, robust=robust,
                                         initial=estimate.world_T_rx)
        assert estimate.ok and reference.converged
        assert np.max(np.abs(reference.world_T_rx.localCoordinates(estimate.world_T_rx))) < 1e-6


def test_luminaires_and_an_as_built_receiver_are_the_reference_graphs():
    office = load_scenario("paper_office")
    build = AsBuiltTruth((1.0, 1.012, 0.991, 1.004), 40e-6, 0.03)
    leds = build.luminaires(office.led_map(5.0))
    truth = build.receiver_intrinsics(office.receiver.intrinsics)
    _, rotation, translation = office.path_poses(12, 0.2, np.random.default_rng(5))
    sim = simulate_observations(rotation, translation, leds, office.receiver, truth,
                                office.noise_std(), np.random.default_rng(6))
    epochs = simulated_epochs(sim, leds, office.receiver, office.noise_std())
    assert all(epoch.luminaires is not None for epoch in epochs if len(epoch))
    for estimate, epoch in zip(estimate_poses(epochs, office.receiver, intrinsics=truth), epochs,
                               strict=True):
        _agree(estimate, reference_pose_graph(epoch, office.receiver, intrinsics=truth),
               tangent=1e-7, covariance=1e-5)


def test_an_unknown_noise_level_scales_as_the_reference_graph():
    epochs, receiver = office_path_epochs(10, seed=6)
    relative = [EpochObservation(e.led_ids, e.led_positions, e.t, e.snr / 7.0, False)
                for e in epochs]
    for estimate, epoch in zip(estimate_poses(relative, receiver), relative, strict=True):
        _agree(estimate, reference_pose_graph(epoch, receiver), covariance=1e-5)
        assert estimate.variance_factor != 1.0


def test_a_given_start_and_a_batch_of_one():
    epochs, receiver = office_path_epochs(8, seed=7)
    wrong = Intrinsics(0.0, 0.0, 2.9e-3)
    closed = estimate_poses(epochs, receiver, intrinsics=wrong)
    starts = [estimate.world_T_rx for estimate in closed]
    given = estimate_poses(epochs, receiver, intrinsics=wrong, initial=starts)
    for estimate, reference, epoch in zip(given, closed, epochs, strict=True):
        assert estimate.initializer == "given" and estimate.ok
        _agree(replace(estimate, initializer=reference.initializer), reference)
        one = estimate_pose(epoch, receiver, intrinsics=wrong)
        assert np.max(np.abs(one.world_T_rx.localCoordinates(reference.world_T_rx))) < 1e-12
