"""Tests of infoctl.solvers.shooting.solve_ipopt against independent references (never wall time).

Shapes: xs (T+1, nx), us (T, nu), K (T, nu, nx), as in infoctl.ocp.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from problems import double_integrator, lqr_data, lqr_ocp, pendulum, riccati, small_information_model, tiny
from support import error_case_id

from infoctl.ocp import OCP, STATUSES
from infoctl.solvers.shooting import EXPAND_MAX_PARAMS, IPOPT_STATUS, map_status, solve_ipopt

# ---------------------------------------------------------------------------- accuracy


def test_lqr_matches_riccati_including_gains():
    T = 25
    data = lqr_data()
    ocp = lqr_ocp(*data, T)
    xs_ref, us_ref, K_ref, J_ref = riccati(*data, T)
    s = solve_ipopt(ocp)
    assert s.status == "converged" and s.solver == "ipopt" and s.message == "Solve_Succeeded"
    assert s.x.shape == (T + 1, 3) and s.u.shape == (T, 2) and s.K.shape == (T, 2, 3)
    np.testing.assert_allclose(s.u, us_ref, atol=1e-6)
    np.testing.assert_allclose(s.x, xs_ref, atol=1e-6)
    np.testing.assert_allclose(s.K, K_ref, atol=1e-6)
    assert abs(s.cost - J_ref) < 1e-6 * max(1.0, abs(J_ref))
    assert s.cost == pytest.approx(ocp.cost(s.x, s.u), abs=1e-12)
    assert s.constraint_violation < 1e-8
    assert s.cost_history[-1] == pytest.approx(s.cost, abs=1e-6)
    assert len(s.cost_history) == s.iterations + 1
    assert set(s.timings) == {"build", "solve", "gains"}


def test_box_double_integrator_bounds_active_and_respected():
    ocp = double_integrator()
    s = solve_ipopt(ocp, u_init=np.zeros((30, 1)))
    assert s.status == "converged"
    assert np.all(s.u <= 0.5 + 1e-8) and np.all(s.u >= -0.5 - 1e-8)
    assert s.info["u_violation_before_clip"] <= 1e-8
    # Active set from IPOPT's bound multipliers (an interior point leaves active inputs up to
    # ~1e-6 inside their bound, so distance alone does not classify them).
    from infoctl.solvers.shooting import stage_layout

    lam_u = s.info["lam_x"][stage_layout(30, 2, 1)[1][:, 0]]  # w is ordered stage by stage
    active = np.abs(lam_u) > 1e-6
    assert active.sum() >= 5, "the bound should be active on several steps"
    assert np.all(np.abs(np.abs(s.u[active, 0]) - 0.5) < 1e-5)
    # lam_x has the sign of the bound pushing back: negative at the lower, positive at the upper.
    assert np.all(np.sign(lam_u[active]) == np.sign(s.u[active, 0]))
    # Gains: clamped inputs have zero rows (as iLQR), free inputs feed back on the state.
    assert np.all(s.K[active] == 0.0)
    assert np.all(np.abs(s.K[~active]).sum(axis=(1, 2)) > 1e-3)
    # Optimality, independently of IPOPT: no feasible perturbation lowers J.
    rng = np.random.default_rng(0)
    for _ in range(20):
        du = 1e-3 * rng.standard_normal((30, 1))
        u2 = np.clip(s.u + du, -0.5, 0.5)
        assert ocp.cost(ocp.rollout(u2), u2) >= s.cost - 1e-9


def test_limited_memory_hessian_reaches_the_same_cost():
    ocp = double_integrator()
    exact = solve_ipopt(ocp)
    lbfgs = solve_ipopt(ocp, hessian="limited-memory")
    assert lbfgs.status == "converged"
    assert lbfgs.cost == pytest.approx(exact.cost, rel=1e-6)


def test_pendulum_swing_up_with_input_limit_reaches_the_top():
    ocp = pendulum()
    s = solve_ipopt(ocp)
    assert s.status == "converged"
    assert abs(s.x[-1, 0] - np.pi) < 0.05 and abs(s.x[-1, 1]) < 0.1
    assert np.abs(s.u).max() <= 5 + 1e-8
    assert np.abs(s.u).max() > 5 - 1e-4, "the limit (below m g l) must be active to swing up"
    # The plan is dynamically consistent: the model's own rollout of u gives the same states.
    np.testing.assert_allclose(ocp.rollout(s.u), s.x, atol=1e-6)


def test_state_bounds_are_respected_with_x0_on_the_bound():
    # Velocity limited to [-0.3, 0.3] and position >= 0 with x0 = (0, 0) on the position bound:
    # without the bounds the optimal plan overshoots below 0 and exceeds the velocity limit.
    free = double_integrator(T=40, umax=5.0, x0=(1.0, 0.0))
    s_free = solve_ipopt(free)
    assert s_free.x[:, 1].min() < -0.35 and s_free.x[:, 0].min() < -1e-3
    bounded = double_integrator(T=40, umax=5.0, x_min=[0.0, -0.3], x_max=[np.inf, 0.3], x0=(1.0, 0.0))
    s = solve_ipopt(bounded)
    assert s.status == "converged"
    assert s.x[1:, 1].min() >= -0.3 - 1e-8 and s.x[1:, 0].min() >= -1e-8
    assert s.x[1:, 1].min() < -0.3 + 1e-6, "the velocity bound should be active"
    assert s.constraint_violation <= 1e-8
    assert s.cost > s_free.cost
    # x0 exactly on a bound (position 0, velocity 0): x_1 is forced onto it by the dynamics.
    on_bound = double_integrator(T=20, umax=1.0, x_min=[0.0, -0.3], x_max=[2.0, 0.3], x0=(0.0, 0.0))
    s0 = solve_ipopt(on_bound)
    assert s0.status == "converged" and s0.constraint_violation <= 1e-8
    np.testing.assert_array_equal(s0.x[0], [0.0, 0.0])


# ---------------------------------------------------------------------------- statuses


def test_nan_initial_guess_fails_cleanly():
    ocp = double_integrator()
    u = np.zeros((30, 1))
    u[7] = np.nan
    s = solve_ipopt(ocp, u_init=u)
    assert s.status == "failed" and "u_init" in s.message and "t=7" in s.message
    assert s.iterations == 0 and s.x.shape == (31, 2) and s.K.shape == (30, 1, 2)


def test_nan_in_the_model_at_the_initial_guess_fails_cleanly():
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u")
    f = ca.vertcat(x[0] + 0.1 * x[1], x[1] + 0.1 * u)
    # log of a negative position at the guess (x0 = -1): the running cost is NaN.
    ocp = OCP(x, u, f, ca.log(x[0]) + u**2, ca.sumsqr(x), x0=[-1.0, 0.0], horizon=10, u_min=-1, u_max=1)
    s = solve_ipopt(ocp)
    assert s.status == "failed" and "running cost" in s.message and "t=0" in s.message
    # A finite cost with NaN derivatives (norm at 0) is named too, before IPOPT sees it.
    ocp2 = OCP(x, u, f, ca.norm_2(x) + u**2, ca.sumsqr(x), x0=[0.0, 0.0], horizon=10, u_min=-1, u_max=1)
    s2 = solve_ipopt(ocp2)
    assert s2.status == "failed" and "derivative" in s2.message


def test_max_iter_reports_max_iterations():
    s = solve_ipopt(pendulum(), max_iter=2)
    assert s.status == "max_iterations" and s.message == "Maximum_Iterations_Exceeded"
    assert s.iterations == 2 and np.all(np.isfinite(s.x)) and np.abs(s.u).max() <= 5 + 1e-8


def test_casadi_error_returns_failed_with_the_last_iterate():
    ocp = double_integrator()
    solve_ipopt(ocp)  # builds the cached solver

    class Boom:
        def __call__(self, **kwargs):
            raise RuntimeError("Error in Function::call\nsomething broke inside")

    (entry,) = ocp._cache["shooting"].values()
    entry["solver"] = Boom()
    s = solve_ipopt(ocp, u_init=0.1 * np.ones((30, 1)))
    assert s.status == "failed" and "something broke inside" in s.message
    np.testing.assert_allclose(s.u, 0.1)  # no iterate recorded: the initial guess is returned


def test_status_mapping_covers_ipopt_and_unknowns():
    assert set(IPOPT_STATUS.values()) <= set(STATUSES)
    assert map_status("Solve_Succeeded") == "converged"
    assert map_status("Solved_To_Acceptable_Level") == "converged"
    assert map_status("Maximum_CpuTime_Exceeded") == "max_iterations"
    assert map_status("Infeasible_Problem_Detected") == "infeasible"
    assert map_status("Diverging_Iterates") == "diverged"
    assert map_status("Invalid_Number_Detected") == "failed"
    assert map_status("something new") == "failed"


def test_infeasible_state_bounds_are_not_converged():
    # Position must stay in [0.9, 1.1] but the inputs cannot stop the initial velocity 2 in time.
    ocp = double_integrator(T=10, umax=0.1, x_min=[0.9, -10], x_max=[1.1, 10], x0=(1.0, 2.0))
    s = solve_ipopt(ocp, max_iter=200)
    assert s.status in ("infeasible", "failed") and s.status != "converged"
    assert s.constraint_violation > 1e-3


# ---------------------------------------------------------------------------- interface


def test_input_validation_names_the_argument():
    ocp = double_integrator()
    with pytest.raises(ValueError, match=r"u_init.*\(30, 1\)"):
        solve_ipopt(ocp, u_init=np.zeros((29, 1)))
    with pytest.raises(ValueError, match=r"x_init.*\(31, 2\).*\(30, 2\)"):
        solve_ipopt(ocp, x_init=np.zeros((30, 2)))
    with pytest.raises(ValueError, match="hessian"):
        solve_ipopt(ocp, hessian="bfgs")


def test_warm_start_from_a_solution():
    ocp = double_integrator()
    cold = solve_ipopt(ocp)
    # x_init only: inputs default to zeros, states from the given trajectory.
    from_x = solve_ipopt(ocp, x_init=cold.x)
    assert from_x.status == "converged" and from_x.cost == pytest.approx(cold.cost, rel=1e-8)
    warm = solve_ipopt(ocp.with_x0([1.0, 0.01]), u_init=cold.u, x_init=cold.x, warm_start=cold)
    assert warm.status == "converged" and warm.iterations < cold.iterations
    ref = solve_ipopt(ocp.with_x0([1.0, 0.01]))
    assert warm.cost == pytest.approx(ref.cost, rel=1e-7)
    with pytest.raises(ValueError, match="warm_start"):
        solve_ipopt(double_integrator(T=10), warm_start=cold)


def _tracking(target_symbol, xtype=ca.SX):
    x, u = xtype.sym("x", 2), xtype.sym("u")
    f = ca.vertcat(x[0] + 0.1 * x[1], x[1] + 0.1 * u)
    l = (x[0] - target_symbol) ** 2 + 0.1 * u**2
    return x, u, f, l, 10 * (x[0] - target_symbol) ** 2 + x[1] ** 2


def test_solver_built_once_and_reused_across_parameters():
    p = ca.SX.sym("p")
    x, u, f, l, h = _tracking(p)
    base = OCP(x, u, f, l, h, x0=[0, 0], horizon=30, u_min=-1, u_max=1, p=p, p_value=[0.0])
    a, b = base.with_parameters([1.0]), base.with_parameters([-0.5])
    sa, sb = solve_ipopt(a), solve_ipopt(b)
    assert sa.info["built"] and not sb.info["built"] and sb.timings["build"] == 0.0
    assert len(base._cache["shooting"]) == 1 and a._cache is base._cache is b._cache
    assert sa.status == sb.status == "converged"
    # Right answers: each equals the solve of a separately built problem with p baked in.
    for s, pv in ((sa, 1.0), (sb, -0.5)):
        xs_, us_, fs_, ls_, hs_ = _tracking(pv)
        ref = solve_ipopt(OCP(xs_, us_, fs_, ls_, hs_, x0=[0, 0], horizon=30, u_min=-1, u_max=1))
        np.testing.assert_allclose(s.u, ref.u, atol=1e-6)
        assert s.cost == pytest.approx(ref.cost, rel=1e-8)
    assert abs(sa.x[-1, 0] - 1.0) < 0.1 and abs(sb.x[-1, 0] + 0.5) < 0.1


def test_expand_falls_back_on_mx_models_that_do_not_expand():
    # An MX model with a linear solve in a parameter matrix (no SX form) and its SX twin.
    xm, um, pm = ca.MX.sym("x", 2), ca.MX.sym("u"), ca.MX.sym("p", 4)
    fm = xm + 0.1 * ca.solve(ca.reshape(pm, 2, 2), ca.vertcat(xm[1], um))
    lm, hm = 0.5 * ca.sumsqr(xm) + 0.05 * um**2, 5 * ca.sumsqr(xm)
    A = np.array([[2.0, 0.3], [0.1, 1.5]])
    mx = OCP(xm, um, fm, lm, hm, x0=[1, 0], horizon=20, u_min=-1, u_max=1, p=pm, p_value=A.ravel(order="F"))
    s = solve_ipopt(mx)
    assert s.status == "converged" and not s.info["expanded"] and s.info["expand_error"]
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u")
    fs = x + 0.1 * ca.mtimes(ca.DM(np.linalg.inv(A)), ca.vertcat(x[1], u))
    sx = OCP(
        x, u, fs, 0.5 * ca.sumsqr(x) + 0.05 * u**2, 5 * ca.sumsqr(x), x0=[1, 0], horizon=20, u_min=-1, u_max=1
    )
    r = solve_ipopt(sx)
    assert r.info["expanded"]
    np.testing.assert_allclose(s.u, r.u, atol=1e-6)
    np.testing.assert_allclose(s.K, r.K, atol=1e-6)
    # Expandable MX (mtimes, elementwise) is expanded; expand=False is honoured.
    assert solve_ipopt(mx, expand=False).info["expanded"] is False
    xe, ue = ca.MX.sym("x", 2), ca.MX.sym("u")
    fe = xe + 0.1 * ca.mtimes(ca.DM(np.linalg.inv(A)), ca.vertcat(xe[1], ue))
    mxe = OCP(xe, ue, fe, 0.5 * ca.sumsqr(xe) + 0.05 * ue**2, 5 * ca.sumsqr(xe), [1, 0], 20, -1, 1)
    se = solve_ipopt(mxe)
    assert se.info["expanded"] and se.cost == pytest.approx(r.cost, rel=1e-8)


def test_expand_auto_rule():
    # SX models and small MX models are expanded by default; MX with big parameters are not.
    assert solve_ipopt(double_integrator()).info["expanded"]
    x, u, p = ca.MX.sym("x", 2), ca.MX.sym("u"), ca.MX.sym("p", EXPAND_MAX_PARAMS + 1)
    f = ca.vertcat(x[0] + 0.1 * x[1], x[1] + 0.1 * u)
    l = 0.5 * ca.sumsqr(x - p[0]) + 0.05 * u**2 + 1e-3 * ca.dot(p[1:], p[1:])
    big = OCP(x, u, f, l, 5 * ca.sumsqr(x - p[0]), [1, 0], 10, -1, 1, p=p, p_value=np.full(p.numel(), 0.1))
    s = solve_ipopt(big)
    assert s.status == "converged" and not s.info["expanded"] and not s.info["expand_error"]
    forced = solve_ipopt(big, expand=True)
    assert forced.info["expanded"] and forced.cost == pytest.approx(s.cost, rel=1e-8)
    assert len(big._cache["shooting"]) == 2  # one solver per expand setting


def test_gp_information_cost_solves_with_and_without_expansion():
    # The project's MX model: the GP mutual-information cost with the belief factors as p.
    im = small_information_model(seed=0, n=12)
    x, u, p = ca.MX.sym("x", 2), ca.MX.sym("u", 2), ca.MX.sym("p", im.n_params)
    mi = im.mi_expr(x, p)
    ocp = OCP(x, u, x + 0.1 * u, -mi + 0.1 * ca.sumsqr(u), -mi, [0, 0], 8, -1, 1, -1, 1, p=p)
    belief = [
        im.pack(im.factors([0.5, 0.5], np.diag([0.04, 0.03]))),
        im.pack(im.factors([0.3, 0.6], 0.02 * np.eye(2))),
    ]
    for pv in belief:
        o = ocp.with_parameters(pv)
        mx, sx = solve_ipopt(o, expand=False), solve_ipopt(o, expand=True)
        assert mx.status == sx.status == "converged"
        assert not mx.info["expanded"] and sx.info["expanded"]  # mtimes/exp/log expand fine
        assert mx.cost == pytest.approx(sx.cost, rel=1e-8)
        us0 = np.zeros((8, 2))  # the default initial guess: the plan must improve on it
        assert mx.cost < o.cost(o.rollout(us0), us0) - 1e-3
    assert len(ocp._cache["shooting"]) == 2


def test_bad_ipopt_option_fails_without_raising_or_caching():
    ocp = double_integrator()
    s = solve_ipopt(ocp, ipopt_options={"no_such_option": 1})
    assert s.status == "failed" and "building" in s.message and s.x.shape == (31, 2)
    assert len(ocp._cache.get("shooting", {})) == 0


def _gp_info_ocp(batch: bool) -> OCP:
    """A small GP-MI problem (MX, p = belief factors + one dynamics gain) with nu = 2, nonlinear
    dynamics that read p, and optionally the trajectory-level cost row."""
    im = small_information_model(seed=3, n=10)
    npi = im.n_params
    x, u, p = ca.MX.sym("x", 2), ca.MX.sym("u", 2), ca.MX.sym("p", npi + 1)
    f = ca.vertcat(x[0] + 0.1 * ca.sin(x[1]) * u[0], x[1] + 0.1 * p[npi] * u[1] * u[0] - 0.05 * x[0] ** 2)

    def row(Xr, Ur, P):
        return -im.mi_expr(Xr, P[:npi]) + 0.1 * ca.sum1(Ur**2) + 0.2 * Xr[0, :] * Ur[1, :]

    l = -im.mi_expr(x, p[:npi]) + 0.1 * ca.sumsqr(u) + 0.2 * x[0] * u[1]
    pv = np.append(im.pack(im.factors([0.5, 0.5], np.diag([0.04, 0.03]))), 0.7)
    return OCP(
        x, u, f, l, -im.mi_expr(x, p[:npi]) + ca.sumsqr(x), [0.1, -0.2], 6, -1, 1, p=p, p_value=pv,
        stage_cost_batch=row if batch else None,
    )  # fmt: skip


@pytest.mark.parametrize("batch", [True, False])
def test_supplied_hessian_of_the_lagrangian_equals_casadis(batch):
    # The hand-assembled hess_lag (block-diagonal stage blocks) against CasADi's own Hessian of
    # the Lagrangian of the same transcription, at a random point with random multipliers.
    from infoctl.solvers.shooting import _dynamics_map, _hess_lag

    ocp = _gp_info_ocp(batch)
    T, nx, nu = ocp.horizon, ocp.nx, ocp.nu
    # w ordered stage by stage, as the transcription orders it
    Z, xT, P = ca.MX.sym("Z", nx + nu, T), ca.MX.sym("xT", nx), ca.MX.sym("p", ocp.np)
    X, U = ca.horzcat(Z[:nx, :], xT), Z[nx:, :]
    w = ca.vertcat(ca.vec(Z), xT)
    F = _dynamics_map(ocp)
    g = ca.vec(X[:, 1:] - F(X[:, :T], U, P))
    J = ocp.l.map("l_sum", "serial", T, [2], [0])(X[:, :T], U, P) + ocp.h(X[:, T], P)
    lf, lg = ca.MX.sym("lf"), ca.MX.sym("lg", g.numel())
    ref = ca.Function("ref", [w, P, lf, lg], [ca.hessian(lf * J + ca.dot(lg, g), w)[0]])
    H = _hess_lag(ocp, F)
    assert H.sparsity_out(0).is_triu() and H.size_out(0) == (w.numel(), w.numel())
    rng = np.random.default_rng(0)
    args = [0.5 * rng.standard_normal(w.numel()), ocp.p_value, 1.3, rng.standard_normal(g.numel())]
    got = np.array(ca.densify(H(*args)))
    want = np.triu(np.array(ca.densify(ref(*args))))
    assert np.abs(want).max() > 1.0
    np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-10)


def test_trajectory_cost_path_solves_like_the_expanded_per_stage_path():
    batch, stage = _gp_info_ocp(True), _gp_info_ocp(False)
    a, b = solve_ipopt(batch, expand=False), solve_ipopt(stage, expand=True)
    assert a.status == b.status == "converged" and not a.info["expanded"] and b.info["expanded"]
    assert a.cost == pytest.approx(b.cost, rel=1e-8)
    np.testing.assert_allclose(a.u, b.u, atol=1e-6)
    lm = solve_ipopt(batch, expand=False, hessian="limited-memory")
    assert lm.status == "converged" and lm.cost == pytest.approx(a.cost, rel=1e-6)


# ---------------------------------------------------------------------------- argument errors
_ocp = tiny()
# fmt: off
API = [
    ("ipopt u_init (4, 1)", lambda: solve_ipopt(_ocp, np.zeros((4, 1))), ValueError, r"u_init: expected shape \(5, 1\), got \(4, 1\)"),
    ("ipopt x_init (5, 2)", lambda: solve_ipopt(_ocp, x_init=np.zeros((5, 2))), ValueError, r"x_init: expected shape \(6, 2\), got \(5, 2\)"),
    ("ipopt hessian", lambda: solve_ipopt(_ocp, hessian="bfgs"), ValueError, "hessian: expected one of"),
]
# fmt: on


@pytest.mark.parametrize("name,fn,exc,message", API, ids=error_case_id)
def test_api_errors_name_the_argument(name, fn, exc, message):
    with pytest.raises(exc, match=message):
        fn()


def test_api_ipopt_nan_initial_guess_is_a_status():
    sol = solve_ipopt(_ocp, np.full((5, 1), np.nan))
    assert sol.status == "failed" and "u_init is not finite" in sol.message
