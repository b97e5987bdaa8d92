"""The solvers section of ``infoctl bench`` on its own, compiled (the full run's setting), with the
iLQR plan split and fatrop against IPOPT on the given scenarios, in one run.

    python scripts/bench_solvers.py [models/arm.toml models/finger.toml ...] [--plan-solvers ilqr]
        [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from infoctl.bench import time_plan
from infoctl.blas import limit_threads
from infoctl.config import ConfigError
from infoctl.numpy_call import NumpyCall
from infoctl.recognition import solver_options
from infoctl.scenarios.base import load
from infoctl.solver_bench import format_solvers, run_solvers
from infoctl.solvers.ilqr import solve_ilqr
from infoctl.solvers.ilqr_iteration import rollout_function


def _trial_rollouts(scenario, reps: int) -> float:
    """Seconds of a plan's trial calls spent in their rollouts: the number of trial calls times
    the median time of the rollout Function alone at the plan (the trial call fuses the rollout
    with the derivatives at its end, so its time is not split by the solver's timings)."""
    ocp = scenario.plan_ocp(scenario.prior(), 0)
    sol = solve_ilqr(ocp, scenario.u_init(), **solver_options(scenario, "ilqr"))
    roll = NumpyCall(rollout_function(ocp))
    T, nx, nu = ocp.horizon, ocp.nx, ocp.nu
    args = (ocp.x0, sol.u, sol.x[:-1], np.zeros((T, nu)), np.zeros((T, nx * nu)), 1.0, ocp.dynamics_p(),
            ocp.u_min, ocp.u_max)  # fmt: skip
    roll(*args)
    times = []
    for _ in range(max(5, reps)):
        t0 = time.perf_counter()
        roll(*args)
        times.append(time.perf_counter() - t0)
    return sol.info["n_trial"] * float(np.median(times))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenarios", nargs="*", default=["models/arm.toml", "models/finger.toml"])
    ap.add_argument("--reps", type=int, default=3, help="timed plans per solver (median)")
    ap.add_argument(
        "--plan-solvers",
        default="ilqr,ipopt,fatrop",
        help="comma-separated solvers of the scenario plans (the iLQR split needs ilqr)",
    )
    ap.add_argument("--json")
    a = ap.parse_args(argv)
    solvers = [x.strip() for x in a.plan_solvers.split(",") if x.strip()]
    bad = [x for x in solvers if x not in ("ilqr", "ipopt", "fatrop")]
    if bad:
        print(
            f"error: --plan-solvers: unknown solver {bad[0]!r} (expected ilqr, ipopt, fatrop)",
            file=sys.stderr,
        )
        return 2
    if a.reps < 1:
        print(f"error: --reps: must be >= 1, got {a.reps}", file=sys.stderr)
        return 2
    try:
        scenarios = [load(path) for path in a.scenarios]
    except (ConfigError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    limit_threads()  # one BLAS thread, as `infoctl bench` and every CLI command run
    res = run_solvers(quick=False)
    plans, rows = {}, {}
    kinds = [s.kind for s in scenarios]
    for path, s in zip(a.scenarios, scenarios, strict=True):
        # the kind names a row, or the file's stem where two files are of one kind
        name = s.kind if kinds.count(s.kind) == 1 else Path(path).stem
        rows[name] = {solver: time_plan(s, solver, a.reps) for solver in solvers}
        if "ilqr" in rows[name]:
            plans[name] = rows[name]["ilqr"]
            plans[name]["trial_rollouts_s"] = _trial_rollouts(s, a.reps)
    lines = format_solvers(res, plans)
    for name, r in rows.items():
        if "ipopt" not in r or "fatrop" not in r:
            continue
        ip, fa = r["ipopt"], r["fatrop"]
        lines.append(
            f"{name}: fatrop {fa['plan_s']:.3f} s ({fa['status']}, {fa['iterations']} it), IPOPT {ip['plan_s']:.3f} s "
            f"({ip['status']}, {ip['iterations']} it): time ratio {fa['plan_s'] / ip['plan_s']:.2f}, cost "
            f"{(fa['cost'] - ip['cost']) / abs(ip['cost']):.2e} relative"
        )
    print("\n".join(lines))
    if a.json:
        with open(a.json, "w") as fh:
            json.dump({"solvers": res, "plans": rows}, fh, indent=1, default=str)
    return 0


if __name__ == "__main__":
    sys.exit(main())
