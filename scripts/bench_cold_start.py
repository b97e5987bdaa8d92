"""`infoctl plan SCENARIO` as a process (cache warm) against the same plan warm in one process, and
fatrop against IPOPT on the same plan, each a median, in one run.

    python scripts/bench_cold_start.py [models/arm.toml] [--runs 3] [--reps 5] [--no-fatrop]

The process runs are timed after one warm-up run (which fills the GP and Function caches);
the warm plans are the plan n = 0 repeated in this process after its first solve.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time


def process_walls(scenario: str, runs: int) -> list[float]:
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [
            sys.executable,
            "-m",
            "infoctl.cli",
            "plan",
            scenario,
            "--json",
            os.path.join(tmp, "p.json"),
            "--force",
        ]
        subprocess.run(cmd, check=True, capture_output=True)  # warm-up: caches filled
        walls = []
        for _ in range(runs):
            t = time.perf_counter()
            subprocess.run(cmd, check=True, capture_output=True)
            walls.append(time.perf_counter() - t)
    return walls


def warm_plans(scenario: str, solvers, reps: int) -> dict:
    from infoctl.blas import limit_threads
    from infoctl.recognition import plan
    from infoctl.scenarios.base import load

    limit_threads()
    sc = load(scenario)
    out = {}
    for s in solvers:
        t = time.perf_counter()
        sol = plan(sc, sc.prior(), 0, s)
        out[s] = {
            "first_s": time.perf_counter() - t,
            "cost": sol.cost,
            "iterations": sol.iterations,
            "status": sol.status,
            "wall": [],
            "cpu": [],
        }
    for _ in range(reps):  # interleaved, so that load changes hit every solver alike
        for s in solvers:
            c = time.process_time()
            sol = plan(sc, sc.prior(), 0, s)
            out[s]["cpu"].append(time.process_time() - c)
            out[s]["wall"].append(sol.wall_time_s)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario", nargs="?", default="models/arm.toml")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--no-fatrop", action="store_true")
    a = ap.parse_args(argv)
    print(f"load average before: {os.getloadavg()}")
    walls = process_walls(a.scenario, a.runs)
    solvers = ("ilqr",) if a.no_fatrop else ("ilqr", "ipopt", "fatrop")
    res = warm_plans(a.scenario, solvers, a.reps)
    med = statistics.median
    print(f"process: {', '.join(f'{w:.3f}' for w in walls)} s, median {med(walls):.3f} s")
    for s, r in res.items():
        print(
            f"{s}: first {r['first_s']:.3f} s, warm median {med(r['wall']):.3f} s (CPU {med(r['cpu']):.3f} s), "
            f"{r['iterations']} it, {r['status']}, cost {r['cost']!r}"
        )
    print(f"process / warm iLQR plan: {med(walls) / med(res['ilqr']['wall']):.2f}")
    if not a.no_fatrop:
        ip, fa = res["ipopt"], res["fatrop"]
        print(
            f"fatrop / IPOPT: warm {med(fa['wall']) / med(ip['wall']):.2f} (CPU {med(fa['cpu']) / med(ip['cpu']):.2f}), "
            f"first {fa['first_s'] / ip['first_s']:.2f}; cost {(fa['cost'] - ip['cost']) / abs(ip['cost']):.1e} relative"
        )
    print(f"load average after: {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
