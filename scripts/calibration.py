"""Calibration, recognition, interaction time and energy of evaluated episodes, per object and controller.

Usage: ``python scripts/calibration.py EVAL.json [EVAL.json ...]`` (files of ``infoctl evaluate
--json``). For each final belief N(mu, Sigma) and the true theta of its object, the squared
Mahalanobis distance ``d2 = (theta - mu)^T Sigma^{-1} (theta - mu)`` (Cholesky solve): the belief's
95 % region holds theta when ``d2 <= chi2_dtheta(0.95)`` (1.96^2 in 1-D); NEES is the mean of d2
(dtheta for a calibrated belief).
"""

from __future__ import annotations

import json
import sys

import numpy as np
from scipy.linalg import cho_solve, cholesky
from scipy.stats import chi2

import infoctl


def interaction_time(sc, e: dict) -> float:
    """The episode's ``interaction_time_s``; for files written before the field: updates x T x dt."""
    return float(e.get("interaction_time_s", e["updates"] * sc.horizon * sc.dt))


def rows(paths: list[str]) -> list[dict]:
    episodes, scenarios = [], {}
    for p in paths:
        data = json.loads(open(p).read())
        sc_path = data["scenario"]
        if sc_path not in scenarios:
            scenarios[sc_path] = infoctl.load_scenario(sc_path)
        episodes += [(scenarios[sc_path], e) for e in data["episodes"]]
    groups: dict = {}
    for sc, e in episodes:
        label = e["controller"] if e["r"] is None else f"{e['controller']} r={e['r']:g}"
        groups.setdefault((e["object"], label), []).append((sc, e))
    out = []
    for (obj, label), es in groups.items():
        d2 = []
        for sc, e in es:
            theta = sc.thetas[sc.names.index(obj)]
            mu, S = np.array(e["belief"][-1]["mean"]), np.array(e["belief"][-1]["cov"])
            d = theta - mu
            d2.append(float(d @ cho_solve((cholesky(S, lower=True), True), d)))
        dt = len(es[0][0].thetas[0])
        d2 = np.array(d2)
        out.append(
            {
                "object": obj,
                "controller": label,
                "episodes": len(es),
                "seeds": sorted(e["seed"] for _, e in es),
                "recognition_rate": float(np.mean([e["correct"] for _, e in es])),
                "interaction_time_s_mean": float(np.mean([interaction_time(sc, e) for sc, e in es])),
                "energy_mean": float(np.mean([e["energy"]["total"] for _, e in es])),
                "coverage_95": float(np.mean(d2 <= chi2.ppf(0.95, dt))),
                "nees_mean": float(np.mean(d2)),
                "nees_max": float(np.max(d2)),
                "step_compute_s_median": (
                    float(np.median([e["step_compute_s"]["median"] for _, e in es]))
                    if "step_compute_s" in es[0][1]
                    else None
                ),
            }
        )
    return out


def main(argv: list[str]) -> int:
    rs = rows(argv)
    head = f"{'object':<10}{'controller':<20}{'n':>3}{'rate':>6}{'time s':>8}{'energy':>9}{'cov95':>7}{'NEES':>9}{'NEESmax':>9}{'step ms':>9}"
    print(head)
    for r in rs:
        step = "-" if r["step_compute_s_median"] is None else f"{1e3 * r['step_compute_s_median']:.1f}"
        print(
            f"{r['object']:<10}{r['controller']:<20}{r['episodes']:>3}{r['recognition_rate']:>6.2f}"
            f"{r['interaction_time_s_mean']:>8.2f}{r['energy_mean']:>9.3g}{r['coverage_95']:>7.2f}"
            f"{r['nees_mean']:>9.3g}{r['nees_max']:>9.3g}{step:>9}"
        )
    by: dict = {}
    for r in rs:
        by.setdefault(r["controller"], []).append(r)
    for c, rr in by.items():
        n = sum(r["episodes"] for r in rr)
        cov = sum(r["coverage_95"] * r["episodes"] for r in rr) / n
        print(f"overall {c}: {n} episodes, coverage {cov:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
