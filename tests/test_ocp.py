"""The OCP (infoctl.ocp): argument errors that name the argument, the trajectory-level cost path
against the per-stage one, and rollouts that read only the dynamics' parameters."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from conftest import small_gp
from problems import TINY_ARGS as _OCP
from problems import TINY_F as _f
from problems import TINY_U as _u
from problems import TINY_X as _x
from support import error_case_id

from infoctl.inference.information import information_model
from infoctl.ocp import OCP

# ---------------------------------------------------------------------------- argument errors
API = [
    (
        "OCP x numpy",
        lambda: OCP(**_OCP | {"x": np.zeros(2)}),
        TypeError,
        "x: expected a CasADi SX or MX column symbol, got ndarray",
    ),
    (
        "OCP x matrix",
        lambda: OCP(**_OCP | {"x": ca.SX.sym("x", 2, 2)}),
        TypeError,
        "x: expected a CasADi SX or MX column symbol, got SX",
    ),
    (
        "OCP u expression",
        lambda: OCP(**_OCP | {"u": 2 * _u}),
        TypeError,
        "u: expected a CasADi SX or MX column symbol",
    ),
    (
        "OCP p numpy",
        lambda: OCP(**_OCP | {"p": np.zeros(2)}),
        TypeError,
        "p: expected a CasADi SX or MX column symbol, got ndarray",
    ),
    (
        "OCP dynamics (3, 1)",
        lambda: OCP(**_OCP | {"dynamics": ca.vertcat(_x, _u)}),
        ValueError,
        r"dynamics: expected shape \(2, 1\), got \(3, 1\)",
    ),
    (
        "OCP dynamics row",
        lambda: OCP(**_OCP | {"dynamics": _f.T}),
        ValueError,
        r"dynamics: expected shape \(2, 1\), got \(1, 2\)",
    ),
    (
        "OCP running cost vector",
        lambda: OCP(**_OCP | {"running_cost": ca.vertcat(_u, _u)}),
        ValueError,
        r"running_cost: expected a scalar expression, got shape \(2, 1\)",
    ),
    (
        "OCP terminal cost in u",
        lambda: OCP(**_OCP | {"terminal_cost": _u}),
        ValueError,
        "terminal_cost: must depend on x",
    ),
    (
        "OCP x0 length",
        lambda: OCP(**_OCP | {"x0": [1, 2, 3]}),
        ValueError,
        r"x0: expected shape \(2,\), got \(3,\)",
    ),
    ("OCP x0 inf", lambda: OCP(**_OCP | {"x0": [np.inf, 0]}), ValueError, "x0: must be finite"),
    (
        "OCP horizon 0",
        lambda: OCP(**_OCP | {"horizon": 0}),
        ValueError,
        "horizon: expected an integer >= 1, got 0",
    ),
    (
        "OCP horizon 2.5",
        lambda: OCP(**_OCP | {"horizon": 2.5}),
        ValueError,
        "horizon: expected an integer >= 1, got 2.5",
    ),
    (
        "OCP u_min length",
        lambda: OCP(**_OCP, u_min=[1, 2]),
        ValueError,
        r"u_min: expected shape \(1,\), got \(2,\)",
    ),
    (
        "OCP x_max length",
        lambda: OCP(**_OCP, x_max=[1, 2, 3]),
        ValueError,
        r"x_max: expected shape \(2,\), got \(3,\)",
    ),
    (
        "OCP u_min > u_max",
        lambda: OCP(**_OCP, u_min=[2], u_max=[1]),
        ValueError,
        r"u_min\[0\] = 2.0 > u_max\[0\] = 1.0",
    ),
    (
        "OCP x_min > x_max",
        lambda: OCP(**_OCP, x_min=[0, 1], x_max=[1, 0]),
        ValueError,
        r"x_min\[1\] = 1.0 > x_max\[1\] = 0.0",
    ),
    ("OCP u_min NaN", lambda: OCP(**_OCP, u_min=[np.nan]), ValueError, "u_min: contains NaN"),
    pytest.param("OCP dynamics str", lambda: OCP(**_OCP | {"dynamics": "f"}), TypeError, "dynamics"),
    pytest.param("OCP x SX, u MX", lambda: OCP(**_OCP | {"u": ca.MX.sym("u")}), TypeError, "u:"),
    pytest.param(
        "OCP running cost str",
        lambda: OCP(**_OCP | {"running_cost": "l"}),
        TypeError,
        "running_cost",
    ),
    pytest.param("OCP x0 str", lambda: OCP(**_OCP | {"x0": "ab"}), TypeError, "x0"),
]


@pytest.mark.parametrize("name,fn,exc,message", API, ids=error_case_id)
def test_api_errors_name_the_argument(name, fn, exc, message):
    with pytest.raises(exc, match=message):
        fn()


# ---------------------------------------------------------------------------- trajectory paths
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


@pytest.mark.parametrize("sym,n_dyn", [(ca.SX, 2), (ca.MX, 2), (ca.SX, 300)])
def test_rollout_reads_only_the_dynamics_parameters(sym, n_dyn):
    """ocp.rollout (one mapaccum, or unrolled with many dynamics parameters) and the iLQR forward
    pass get only the entries of p the dynamics read; they equal stepping ocp.f with the whole p."""
    from infoctl.numpy_call import NumpyCall
    from infoctl.solvers.ilqr_iteration import rollout_function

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
    fw = NumpyCall(rollout_function(ocp))
    X, U = fw(
        ocp.x0, us, np.zeros((25, 2)), np.ones((25, 1)), np.zeros((25, 2)), 0.0, ocp.dynamics_p(), -9, 9
    )  # fmt: skip
    np.testing.assert_allclose(X.reshape(25, 2), np.array(ref)[1:], rtol=1e-13, atol=1e-14)
    # New parameters: the shared Functions see the new values.
    pv2 = pv.copy()
    pv2[n_cost] = 3.0
    o2 = ocp.with_parameters(pv2)
    x1 = np.asarray(ocp.f(ocp.x0, us[0], pv2)).reshape(-1)
    np.testing.assert_allclose(o2.rollout(us)[1], x1, rtol=1e-14)
