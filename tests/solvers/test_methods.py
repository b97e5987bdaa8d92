"""Every shared problem (tests/problems.py) through every solver, against an independent reference.

The references never come from the solver under test: the Riccati solution of the unconstrained
LQR, scipy on the condensed problem (input box; SLSQP with the state bound), the KKT condition of
the input box, and, for the nonconvex swing-up, agreement with the other solvers. The solvers
share only the OCP. A new solver is one line in ``SOLVERS``.
Shapes: xs (T+1, nx), us (T, nu), K (T, nu, nx).
"""

from __future__ import annotations

import functools
import importlib

import numpy as np
import pytest
from problems import (
    REACH_BOUNDS,
    double_integrator,
    lqr_data,
    lqr_joint_data,
    lqr_ocp,
    pendulum,
    projected_gradient,
    reach,
    riccati,
    single_shooting,
)

from infoctl.ocp import STATUSES
from infoctl.solvers.ilqr import solve_ilqr
from infoctl.solvers.shooting import solve_ipopt

# Every solver, as "module:function" with the signature solve(ocp, u_init, ...) -> Solution. A new
# solver is one line here; every test below runs it with its default options from u = 0.
SOLVERS = {
    "ilqr": "infoctl.solvers.ilqr:solve_ilqr",
    "ipopt": "infoctl.solvers.shooting:solve_ipopt",
    "fatrop": "infoctl.solvers.shooting:solve_fatrop",
}


@functools.cache
def solved(solver: str, problem: str):
    """One solve per solver and problem for the whole module (from u = 0)."""
    module, name = SOLVERS[solver].split(":")
    solve = getattr(importlib.import_module(module), name)
    ocp = PROBLEMS[problem]()
    return ocp, solve(ocp, np.zeros((ocp.horizon, ocp.nu)))


LQR = {"lqr-joint": lambda: lqr_joint_data(0), "lqr-small-cross": lambda: lqr_data(seed=1)}
PROBLEMS = {
    **{k: (lambda d=d: lqr_ocp(*d(), 20)) for k, d in LQR.items()},
    "double-integrator": double_integrator,
    "pendulum": pendulum,
    "reach": reach,
}


def test_every_problem_is_checked():
    assert set(PROBLEMS) == set(LQR) | {"double-integrator", "pendulum", "reach"}


@pytest.mark.parametrize("problem", PROBLEMS)
@pytest.mark.parametrize("solver", SOLVERS)
def test_solution_contract(solver, problem):
    ocp, s = solved(solver, problem)
    T, nx, nu = ocp.horizon, ocp.nx, ocp.nu
    assert s.status == "converged", s.message
    assert s.status in STATUSES and s.solver == solver
    assert s.x.shape == (T + 1, nx) and s.u.shape == (T, nu) and s.K.shape == (T, nu, nx)
    np.testing.assert_array_equal(s.x[0], ocp.x0)
    # The plan is dynamically consistent and its cost is the true cost of the plan.
    np.testing.assert_allclose(s.x, ocp.rollout(s.u), atol=1e-6)
    assert s.cost == pytest.approx(ocp.cost(s.x, s.u), rel=1e-9, abs=1e-12)
    assert np.all(s.u <= ocp.u_max + 1e-8) and np.all(s.u >= ocp.u_min - 1e-8)


@pytest.mark.parametrize("problem", LQR)
@pytest.mark.parametrize("solver", SOLVERS)
def test_unconstrained_lqr_is_the_riccati_solution(solver, problem):
    ocp, s = solved(solver, problem)
    xs, us, K, J = riccati(*LQR[problem](), ocp.horizon)
    np.testing.assert_allclose(s.u, us, atol=1e-3)
    np.testing.assert_allclose(s.x, xs, atol=1e-3)
    np.testing.assert_allclose(s.K, K, atol=1e-6)  # LQR gains do not depend on the trajectory
    assert s.cost == pytest.approx(J, rel=1e-6)


