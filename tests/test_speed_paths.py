"""Fast paths (per-output blocks, whole-trajectory MI, OCP trajectory derivatives) vs the naive
reference and the per-stage path; the benchmark runs in quick mode (timings never asserted)."""

import casadi as ca
import numpy as np
import pytest

from infoctl.inference.gp import GaussianProcess
from infoctl.inference.information import information_model
from infoctl.inference.reference import moments_naive, mutual_information_naive
from infoctl.ocp import OCP


def small_gp(seed=0, dy=2, dtheta=1, G=12, L=3):
    rng = np.random.default_rng(seed)
    Xu = rng.uniform(-1, 1, (G, 2))
    Tu = rng.uniform(-1, 1, (L, dtheta))
    X = np.repeat(Xu, L, 0)
    Th = np.tile(Tu, (G, 1))
    Y = np.column_stack([np.sin(X[:, 0] + Th[:, 0]) + (a + 1) * X[:, 1] * Th[:, -1] for a in range(dy)])
    ell = rng.uniform(0.6, 1.2, (dy, 2 + dtheta))
    return GaussianProcess(X, Th, Y, ell, rng.uniform(0.8, 1.2, dy), rng.uniform(0.05, 0.1, dy))


@pytest.mark.parametrize("seed,dy,dtheta", [(0, 2, 1), (1, 1, 2), (2, 3, 1)])
def test_moments_and_mi_vs_naive(seed, dy, dtheta):
    gp = small_gp(seed, dy, dtheta)
    m = information_model(gp)
    mu, Sig = np.full(dtheta, 0.1), np.diag(np.full(dtheta, 0.3))
    p = m.pack(m.factors(mu, Sig))
    rng = np.random.default_rng(seed)
    xs = rng.uniform(-1, 1, (5, 2))
    for x in xs:
        mm, Phi, C, I = m.moments_fn(x, p)
        mn, Pn, Cn = moments_naive(gp, x, mu, Sig)
        np.testing.assert_allclose(np.asarray(mm).ravel(), mn, rtol=1e-9, atol=1e-10)
        np.testing.assert_allclose(np.asarray(Phi), Pn, rtol=1e-9, atol=1e-10)
        np.testing.assert_allclose(np.asarray(C), Cn, rtol=1e-9, atol=1e-10)
        assert abs(float(I) - mutual_information_naive(gp, x, mu, Sig)) < 1e-9
    # the whole-trajectory form: one (1, T) row equals the per-state values
    X = ca.MX.sym("X", 2, xs.shape[0])
    P = ca.MX.sym("p", m.n_params)
    row = ca.Function("r", [X, P], [m.mi_expr(X, P)])(xs.T, p)
    per = [float(m.mi_fn(x, p)) for x in xs]
    np.testing.assert_allclose(np.asarray(row).ravel(), per, rtol=1e-12, atol=1e-13)


@pytest.mark.parametrize("dy", [2, 3])
def test_low_rank_and_dense_layouts_of_p_agree(dy):
    """The off-diagonal blocks W_ab = U_ab R_b^T (low-rank p) against the dense blocks and the
    naive formulas: moments, MI and the trajectory moments (which rebuild the full W)."""
    from infoctl.inference.information import InformationModel

    gp = small_gp(4, dy, 1)
    mu, Sig = np.array([0.1]), np.array([[0.3]])
    models = [InformationModel(gp, lowrank=True), InformationModel(gp, lowrank=False)]
    assert models[0].lowrank and not models[1].lowrank
    assert models[0].n_params <= models[1].n_params
    xs = np.random.default_rng(4).uniform(-1, 1, (4, 2))
    outs = []
    for m in models:
        fac = m.factors(mu, Sig)
        p = m.pack(fac)
        mom = [np.concatenate([np.asarray(a).ravel() for a in m.moments_fn(x, p)]) for x in xs]
        traj = [np.ravel(a) for a in m.trajectory_covariance(xs, fac)]
        outs.append((np.array(mom), traj))
    np.testing.assert_allclose(outs[0][0], outs[1][0], rtol=1e-11, atol=1e-12)
    for a, b in zip(outs[0][1], outs[1][1], strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-11, atol=1e-12)
    for x, row in zip(xs, outs[0][0], strict=True):
        mn, Pn, Cn = moments_naive(gp, x, mu, Sig)
        np.testing.assert_allclose(row[:dy], mn, rtol=1e-9, atol=1e-10)
        np.testing.assert_allclose(row[dy : dy + dy * dy], np.ravel(Pn, "F"), rtol=1e-9, atol=1e-10)
        assert abs(row[-1] - mutual_information_naive(gp, x, mu, Sig)) < 1e-9


