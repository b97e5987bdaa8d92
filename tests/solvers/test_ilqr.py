"""Tests of infoctl.solvers.ilqr against independent solutions (Riccati, scipy, enumerated active sets)."""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np
import pytest
from problems import (
    double_integrator,
    lqr_problem,
    pendulum,
    reach_running_cost,
    riccati,
    single_shooting,
    tiny,
)
from support import error_case_id

from infoctl.ocp import OCP, STATUSES
from infoctl.solvers.ilqr import solve_ilqr

# ------------------------------------------------------------------------------------ LQR


@pytest.mark.parametrize("bound", [None, 100.0])
def test_lqr_matches_riccati_in_two_iterations(bound):
    T = 20
    ocp, A, B, Q, R, S, Qf = lqr_problem(T, bound)
    xs, us, Ks, _ = riccati(A, B, Q, R, S, Qf, ocp.x0, T)
    sol = solve_ilqr(ocp, np.zeros((T, 2)), lambda_init=0.0)
    assert sol.status == "converged"
    assert sol.iterations <= 2
    np.testing.assert_allclose(sol.u, us, atol=1e-8)
    np.testing.assert_allclose(sol.x, xs, atol=1e-8)
    np.testing.assert_allclose(sol.K, Ks, atol=1e-8)
    assert sol.solver == "ilqr"
    assert sol.cost == pytest.approx(ocp.cost(xs, us), rel=1e-12)


def test_lqr_default_options_reach_riccati():
    T = 20
    ocp, A, B, Q, R, S, Qf = lqr_problem(T, seed=3)
    xs, us, Ks, _ = riccati(A, B, Q, R, S, Qf, ocp.x0, T)
    sol = solve_ilqr(ocp, np.zeros((T, 2)))
    assert sol.status == "converged"
    # Regularised steps stop at tol_grad (a relative step of 1e-4), not at machine precision ...
    np.testing.assert_allclose(sol.u, us, atol=1e-3)
    assert sol.cost == pytest.approx(ocp.cost(xs, us), rel=1e-6)
    # ... but the gains of an LQR do not depend on the trajectory, and the final ones are unregularised.
    np.testing.assert_allclose(sol.K, Ks, atol=1e-10)


def test_state_fallback_when_quu_cannot_be_made_positive_definite():
    """x+ = 1.5 x + 0.1 u with the concave cost -x^2 / 2: Vxx grows like -2.25^t, so at T = 32
    (2.25^32 = 1.9e11) no lambda <= lambda_max = 1e9 on Quu gives a positive-definite Quu at the
    first iteration. The optimum is known: u = u_max at every step but the last (whose input only
    costs energy)."""
    x, u = ca.SX.sym("x", 1), ca.SX.sym("u")
    T = 32
    ocp = OCP(
        x,
        u,
        1.5 * x + 0.1 * u,
        0.05 * u**2 - 0.5 * x[0] ** 2,
        0 * x[0],
        x0=[0.1],
        horizon=T,
        u_min=[-1],
        u_max=[1],
    )
    stopped = solve_ilqr(ocp, np.zeros((T, 1)), state_fallback=False, lambda_max=1e9)
    assert stopped.status == "diverged" and "backward pass" in stopped.message
    sol = solve_ilqr(ocp, np.zeros((T, 1)), lambda_max=1e9)
    assert sol.status == "converged", sol.message
    assert sol.info["regularization"] == "state" and sol.info["regularization_switched_at"] == 1
    assert "state regularisation from iteration 1" in sol.message
    best = np.r_[np.ones(T - 1), 0.0][:, None]
    np.testing.assert_allclose(sol.u[:-1], best[:-1], atol=1e-9)
    assert abs(sol.u[-1, 0]) < 1e-3
    assert sol.cost == pytest.approx(ocp.cost(ocp.rollout(best), best), rel=1e-9)
    # A problem the control regularisation solves never switches.
    ok = solve_ilqr(double_integrator(), np.zeros((30, 1)))
    assert ok.info["regularization"] == "control" and ok.info["regularization_switched_at"] is None


