"""Tests of infoctl.solvers.ilqr against independent solutions (Riccati, scipy, enumerated active sets)."""

from __future__ import annotations

import dataclasses
import itertools

import casadi as ca
import numpy as np
import pytest
from scipy.optimize import minimize

from infoctl.ocp import OCP, STATUSES
from infoctl.solvers.ilqr import solve_ilqr
from infoctl.solvers.lqr import backward_pass, boxqp

# ------------------------------------------------------------------------------------ problems


def lqr_problem(T: int = 20, bound: float | None = None, seed: int = 0):
    """Linear dynamics, quadratic cost with a cross term; returns (ocp, A, B, Q, R, S, Qf)."""
    rng = np.random.default_rng(seed)
    nx, nu = 3, 2
    A = np.eye(nx) + 0.1 * rng.standard_normal((nx, nx))
    B = 0.3 * rng.standard_normal((nx, nu))
    M = rng.standard_normal((nx + nu, nx + nu))
    W = M @ M.T / (nx + nu) + 0.5 * np.eye(nx + nu)
    Q, R, S = W[:nx, :nx], W[nx:, nx:], W[nx:, :nx]
    Qf = 2.0 * np.eye(nx)
    x, u = ca.SX.sym("x", nx), ca.SX.sym("u", nu)
    z = ca.vertcat(x, u)
    ocp = OCP(
        x,
        u,
        ca.DM(A) @ x + ca.DM(B) @ u,
        0.5 * z.T @ ca.DM(W) @ z,
        0.5 * x.T @ ca.DM(Qf) @ x,
        x0=[1.0, -0.5, 0.3],
        horizon=T,
        u_min=None if bound is None else [-bound] * nu,
        u_max=None if bound is None else [bound] * nu,
    )
    return ocp, A, B, Q, R, S, Qf


def riccati(A, B, Q, R, S, Qf, x0, T):
    """Finite-horizon discrete Riccati recursion for l = 1/2 x'Qx + 1/2 u'Ru + u'Sx: (xs, us, Ks)."""
    P = Qf
    Ks = np.zeros((T, B.shape[1], A.shape[0]))
    for t in range(T - 1, -1, -1):
        G = R + B.T @ P @ B
        H = S + B.T @ P @ A
        Ks[t] = -np.linalg.solve(G, H)
        P = Q + A.T @ P @ A + H.T @ Ks[t]
        P = 0.5 * (P + P.T)
    xs = np.zeros((T + 1, A.shape[0]))
    us = np.zeros((T, B.shape[1]))
    xs[0] = x0
    for t in range(T):
        us[t] = Ks[t] @ xs[t]
        xs[t + 1] = A @ xs[t] + B @ us[t]
    return xs, us, Ks


def double_integrator(T: int = 30, x_min=None, x_max=None, running=None, x0=(1.0, 0.0), umax=0.5):
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 1)
    f = ca.vertcat(x[0] + 0.1 * x[1], x[1] + 0.1 * u[0])
    l = 0.5 * (x[0] ** 2 + 0.1 * x[1] ** 2 + 0.01 * u[0] ** 2) if running is None else running(x, u)
    h = 5 * (x[0] ** 2 + x[1] ** 2)
    return OCP(x, u, f, l, h, x0=list(x0), horizon=T, u_min=[-umax], u_max=[umax], x_min=x_min, x_max=x_max)


def pendulum(T: int = 60, umax: float = 5.0):
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u")
    f = ca.vertcat(x[0] + 0.05 * x[1], x[1] + 0.05 * (-9.81 * ca.sin(x[0]) + u))
    return OCP(
        x,
        u,
        f,
        0.01 * u**2,
        100 * ((x[0] - ca.pi) ** 2 + x[1] ** 2),
        x0=[0, 0],
        horizon=T,
        u_min=[-umax],
        u_max=[umax],
    )