def test_mi_gradient_hessian_vs_fd_of_naive():
    from infoctl.bench import _mi_derivative_fn, naive_mi_derivatives

    gp = small_gp(3)
    m = information_model(gp)
    mu, Sig = np.array([0.2]), np.array([[0.4]])
    p = m.pack(m.factors(mu, Sig))
    xs = np.array([[0.1, -0.3], [0.5, 0.2], [-0.4, 0.6]])
    I, g, Hc = (np.asarray(a) for a in _mi_derivative_fn(m, 3)(xs.T, p))
    for t, x in enumerate(xs):
        f0, gn, Hn = naive_mi_derivatives(gp, x, mu, Sig, h=1e-4)
        H = np.column_stack([Hc[:, j * 3 + t] for j in range(2)])
        assert abs(I[0, t] - f0) < 1e-9
        assert np.abs(g[:, t] - gn).max() < 1e-6 * max(1, np.abs(gn).max())
        assert np.abs(H - Hn).max() < 1e-4 * max(1, np.abs(H).max())


def _info_ocp(gp, T=6, batch=True):
    m = information_model(gp)
    npi = m.n_params
    x, u = ca.MX.sym("x", 2), ca.MX.sym("u", 1)
    p = ca.MX.sym("p", npi + 2)

    def cost(X, U, P):
        return (
            ca.exp(-P[npi] * m.mi_expr(X, P[:npi]))
            + P[npi + 1] * ca.sum1(U**2)
            + 0.1 * X[0, :] ** 2 * X[1, :]
        )

    f = ca.vertcat(x[0] + 0.1 * x[1], x[1] + 0.1 * (u - ca.sin(x[0]) * p[npi + 1]))
    pv = np.concatenate([m.pack(m.factors([0.1], [[0.3]])), [2.0, 0.5]])
    return OCP(
        x,
        u,
        f,
        cost(x, u, p),
        cost(x, ca.MX(0), p),
        x0=[-0.5, 0.2],
        horizon=T,
        p=p,
        p_value=pv,
        stage_cost_batch=cost if batch else None,
    )


def test_trajectory_derivatives_equal_per_stage():
    gp = small_gp(4)
    a, b = _info_ocp(gp, batch=True), _info_ocp(gp, batch=False)
    us = np.linspace(-1, 1, 6)[:, None]
    xs = b.rollout(us)
    da, db = a.derivatives(xs, us), b.derivatives(xs, us)
    for k in db.__dict__:
        np.testing.assert_allclose(
            np.asarray(getattr(da, k)), np.asarray(getattr(db, k)), rtol=1e-10, atol=1e-11
        )
    np.testing.assert_allclose(a.costs(xs, us), b.costs(xs, us), rtol=1e-12)
    # copies share the trajectory path
    c = a.with_parameters(a.p_value * 1.0)
    assert c.stage_cost_batch is a.stage_cost_batch


def test_stage_cost_batch_must_be_separable():
    x, u = ca.SX.sym("x", 1), ca.SX.sym("u", 1)
    ocp = OCP(
        x,
        u,
        x + u,
        x**2 + u**2,
        x**2,
        x0=[1.0],
        horizon=4,
        stage_cost_batch=lambda X, U, P: X**2 + U**2 + ca.sum2(X),
    )
    with pytest.raises(ValueError, match="depend on X"):
        ocp.derivatives(np.ones((5, 1)), np.ones((4, 1)))


