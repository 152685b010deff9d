"""The per-epoch covariance grown to the likelihood-ratio region: the identity where the cost is
quadratic, support points that are the region's profile maxima, and a gate whose poses lie in
their covariance at low power where the Wald ellipsoid's do not."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import minimize
from scipy.stats import chi2

import qada_gtsam.per_epoch.epoch_gate as epoch_gate
import qada_gtsam.per_epoch.likelihood_region as region_module
from qada_gtsam.experiments.consistency_study import (
    ConsistencyStudy,
    consistency_log,
    track_errors,
)
from qada_gtsam.factors.normdiff import Weighting
from qada_gtsam.per_epoch.epoch_gate import gated_epoch_poses
from qada_gtsam.per_epoch.likelihood_region import (
    at_least,
    likelihood_region_covariances,
    region_covariance,
    region_level,
)


def test_region_covariance_is_the_identity_on_the_wald_ellipsoid():
    """Support points at ``sqrt(q)`` along every axis (a quadratic cost) give the identity; a
    region twice as long along one axis gives four times its variance there; a shorter one
    is not reported tighter than the ellipsoid."""
    level = region_level()
    axes = np.concatenate([np.eye(6), -np.eye(6)])
    np.testing.assert_allclose(region_covariance(np.sqrt(level) * axes, level), np.eye(6),
                               atol=1e-12)
    longer = np.sqrt(level) * axes
    longer[[2, 8], 2] *= 2.0  # both signs of axis 2
    expected = np.eye(6)
    expected[2, 2] = 6.0 * 4.0 * 2.0 / 12.0  # 6 / q * mean outer product, q cancels
    np.testing.assert_allclose(region_covariance(longer, level), expected, atol=1e-12)
    shorter = 0.5 * np.sqrt(level) * axes
    np.testing.assert_allclose(region_covariance(shorter, level), np.eye(6), atol=1e-12)


def test_at_least_is_above_both():
    rng = np.random.default_rng(3)
    a, b = rng.standard_normal((2, 6, 6))
    first, second = a @ a.T + 0.1 * np.eye(6), b @ b.T + 0.1 * np.eye(6)
    both = at_least(first, second)
    for covariance in (first, second):
        assert np.linalg.eigvalsh(both - covariance).min() > -1e-10
    np.testing.assert_allclose(at_least(first, first), first, atol=1e-10)


def _gate_inputs(monkeypatch, power_w: float, seed: int):
    """A 20 s office log's epochs, and the gate's least-squares estimates with their Wald
    covariances (the region is measured on these), captured from the gate."""
    study = ConsistencyStudy(powers_w=(power_w,), trials=1, seed=seed)
    data, receiver, _, _ = consistency_log(study, power_w, 0)
    captured = {}

    def capture(*args, **kwargs):
        captured["args"] = args
        return likelihood_region_covariances(*args, **kwargs)

    monkeypatch.setattr(epoch_gate, "likelihood_region_covariances", capture)
    epoch_gate.gated_epoch_poses(data.epochs, data.stamps_ns, receiver)
    return captured["args"]


def test_high_power_epochs_of_many_leds_keep_their_covariance(monkeypatch):
    """At 5 W most epochs see many LEDs and their cost is quadratic over the region: those keep
    the Wald covariance exactly."""
    args = _gate_inputs(monkeypatch, 5.0, seed=61)
    result = likelihood_region_covariances(*args)
    kept = ~result.searched
    assert kept.mean() > 0.9
    np.testing.assert_array_equal(result.covariances[kept], args[4][kept])
    assert result.bounded.all()


def test_support_points_are_the_profile_maxima_of_the_region(monkeypatch):
    """On 1 W epochs of four LEDs: each support point maximizes ``u^T x`` on the region, as an
    independent constrained optimizer (SLSQP from the minimum) finds it, and lies on its level."""
    epochs, weights_mu, world_R_rx, world_t_rx, covariances, receiver, k, factors = (
        _gate_inputs(monkeypatch, 1.0, seed=62))
    rows = np.arange(0, len(epochs), max(1, len(epochs) // 12))[:12]
    pick = [epochs[row] for row in rows], [weights_mu[row] for row in rows]
    level = region_level()
    axes = np.concatenate([np.eye(6), -np.eye(6)])
    lower = np.linalg.cholesky(covariances[rows])
    padded = region_module.pad_epochs(pick[0], k, receiver, Weighting.SIGMA, pick[1])
    problems = region_module._Problems.of(padded, np.repeat(np.arange(rows.size), 12),
                                          world_R_rx[rows], world_t_rx[rows], lower,
                                          factors[rows], k, receiver.aperture_radius)
    base = region_module._Problems.of(padded, np.arange(rows.size), world_R_rx[rows],
                                      world_t_rx[rows], lower, factors[rows], k,
                                      receiver.aperture_radius)
    base_cost = np.sum(base.residuals(np.zeros((rows.size, 6)))[0] ** 2, axis=1)
    support, reached = region_module._support_points(problems, base_cost, axes, level)
    assert not reached.any()
    agreements, levels = [], []
    for epoch in range(rows.size):
        single = region_module._Problems.of(padded, np.array([epoch]), world_R_rx[rows],
                                            world_t_rx[rows], lower, factors[rows], k,
                                            receiver.aperture_radius)

        def rise(x, single=single, epoch=epoch):
            residual, _ = single.residuals(np.asarray(x)[None])
            return float(np.sum(residual**2) - base_cost[epoch])

        for direction, axis in enumerate(axes):
            found = support[epoch, direction]
            levels.append(rise(found) / level)
            best = minimize(lambda x, axis=axis: -axis @ x, 0.5 * np.sqrt(level) * axis,
                            constraints=[{"type": "ineq", "fun": lambda x: level - rise(x)}],
                            method="SLSQP", options={"maxiter": 200, "ftol": 1e-10})
            agreements.append((axis @ found) / (axis @ best.x))
    agreements, levels = np.array(agreements), np.array(levels)
    assert np.median(np.abs(levels - 1.0)) < 1e-3
    assert np.mean(np.abs(levels - 1.0) < 0.05) > 0.9
    assert np.median(np.abs(agreements - 1.0)) < 1e-3
    assert np.mean(np.abs(agreements - 1.0) < 0.05) > 0.9


@pytest.mark.parametrize("power_w", [1.0, 0.5])
def test_gated_poses_lie_in_their_covariance_at_low_power(power_w):
    """Two 20 s office logs per power (seed 63, not the seed the constants were chosen on): with
    the region, at least 0.93 of the epochs' NEES in the chi-square(6) 95% band and a mean NEES
    in [4.5, 8]; with the Wald ellipsoid (and its second-order growth) alone, fewer than 0.93."""
    study = ConsistencyStudy(powers_w=(power_w,), trials=2, seed=63)
    nees = {True: [], False: []}
    for trial in range(study.trials):
        data, receiver, rotations, positions = consistency_log(study, power_w, trial)
        for region in (True, False):
            gated = gated_epoch_poses(data.epochs, data.stamps_ns, receiver, region=region)
            values = track_errors(gated.poses, gated.covariances, rotations, positions)["nees"]
            nees[region].extend(values[np.isfinite(values)])
    limit = chi2.ppf(0.95, 6)
    with_region, without = np.array(nees[True]), np.array(nees[False])
    assert np.mean(with_region <= limit) >= 0.93
    assert 4.5 <= with_region.mean() <= 8.0
    assert np.mean(without <= limit) < 0.93