def single_shooting(ocp: OCP, u0: np.ndarray, state_upper: float | None = None):
    """Independent reference: scipy over the inputs of the condensed problem (exact gradients by
    CasADi on the unrolled model), optionally with ``x_t[0] <= state_upper`` for t = 1..T."""
    T, nu = ocp.horizon, ocp.nu
    v = ca.SX.sym("v", T * nu)
    x, J, xs = ca.DM(ocp.x0), 0, []
    for t in range(T):
        ut = v[t * nu : (t + 1) * nu]
        J += ocp.l(x, ut, ocp.p_value)
        x = ocp.f(x, ut, ocp.p_value)
        xs.append(x[0])
    J += ocp.h(x, ocp.p_value)
    fJ = ca.Function("J", [v], [J, ca.gradient(J, v)])
    pos = ca.vertcat(*xs)
    fg = ca.Function("g", [v], [pos, ca.jacobian(pos, v)])

    def fun(w):
        c, g = fJ(w)
        return float(c), np.asarray(g).reshape(-1)

    bounds = [(ocp.u_min[i % nu], ocp.u_max[i % nu]) for i in range(T * nu)]
    if state_upper is None:
        opts = {"maxiter": 20000, "ftol": 1e-15, "gtol": 1e-11}
        return minimize(fun, u0.reshape(-1), jac=True, method="L-BFGS-B", bounds=bounds, options=opts)
    cons = {
        "type": "ineq",
        "fun": lambda w: state_upper - np.asarray(fg(w)[0]).reshape(-1),
        "jac": lambda w: -np.asarray(fg(w)[1]),
    }
    opts = {"maxiter": 1000, "ftol": 1e-13}
    return minimize(
        fun, u0.reshape(-1), jac=True, method="SLSQP", bounds=bounds, constraints=[cons], options=opts
    )


# ------------------------------------------------------------------------------------ LQR


@pytest.mark.parametrize("bound", [None, 100.0])
def test_lqr_matches_riccati_in_two_iterations(bound):
    T = 20
    ocp, A, B, Q, R, S, Qf = lqr_problem(T, bound)
    xs, us, Ks = riccati(A, B, Q, R, S, Qf, ocp.x0, T)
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
    xs, us, Ks = riccati(A, B, Q, R, S, Qf, ocp.x0, T)
    sol = solve_ilqr(ocp, np.zeros((T, 2)))
    assert sol.status == "converged"
    # Regularised steps stop at tol_grad (a relative step of 1e-4), not at machine precision ...
    np.testing.assert_allclose(sol.u, us, atol=1e-3)
    assert sol.cost == pytest.approx(ocp.cost(xs, us), rel=1e-6)
    # ... but the gains of an LQR do not depend on the trajectory, and the final ones are unregularised.
    np.testing.assert_allclose(sol.K, Ks, atol=1e-10)


def test_backward_pass_public_helper():
    T = 15
    ocp, A, B, Q, R, S, Qf = lqr_problem(T)
    xs, us, Ks = riccati(A, B, Q, R, S, Qf, ocp.x0, T)
    d = ocp.derivatives(xs, us)
    k, K, dV = backward_pass(d, us, ocp.u_min, ocp.u_max)
    assert k.shape == (T, 2) and K.shape == (T, 2, 3) and dV.shape == (2,)
    np.testing.assert_allclose(k, 0.0, atol=1e-10)  # at the optimum there is no step left
    np.testing.assert_allclose(K, Ks, atol=1e-10)
    # A concave input cost makes Quu indefinite: the pass reports failure instead of raising.
    d.luu = -10.0 * d.luu
    assert backward_pass(d, us, ocp.u_min, ocp.u_max) is None
    assert backward_pass(d, us, ocp.u_min, ocp.u_max, reg=1e6) is not None


def _random_derivatives(rng, T, nx, nu, curvature):
    from infoctl.ocp import Derivatives

    def sym(n, scale):
        M = rng.standard_normal((T, n, n))
        return scale * (M + M.transpose(0, 2, 1)) / 2

    return Derivatives(
        fx=np.eye(nx) + 0.2 * rng.standard_normal((T, nx, nx)),
        fu=0.5 * rng.standard_normal((T, nx, nu)),
        l=np.zeros(T),
        lx=rng.standard_normal((T, nx)),
        lu=rng.standard_normal((T, nu)),
        lxx=sym(nx, 0.5) + 2.0 * np.eye(nx),
        luu=sym(nu, 0.3) + curvature * np.eye(nu),
        lux=0.3 * rng.standard_normal((T, nu, nx)),
        h=0.0,
        hx=rng.standard_normal(nx),
        hxx=np.eye(nx),
    )


