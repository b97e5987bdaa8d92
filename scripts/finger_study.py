"""Run finger recognition episodes and keep every update's arrays, for the analyses of
docs/method.md (Experiment 2 at ten objects; the recognition rules, the calibration, the gains).

Usage::

    .venv/bin/python scripts/finger_study.py models/finger.toml --out results/study4 \\
        --controllers info pd-low open-loop --seeds 0-9 [--objects bumpycup ...] [--max-gain 5]
    .venv/bin/python scripts/finger_study.py [models/finger.toml] --summary results/study4

One ``<object>_<controller>_<seed>.npz`` per episode (skipped when it exists, so a run can be
resumed), with the beliefs ``means`` (n+1, 2) and ``covs`` (n+1, 2, 2), the executed ``xs``
(n, T+1, 4), ``ys`` (n, T+1, 3), ``us`` (n, T, 2), the planned and executed gains per update,
the energies and the outcome; ``--summary`` prints the per-object and per-controller rates with
Wilson 95 % intervals, the calibration and the gains (:mod:`infoctl.scenarios.finger.study`),
with ``--plot FILE`` the confusion matrices, and with ``--stop-rules 2:200 ...`` the decision-based
stopping rule (``[belief] stop = "decision"``, stop_stable:stop_margin) replayed on the episodes.
``--budget [OBJECT ...]`` adds the recognition rate against the touch budget k = 1 .. n_max
(:mod:`infoctl.scenarios.finger.budget`; pooled over the objects and for the objects named), and
``--budget-plot FILE`` its figure::

    .venv/bin/python scripts/finger_study.py models/finger.toml --summary results/study4 \\
        --budget bumpycup tumbler --budget-plot budget4.png
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np


def _seeds(s: str) -> list[int]:
    if "-" in s:
        a, b = s.split("-")
        return list(range(int(a), int(b) + 1))
    return [int(v) for v in s.split(",")]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scenario", nargs="?")
    ap.add_argument("--out", type=Path)
    ap.add_argument("--objects", nargs="+")
    ap.add_argument("--controllers", nargs="+", default=["info"])
    ap.add_argument("--seeds", default="0-9")
    ap.add_argument("--max-gain", type=float, default=None, help="override [controllers] max_gain")
    ap.add_argument("--summary", type=Path, help="summarise a directory of episodes instead")
    ap.add_argument("--json", type=Path, help="with --summary: write the summary as JSON")
    ap.add_argument("--plot", type=Path, help="with --summary: write the confusion matrices (PNG)")
    ap.add_argument(
        "--stop-rules",
        nargs="+",
        default=[],
        metavar="STABLE:MARGIN",
        help='with --summary and a scenario: replay [belief] stop = "decision" with these settings',
    )
    ap.add_argument(
        "--budget",
        nargs="*",
        default=None,
        metavar="OBJECT",
        help="with --summary and a scenario: the rate against the touch budget, pooled and for these objects",
    )
    ap.add_argument("--budget-plot", type=Path, help="with --budget: write the rate-vs-budget figure (PNG)")
    a = ap.parse_args(argv)

    from infoctl.blas import limit_threads
    from infoctl.recognition import run_episode
    from infoctl.scenarios import base
    from infoctl.scenarios.finger.study import episode_arrays, summarise

    limit_threads()
    if a.summary is not None:
        try:
            rules = [(int(r.split(":")[0]), float(r.split(":")[1])) for r in a.stop_rules]
        except (ValueError, IndexError):
            ap.error(
                f"--stop-rules: expected STABLE:MARGIN pairs such as 2:200, got {' '.join(a.stop_rules)}"
            )
        if any(st < 1 or not mg >= 0.0 for st, mg in rules):
            ap.error("--stop-rules: STABLE must be >= 1 and MARGIN a number >= 0")
        if rules and a.scenario is None:
            ap.error("--stop-rules: needs the scenario (its GP scores the touches)")
        if a.budget is not None and a.scenario is None:
            ap.error("--budget: needs the scenario (its GP scores the touches)")
        if a.budget_plot is not None and a.budget is None:
            ap.error("--budget-plot: needs --budget")
        sc = base.load(a.scenario) if a.scenario else None
        if a.budget is not None:
            unknown = [o for o in a.budget if o not in sc.names]
            if unknown:
                ap.error(
                    f"--budget: unknown object(s) {' '.join(unknown)}; the scenario has {' '.join(sc.names)}"
                )
        scopes = None if a.budget is None else ["all", *a.budget]
        out = summarise(a.summary, sc, rules, scopes)
        print(out["text"])
        if a.json:
            a.json.write_text(json.dumps({k: v for k, v in out.items() if k != "text"}, indent=1))
        if a.plot:
            from infoctl.scenarios.finger.figures import confusion_figure

            confusion_figure(out["confusion"], out["names"], a.plot)
        if a.budget_plot:
            from infoctl.scenarios.finger.figures import budget_figure

            budget_figure(out["budget"], scopes, a.budget_plot)
        return 0
    if a.scenario is None or a.out is None:
        ap.error("scenario and --out are required (or --summary DIR)")
    sc = base.load(a.scenario)
    a.out.mkdir(parents=True, exist_ok=True)
    objects = a.objects or sc.names
    t0 = time.perf_counter()
    for seed in _seeds(a.seeds):
        for obj in objects:
            for ctl in a.controllers:
                f = a.out / f"{obj}_{ctl}_{seed}.npz"
                if f.exists():
                    continue
                t1 = time.perf_counter()
                ep = run_episode(sc, obj, ctl, seed=seed, max_gain=a.max_gain)
                arrs = episode_arrays(ep, sc)
                arrs["scenario"] = np.array(str(sc.path))
                arrs["max_gain"] = np.array(
                    sc.config["controllers"]["max_gain"] if a.max_gain is None else a.max_gain
                )
                tmp = f.with_suffix(".tmp.npz")
                np.savez_compressed(tmp, **arrs)
                tmp.replace(f)
                print(
                    f"{obj} {ctl} seed {seed}: {ep.recognized} ({ep.updates} updates, "
                    f"{time.perf_counter() - t1:.0f} s, total {time.perf_counter() - t0:.0f} s)",
                    flush=True,
                )
    return 0


if __name__ == "__main__":
    sys.exit(main())
