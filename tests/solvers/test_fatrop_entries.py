"""fatrop's cost callbacks, kept per built solver and evaluated once per point. Reference:
IPOPT's cost on the same problems.

Two fatrop solvers of one problem that does not expand (other options: a second build) both stay
usable: each solve, in any order, gives IPOPT's cost. Before, the second build replaced the first
one's cost callbacks (CasADi holds them by weak reference), and the first solver's next solve
failed with "Callback object has been deleted"."""

from __future__ import annotations

import numpy as np
from test_fatrop_callbacks import _problem

from infoctl.solvers.shooting import solve_fatrop, solve_ipopt


def test_a_second_fatrop_build_leaves_the_first_usable():
    ocp = _problem()
    u0 = np.zeros((8, 1))
    ref = solve_ipopt(ocp, u_init=u0, expand=False)
    runs = [
        solve_fatrop(ocp, u_init=u0, expand=False),
        solve_fatrop(ocp, u_init=u0, expand=False, fatrop_options={"mu_init": 1e-2}),
        solve_fatrop(ocp, u_init=u0, expand=False),  # the first solver again
        solve_fatrop(ocp.with_parameters([0.5, 1.0, -2.0]), u_init=u0, expand=False),
    ]
    assert len(ocp.cached("shooting", dict)) == 3  # IPOPT and two fatrop solvers
    other = solve_ipopt(ocp.with_parameters([0.5, 1.0, -2.0]), u_init=u0, expand=False)
    for s, r in zip(runs, [ref, ref, ref, other], strict=True):
        assert s.converged, s.message
        assert abs(s.cost - r.cost) <= 1e-7 * abs(r.cost)


def test_the_cost_is_evaluated_once_per_point(monkeypatch):
    """CasADi's gradient and Hessian of the cost callback take J at their w as an input; fatrop
    has just evaluated it there (the accepted trial point), so the callback evaluates J only
    where fatrop asks for it (no more than its nlp_f calls), with the same solution."""
    from infoctl.solvers import shooting

    real = shooting.NumpyCall
    calls: list = []

    class Counting:
        def __init__(self, fn):
            self.call, self.name = real(fn), fn.name()

        def __call__(self, *args):
            calls.append(self.name)
            return self.call(*args)

    monkeypatch.setattr(shooting, "NumpyCall", Counting)
    ocp = _problem()
    u0 = np.zeros((8, 1))
    s = solve_fatrop(ocp, u_init=u0, expand=False)
    (entry,) = ocp.cached("shooting", dict).values()
    n_f = entry["solver"].stats()["n_call_nlp_f"]
    assert s.converged and 0 < calls.count("J") <= n_f
    ref = solve_ipopt(_problem(), u_init=u0, expand=False)
    assert abs(s.cost - ref.cost) <= 1e-7 * abs(ref.cost)
