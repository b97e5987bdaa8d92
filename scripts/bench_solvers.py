"""The solvers section of ``infoctl bench`` on its own, compiled (the full run's setting), with the
iLQR plan split and fatrop against IPOPT on the given scenarios, in one run.

    python scripts/bench_solvers.py [models/arm.toml models/finger.toml ...] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import sys

from infoctl.bench import _plan
from infoctl.scenarios.base import load
from infoctl.solver_bench import format_solvers, run_solvers


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenarios", nargs="*", default=["models/arm.toml", "models/finger.toml"])
    ap.add_argument("--reps", type=int, default=3, help="timed plans per solver (median)")
    ap.add_argument("--json")
    a = ap.parse_args(argv)
    res = run_solvers(quick=False)
    plans, rows = {}, {}
    for path in a.scenarios:
        s = load(path)
        name = s.kind
        rows[name] = {solver: _plan(s, solver, a.reps) for solver in ("ilqr", "ipopt", "fatrop")}
        plans[name] = rows[name]["ilqr"]
    lines = format_solvers(res, plans)
    for name, r in rows.items():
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
