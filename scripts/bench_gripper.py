"""The gripper through the public path (infoctl.InfoEnergyProblem, N = 288, T = 80) against the
bundled arm (models/arm.toml, N = 675, T = 100), one plan from the prior with each solver, in
one run: the first solve (building the Functions / the NLP included) and the median of the
solves after it. Usage: ``.venv/bin/python scripts/bench_gripper.py [--reps 3] [--json FILE]``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

import infoctl
from infoctl.recognition import solver_options
from infoctl.results import versions

ROOT = Path(__file__).resolve().parents[1]


def gripper_problem():
    sys.path.insert(0, str(ROOT / "models" / "gripper"))
    import gripper  # the user's module of models/gripper

    X, Theta, Y = gripper.training_data(np.random.default_rng(0))
    gp = infoctl.GaussianProcess.fit(X, Theta, Y, restarts=2, seed=0)
    mu, Sigma = np.array([2.5, 0.25]), np.diag([1.5**2, 0.15**2])
    prob = infoctl.InfoEnergyProblem(
        gp,
        lambda x, u: gripper.dynamics(x, u, mu),
        x0=[-0.25, 0.0],
        horizon=80,
        u_min=[-2.0],
        u_max=[2.0],
        r=0.01,
        info_weight=10.0,
        rho=5.0,
    )
    return gp, prob.ocp(mu, Sigma), np.full((80, 1), 0.5)


def timed(run, reps: int) -> dict:
    t0 = time.perf_counter()
    sol = run()
    first = time.perf_counter() - t0
    times = [run().wall_time_s for _ in range(reps)]
    return {
        "first_call_s": first,
        "plan_s": float(statistics.median(times)),
        "status": sol.status,
        "iterations": sol.iterations,
        "cost": float(sol.cost),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--json")
    ap.add_argument(
        "--expanded", action="store_true", help="also the gripper's IPOPT plan with the NLP expanded to SX"
    )
    a = ap.parse_args()
    out: dict = {"versions": versions(), "reps": a.reps}
    arm = infoctl.load_scenario(ROOT / "models" / "arm.toml")
    arm_ocp, arm_u = arm.plan_ocp(arm.prior(), 0), arm.u_init()
    gp, g_ocp, g_u = gripper_problem()
    out["arm"] = {"N": arm.gp.N, "T": arm.horizon}
    out["gripper"] = {"N": gp.N, "T": g_ocp.horizon}
    for solver in ("ipopt", "ilqr"):
        if solver == "ilqr":
            ra = lambda: infoctl.solve_ilqr(arm_ocp, arm_u, **solver_options(arm, "ilqr"))  # noqa: E731
            rg = lambda: infoctl.solve_ilqr(g_ocp, g_u)  # noqa: E731
        else:
            ra = lambda: infoctl.solve_ipopt(arm_ocp, arm_u, **solver_options(arm, "ipopt"))  # noqa: E731
            rg = lambda: infoctl.solve_ipopt(g_ocp, g_u)  # noqa: E731
        out["arm"][solver] = timed(ra, a.reps)
        out["gripper"][solver] = timed(rg, a.reps)
        ga, gg = out["arm"][solver], out["gripper"][solver]
        print(
            f"{solver}: gripper (N = {gp.N}, T = 80) first {gg['first_call_s']:.2f} s, plan {gg['plan_s']:.2f} s "
            f"({gg['status']}, {gg['iterations']} it); arm (N = {arm.gp.N}, T = {arm.horizon}) first "
            f"{ga['first_call_s']:.2f} s, plan {ga['plan_s']:.2f} s ({ga['status']}, {ga['iterations']} it); "
            f"ratio gripper/arm: first {gg['first_call_s'] / ga['first_call_s']:.2f}, plan {gg['plan_s'] / ga['plan_s']:.2f}"
        )
    if a.expanded:
        gx = out["gripper"]["ipopt_expanded"] = timed(
            lambda: infoctl.solve_ipopt(g_ocp, g_u, expand=True), a.reps
        )
        gm = out["gripper"]["ipopt"]
        print(
            f"ipopt, expanded to SX: gripper first {gx['first_call_s']:.2f} s, plan {gx['plan_s']:.2f} s; "
            f"ratio expanded/MX: first {gx['first_call_s'] / gm['first_call_s']:.1f}, plan {gx['plan_s'] / gm['plan_s']:.1f}"
        )
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
