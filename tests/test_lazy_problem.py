"""The info-energy problem's symbolic costs are built only when a Function is not in the cache.
Reference: the same plan from a cold build (every Function built in this process), bit for bit;
the costs given eagerly to ``OCP`` (the deferred ones must give the same Functions)."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from conftest import small_gp

import infoctl
from infoctl.inference.gp import GaussianProcess
from infoctl.inference.information import InformationModel


def _dyn(x, u, pd):
    return ca.vertcat(x[0] + 0.1 * x[1], x[1] + 0.1 * (u[0] - pd[0] * x[0]))


def _problem(gp, **kw):
    args = dict(x0=[-0.5, 0.2], horizon=6, u_min=[-2.0], u_max=[2.0], r=0.05, rho=2.0, n_dyn=1)
    return infoctl.InfoEnergyProblem(gp, _dyn, **(args | kw))


MU, SIGMA, PD = np.array([0.1]), np.array([[0.2]]), np.array([0.3])


def _count_builds(monkeypatch) -> list:
    """Every call of the MI expression's builder and of a GP's factorisation, recorded."""
    calls = []
    mi_expr, factors = InformationModel.mi_expr, GaussianProcess.factors

    def counted_mi(self, *a, **k):
        calls.append("mi_expr")
        return mi_expr(self, *a, **k)

    def counted_factors(self):
        calls.append("factors")
        return factors(self)

    monkeypatch.setattr(InformationModel, "mi_expr", counted_mi)
    monkeypatch.setattr(GaussianProcess, "factors", counted_factors)
    return calls


def _solve(ocp):
    return infoctl.solve_ilqr(ocp, u_init=np.full((ocp.horizon, 1), 0.3))


def test_a_full_cache_hit_builds_no_expression_and_plans_bit_for_bit(tmp_path, monkeypatch):
    monkeypatch.setenv("INFOCTL_CACHE", str(tmp_path))
    gp = small_gp(3)
    cold_problem = _problem(gp)
    cold_ocp = cold_problem.ocp(MU, SIGMA, 0, p_dyn=PD)
    cold = _solve(cold_ocp)  # builds and stores every Function
    assert cold.status == "converged"
    gp.save(tmp_path / "gp.npz")
    calls = _count_builds(monkeypatch)
    hit_problem = _problem(GaussianProcess.load(tmp_path / "gp.npz"))  # a new process would do this
    hot = _solve(hit_problem.template.with_parameters(cold_ocp.p_value))
    assert calls == []  # neither the MI expressions nor the GP's factors
    for name in ("x", "u", "K"):
        np.testing.assert_array_equal(getattr(hot, name), getattr(cold, name))
    assert hot.cost == cold.cost and hot.iterations == cold.iterations
    # what needs the expressions builds them, on the same problem, with the same values
    np.testing.assert_array_equal(
        hit_problem.template.with_parameters(cold_ocp.p_value).costs(hot.x, hot.u),
        cold_ocp.costs(hot.x, hot.u),
    )
    assert "mi_expr" in calls


def test_a_miss_still_builds(tmp_path, monkeypatch):
    monkeypatch.setenv("INFOCTL_CACHE", str(tmp_path))
    gp = small_gp(3)
    _solve(_problem(gp).ocp(MU, SIGMA, 0, p_dyn=PD))
    calls = _count_builds(monkeypatch)
    other = _problem(gp, info_weight=7.0)  # another expression: another content key
    sol = _solve(other.ocp(MU, SIGMA, 0, p_dyn=PD))
    assert "mi_expr" in calls
    monkeypatch.setenv("INFOCTL_FUNCTION_CACHE", "0")
    direct = _solve(_problem(gp, info_weight=7.0).ocp(MU, SIGMA, 0, p_dyn=PD))
    np.testing.assert_allclose(sol.cost, direct.cost, rtol=1e-12)


def _pendulum(deferred: bool):
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u")
    f = ca.vertcat(x[0] + 0.05 * x[1], x[1] + 0.05 * (-9.81 * ca.sin(x[0]) + u))
    lc, tc = 0.01 * u**2 + 0.1 * x[1] ** 2, 100 * ((x[0] - ca.pi) ** 2 + x[1] ** 2)
    kw = dict(x0=[0, 0], horizon=30, u_min=[-5], u_max=[5])
    if deferred:
        return infoctl.OCP(x, u, f, None, None, costs=lambda: (lc, tc), **kw)
    return infoctl.OCP(x, u, f, lc, tc, **kw)


def test_deferred_costs_give_the_eager_problem():
    eager, lazy = _pendulum(False), _pendulum(True)
    us = np.linspace(-1, 1, 30)[:, None]
    xs = eager.rollout(us)
    np.testing.assert_array_equal(lazy.rollout(us), xs)
    np.testing.assert_array_equal(lazy.costs(xs, us), eager.costs(xs, us))
    a, b = _solve(eager), _solve(lazy)
    np.testing.assert_array_equal(a.u, b.u)
    ipopt = infoctl.solve_ipopt(_pendulum(True), u_init=np.full((30, 1), 0.3))
    assert ipopt.status == "converged"
    np.testing.assert_allclose(
        ipopt.cost, infoctl.solve_ipopt(eager, u_init=np.full((30, 1), 0.3)).cost, rtol=1e-9
    )


def test_deferred_costs_are_checked_when_built():
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u")
    f = ca.vertcat(x[0] + 0.05 * x[1], x[1] + 0.05 * u)
    ocp = infoctl.OCP(x, u, f, None, None, x0=[0, 0], horizon=5, costs=lambda: (ca.vertcat(u, u), x[0] ** 2))
    with pytest.raises(ValueError, match="running_cost: expected a scalar"):
        ocp.l  # noqa: B018
    ocp = infoctl.OCP(x, u, f, None, None, x0=[0, 0], horizon=5, costs=lambda: (u**2, x[0] * u))
    with pytest.raises(ValueError, match="terminal_cost: must depend on x"):
        ocp.h  # noqa: B018
    ocp = infoctl.OCP(x, u, f, None, None, x0=[0, 0], horizon=5, costs=lambda: (ca.MX.sym("v") ** 2, x[0]))
    with pytest.raises(TypeError, match="running_cost: expected a SX expression like x, got MX"):
        ocp.l  # noqa: B018
    with pytest.raises(TypeError, match="costs: expected a callable"):
        infoctl.OCP(x, u, f, u**2, None, x0=[0, 0], horizon=5, costs=lambda: (u**2, x[0]))
