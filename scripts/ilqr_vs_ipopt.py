"""iLQR option sets against IPOPT on the same problems: cost relative to IPOPT's, iterations,
CPU time of a second solve (the first builds the Functions), status.

Problems: the unicycle free and boxed and the pendulum (compiled), and each given scenario's
first plans at n = 0, 1, 2 from its prior, with the scenario's own solver options. Each option
set is a name and ``key=value`` pairs of :class:`infoctl.ILQROptions`:

    python scripts/ilqr_vs_ipopt.py models/arm.toml --set tassa lambda_factor=1.6 \
        --set default --json out.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

import infoctl
from infoctl.recognition import solver_options
from infoctl.results import versions
from infoctl.solvers.ilqr import ILQROptions
from infoctl.standard_problems import pendulum, unicycle


def _option_set(text: list[str]) -> tuple[str, dict]:
    name, pairs = text[0], {}
    fields = ILQROptions.__dataclass_fields__
    for item in text[1:]:
        key, sep, value = item.partition("=")
        if not sep or key not in fields:
            raise ValueError(f"--set {name}: {item!r}: expected key=value with a key of ILQROptions")
        kind = type(getattr(ILQROptions(), key))
        if kind not in (int, float, bool, str):
            raise ValueError(f"--set {name}: {key}: not settable from the command line")
        try:
            pairs[key] = (value.lower() in ("1", "true")) if kind is bool else kind(value)
        except ValueError as exc:
            raise ValueError(f"--set {name}: {key}: {exc}") from None
    try:
        ILQROptions.from_options(pairs)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"--set {name}: {exc}") from None
    return name, pairs


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scenarios", nargs="*", help="scenario files (their first plans are added)")
    ap.add_argument("--set", nargs="+", action="append", metavar=("NAME", "KEY=VALUE"), default=None)
    ap.add_argument("--no-standard", action="store_true", help="skip the unicycle and the pendulum")
    ap.add_argument("--json", help="write the rows here")
    args = ap.parse_args(argv)
    try:
        sets = dict(_option_set(s) for s in (args.set or [["default"], ["tassa", "lambda_factor=1.6"]]))
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    problems = []
    if not args.no_standard:
        problems += [
            ("unicycle", unicycle(compile=True), np.zeros((100, 2)), {}),
            ("unicycle_boxed", unicycle(boxed=True, compile=True), np.zeros((100, 2)), {}),
            ("pendulum", pendulum(compile=True), np.zeros((80, 1)), {}),
        ]
    for path in args.scenarios:
        try:
            sc = infoctl.load_scenario(path)
        except (OSError, ValueError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        belief = sc.prior()
        for n in (0, 1, 2):
            problems.append(
                (f"{sc.name} n={n}", sc.plan_ocp(belief, n), sc.u_init(), solver_options(sc, "ilqr"))
            )
    rows = []
    for name, ocp, u0, base in problems:
        ref = infoctl.solve_ipopt(ocp, u0)
        row = {"problem": name, "ipopt_cost": float(ref.cost), "ipopt_status": ref.status, "sets": {}}
        for label, opts in sets.items():
            infoctl.solve_ilqr(ocp, u0, **(base | opts))
            c0 = time.process_time()
            sol = infoctl.solve_ilqr(ocp, u0, **(base | opts))
            cpu = time.process_time() - c0
            row["sets"][label] = {
                "cost": float(sol.cost),
                "rel_vs_ipopt": float((sol.cost - ref.cost) / abs(ref.cost)),
                "iterations": sol.iterations,
                "cpu_s": cpu,
                "status": sol.status,
            }
            print(
                f"{name:16s} {label:10s} J {sol.cost:.9g} ({row['sets'][label]['rel_vs_ipopt']:+.2e} vs IPOPT)"
                f" {sol.iterations:4d} it {cpu:.3f} s {sol.status}",
                flush=True,
            )
        rows.append(row)
    if args.json:
        out = {"rows": rows, "sets": sets, "versions": versions()}
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
