"""Experiment 1 (models/arm.toml as shipped, T = 100): both solvers plan the first action of the
recognition loop, and the plan run on the plant does what the plan predicted.

The full experiment, not a reduced copy: with the GP in the cache (``$INFOCTL_CACHE`` or
``~/.cache/infoctl``, written by any earlier load of models/arm.toml) the module takes ~20 s
(iLQR ~6-9 s, IPOPT ~5-7 s including its build). On a cold cache the first load fits the GP
first (about 1-2 min, once).

Plan vs execution. The plant is not the planning model: it integrates with 10 substeps instead of
one Euler step, uses the unsmoothed friction, and has a hard end stop at q = +-pi/2 where the plan
has a state bound; the true D of object "D=3" equals the planner's D_hat (the prior mean, 3), so
the model error here is the integration and friction, not D. Measured with the shipped GP (the
9 x 25 design, ``[training] qdot_power = 2``; the plan's feedback policy, any noise seed: the
observations do not feed back into the run): the executed trajectory's summed MI is 1.39 % (iLQR)
and 1.51 % (IPOPT) below the plan's (max |q - q_plan| 0.031-0.033 rad, |qdot - qdot_plan|
0.31-0.34 rad/s), the energy sum u^2 dt 1.00 % and 1.17 % below (the feedback changes u by up to
0.49-0.76 N m). With the paper's 15 x 15 grid it was 1.06 % (MI) and 0.09 % (energy). Tolerances:
3 % on both (about 2x and 2.5x what was measured).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from infoctl.scenarios import base as scenario
from infoctl.solvers.ilqr import solve_ilqr
from infoctl.solvers.shooting import solve_ipopt

ARM = Path(__file__).resolve().parents[3] / "models" / "arm.toml"


@pytest.fixture(scope="module")
def plans():
    s = scenario.load(ARM)
    ocp = s.plan_ocp(s.prior(), 0)
    return s, ocp, solve_ilqr(ocp, s.u_init()), solve_ipopt(ocp, s.u_init())


def test_both_solvers_converge_within_bounds_and_agree(plans):
    s, ocp, a, b = plans
    assert a.status == b.status == "converged"
    assert a.x.shape == b.x.shape == (s.horizon + 1, 2) and a.u.shape == b.u.shape == (s.horizon, 1)
    u_max = float(s.config["planning"]["u_max"][0])
    assert u_max == 10.0 and np.all(np.abs(a.u) <= u_max)  # iLQR's box-QP: exactly
    assert np.all(np.abs(b.u) <= u_max + 1e-8) and b.info["u_violation_before_clip"] <= 1e-8
    for sol in (a, b):
        q = sol.x[:, 0]
        assert np.all(q >= -np.pi / 2 - 1e-3) and np.all(q <= np.pi / 2 + 1e-3)
        assert sol.cost == pytest.approx(ocp.cost(sol.x, sol.u), rel=1e-12)
    assert b.constraint_violation < 1e-6
    assert abs(a.cost - b.cost) <= 0.02 * abs(a.cost)
    # The plan moves the arm through its range (it does not sit at the initial guess).
    assert a.x[:, 0].max() > 1.0 and b.x[:, 0].max() > 1.0


@pytest.mark.parametrize("which", ["ilqr", "ipopt"])
def test_executed_plan_matches_the_predicted_information_and_energy(plans, which):
    s, ocp, a, b = plans
    sol = a if which == "ilqr" else b
    T, dt = s.horizon, s.dt
    xs, us, ys = s.plant("D=3").execute(sol.policy, ocp.x0, T, np.random.default_rng(0))
    assert xs.shape == (T + 1, 2) and us.shape == (T, 1) and ys.shape == (T + 1, 2)
    mi_plan = s.problem.mutual_information(sol.x, ocp.p_value)
    mi_exec = s.problem.mutual_information(xs, ocp.p_value)
    assert mi_plan.shape == mi_exec.shape == (T + 1,) and mi_plan.sum() > 1.0
    assert mi_exec.sum() == pytest.approx(mi_plan.sum(), rel=0.03)
    e_plan, e_exec = float(np.sum(sol.u**2) * dt), float(np.sum(us**2) * dt)
    assert e_plan > 1.0 and e_exec == pytest.approx(e_plan, rel=0.03)
    assert np.all(np.abs(us) <= 10.0)
    assert np.all(np.abs(xs[:, 0]) <= np.pi / 2 + 1e-12)  # the plant's hard end stop


@pytest.mark.parametrize("warm", [False, True])
def test_recognition_loop_warm_start_option(plans, monkeypatch, warm):
    """``[solver] warm_start``: the plans after the first start from the previous update's plan
    (its inputs and multipliers); off (the default), every plan starts from u_init."""
    import copy
    import dataclasses

    from infoctl import recognition

    s = plans[0]
    cfg = copy.deepcopy(s.config)
    assert cfg["solver"]["warm_start"] is False  # the shipped default
    cfg["solver"]["warm_start"] = warm
    sc = dataclasses.replace(s, config=cfg)
    seen, real = [], recognition.plan

    def spy(scenario, belief, n, solver="ilqr", r=None, warm_start=None, **kw):
        sol = real(scenario, belief, n, solver, r, warm_start=warm_start, **kw)
        seen.append((warm_start, sol))
        return sol

    monkeypatch.setattr(recognition, "plan", spy)
    ep = recognition.run_episode(sc, "D=5", seed=0, n_max=2)
    assert ep.updates == 2 and seen[0][0] is None
    if warm:
        assert seen[1][0] is seen[0][1] and "al_multipliers" in seen[0][1].info
    else:
        assert seen[1][0] is None