@pytest.mark.parametrize("nu", [1, 2])
@pytest.mark.parametrize("seed", range(6))
def test_compiled_backward_pass_equals_the_python_recursion(nu, seed):
    """The compiled recursion (one CasADi Function) against the Python loop with its box-QP:
    the same steps, gains and expected decrease, and the same failures, with and without bounds,
    indefinite Quu (nu = 1: the box-QP's all-clamped case) and warm starts."""
    rng = np.random.default_rng(seed)
    T, nx = 25, 3
    for curvature in (1.5, 0.2, -0.5):
        d = _random_derivatives(rng, T, nx, nu, curvature)
        us = rng.uniform(-1, 1, (T, nu))
        for lo, hi in ((-np.inf, np.inf), (-1.2, 1.2), (-0.3, 0.8)):
            u_min, u_max = np.full(nu, lo), np.full(nu, hi)
            for reg in (0.0, 0.05, 2.0):
                for warm in (None, rng.uniform(-2, 2, (T, nu))):
                    ref = backward_pass(d, us, u_min, u_max, reg, warm, compiled=False)
                    got = backward_pass(d, us, u_min, u_max, reg, warm)
                    assert (ref is None) == (got is None)
                    if ref is not None:
                        for a, b in zip(got, ref, strict=True):
                            np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9 * max(1, np.abs(b).max()))


@pytest.mark.parametrize("nu", [1, 2])
def test_state_regularization_is_the_proximal_term_on_the_states(nu):
    """regularization="state": the plain recursion on lxx[1:] + lam I, hxx + lam I (x_0 is given),
    compiled and in Python; at lam = 0 it is the unregularised pass."""
    import dataclasses

    rng = np.random.default_rng(7)
    T, nx = 25, 3
    for curvature in (1.5, -0.5):
        d = _random_derivatives(rng, T, nx, nu, curvature)
        us = rng.uniform(-1, 1, (T, nu))
        for lo, hi in ((-np.inf, np.inf), (-0.3, 0.8)):
            u_min, u_max = np.full(nu, lo), np.full(nu, hi)
            for reg in (0.0, 0.05, 2.0, 50.0):
                lxx = d.lxx.copy()
                lxx[1:] += reg * np.eye(nx)
                dp = dataclasses.replace(d, lxx=lxx, hxx=d.hxx + reg * np.eye(nx))
                ref = backward_pass(dp, us, u_min, u_max, 0.0, compiled=False)
                for compiled in (True, False):
                    got = backward_pass(d, us, u_min, u_max, reg, compiled=compiled, regularization="state")
                    assert (ref is None) == (got is None)
                    if ref is not None:
                        for a, b in zip(got, ref, strict=True):
                            np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9 * max(1, np.abs(b).max()))
    with pytest.raises(ValueError, match="regularization"):
        backward_pass(d, us, u_min, u_max, 1.0, regularization="states")


def test_state_fallback_when_quu_cannot_be_made_positive_definite():
    """x+ = 1.5 x + 0.1 u with the concave cost -x^2 / 2: Vxx grows like -2.25^t, so at T = 32
    no lambda <= lambda_max on Quu gives a positive-definite Quu at the first iteration. The
    optimum is known: u = u_max at every step but the last (whose input only costs energy)."""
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
    stopped = solve_ilqr(ocp, np.zeros((T, 1)), state_fallback=False)
    assert stopped.status == "diverged" and "backward pass" in stopped.message
    sol = solve_ilqr(ocp, np.zeros((T, 1)))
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
    xs, us, Ks = riccati(A, B, Q, R, S, Qf, ocp.x0, T)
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


def _reach(x, u):
    # Wants the position at 2, beyond the bound pi/2, as the arm's cost pushes past its joint range.
    return 0.5 * (x[0] - 2.0) ** 2 + 0.01 * x[1] ** 2 + 0.01 * u[0] ** 2


@pytest.mark.parametrize("schedule", [(300.0, 0.1), (1.0, 1.0)])
def test_state_bounds_augmented_lagrangian(schedule):
    """With the default loose-early inner tolerances and with every inner solve tight."""
    al = {"al_tol_init": schedule[0], "al_tol_factor": schedule[1]}
    T = 30
    lo, hi = [-np.pi / 2, -np.inf], [np.pi / 2, np.inf]
    kw = dict(T=T, running=_reach, x0=(-np.pi / 2, 0.0), umax=5.0)  # x0 sits on the lower bound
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
    kw = dict(T=T, running=_reach, x0=(-np.pi / 2, 0.0), umax=5.0)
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
    sol = solve_ilqr(ocp, np.zeros((30, 1)))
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