@pytest.mark.parametrize("problem", ["double-integrator", "pendulum"])
@pytest.mark.parametrize("solver", SOLVERS)
def test_input_box_kkt_holds(solver, problem):
    """No descent direction that the input box allows: the projected gradient of the condensed
    cost vanishes (relative to the gradient at the initial guess), and clamped inputs get no
    feedback."""
    ocp, s = solved(solver, problem)
    g0 = projected_gradient(ocp, np.zeros((ocp.horizon, ocp.nu)))
    assert np.abs(projected_gradient(ocp, s.u)).max() <= 1e-3 * np.abs(g0).max()
    at_bound = np.isclose(np.abs(s.u), ocp.u_max, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(s.K[at_bound], 0.0)


@pytest.mark.parametrize("solver", SOLVERS)
def test_input_box_is_the_scipy_optimum(solver):
    ocp, s = solved(solver, "double-integrator")
    ref = single_shooting(ocp, np.zeros((ocp.horizon, 1)))
    assert (np.abs(ref.x) >= 0.5 - 1e-9).sum() >= 3, "the test needs active bounds"
    assert s.cost == pytest.approx(ref.fun, rel=1e-6)
    np.testing.assert_allclose(s.u[:, 0], ref.x, atol=2e-3)


@pytest.mark.parametrize("solver", SOLVERS)
def test_state_bound_is_the_slsqp_optimum(solver):
    ocp, s = solved(solver, "reach")
    free = single_shooting(reach(bounded=False), np.ones((ocp.horizon, 1)))
    assert free.fun < s.cost, "the state bound must cost something"
    ref = single_shooting(ocp, np.ones((ocp.horizon, 1)), state_upper=REACH_BOUNDS[1][0])
    assert ref.success
    assert s.cost == pytest.approx(ref.fun, rel=1e-3)
    assert s.constraint_violation <= 1e-3
    lo, hi = REACH_BOUNDS
    assert np.all(s.x[1:] <= np.add(hi, 1e-3)) and np.all(s.x[1:] >= np.subtract(lo, 1e-3))


@pytest.mark.parametrize("solver", SOLVERS)
def test_swing_up_agrees_with_every_other_solver(solver):
    ocp, s = solved(solver, "pendulum")
    assert abs(s.x[-1, 0] - np.pi) < 0.05
    assert np.abs(s.u).max() > 5 - 1e-4, "the limit (below m g l) must be active to swing up"
    for other in SOLVERS:
        assert abs(s.cost - solved(other, "pendulum")[1].cost) <= 0.005 * abs(s.cost)


# ------------------------------------------------------------------------------------ pairwise


def test_box_double_integrator_same_cost():
    ocp = double_integrator()
    u0 = np.zeros((30, 1))
    a, b = solve_ilqr(ocp, u0), solve_ipopt(ocp, u_init=u0)
    assert a.status == b.status == "converged"
    assert abs(a.cost - b.cost) < 1e-6
    # Same plan and the same active set, hence the same clamped (zero) gain rows.
    np.testing.assert_allclose(a.u, b.u, atol=1e-4)
    clamped_a = np.all(a.K == 0, axis=(1, 2))
    clamped_b = np.all(b.K == 0, axis=(1, 2))
    np.testing.assert_array_equal(clamped_a, clamped_b)
    np.testing.assert_allclose(a.K, b.K, atol=1e-2)


def test_pendulum_swing_up_same_cost():
    ocp = pendulum()
    u0 = np.zeros((60, 1))  # the same initial guess for both
    a, b = solve_ilqr(ocp, u0), solve_ipopt(ocp, u_init=u0)
    assert a.status == b.status == "converged"
    assert abs(a.cost - b.cost) <= 0.005 * abs(b.cost)
    for s in (a, b):
        assert abs(s.x[-1, 0] - np.pi) < 0.05
        assert np.abs(s.u).max() <= 5 + 1e-8
