"""info-mpc's control-step time on a scenario, for several receding horizons in one run.

    .venv/bin/python scripts/bench_online.py models/arm.toml --horizons 100 30 --seeds 0 1
    .venv/bin/python scripts/bench_online.py models/arm.toml --horizons 30 --seeds 0 1 --background-lag 3

For each horizon H (``[mpc] horizon``; the rest of ``[mpc]`` as in the file) and each object and
seed: one info-mpc episode after a warm-up episode that builds the Functions. Prints per episode
the recognition, interaction time, energy, the final belief's z-score (one-dimensional theta) and
the step time: wall (``step_compute_s``) and CPU of the control thread (``step_cpu_s``), median
and max, the max's step, the replans' median wall time (the solver's share of a step) and the
first plan (made before motion); then per horizon, over every control step of every episode:
the median, 95th and 99th percentiles and max of the step (wall and CPU) and how many steps took
longer than dt. The load average is printed before and after: on a shared machine compare
horizons only within one run.
"""

from __future__ import annotations

import argparse
import dataclasses
import os

import numpy as np

from infoctl.blas import limit_threads
from infoctl.recognition import run_episode
from infoctl.scenarios.base import load


def with_horizon(sc, H: int, lag: int | None = None):
    cfg = dict(sc.config)
    cfg["mpc"] = dict(cfg["mpc"], horizon=H)
    if lag is not None:
        cfg["mpc"]["background_lag"] = lag
    # the kind's extras (e.g. the finger's NARX model) kept, not the horizon scenarios of the old [mpc]
    extras = {k: v for k, v in sc.extras.items() if k != "mpc_horizon_scenarios"}
    return dataclasses.replace(sc, config=cfg, extras=extras)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("scenario")
    ap.add_argument("--horizons", type=int, nargs="+", default=[100, 30])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--objects", nargs="+", default=None)
    ap.add_argument(
        "--background-lag", type=int, default=None, help="[mpc] background_lag (default: the file's)"
    )
    args = ap.parse_args()
    limit_threads(1)
    base = load(args.scenario)
    print(f"load average before: {os.getloadavg()}")
    rows = []
    for H in args.horizons:
        sc = with_horizon(base, H, args.background_lag)
        run_episode(sc, sc.names[0], controller="info-mpc", seed=10_000)  # builds the Functions
        for obj in args.objects or sc.names:
            truth = sc.thetas[sc.names.index(obj)]
            for seed in args.seeds:
                ep = run_episode(sc, obj, controller="info-mpc", seed=seed)
                run = ep.online
                w, c = run.step_compute_s, run.step_cpu_s
                b = ep.beliefs[-1]
                z = (b.mean - truth) / b.std
                rows.append((H, np.median(w), np.median(c), w, c, sc.dt))
                print(
                    f"H={H:4d} {obj:10s} seed {seed}: {ep.recognized} ({'ok' if ep.correct else 'WRONG'}), "
                    f"t={run.interaction_time_s:.2f} s, energy {ep.energy:.3g}, z={np.array2string(z, precision=2)}; "
                    f"step wall median {1e3 * np.median(w):.1f} ms max {1e3 * w.max():.0f} ms (step {int(np.argmax(w))}), "
                    f"CPU median {1e3 * np.median(c):.1f} ms max {1e3 * c.max():.0f} ms; "
                    f"replan wall median {1e3 * np.median([rp['time_s'] for rp in run.replans] or [np.nan]):.1f} ms; "
                    f"first plan {run.first_plan_s:.2f} s; {w.size} steps; "
                    f"background CPU {1e3 * run.background_cpu_s:.0f} ms",
                    flush=True,
                )
    for H in args.horizons:
        sel = [r for r in rows if r[0] == H]
        print(
            f"H={H}: median over episodes of the median step: wall {1e3 * np.median([r[1] for r in sel]):.1f} ms, "
            f"CPU {1e3 * np.median([r[2] for r in sel]):.1f} ms"
        )
        for name, i in (("wall", 3), ("CPU", 4)):
            a = np.concatenate([r[i] for r in sel])
            late = int(np.sum(a > sel[0][5]))
            print(
                f"H={H}: every step ({a.size}), {name}: median {1e3 * np.median(a):.1f} ms, "
                f"p95 {1e3 * np.percentile(a, 95):.1f} ms, p99 {1e3 * np.percentile(a, 99):.1f} ms, "
                f"max {1e3 * a.max():.1f} ms; {late} steps longer than dt = {1e3 * sel[0][5]:g} ms"
            )
    print(f"load average after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
