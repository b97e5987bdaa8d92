"""The compiled solver core (issue 14): the compiled backward pass against the Python recursion
on whole solves, the boxed unicycle's stopping point checked by IPOPT, fatrop against IPOPT,
the cross-process Function cache with corrupt entries, and NumpyCall against Function calls."""

from __future__ import annotations

import functools

import casadi as ca
import numpy as np
import pytest
from problems import unicycle as _unicycle

from infoctl import function_cache
from infoctl.numpy_call import NumpyCall
from infoctl.ocp import OCP
from infoctl.solvers import ilqr as ilqr_module
from infoctl.solvers.lqr import backward_pass
from infoctl.solvers.shooting import solve_fatrop, solve_ipopt, stage_layout
from infoctl.standard_problems import pendulum


def _double_integrator(T=30):
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 1)
    f = ca.vertcat(x[0] + 0.1 * x[1], x[1] + 0.1 * u[0])
    l = 0.5 * (x[0] ** 2 + 0.1 * x[1] ** 2 + 0.01 * u[0] ** 2)
    return OCP(x, u, f, l, 5 * ca.sumsqr(x), x0=[1.0, 0.0], horizon=T, u_min=[-0.5], u_max=[0.5])


def _problems():
    return {
        "double_integrator": _double_integrator(),
        "pendulum": pendulum(),
        "unicycle": _unicycle(40),
        "unicycle_boxed": _unicycle(40, boxed=True),
    }


