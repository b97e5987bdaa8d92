"""The persistent iLQR (:class:`infoctl.solvers.ilqr.ILQRSolver`) and the real-time iteration.

- Over a receding-horizon sequence of warm-started solves (x0 moved along the plan with a
  disturbance, the plan shifted by one step as :func:`infoctl.online.shift_plan` does), the
  persistent solver gives the iterates of fresh :func:`solve_ilqr` calls to 1e-12, on the shared
  problems: input bounds, state bounds (the AL multipliers carried over), converged solves and
  real-time iterations.
- A real-time iteration (``max_iter = 1``, ``final_gains = False``) takes its line search's
  steps without the derivatives at their ends (nothing uses them); its iterates equal the plain
  computation's (:class:`infoctl.solvers.ilqr.ReferenceCalls`, the rollout stepped in Python)
  to 1e-9, and its cost is ``OCP.cost`` of the returned plan.
"""

from __future__ import annotations

import numpy as np
import pytest
from problems import pendulum, reach, unicycle

from infoctl.online import shift_plan
from infoctl.solvers import ilqr as ilqr_module
from infoctl.solvers.ilqr import ILQRSolver, solve_ilqr

PROBLEMS = {
    "pendulum": lambda: pendulum(40),
    "unicycle_boxed": lambda: unicycle(30, boxed=True),
    "reach_state_bounds": lambda: reach(30),
}
RTI = {"max_iter": 1, "final_gains": False}
# The boxed unicycle's fourth solve has an input at 1 - 1e-16: without the snap of
# lqr.step_bound the compiled pass and numpy's parted there (6e-2 in u).
REFERENCE = {
    "pendulum": PROBLEMS["pendulum"],
    "unicycle": lambda: unicycle(30),
    "unicycle_boxed": PROBLEMS["unicycle_boxed"],
    "reach": PROBLEMS["reach_state_bounds"],
}


def receding(solve, ocp, steps: int = 6, seed: int = 0):
    """The solutions of a first solve and ``steps`` warm-started replans from disturbed states."""
    rng = np.random.default_rng(seed)
    sol = solve(ocp, np.zeros((ocp.horizon, ocp.nu)), None)
    out = [sol]
    for _ in range(steps):
        warm = shift_plan(sol, 1)
        x0 = sol.x[1] + 0.01 * rng.standard_normal(ocp.nx)
        sol = solve(ocp.with_x0(x0), warm.u, warm)
        out.append(sol)
    return out


def assert_same(got, ref, tol):
    for g, r in zip(got, ref, strict=True):
        assert g.status == r.status and g.iterations == r.iterations
        np.testing.assert_allclose(g.x, r.x, rtol=tol, atol=tol)
        np.testing.assert_allclose(g.u, r.u, rtol=tol, atol=tol)
        np.testing.assert_allclose(g.K, r.K, rtol=tol, atol=tol * max(1.0, np.abs(r.K).max()))
        np.testing.assert_allclose(g.cost_history, r.cost_history, rtol=tol)
        if "al_multipliers" in r.info:
            for side in ("lower", "upper"):
                np.testing.assert_allclose(
                    g.info["al_multipliers"][side], r.info["al_multipliers"][side], rtol=tol, atol=tol
                )


@pytest.mark.parametrize("name", list(PROBLEMS))
@pytest.mark.parametrize("opts", [{}, RTI], ids=["converged", "rti"])
def test_persistent_solver_gives_the_fresh_solves(name, opts):
    ocp = PROBLEMS[name]()
    solver = ILQRSolver(**opts)
    kept = []

    def persistent(o, u, w):
        s = solver.solve(o, u, warm_start=w)
        kept.append(solver.calls)
        return s

    got = receding(persistent, ocp)
    ref = receding(lambda o, u, w: solve_ilqr(o, u, warm_start=w, **opts), ocp)
    assert_same(got, ref, 1e-12)
    assert all(c is kept[0] for c in kept)  # one set of calls, rebound to the replans' copies
    if name == "reach_state_bounds":
        assert all("al_multipliers" in s.info for s in got)


@pytest.mark.parametrize("name", list(REFERENCE))
def test_real_time_iteration_gives_the_reference_iterates(name, monkeypatch):
    ocp = REFERENCE[name]()
    got = receding(lambda o, u, w: solve_ilqr(o, u, warm_start=w, **RTI), ocp)
    monkeypatch.setattr(ilqr_module, "CALLS", ilqr_module.ReferenceCalls)
    ref = receding(lambda o, u, w: solve_ilqr(o, u, warm_start=w, **RTI), ocp)
    assert_same(got, ref, 1e-9)
    for s in got:
        assert s.iterations == 1
        # one rollout with derivatives (the start), the line search's steps with the cost only
        assert s.info["n_trial"] == 1 and s.info["n_forward"] >= 1 and s.info["n_derivatives"] == 0
        # the reported cost is the returned plan's (checked by OCP.cost, the plain sum)
        o = ocp.with_x0(s.x[0])
        assert s.cost == pytest.approx(o.cost(s.x, s.u), rel=1e-12)


def test_persistent_solver_takes_another_problem_and_checks_its_options():
    solver = ILQRSolver(max_iter=3)
    a = solver.solve(pendulum(40), np.zeros(40))
    calls_a = solver.calls
    other = unicycle(30, boxed=True)
    b = solver.solve(other, np.zeros((30, 2)))
    assert solver.calls is not calls_a  # another OCP: calls of its own
    ref = solve_ilqr(other, np.zeros((30, 2)), max_iter=3)
    np.testing.assert_allclose(b.u, ref.u, rtol=1e-12, atol=1e-12)
    assert a.iterations == 3 and b.iterations == ref.iterations
    # a copy whose Functions were dropped (the problem's cache cleared) gets calls of its own
    other.clear_stage_cost_batch()
    calls_b = solver.calls
    again = solver.solve(other.with_x0(other.x0), np.zeros((30, 2)))
    assert solver.calls is not calls_b
    np.testing.assert_allclose(again.u, ref.u, rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match="max_iter"):
        ILQRSolver(max_iter=0)
    with pytest.raises(TypeError, match="max_itr"):
        ILQRSolver(max_itr=3)


def test_an_input_at_its_bound_to_round_off_is_clamped():
    """lqr.step_bound: an input 1 ulp inside its bound is at the bound for the step k (so the
    box-QP clamps it, as it would at exactly the bound); a real gap and an infinite bound stay."""
    from infoctl.solvers.lqr import boxqp, step_bound

    u = np.array([np.nextafter(1.0, 0.0), 0.5, 0.0])
    hi = step_bound(np.array([1.0, 1.0, np.inf]), u)
    assert hi[0] == 0.0 and hi[1] == 0.5 and hi[2] == np.inf
    lo = step_bound(np.array([-1.0, -1.0, -np.inf]), u)
    # a QP pulling input 0 up (against its bound) and the others to their unconstrained minimum
    H, g = np.diag([7.0, 6.0, 5.0]), np.array([-6.0, 3.0, 1.0])
    res = boxqp(H, g, lo, hi, np.zeros(3))
    assert res.status >= 1 and res.x[0] == 0.0 and not res.free[0]
    np.testing.assert_allclose(res.x[1:], [-0.5, -0.2], atol=1e-12)