def test_sx_pendulum_trajectory_path():
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u")

    def cost(X, U, P):
        return 0.01 * U**2 + 0.1 * ca.sin(X[0, :]) ** 2 * X[1, :] ** 2

    f = ca.vertcat(x[0] + 0.05 * x[1], x[1] + 0.05 * (-9.81 * ca.sin(x[0]) + u))
    mk = lambda b: OCP(
        x,
        u,
        f,
        cost(x, u, None),
        100 * ((x[0] - ca.pi) ** 2 + x[1] ** 2),
        x0=[0.1, 0],  # noqa: E731
        horizon=10,
        u_min=[-5],
        u_max=[5],
        stage_cost_batch=cost if b else None,
    )
    a, b = mk(True), mk(False)
    us = np.full((10, 1), 0.3)
    xs = a.rollout(us)
    da, db = a.derivatives(xs, us), b.derivatives(xs, us)
    for k in db.__dict__:
        np.testing.assert_allclose(
            np.asarray(getattr(da, k)), np.asarray(getattr(db, k)), rtol=1e-12, atol=1e-13
        )


def test_bench_quick_tiny(tmp_path):
    from infoctl import bench

    gp = small_gp(5)
    m = information_model(gp)
    # run_bench needs a scenario file; its pieces are exercised here on the tiny GP
    t = bench._mi_derivative_fn(m, 4)
    assert t.n_out() == 3
    res = {
        "quick": True,
        "scenario": "tiny",
        "N": gp.N,
        "T": 4,
        "dt": 0.01,
        "mi": {
            "naive_per_state_s": 1.0,
            "fast_single_state_s": 0.1,
            "fast_per_state_s": 0.01,
            "speedup": 100.0,
            "speedup_single_state": 10.0,
        },
        "trajectory": {
            "per_stage": {"derivatives_s": 1.0, "costs_s": 1.0},
            "fast": {"derivatives_s": 0.5, "costs_s": 0.1},
            "speedup_derivatives": 2.0,
            "speedup_costs": 10.0,
        },
        "plans": {
            "ilqr": {
                "fast": {
                    "plan_s": 1.0,
                    "plan_min_s": 0.75,
                    "rtf": 1.0,
                    "iterations": 3,
                    "status": "converged",
                }
            }
        },
        "scaling": [
            {"N": gp.N, "T": 4, "derivatives_s": 0.1, "costs_s": 0.01},
            {
                "N": gp.N,
                "T": 4,
                "dt": 0.01,
                "series": "fixed dt",
                "derivatives_s": 0.1,
                "costs_s": 0.01,
                "ilqr_plan_s": 0.2,
                "ilqr_iterations": 5,
                "ilqr_status": "max_iterations",
                "ilqr_cost": 1.5,
            },
        ],
        "peak_mb": 10.0,
        "total_s": 1.0,
    }
    text = bench.format_bench(res)
    assert "iLQR" in text and "(iLQR max_iterations)" in text
    assert "fastest" in text and "0.75s" in text  # the fastest of the timed solves, next to the median
    # the full run's finger section, with its FITC plan
    plan = {"plan_s": 2.0, "rtf": 2.0, "iterations": 20, "status": "converged"}
    res["finger"] = {
        "N": 40,
        "T": 10,
        "derivatives_s": 0.05,
        "costs_s": 0.01,
        "ilqr": plan,
        "sparse": {
            "gp": "FITC M=12",
            "derivatives_s": 0.01,
            "ilqr": plan | {"plan_s": 0.5, "rtf": 0.5},
            "plan_vs_full": 0.25,
            "mi_vs_full_rel_sum": 0.03,
        },
    }
    text = bench.format_bench(res)
    assert "finger, FITC M=12" in text and "0.25x the full plan" in text and "3.0 % (sum)" in text
    bench.plot_bench(res, tmp_path / "b.png")
    assert (tmp_path / "b.png").exists()