@pytest.mark.parametrize("name", ["double_integrator", "pendulum", "unicycle", "unicycle_boxed"])
def test_compiled_iteration_gives_the_python_recursions_iterates(name, monkeypatch):
    """Reference: the Python recursion with numpy's box-QP (compiled=False). Whole solves give the
    same cost after every iteration, the same plan and gains (1e-9), on nu = 1 and on nu = 2
    with active bounds (the compiled box-QP)."""
    ocp = _problems()[name]
    u0 = np.zeros((ocp.horizon, ocp.nu))
    got = ilqr_module.solve_ilqr(ocp, u0)
    monkeypatch.setattr(ilqr_module, "backward_pass", functools.partial(backward_pass, compiled=False))
    ref = ilqr_module.solve_ilqr(ocp, u0)
    assert got.iterations == ref.iterations and got.status == ref.status
    np.testing.assert_allclose(got.cost_history, ref.cost_history, rtol=1e-9)
    np.testing.assert_allclose(got.u, ref.u, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(got.K, ref.K, rtol=1e-9, atol=1e-9 * max(1.0, np.abs(ref.K).max()))
    if name == "unicycle_boxed":
        assert np.any(np.isclose(np.abs(got.u), 1.0))  # the box-QP was exercised


def test_boxed_unicycle_default_reaches_ipopts_minimum():
    """The issue's target: from u = 0 the default iLQR ends within 1e-6 (relative) of the cost
    IPOPT reaches on the boxed unicycle (J = 892.486), and calls it converged."""
    ocp = _unicycle(100, boxed=True)
    u0 = np.zeros((100, 2))
    il = ilqr_module.solve_ilqr(ocp, u0)
    ip = solve_ipopt(ocp, u0)
    assert il.converged and ip.converged
    assert abs(il.cost - ip.cost) <= 1e-6 * ip.cost
    assert np.abs(il.u).max() <= 1.0 + 1e-12


def test_boxed_unicycle_stops_at_a_point_ipopt_confirms():
    """The boxed unicycle (T = 100) with Tassa's regularisation factor 1.6: iLQR's "converged"
    plan (J = 893.18) is a local optimum, not a premature stop: IPOPT started there stays within
    1e-7 of its cost. The optimum IPOPT finds from u = 0 (J = 892.486) is another one: iLQR
    started there stays within 1e-6."""
    ocp = _unicycle(100, boxed=True)
    u0 = np.zeros((100, 2))
    il = ilqr_module.solve_ilqr(ocp, u0, lambda_factor=1.6)
    assert il.cost > 893.0  # the other minimum, which this test is about
    assert il.converged
    check = solve_ipopt(ocp, il.u, il.x)
    assert check.converged
    assert abs(check.cost - il.cost) <= 1e-7 * il.cost
    ip = solve_ipopt(ocp, u0)
    il2 = ilqr_module.solve_ilqr(ocp, ip.u)
    assert il2.converged and abs(il2.cost - ip.cost) <= 1e-6 * ip.cost


@pytest.mark.parametrize("name", ["double_integrator", "pendulum", "unicycle_boxed"])
def test_fatrop_matches_ipopt(name):
    """Reference: IPOPT on the same NLP. fatrop reaches its cost (1e-6 relative), within the
    bounds and the dynamics, and its gains are the shared backward pass at its own plan."""
    ocp = _problems()[name]
    u0 = np.zeros((ocp.horizon, ocp.nu))
    ip = solve_ipopt(ocp, u0)
    fa = solve_fatrop(ocp, u_init=u0)
    assert fa.solver == "fatrop" and fa.status == "converged", fa.message
    assert abs(fa.cost - ip.cost) <= 1e-6 * abs(ip.cost)
    assert fa.constraint_violation < 1e-6
    assert np.abs(fa.u).max() <= np.max(np.abs(ocp.u_max)) + 1e-12
    k, K, _ = backward_pass(ocp.derivatives(fa.x, fa.u), fa.u, ocp.u_min, ocp.u_max, reg=0.0)
    np.testing.assert_allclose(fa.K, K, atol=1e-9 * max(1.0, np.abs(K).max()))
    warm = solve_fatrop(ocp, u_init=fa.u, x_init=fa.x, warm_start=fa)
    assert warm.converged and abs(warm.cost - fa.cost) <= 1e-8 * abs(fa.cost)


def test_fatrop_failures_are_statuses():
    ocp = pendulum()
    u0 = np.zeros((80, 1))
    short = solve_fatrop(ocp, u_init=u0, max_iter=2)
    assert short.status == "max_iterations" and short.iterations <= 3
    # An MX problem that is not expanded: the cost goes to fatrop as callbacks with the OCP's
    # gradient and stage Hessians; the reference is IPOPT with its assembled hess_lag.
    x, u, p = ca.MX.sym("x", 2), ca.MX.sym("u", 1), ca.MX.sym("p", 3)
    f = ca.vertcat(x[0] + 0.1 * x[1], x[1] + 0.1 * u[0] * p[0])
    lc = p[1] * ca.sumsqr(x) + u**2 + 0.1 * ca.sin(x[0]) * p[2]
    o = OCP(x, u, f, lc, ca.sumsqr(x), x0=[1, 0], horizon=10, p=p, p_value=[1, 2, 3], u_min=[-1], u_max=[1])
    cb = solve_fatrop(o, u_init=np.zeros((10, 1)), expand=False)
    ref = solve_ipopt(o, u_init=np.zeros((10, 1)), expand=False)
    assert cb.converged and ref.converged and not cb.info["expanded"]
    assert abs(cb.cost - ref.cost) <= 1e-7 * abs(ref.cost)
    # new parameters, the same built solver and callbacks: the new p is used
    o2 = o.with_parameters([2.0, 1.0, -3.0])
    cb2 = solve_fatrop(o2, u_init=np.zeros((10, 1)), expand=False)
    ref2 = solve_ipopt(o2, u_init=np.zeros((10, 1)), expand=False)
    assert cb2.converged and abs(cb2.cost - ref2.cost) <= 1e-7 * abs(ref2.cost)
    assert abs(ref2.cost - ref.cost) > 1e-3 * abs(ref.cost)
    # A NaN derivative at the initial guess (sqrt at 0) is a status naming it, not an exception.
    xs, us = ca.SX.sym("x", 1), ca.SX.sym("u", 1)
    nan = OCP(xs, us, xs + us, ca.sqrt(xs[0]) + us**2, xs[0] ** 2, x0=[0.0], horizon=5)
    bad = solve_fatrop(nan, u_init=np.zeros((5, 1)))
    assert bad.status == "failed" and "not finite" in bad.message
    with pytest.raises(TypeError, match="unknown option"):
        solve_fatrop(ocp, u_init=u0, hessian="exact")


def test_stage_layout_orders_the_variables_stage_by_stage():
    ix, iu = stage_layout(3, 2, 1)
    w = np.empty(3 * 3 + 2)
    w[ix], w[iu] = 1.0, 2.0
    np.testing.assert_array_equal(w, [1, 1, 2, 1, 1, 2, 1, 1, 2, 1, 1])
    assert sorted(np.concatenate([ix.ravel(), iu.ravel()])) == list(range(11))


def test_numpy_call_equals_the_function_call():
    """Reference: casadi's own call with DM conversion, on dense, sparse and scalar outputs."""
    X, p = ca.SX.sym("X", 3, 4), ca.SX.sym("p", 2)
    J = ca.jacobian(ca.vec(ca.sin(X) * p[0]), ca.vec(X))  # sparse (diagonal)
    fn = ca.Function("f", [X, p], [X * p[1], J, ca.sum1(ca.sum2(X)) * p[0]])
    rng = np.random.default_rng(0)
    Xv, pv = rng.standard_normal((4, 3)), rng.standard_normal(2)  # numpy (4, 3) is CasADi (3, 4)
    got = NumpyCall(fn)(Xv, pv)
    ref = [np.asarray(r) for r in fn(Xv.T, pv)]
    np.testing.assert_allclose(got[0], ref[0].T)
    np.testing.assert_allclose(got[1], ref[1].T)
    np.testing.assert_allclose(got[2], ref[2].reshape(-1))
    with pytest.raises(ValueError, match="input i1: expected 2 numbers, got 3"):
        NumpyCall(fn)(Xv, np.zeros(3))


def _count_make(counter):
    def make():
        counter.append(1)
        x = ca.SX.sym("x", 2)
        return ca.Function("g", [x], [ca.sin(x) * 3])

    return make


def test_persistent_cache_rebuilds_corrupt_entries(tmp_path, monkeypatch):
    """A stored Function is reused; an entry whose bytes changed (checksum), a truncated one and
    one with a valid checksum over garbage are rebuilt, never trusted."""
    monkeypatch.setenv("INFOCTL_CACHE", str(tmp_path))
    calls: list = []
    key = function_cache.content_hash("test-entry")
    f1 = function_cache.persistent(key, _count_make(calls))
    f2 = function_cache.persistent(key, _count_make(calls))
    assert len(calls) == 1
    np.testing.assert_allclose(np.asarray(f2([0.3, 1.0])).ravel(), 3 * np.sin([0.3, 1.0]))
    (entry,) = (tmp_path / "functions").glob("*.casadi")
    raw = entry.read_bytes()
    for damaged in (raw[:-7] + b"garbage", raw[: len(raw) // 2], b""):
        entry.write_bytes(damaged)
        f3 = function_cache.persistent(key, _count_make(calls))
        np.testing.assert_allclose(np.asarray(f3([0.3, 1.0])).ravel(), 3 * np.sin([0.3, 1.0]))
    assert len(calls) == 4
    # a checksum that matches a payload casadi cannot read
    payload = b"Fnot a casadi function"
    entry.write_bytes(function_cache._entry(payload))
    f4 = function_cache.persistent(key, _count_make(calls))
    assert len(calls) == 5 and np.isfinite(np.asarray(f4([0.1, 0.2]))).all()
    assert f1.name() == "g"


def test_compiled_library_is_checked_before_it_is_loaded(tmp_path, monkeypatch):
    """The C library of a Function is reused across calls; a damaged one is rebuilt. The compiled
    Function equals the uncompiled one."""
    if function_cache.compiler() is None:
        pytest.skip("no C compiler")
    monkeypatch.setenv("INFOCTL_CACHE", str(tmp_path))
    calls: list = []
    key = function_cache.content_hash("test-lib")
    g = function_cache.compiled(_count_make(calls), key)
    g2 = function_cache.compiled(_count_make(calls), key)
    assert len(calls) == 1
    np.testing.assert_allclose(np.asarray(g2([0.3, 1.0])).ravel(), 3 * np.sin([0.3, 1.0]))
    (lib,) = (tmp_path / "functions").glob("lib-*.so")
    # damaged on disk as a new file (this process has the old one mapped: writing into that
    # inode would change the loaded code under it)
    damaged = tmp_path / "damaged.so"
    damaged.write_bytes(lib.read_bytes()[:100])
    damaged.replace(lib)
    g3 = function_cache.compiled(_count_make(calls), key)
    assert len(calls) == 2
    np.testing.assert_allclose(np.asarray(g3([0.3, 1.0])).ravel(), 3 * np.sin([0.3, 1.0]))
    assert g.name() == "g"


def test_ocp_functions_are_cached_across_problems(tmp_path, monkeypatch):
    """Two separately built copies of one problem (as two processes build them) share the disk
    entries; their solves are identical."""
    monkeypatch.setenv("INFOCTL_CACHE", str(tmp_path))
    a = pendulum()
    sa = ilqr_module.solve_ilqr(a, np.zeros((80, 1)))
    n_entries = len(list((tmp_path / "functions").glob("*.casadi")))
    # the derivative and cost Functions share one entry (OCP._problem_functions), the rollout another
    assert n_entries >= 2 and a.content_key() == pendulum().content_key()
    b = pendulum()
    sb = ilqr_module.solve_ilqr(b, np.zeros((80, 1)))
    assert len(list((tmp_path / "functions").glob("*.casadi"))) == n_entries
    np.testing.assert_array_equal(sa.u, sb.u)
    assert _unicycle().content_key() != a.content_key()


def test_solvers_section_without_crocoddyl_says_so():
    from infoctl.solver_bench import format_solvers

    row = {"solver": "ilqr", "time_s": 0.01, "iterations": 6, "cost": 250.0, "status": "converged"}
    res = {
        "crocoddyl": False,
        "reps": 3,
        "problems": {"unicycle": [{**row, "vs_crocoddyl": None, "rel_cost_vs_ipopt": 0.0}]},
    }
    text = "\n".join(
        format_solvers(res, {"arm": {"plan_s": 2.0, "timings": {"backward": 0.1, "forward": 0.2}}})
    )
    assert "crocoddyl not installed" in text
    assert "backward + forward 15.0 %" in text