def test_state_regularization_solves_reach_the_same_optimum():
    T = 20
    ocp, A, B, Q, R, S, Qf = lqr_problem(T, seed=3)
    xs, us, Ks, _ = riccati(A, B, Q, R, S, Qf, ocp.x0, T)
    sol = solve_ilqr(ocp, np.zeros((T, 2)), regularization="state")
    assert sol.status == "converged", sol.message
    np.testing.assert_allclose(sol.u, us, atol=1e-3)
    np.testing.assert_allclose(sol.K, Ks, atol=1e-10)
    pend = pendulum(T=60, umax=5.0)
    a = solve_ilqr(pend, np.zeros((60, 1)))
    b = solve_ilqr(pend, np.zeros((60, 1)), regularization="state")
    assert b.status == "converged", b.message
    assert b.cost == pytest.approx(a.cost, rel=1e-4)
    with pytest.raises(ValueError, match="regularization"):
        solve_ilqr(pend, np.zeros((60, 1)), regularization="both")


# ------------------------------------------------------------------------------------ input bounds


def test_box_constrained_double_integrator():
    ocp = double_integrator()
    sol = solve_ilqr(ocp, np.zeros((30, 1)))
    assert sol.status == "converged"
    assert sol.x.shape == (31, 2) and sol.u.shape == (30, 1) and sol.K.shape == (30, 1, 2)
    assert np.all(sol.u <= 0.5) and np.all(sol.u >= -0.5)  # exactly, no tolerance
    at_bound = np.abs(sol.u[:, 0]) == 0.5
    assert at_bound.sum() >= 3, "the test needs active bounds"
    np.testing.assert_array_equal(sol.K[at_bound], 0.0)  # no feedback on clamped inputs
    assert sol.constraint_violation == 0.0
    ref = single_shooting(ocp, np.zeros((30, 1)))
    assert sol.cost <= ref.fun + 1e-7
    np.testing.assert_allclose(sol.u[:, 0], ref.x, atol=2e-3)
    np.testing.assert_allclose(sol.x, ocp.rollout(sol.u), atol=1e-12)
    assert set(sol.timings) >= {"derivatives", "backward", "forward"}
    assert sol.info["n_derivatives"] <= sol.iterations + 1


def test_two_inputs_with_active_bounds_match_scipy():
    # nu = 2 goes through the projected-Newton box-QP (nu = 1 has a closed form).
    T = 20
    ocp = lqr_problem(T, bound=0.3, seed=1)[0]
    sol = solve_ilqr(ocp, np.zeros((T, 2)))
    assert sol.status == "converged", sol.message
    assert np.all(np.abs(sol.u) <= 0.3)
    clamped = np.abs(sol.u) == 0.3
    assert clamped.any() and (~clamped).any()
    np.testing.assert_array_equal(sol.K[clamped], 0.0)
    ref = single_shooting(ocp, np.zeros((T, 2)))
    assert sol.cost == pytest.approx(ref.fun, rel=1e-7)
    np.testing.assert_allclose(sol.u.reshape(-1), ref.x, atol=1e-3)


def test_u_init_is_clipped_to_bounds():
    ocp = double_integrator()
    sol = solve_ilqr(ocp, np.full((30, 1), 7.0), max_iter=1)
    assert np.all(np.abs(sol.u) <= 0.5)
    assert sol.cost_history[0] == pytest.approx(
        ocp.cost(ocp.rollout(np.full((30, 1), 0.5)), np.full(30, 0.5))
    )


def test_pendulum_swing_up():
    ocp = pendulum(T=60, umax=5.0)
    sol = solve_ilqr(ocp, np.zeros((60, 1)))
    assert sol.status == "converged", sol.message
    np.testing.assert_allclose(sol.x[-1], [np.pi, 0.0], atol=0.05)
    assert np.all(np.diff(sol.cost_history) <= 0)
    assert sol.cost == pytest.approx(sol.cost_history[-1])
    assert np.all(np.abs(sol.u) <= 5.0) and np.isclose(np.abs(sol.u).max(), 5.0)
    # Policy convention: pi(t, x[t]) = u[t].
    np.testing.assert_allclose(sol.policy(10, sol.x[10]), sol.u[10])


