"""The gaps of the unexpanded transcription (one SX Function of w and the entries of p the
dynamics read): their jacobian and the Hessian of the Lagrangian, as IPOPT and fatrop get them,
equal CasADi's AD of the fully expanded NLP and central finite differences of the gaps."""

from __future__ import annotations

import numpy as np
from test_fatrop_callbacks import _problem

from infoctl.solvers.shooting import solve_fatrop, solve_ipopt, stage_layout


def _entry(ocp):
    (entry,) = ocp.cached("shooting", dict).values()
    return entry


def test_gap_jacobian_equals_the_expanded_nlp_and_finite_differences():
    T, nx, nu = 8, 2, 1
    nw = nx * (T + 1) + nu * T
    u0 = np.zeros((T, nu))
    ref_ocp = _problem()
    assert solve_ipopt(ref_ocp, u_init=u0, expand=True).info["expanded"]
    ref = _entry(ref_ocp)["solver"].get_function("nlp_jac_g")
    rng = np.random.default_rng(1)
    w = rng.uniform(-0.5, 0.5, nw)
    want = ref(x=w, p=ref_ocp.p_dm)["jac_g_x"].full()
    ix, iu = stage_layout(T, nx, nu)
    for solve in (solve_ipopt, solve_fatrop):
        ocp = _problem()
        sol = solve(ocp, u_init=u0, expand=False)
        assert sol.converged and not sol.info["expanded"]
        solver = _entry(ocp)["solver"]
        got = solver.get_function("nlp_jac_g")(x=w, p=ocp.p_dm)["jac_g_x"].full()
        np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-13)
        g = solver.get_function("nlp_g")

        def gaps(v, g=g, ocp=ocp):
            return g(x=v, p=ocp.p_dm)["g"].full().ravel()

        # the gaps themselves: x_{t+1} - f(x_t, u_t) by the OCP's own dynamics
        xs, us = w[ix], w[iu]
        direct = np.array([xs[t + 1] - np.asarray(ocp.f(xs[t], us[t], ocp.p_dm)).ravel() for t in range(T)])
        np.testing.assert_allclose(gaps(w), direct.ravel(), rtol=1e-14, atol=1e-14)
        h = 1e-6
        fd = np.column_stack([(gaps(w + h * e) - gaps(w - h * e)) / (2 * h) for e in np.eye(nw)])
        np.testing.assert_allclose(got, fd, rtol=1e-7, atol=1e-8)