# ------------------------------------------------------------------------------------ boxqp


def enumerated_boxqp(H, g, lo, hi):
    """Solve the convex box-QP by trying every active set: each dimension free, at lo, or at hi."""
    n = len(g)
    best, best_v = None, np.inf
    for combo in itertools.product((0, 1, 2), repeat=n):
        if any((c == 1 and np.isinf(lo[i])) or (c == 2 and np.isinf(hi[i])) for i, c in enumerate(combo)):
            continue
        x = np.zeros(n)
        fixed = np.array([c != 0 for c in combo])
        x[fixed] = [lo[i] if combo[i] == 1 else hi[i] for i in range(n) if fixed[i]]
        fr = ~fixed
        if fr.any():
            x[fr] = np.linalg.solve(H[np.ix_(fr, fr)], -(g[fr] + H[np.ix_(fr, fixed)] @ x[fixed]))
        if np.all(x >= lo - 1e-12) and np.all(x <= hi + 1e-12):
            v = 0.5 * x @ H @ x + g @ x
            if v < best_v:
                best, best_v = x, v
    return best


def test_boxqp_matches_enumeration_and_scipy():
    rng = np.random.default_rng(7)
    for _ in range(60):
        n = int(rng.integers(1, 5))
        M = rng.standard_normal((n, n))
        H = M @ M.T + 0.05 * np.eye(n)
        g = 3.0 * rng.standard_normal(n)
        lo, hi = -rng.uniform(0.0, 1.0, n), rng.uniform(0.0, 1.0, n)
        lo[rng.random(n) < 0.2] = -np.inf
        x0 = rng.uniform(-2, 2, n)
        res = boxqp(H, g, lo, hi, x0)
        assert res.status >= 1
        ref = enumerated_boxqp(H, g, lo, hi)
        np.testing.assert_allclose(res.x, ref, atol=1e-7)
        sp = minimize(
            lambda x, H=H, g=g: 0.5 * x @ H @ x + g @ x,
            np.zeros(n),
            jac=lambda x, H=H, g=g: H @ x + g,
            bounds=[(None if np.isinf(a) else a, b) for a, b in zip(lo, hi, strict=True)],
            method="L-BFGS-B",
            options={"ftol": 1e-15, "gtol": 1e-12},
        )
        np.testing.assert_allclose(res.x, sp.x, atol=1e-5)
        assert np.all(res.x >= lo) and np.all(res.x <= hi)
        # The factor returned is the free block's: it gives the feedback rows.
        if res.chol is not None:
            Hf = H[np.ix_(res.free, res.free)]
            np.testing.assert_allclose(res.chol @ res.chol.T, Hf, atol=1e-10)


def test_boxqp_reads_lower_triangle_and_reports_indefinite():
    H = np.array([[2.0, 99.0], [0.5, 1.0]])  # upper triangle is garbage
    g = np.array([-1.0, 1.0])
    lo, hi = np.full(2, -1.0), np.full(2, 1.0)
    sym = np.array([[2.0, 0.5], [0.5, 1.0]])
    np.testing.assert_allclose(boxqp(H, g, lo, hi).x, boxqp(sym, g, lo, hi).x)
    np.testing.assert_allclose(boxqp(H, g, lo, hi).x, enumerated_boxqp(sym, g, lo, hi), atol=1e-9)
    res = boxqp(np.array([[1.0, 0.0], [0.0, -1.0]]), np.array([0.1, 0.1]), lo, hi)
    assert res.status == -1
    # All dimensions clamped needs no factorisation, so it succeeds even when H is indefinite.
    res = boxqp(np.array([[-1.0, 0.0], [0.0, -1.0]]), np.array([1.0, -1.0]), lo, hi, np.array([-1.0, 1.0]))
    assert res.status == 6 and np.array_equal(res.x, [-1.0, 1.0])


def test_conformance_problem():
    sol = solve_ilqr(double_integrator(), np.zeros((30, 1)))
    assert np.shape(sol.x) == (31, 2) and np.shape(sol.u) == (30, 1) and np.shape(sol.K) == (30, 1, 2)
    assert np.abs(sol.u).max() <= 0.5 + 1e-12
    assert sol.status in STATUSES
