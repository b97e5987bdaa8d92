"""The fused iLQR iteration (infoctl.solvers.ilqr_iteration) against the plain computation.

Reference: :class:`infoctl.solvers.ilqr.ReferenceCalls`: the rollout stepped in Python with
``ocp.f``, the cost by ``OCP.cost``, the derivatives by ``OCP.derivatives``, the AL terms by
``AugmentedLagrangian.augment`` and the backward pass by the Python recursion with numpy's
box-QP. Whole solves give the same iterates (1e-9) on the shared problems: nu = 1 and nu = 2,
with and without active input bounds, state bounds (the AL outer loop), the state
regularisation, and a concave cost (failed backward passes, backtracking)."""

from __future__ import annotations

import numpy as np
import pytest
from problems import double_integrator, pendulum, reach, unicycle

from infoctl.solvers import ilqr as ilqr_module
from infoctl.solvers.ilqr_iteration import IterationCalls

PROBLEMS = {
    "double_integrator": (lambda: double_integrator(30), {}),
    "pendulum": (lambda: pendulum(60), {}),
    "unicycle": (lambda: unicycle(40), {}),
    "unicycle_boxed": (lambda: unicycle(40, boxed=True), {}),
    "reach_state_bounds": (lambda: reach(30), {}),
    "pendulum_state_regularisation": (lambda: pendulum(60), {"regularization": "state"}),
    # concave in the velocity: indefinite Quu, failed backward passes, backtracking
    "concave_cost": (
        lambda: double_integrator(
            30,
            umax=2.0,
            x0=(1.0, 0.5),
            running=lambda x, u: 0.5 * x[0] ** 2 - 0.5 * x[1] ** 2 + 0.01 * u[0] ** 2,
        ),
        {},
    ),
}


@pytest.mark.parametrize("name", list(PROBLEMS))
def test_fused_iteration_gives_the_reference_iterates(name, monkeypatch):
    make, opts = PROBLEMS[name]
    ocp = make()
    u0 = np.zeros((ocp.horizon, ocp.nu))
    got = ilqr_module.solve_ilqr(ocp, u0, **opts)
    monkeypatch.setattr(ilqr_module, "CALLS", ilqr_module.ReferenceCalls)
    ref = ilqr_module.solve_ilqr(ocp, u0, **opts)
    assert got.status == ref.status and got.iterations == ref.iterations
    assert got.info["outer_iterations"] == ref.info["outer_iterations"]
    np.testing.assert_allclose(got.cost_history, ref.cost_history, rtol=1e-9)
    np.testing.assert_allclose(got.x, ref.x, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(got.u, ref.u, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(got.K, ref.K, rtol=1e-9, atol=1e-9 * max(1.0, np.abs(ref.K).max()))
    assert len(got.cost_history) > 3  # a real solve, not a stop at the initial guess
    if name == "unicycle_boxed":
        assert np.any(np.isclose(np.abs(got.u), 1.0))  # the box-QP was exercised
    if name == "concave_cost":
        # the raised regularisation, the line search's later steps and the first steps without
        # the derivatives (after a rejected one) were exercised
        assert (
            got.info["n_backward_failures"] > 0
            and got.info["n_forward"] > 0
            and got.info["n_derivatives"] > 0
        )
    if name == "reach_state_bounds":
        assert got.info["outer_iterations"] > 1 and got.converged  # the AL terms were exercised


def test_calls_report_non_finite_results_as_none():
    """A NaN in the states (a rollout that blew up, a derivative of sqrt at 0) is None, never an
    exception or a silently finite number."""
    ocp = unicycle(10, boxed=True)
    calls = IterationCalls(ocp)
    us = np.zeros((10, 2))
    xs = ocp.rollout(us)
    d = calls.data(xs, us)
    assert d is not None and np.isclose(d.J, ocp.cost(xs, us), rtol=1e-12)
    bad = xs.copy()
    bad[3, 0] = np.nan
    assert calls.data(bad, us) is None
    k = np.full((10, 2), np.nan)
    assert calls.forward(xs, us, 1.0, k, np.zeros((10, 3, 2))) is None
    assert calls.trial(xs, us, 1.0, k, np.zeros((10, 3, 2))) is None
    D = d.D.copy()
    D[2, 0] = np.inf
    assert calls.backward(d._replace(D=D), us, 0.0, np.zeros((10, 2))) is None
