"""Levenberg-Marquardt's loop (:func:`qada_gtsam.graphs.solver.damped_loop`) with the
candidate's linearization kept (``linearizes_on_evaluate``): the same iterates as with a
separate cost, one linearization per accepted step, and the last one handed back."""

from __future__ import annotations

import numpy as np

from qada_gtsam.graphs.solver import damped_loop


def _rosenbrock_problem():
    """Residuals of Rosenbrock's function: r = (10 (y - x^2), 1 - x)."""
    calls = {"linearize": 0, "cost": 0}

    def residual(state):
        return np.array([10.0 * (state[1] - state[0] ** 2), 1.0 - state[0]])

    def linearize(state):
        calls["linearize"] += 1
        jacobian = np.array([[-20.0 * state[0], 10.0], [-1.0, 0.0]])
        r = residual(state)
        return {"at": state.copy(), "h": jacobian.T @ jacobian, "g": jacobian.T @ r,
                "cost": 0.5 * float(r @ r)}

    def cost(state):
        calls["cost"] += 1
        r = residual(state)
        return 0.5 * float(r @ r)

    def solve(system, damping):
        h = system["h"] + damping * np.diag(np.maximum(np.diag(system["h"]), 1e-12))
        return -np.linalg.solve(h, system["g"])

    return linearize, cost, solve, calls


def test_keeping_the_candidates_linearization_takes_the_same_steps():
    outcomes = []
    for keep in (False, True):
        linearize, cost, solve, calls = _rosenbrock_problem()

        def evaluate(state, keep=keep, linearize=linearize, cost=cost):
            if not keep:
                return cost(state)
            system = linearize(state)
            return system["cost"], system

        start = np.array([-1.2, 1.0])
        outcome = damped_loop(start, cost(start), linearize=linearize, solve=solve,
                              retract=lambda state, step: state + step, evaluate=evaluate,
                              largest_step=lambda step: float(np.max(np.abs(step))),
                              initial_damping=1e-3, linearizes_on_evaluate=keep)
        outcomes.append((outcome, dict(calls)))
    (plain, plain_calls), (kept, kept_calls) = outcomes
    assert plain.converged and kept.converged
    np.testing.assert_array_equal(kept.state, plain.state)
    np.testing.assert_allclose(kept.state, [1.0, 1.0], atol=1e-8)
    assert kept.iterations == plain.iterations and kept.cost == plain.cost
    assert plain.system is None
    np.testing.assert_array_equal(kept.system["at"], kept.state)  # at the solution
    # one linearization per evaluated candidate and the start's, no separate costs
    assert kept_calls["cost"] == 1
    assert plain_calls["linearize"] + plain_calls["cost"] - 1 > kept_calls["linearize"]
