"""fatrop's warm start: casadi's fatrop interface takes no initial multipliers, so a warm start
is the previous plan with IPOPT's warm-start barrier (mu_init 1e-6). Started at a converged
plan (its own or IPOPT's) it stays there, in fewer iterations than the restart from the same
point with fatrop's default barrier. Reference: IPOPT's optimum of the same NLP."""

from __future__ import annotations

import numpy as np
from test_fatrop_callbacks import _problem

from infoctl.solvers.shooting import solve_fatrop, solve_ipopt


def test_a_warm_start_at_a_converged_plan_stays_there():
    ocp = _problem()
    u0 = np.zeros((8, 1))
    ip = solve_ipopt(ocp, u_init=u0, expand=False)
    fa = solve_fatrop(ocp, u_init=u0, expand=False)
    assert ip.converged and fa.converged and abs(fa.cost - ip.cost) <= 1e-7 * abs(ip.cost)
    for start in (fa, ip):
        warm = solve_fatrop(ocp, u_init=start.u, x_init=start.x, warm_start=start, expand=False)
        cold = solve_fatrop(ocp, u_init=start.u, x_init=start.x, expand=False)
        assert warm.converged and cold.converged
        assert abs(warm.cost - start.cost) <= 1e-9 * abs(start.cost)
        np.testing.assert_allclose(warm.u, start.u, atol=1e-5)
        assert warm.iterations < cold.iterations
    # warm and cold are two solvers of the problem (the barrier is baked into each)
    assert len(ocp.cached("shooting", dict)) == 3