def test_max_iterations_returns_best_iterate():
    ocp = pendulum(T=60, umax=5.0)
    sol = solve_ilqr(ocp, np.zeros((60, 1)), maxIter=2)
    assert sol.status == "max_iterations"
    assert sol.iterations == 2
    assert sol.cost == pytest.approx(min(sol.cost_history))
    assert sol.cost < sol.cost_history[0]
    assert sol.cost == pytest.approx(ocp.cost(sol.x, sol.u))
    np.testing.assert_allclose(sol.x, ocp.rollout(sol.u), atol=1e-12)


# ------------------------------------------------------------------------------------ state bounds


@pytest.mark.parametrize("schedule", [(300.0, 0.1), (1.0, 1.0)])
def test_state_bounds_augmented_lagrangian(schedule):
    """With the default loose-early inner tolerances and with every inner solve tight."""
    al = {"al_tol_init": schedule[0], "al_tol_factor": schedule[1]}
    T = 30
    lo, hi = [-np.pi / 2, -np.inf], [np.pi / 2, np.inf]
    kw = dict(T=T, running=reach_running_cost, x0=(-np.pi / 2, 0.0), umax=5.0)  # x0 sits on the lower bound
    free = solve_ilqr(double_integrator(**kw), np.full((T, 1), 3.0))
    assert free.x[:, 0].max() > np.pi / 2 + 0.1, "the unconstrained optimum must leave the box"
    ocp = double_integrator(**kw, x_min=lo, x_max=hi)
    sol = solve_ilqr(ocp, np.full((T, 1), 3.0), **al)
    assert sol.status == "converged", sol.message
    assert sol.constraint_violation <= 1e-3
    assert sol.x[1:, 0].max() <= np.pi / 2 + 1e-3 and sol.x[1:, 0].min() >= -np.pi / 2 - 1e-3
    assert sol.info["outer_iterations"] >= 2
    assert sol.cost == pytest.approx(ocp.cost(sol.x, sol.u))  # the true cost, not the AL one
    assert sol.cost > free.cost
    # Independent reference: SLSQP on the inputs with the state bounds as constraints.
    ref = single_shooting(ocp, np.ones((T, 1)), state_upper=np.pi / 2)
    assert ref.success
    assert sol.cost == pytest.approx(ref.fun, rel=1e-3)


def test_warm_start_carries_the_al_multipliers():
    """From its own plan and multipliers a solve stops at once; from the plan alone the first AL
    iteration (zero multipliers) leaves the optimum and has to come back. The multipliers are the
    KKT ones: SLSQP's cost gradient at the bound equals them (checked through the cost change
    when the bound moves)."""
    T = 30
    lo, hi = [-np.pi / 2, -np.inf], [np.pi / 2, np.inf]
    kw = dict(T=T, running=reach_running_cost, x0=(-np.pi / 2, 0.0), umax=5.0)
    ocp = double_integrator(**kw, x_min=lo, x_max=hi)
    cold = solve_ilqr(ocp, np.full((T, 1), 3.0))
    mult = cold.info["al_multipliers"]
    assert mult["upper"].shape == mult["lower"].shape == (T, 2)
    assert np.all(mult["upper"] >= 0) and mult["upper"][:, 0].max() > 0  # the upper bound is active
    assert np.all(mult["upper"][:, 1] == 0) and np.all(mult["lower"][:, 1] == 0)  # infinite bounds
    primal = solve_ilqr(ocp, cold.u)
    warm = solve_ilqr(ocp, cold.u, warm_start=cold)
    assert warm.status == "converged", warm.message
    assert warm.iterations <= 3 < primal.iterations
    assert warm.cost == pytest.approx(cold.cost, rel=1e-5)  # both within state_tol of the bound
    # Sum of the multipliers of q <= b: dJ*/db = -sum lam (envelope theorem), by a moved bound.
    db = 1e-3
    moved = solve_ilqr(
        double_integrator(**kw, x_min=lo, x_max=[np.pi / 2 + db, np.inf]), cold.u, tol_fun=1e-12
    )
    slope = (cold.cost - moved.cost) / db
    assert slope == pytest.approx(mult["upper"][:, 0].sum(), rel=0.05)
    # Without state bounds there is nothing to carry over; the wrong kind or shape is an error.
    free = double_integrator(**kw)
    assert solve_ilqr(free, cold.u, warm_start=cold).status == "converged"
    with pytest.raises(ValueError, match="warm_start: expected an iLQR Solution"):
        solve_ilqr(ocp, cold.u, warm_start=dataclasses.replace(cold, solver="ipopt"))
    with pytest.raises(ValueError, match=r"warm_start: expected AL multipliers of shape \(20, 2\)"):
        solve_ilqr(double_integrator(**(kw | {"T": 20}), x_min=lo, x_max=hi), cold.u[:20], warm_start=cold)


