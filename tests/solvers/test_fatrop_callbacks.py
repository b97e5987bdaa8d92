"""fatrop on a problem that does not expand (its cost as callbacks): the Hessian of the
Lagrangian CasADi builds from them has the stage-block pattern (not nw^2 entries) and equals the
exact Hessian of the expanded NLP (CasADi's AD on SX, through IPOPT's expanded solver)."""

from __future__ import annotations

import casadi as ca
import numpy as np

from infoctl.ocp import OCP
from infoctl.solvers.shooting import solve_fatrop, solve_ipopt


def _problem():
    x, u, p = ca.MX.sym("x", 2), ca.MX.sym("u", 1), ca.MX.sym("p", 3)
    f = ca.vertcat(x[0] + 0.1 * x[1], x[1] + 0.1 * u[0] * p[0] - 0.05 * ca.sin(x[0]))
    lc = p[1] * ca.sumsqr(x) + u**2 + 0.1 * ca.sin(x[0]) * p[2] * x[1]
    return OCP(
        x,
        u,
        f,
        lc,
        ca.sumsqr(x) + x[0] * x[1],
        x0=[1, 0],
        horizon=8,
        p=p,
        p_value=[1, 2, 3],
        u_min=[-1],
        u_max=[1],
    )


def _solver(ocp, **kw):
    (entry,) = ocp.cached("shooting", dict).values()
    return entry["solver"]


def test_callback_hessian_is_block_sparse_and_exact():
    cb_ocp, ref_ocp = _problem(), _problem()
    u0 = np.zeros((8, 1))
    fa = solve_fatrop(cb_ocp, u_init=u0, expand=False)
    ip = solve_ipopt(ref_ocp, u_init=u0, expand=True)
    assert fa.converged and ip.converged and not fa.info["expanded"] and ip.info["expanded"]
    assert abs(fa.cost - ip.cost) <= 1e-7 * abs(ip.cost)
    H_cb = _solver(cb_ocp).get_function("nlp_hess_l")
    H_ref = _solver(ref_ocp).get_function("nlp_hess_l")
    nx, nu, T = 2, 1, 8
    nw = nx * (T + 1) + nu * T
    # the stage blocks: (nx + nu)^2 per stage and nx^2 at the end, nothing across stages
    assert H_cb.sparsity_out("hess_gamma_x_x").nnz() <= T * (nx + nu) ** 2 + nx**2 < nw * nw
    rng = np.random.default_rng(0)
    w, lam_g = rng.uniform(-0.5, 0.5, nw), rng.standard_normal(nx * T)
    for lam_f in (1.0, 0.3):
        args = {"x": w, "lam_f": lam_f, "lam_g": lam_g}
        got = H_cb(p=cb_ocp.p_dm, **args)["hess_gamma_x_x"].full()
        ref = H_ref(p=ref_ocp.p_dm, **args)["triu_hess_gamma_x_x"].full()
        # IPOPT's is the upper triangle
        np.testing.assert_allclose(np.triu(got), np.triu(ref), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(got, got.T, rtol=0, atol=1e-14)


def test_shared_derivatives_give_the_gains_at_the_plan_and_do_not_outlive_the_solve():
    """The guess check's and the last iterate's stage derivatives are shared with the callbacks:
    the gains are still the backward pass at the returned plan (recomputed here), and nothing is
    kept for the next solve (a solve with other parameters uses its own)."""
    from infoctl.solvers.lqr import backward_pass

    ocp = _problem()
    u0 = np.zeros((8, 1))
    fa = solve_fatrop(ocp, u_init=u0, expand=False)
    assert fa.converged
    _, K, _ = backward_pass(ocp.derivatives(fa.x, fa.u), fa.u, ocp.u_min, ocp.u_max, reg=0.0)
    np.testing.assert_allclose(fa.K, K, rtol=1e-12, atol=1e-12)
    (entry,) = ocp.cached("shooting", dict).values()
    assert entry["fatrop_callbacks"]["memo"] == {}
    other = ocp.with_parameters([0.5, 1.0, -2.0])
    fb = solve_fatrop(other, u_init=u0, expand=False)
    ref = solve_ipopt(other, u_init=u0, expand=False)
    assert fb.converged and abs(fb.cost - ref.cost) <= 1e-7 * abs(ref.cost)


def test_an_exception_in_the_cost_code_ends_the_solve_as_a_status(monkeypatch):
    """An exception in the stage derivatives is reported, not retried: fatrop used to retry the
    failed evaluation about 2,000 times. The next solve of the same problem is unaffected."""
    ocp = _problem()
    u0 = np.zeros((8, 1))
    ref = solve_fatrop(_problem(), u_init=u0, expand=False)
    calls = {"n": 0}
    derivatives = OCP.derivatives

    def failing(self, xs, us):
        calls["n"] += 1
        if calls["n"] > 3:
            raise FloatingPointError("stage 4 blew up")
        return derivatives(self, xs, us)

    monkeypatch.setattr(OCP, "derivatives", failing)
    bad = solve_fatrop(ocp, u_init=u0, expand=False)
    assert bad.status == "failed"
    assert "FloatingPointError: stage 4 blew up" in bad.message
    assert calls["n"] <= 5  # the failing call and the gains' attempt, no retries
    assert bad.info["gain_error"].startswith("FloatingPointError")
    monkeypatch.setattr(OCP, "derivatives", derivatives)
    again = solve_fatrop(ocp, u_init=u0, expand=False)
    assert again.converged and again.cost == ref.cost