@pytest.mark.parametrize("sym,n_dyn", [(ca.SX, 2), (ca.MX, 2), (ca.SX, 300)])
def test_rollout_reads_only_the_dynamics_parameters(sym, n_dyn):
    """ocp.rollout (one mapaccum, or unrolled with many dynamics parameters) and the iLQR forward
    pass get only the entries of p the dynamics read; they equal stepping ocp.f with the whole p."""
    from infoctl.solvers.ilqr import _forward_function

    x, u = sym.sym("x", 2), sym.sym("u", 1)
    n_cost = 40
    p = sym.sym("p", n_cost + n_dyn)
    # The cost reads p[:n_cost], the dynamics a scattered subset of the rest.
    a, b = p[n_cost], p[n_cost + n_dyn - 1]
    f = ca.vertcat(x[0] + 0.1 * x[1], x[1] + 0.1 * (-a * ca.sin(x[0]) - b * x[1] + u))
    if n_dyn > 2:
        f[1] += 1e-3 * ca.sum1(p[n_cost + 1 : n_cost + n_dyn - 1])
    l = ca.sumsqr(p[:n_cost]) * ca.sumsqr(x) + u**2
    rng = np.random.default_rng(0)
    pv = rng.uniform(0.5, 1.5, p.numel())
    ocp = OCP(x, u, f, l, ca.sumsqr(x), x0=[0.3, -0.1], horizon=25, p=p, p_value=pv)
    assert ocp.dynamics_p_entries() == list(range(n_cost, n_cost + n_dyn))
    us = rng.uniform(-1, 1, (25, 1))
    ref = [np.array([0.3, -0.1])]
    for t in range(25):
        ref.append(np.asarray(ocp.f(ref[-1], us[t], pv)).reshape(-1))
    np.testing.assert_allclose(ocp.rollout(us), np.array(ref), rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose(ocp.rollout(us, x0=[0.0, 1.0])[0], [0.0, 1.0])
    # The closed-loop forward pass with alpha = 0 and K = 0 is the open-loop rollout.
    fw = _forward_function(ocp)
    X, U, _ = fw(
        ocp.x0, us, np.zeros((25, 2)), np.ones((25, 1)), np.zeros((25, 2)), 0.0, ocp.dynamics_p(), -9, 9,
        ocp.p_value,
    )  # fmt: skip
    np.testing.assert_allclose(X.reshape(25, 2), np.array(ref)[1:], rtol=1e-13, atol=1e-14)
    # New parameters: the shared Functions see the new values.
    pv2 = pv.copy()
    pv2[n_cost] = 3.0
    o2 = ocp.with_parameters(pv2)
    x1 = np.asarray(ocp.f(ocp.x0, us[0], pv2)).reshape(-1)
    np.testing.assert_allclose(o2.rollout(us)[1], x1, rtol=1e-14)


def test_trajectory_kernel_derivatives_equal_the_single_state_ones(make_gp, belief):
    """The T-state path expands |X_i - x|^2 (one product); the single-state path takes
    differences. At training states themselves (kernel 1, largest curvature) and next to them,
    with dx = 4 and inputs far from the origin (20 length-scales: |X|^2 ~ 1e3, where the
    expansion cancels most), MI values, gradients and Hessians agree."""
    base = make_gp(7, dx=4, dtheta=2, dy=3, n_x=6, n_theta=3)
    gp = GaussianProcess(
        base.X + 20.0, base.Theta, base.Y, base.lengthscales, base.signal_std, base.noise_std
    )
    m = information_model(gp)
    p = m.pack(m.factors(*belief))
    xs = np.vstack([gp.X[:3], gp.X[3:6] + 1e-7, gp.X[:2] + 0.3])  # (T, 4)
    T = xs.shape[0]
    X = ca.MX.sym("X", 4, T)
    P = ca.MX.sym("p", m.n_params)
    total = ca.sum2(m.mi_expr(X, P))
    g, H = ca.gradient(total, X), ca.hessian(total, X)[0]
    row, grad, hess = ca.Function("f", [X, P], [m.mi_expr(X, P), g, H])(xs.T, p)
    x1 = ca.MX.sym("x", 4)
    i1 = m.mi_expr(x1, P)
    single = ca.Function("s", [x1, P], [i1, ca.gradient(i1, x1), ca.hessian(i1, x1)[0]])
    hess = np.asarray(hess)
    for t, x in enumerate(xs):
        v, gt, Ht = (np.asarray(a) for a in single(x, p))
        assert np.asarray(row)[0, t] == pytest.approx(v.item(), rel=1e-10, abs=1e-12)
        np.testing.assert_allclose(np.asarray(grad)[:, t], gt.ravel(), rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(hess[4 * t : 4 * t + 4, 4 * t : 4 * t + 4], Ht, rtol=1e-8, atol=1e-9)