def test_state_bounds_infeasible_is_reported():
    # |u| <= 0.5 cannot make the velocity reach 1 at t = 1.
    ocp = double_integrator(T=10, x_min=[-np.inf, 1.0])
    sol = solve_ilqr(ocp, np.zeros((10, 1)), al_max_outer=4)
    assert sol.status == "infeasible"
    assert sol.constraint_violation > 0.5
    assert "state bounds" in sol.message
    assert np.all(np.abs(sol.u) <= 0.5)


# ------------------------------------------------------------------------------------ failures


def test_nan_cost_of_initial_guess_is_a_status():
    ocp = double_integrator(running=lambda x, u: ca.sqrt(x[0]) + u[0] ** 2, x0=(-1.0, 0.0))
    sol = solve_ilqr(ocp, np.zeros((30, 1)))
    assert sol.status == "failed" and sol.status in STATUSES
    assert "u_init" in sol.message and "not finite" in sol.message
    assert sol.u.shape == (30, 1) and sol.x.shape == (31, 2) and sol.K.shape == (30, 1, 2)
    assert sol.cost_history == []


def test_nan_derivatives_of_initial_guess_is_a_status():
    # sqrt(x) at x = 0: a finite cost with an infinite gradient.
    ocp = double_integrator(running=lambda x, u: ca.sqrt(x[0]) + u[0] ** 2, x0=(0.0, 0.0))
    sol = solve_ilqr(ocp, np.zeros((30, 1)))
    assert sol.status == "failed"
    assert "derivatives" in sol.message
    assert np.isfinite(sol.cost)


def test_nan_in_line_search_is_rejected():
    # log(x0) is NaN for x0 <= 0; the first full steps overshoot there and must be rejected.
    def run(x, u):
        return 0.01 * u[0] ** 2 - 0.1 * ca.log(x[0]) + 5.0 * x[0] ** 2

    ocp = double_integrator(T=30, running=run, x0=(1.0, 0.0), umax=50.0)
    sol = solve_ilqr(ocp, np.zeros((30, 1)))
    assert sol.status == "converged", sol.message
    assert np.all(sol.x[:, 0] > 0) and np.isfinite(sol.cost)
    assert np.all(np.diff(sol.cost_history) <= 0)
    assert sol.info["n_nonfinite"] >= 1, "the test must exercise a rejected NaN rollout"


def test_nan_derivatives_during_the_solve_undo_the_step():
    # sqrt(max(x, 0)) is finite everywhere but its gradient is inf * 0 = NaN for x < 0, where the
    # quadratic term pulls the plan: every step into x < 0 is undone and lambda grows to lambda_max.
    def run(x, u):
        return 0.01 * u[0] ** 2 + (x[0] + 1) ** 2 + ca.sqrt(ca.fmax(x[0], 0))

    ocp = double_integrator(T=30, running=run, x0=(1.0, 0.0), umax=5.0)
    # Tassa's factor 1.6 takes small enough steps in lambda to reach the NaN region (with 10 the
    # backward pass fails first, on the curvature of sqrt near 0: another path to "diverged").
    sol = solve_ilqr(ocp, np.zeros((30, 1)), lambda_factor=1.6)
    assert sol.status == "diverged" and "non-finite derivatives" in sol.message
    assert sol.info["n_rejected"] >= 1
    assert sol.cost == pytest.approx(min(sol.cost_history)) and sol.cost < sol.cost_history[0]
    d = ocp.derivatives(sol.x, sol.u)
    assert np.all(np.isfinite(d.lx)) and np.all(np.isfinite(d.lxx))
    assert np.all(np.isfinite(sol.K))


