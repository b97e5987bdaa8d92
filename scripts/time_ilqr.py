"""Time iLQR solves in this process: the unicycle free and boxed (compiled) and a scenario's
first plan, as JSON (wall and CPU medians, iterations, cost). Run it with PYTHONPATH set to two
checkouts in alternation to compare them under the same load:

    for wt in ../main .; do PYTHONPATH=$wt python scripts/time_ilqr.py --reps 20; done
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time

import numpy as np

import infoctl
from infoctl.solvers.ilqr import solve_ilqr
from infoctl.standard_problems import unicycle


def _times(run, reps: int) -> dict:
    sol = run()  # builds the Functions
    wall, cpu = [], []
    for _ in range(max(1, reps)):
        t0, c0 = time.perf_counter(), time.process_time()
        sol = run()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return {
        "wall_median_s": statistics.median(wall),
        "wall_min_s": min(wall),
        "cpu_median_s": statistics.median(cpu),
        "iterations": sol.iterations,
        "cost": sol.cost,
        "status": sol.status,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=20)
    ap.add_argument("--scenario", help="a scenario file whose first iLQR plan is timed too")
    a = ap.parse_args(argv)
    out: dict = {"infoctl": infoctl.__file__}
    for boxed in (False, True):
        ocp = unicycle(boxed, compile=True)
        u0 = np.zeros((ocp.horizon, ocp.nu))
        out["unicycle_boxed" if boxed else "unicycle"] = _times(lambda o=ocp, u=u0: solve_ilqr(o, u), a.reps)
    if a.scenario:
        from infoctl.recognition import solver_options
        from infoctl.scenarios.base import load

        s = load(a.scenario)
        ocp, u0, opts = s.plan_ocp(s.prior(), 0), s.u_init(), solver_options(s, "ilqr")
        out[s.kind] = _times(lambda: solve_ilqr(ocp, u0, **opts), max(1, a.reps // 5))
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
