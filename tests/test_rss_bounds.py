"""The raw-RSS CRB with nuisance gains: its information matches the Gaussian Fisher formula with a
numerically differentiated covariance, and it orders as theory says."""

from __future__ import annotations

import numpy as np

from qada_gtsam.bounds import BoundProblem
from qada_gtsam.bounds.rss_bounds import rss_crb, rss_information
from qada_gtsam.model.channel import rss_covariance
from qada_gtsam.scenarios import load_scenario
from qada_gtsam.simulation import simulate_observations

NOISE_FREE = 1e-30


def bench_problem(poses: int = 4, seed: int = 0) -> tuple[BoundProblem, float]:
    bench = load_scenario("paper_bench")
    leds = bench.led_map(5)
    rng = np.random.default_rng(seed)
    rotation, translation = bench.sample_poses(rng, count=poses, tilt_rad=np.radians(20))
    sim = simulate_observations(rotation, translation, leds, bench.receiver,
                                bench.receiver.intrinsics, NOISE_FREE, rng)
    problem = BoundProblem(rotation, translation, bench.receiver.intrinsics.as_vector(), leds,
                           bench.receiver, sim.usable, True)
    return problem, bench.noise_std(55.0)


def test_fluctuation_information_matches_the_trace_formula():
    """F_ab = 0.5 tr(P dS_a P dS_b) with dS from central differences of the covariance of g(Theta),
    for the Theta columns (the gains' follow by the same code path)."""
    problem, noise = bench_problem(poses=2)
    sigma_kappa = 0.05
    with_fluctuation, size = rss_information(problem, noise, power_sigma=sigma_kappa,
                                             gains_known=True)
    without, _ = rss_information(problem, noise, gains_known=True)
    g, _ = problem.rss()
    precision = np.linalg.inv(rss_covariance(g, noise, problem.receiver.noise_correlation,
                                             sigma_kappa))
    # the mean term must use the same precision: recompute it and subtract
    _, rows = problem.rss()
    mean_term = np.einsum("jan,jab,jbm->nm", rows, precision, rows)
    derivatives = []
    for index in range(size):
        step = 1e-9 if index < 3 else 1e-6
        delta = np.zeros(size)
        delta[index] = step
        plus = rss_covariance(problem.retract(delta).rss()[0], noise,
                              problem.receiver.noise_correlation, sigma_kappa)
        minus = rss_covariance(problem.retract(-delta).rss()[0], noise,
                               problem.receiver.noise_correlation, sigma_kappa)
        derivatives.append((plus - minus) / (2 * step))
    covariance_term = np.array([[0.5 * np.einsum("jab,jbc,jcd,jda->", precision, a, precision, b)
                                 for b in derivatives] for a in derivatives])
    expected = mean_term + covariance_term
    np.testing.assert_allclose(with_fluctuation, expected, rtol=1e-4,
                               atol=1e-6 * np.abs(expected).max())
    assert not np.allclose(with_fluctuation, without)


def test_bounds_order_known_gains_prior_nuisance_and_fluctuation():
    problem, noise = bench_problem()

    def h_std(**options):
        return float(np.sqrt(rss_crb(problem, noise, **options)[2, 2]))

    known = h_std(gains_known=True)
    tight_prior = h_std(gain_prior=1e-6)
    loose_prior = h_std(gain_prior=0.1)
    free = h_std()
    shared_order = h_std(lambertian_order="shared")
    fluctuating = h_std(power_sigma=0.0667)
    assert known <= tight_prior <= loose_prior <= free <= shared_order
    assert tight_prior < 1.01 * known  # a tight prior is knowing the gains
    assert free < fluctuating  # the fluctuation takes the RSS sum's information away
    # known gains: the eq. 36 CRB of the normalized-difference bounds module
    np.testing.assert_allclose(rss_crb(problem, noise, gains_known=True),
                               _eq36(problem, noise), rtol=1e-6)


def _eq36(problem: BoundProblem, noise: float) -> np.ndarray:
    from qada_gtsam.bounds import compute_bounds

    return compute_bounds(problem, noise, np.random.default_rng(0), exact=False).crb