def test_bad_u_init_and_options():
    ocp = double_integrator()
    with pytest.raises(ValueError, match="u_init"):
        solve_ilqr(ocp, np.zeros((29, 1)))
    with pytest.raises(ValueError, match="u_init"):
        solve_ilqr(ocp, np.full((30, 1), np.nan))
    with pytest.raises(TypeError, match="max_itr"):
        solve_ilqr(ocp, np.zeros((30, 1)), max_itr=3)


def test_parameters_are_used():
    x, u, p = ca.SX.sym("x", 2), ca.SX.sym("u", 1), ca.SX.sym("p", 1)
    f = ca.vertcat(x[0] + 0.1 * x[1], x[1] + 0.1 * u[0])
    ocp = OCP(
        x, u, f, 0.01 * u[0] ** 2, 10 * ((x[0] - p[0]) ** 2 + x[1] ** 2), [0, 0], 20, p=p, p_value=[1.0]
    )
    a = solve_ilqr(ocp, np.zeros(20))
    b = solve_ilqr(ocp.with_parameters([-1.0]), np.zeros(20))
    assert a.x[-1, 0] == pytest.approx(1.0, abs=0.05) and b.x[-1, 0] == pytest.approx(-1.0, abs=0.05)


def test_conformance_problem():
    sol = solve_ilqr(double_integrator(), np.zeros((30, 1)))
    assert np.shape(sol.x) == (31, 2) and np.shape(sol.u) == (30, 1) and np.shape(sol.K) == (30, 1, 2)
    assert np.abs(sol.u).max() <= 0.5 + 1e-12
    assert sol.status in STATUSES


# ------------------------------------------------------------------------------------ argument errors
_ocp = tiny()
# fmt: off
API = [
    ("ilqr u_init (4, 1)", lambda: solve_ilqr(_ocp, np.zeros((4, 1))), ValueError, r"u_init: expected shape \(5, 1\), got \(4, 1\)"),
    ("ilqr u_init (5, 2)", lambda: solve_ilqr(_ocp, np.zeros((5, 2))), ValueError, r"u_init: expected shape \(5, 1\), got \(5, 2\)"),
    ("ilqr u_init (5, 1, 1)", lambda: solve_ilqr(_ocp, np.zeros((5, 1, 1))), ValueError, r"u_init: expected shape \(5, 1\), got \(5, 1, 1\)"),
    ("ilqr u_init NaN", lambda: solve_ilqr(_ocp, np.full((5, 1), np.nan)), ValueError, "u_init: contains NaN or Inf"),
    ("ilqr unknown option", lambda: solve_ilqr(_ocp, np.zeros((5, 1)), maxiter=3), TypeError, "solve_ilqr: unknown option 'maxiter'"),
    pytest.param("ilqr u_init str", lambda: solve_ilqr(_ocp, "abc"), TypeError, "u_init"),
    ("ilqr lambda_factor 1", lambda: solve_ilqr(_ocp, np.zeros((5, 1)), lambda_factor=1.0), ValueError, "lambda_factor: expected a number > 1, got 1.0"),
    ("ilqr lambda_init < 0", lambda: solve_ilqr(_ocp, np.zeros((5, 1)), lambda_init=-1.0), ValueError, "lambda_init: expected a number >= 0"),
    ("ilqr tol_fun NaN", lambda: solve_ilqr(_ocp, np.zeros((5, 1)), tol_fun=float("nan")), ValueError, "tol_fun: expected a number >= 0"),
    ("ilqr lambda_max <= lambda_min", lambda: solve_ilqr(_ocp, np.zeros((5, 1)), lambda_max=1e-7), ValueError, "lambda_max: expected a number > lambda_min"),
]
# fmt: on


@pytest.mark.parametrize("name,fn,exc,message", API, ids=error_case_id)
def test_api_errors_name_the_argument(name, fn, exc, message):
    with pytest.raises(exc, match=message):
        fn()
