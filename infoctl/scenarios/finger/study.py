"""Episode arrays and their summary for the finger's evaluation studies (``scripts/finger_study.py``).

Per group (object, controller, gain bound): the recognition rate with its Wilson 95 % interval,
the calibration (the fraction of episodes whose final 95 % region
``(theta - mu)^T Sigma^{-1} (theta - mu) <= chi2_d(0.95)`` holds the true theta; 5.991 for d = 2), the
energy, and the gains: per plan the largest planned ``max |L_t|`` and the largest executed one
(after ``[controllers] max_gain``, :mod:`infoctl.gain_bound`). The rates against the size of the
database (``subset_rates``) re-decide the same episodes among the first k objects. ``stop_rules``
replays the decision-based stopping rule (``[belief] stop = "decision"``) on the episodes: where it
would have stopped each one and what it would have decided there. An episode stopped by the rule is
the prefix of the longer one (same plans, same random stream), so the replay on full-length episodes
is what the rule does when it runs.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.stats import chi2

from ...evaluation.statistics import mcnemar_exact, sign_flip_test, wilson_interval
from ...inference.database import RunningDecision, decide_by_likelihood, settled
from .budget import budget_table, budget_text

__all__ = [
    "margins",
    "episode_arrays",
    "load_episodes",
    "wilson",
    "summarise",
    "CHI2_95_2D",
    "chi2_95",
    "subset_rates",
    "decision_trace",
    "stop_rules",
]

#: chi-square quantile, 2 degrees of freedom, 0.95: -2 log(0.05).
CHI2_95_2D = float(-2.0 * np.log(0.05))


def chi2_95(d: int) -> float:
    """The chi-square quantile with ``d`` degrees of freedom at 0.95 (``CHI2_95_2D`` for d = 2)."""
    return CHI2_95_2D if d == 2 else float(chi2.ppf(0.95, d))


def episode_arrays(ep, sc) -> dict[str, np.ndarray]:
    """The arrays of an :class:`~infoctl.recognition.Episode` on scenario ``sc`` (see the script)."""
    recs = ep.records
    return {
        "object": np.array(ep.object),
        "controller": np.array(ep.controller),
        "seed": np.array(ep.seed),
        "recognized": np.array(ep.recognized),
        "correct": np.array(bool(ep.correct)),
        "stop_reason": np.array(ep.stop_reason),
        "names": np.array(sc.names),
        "thetas": np.asarray(sc.thetas, float),
        "means": np.array([b.mean for b in ep.beliefs]),
        "covs": np.array([b.cov for b in ep.beliefs]),
        "xs": np.array([r.xs for r in recs]),
        "ys": np.array([r.ys for r in recs]),
        "us": np.array([r.us for r in recs]),
        "planned_gain": np.array([np.abs(r.plan_K).max() if r.plan_K is not None else 0.0 for r in recs]),
        "executed_gain": np.array([r.max_abs_gain for r in recs]),
        "energy": np.array([r.energy for r in recs]),
        "status": np.array([r.status for r in recs]),
        "iterations": np.array([r.iterations for r in recs]),
    }


def load_episodes(d: Path) -> list[dict]:
    out = []
    for f in sorted(Path(d).glob("*_*_*.npz")):
        if f.name.endswith(".tmp.npz"):
            continue
        with np.load(f, allow_pickle=False) as z:
            e = {k: z[k] for k in z.files}
        for k in ("object", "controller", "recognized", "stop_reason", "scenario"):
            if k in e:
                e[k] = str(e[k])
        e["names"] = [str(s) for s in e["names"]]
        e["file"] = f.name
        out.append(e)
    return out


def wilson(k: int, n: int) -> tuple[float, float]:
    """Wilson score 95 % interval of k / n (:func:`infoctl.evaluation.statistics.wilson_interval`;
    [0, 1] for n = 0)."""
    ci = wilson_interval(k, n)
    return (0.0, 1.0) if ci is None else (float(ci[0]), float(ci[1]))


def _in_region(e: dict) -> bool:
    theta = e["thetas"][e["names"].index(e["object"])]
    d = theta - e["means"][-1]
    L = np.linalg.cholesky(e["covs"][-1])
    w = np.linalg.solve(L, d)
    return bool(w @ w <= chi2_95(d.size))


def _nearest(mu: np.ndarray, thetas: np.ndarray) -> int:
    return int(np.argmin(np.linalg.norm(thetas - mu, axis=1)))


def margins(e: dict) -> tuple[float, float]:
    """Signed decision margins of an episode: the mean rule's distance of the final mean from the
    boundary of the true object's cell (half the difference of the distances to the nearest other
    object and to the true one; < 0: wrong), and the likelihood rule's log-likelihood of the true
    object over the best other one (nats; NaN without ``e["ell"]``)."""
    true = e["names"].index(e["object"])
    d = np.linalg.norm(e["thetas"] - e["means"][-1], axis=1)
    m_mean = 0.5 * (np.delete(d, true).min() - d[true])
    if "ell" not in e:
        return float(m_mean), float("nan")
    return float(m_mean), float(e["ell"][true] - np.delete(e["ell"], true).max())


def subset_rates(eps: list[dict], sizes: tuple[int, ...], rule: str = "mean") -> dict:
    """Rate per controller label when the database is the first k objects (k in ``sizes``): the
    episodes on those k objects, decided among the k by the nearest to the final mean (``rule``
    "mean") or by the largest likelihood ("likelihood", needs ``e["ell"]``)."""
    out: dict = {}
    for e in eps:
        lab = e["label"]
        for k in sizes:
            if e["names"].index(e["object"]) >= k:
                continue
            i = _nearest(e["means"][-1], e["thetas"][:k]) if rule == "mean" else int(np.argmax(e["ell"][:k]))
            out.setdefault(lab, {}).setdefault(k, []).append(e["names"][i] == e["object"])
    return {
        lab: {
            k: {"n": len(v), "rate": float(np.mean(v)), "ci95": wilson(int(np.sum(v)), len(v))}
            for k, v in d.items()
        }
        for lab, d in out.items()
    }


def decision_trace(e: dict, sc) -> list[tuple[int, float]]:
    """The likelihood decision and its margin (nats) after each touch of episode ``e``
    (:class:`~infoctl.inference.database.RunningDecision` from the scenario's prior)."""
    b = sc.prior()
    run = RunningDecision(sc.decision_gp, e["thetas"], b.mean, b.cov)
    out = []
    for xs, ys in zip(e["xs"], e["ys"], strict=True):
        run.add(xs, ys)
        out.append((run.decision, run.margin))
    return out


def stop_rules(eps: list[dict], sc, rules) -> list[dict]:
    """Per rule ``(stable, margin)`` and controller label: the replayed stop (touches and decision,
    :func:`~infoctl.inference.database.settled`) against every touch of the episode: rate, Wilson
    interval, mean touches, the episodes whose decision the rule changes, and per object."""
    for e in eps:
        if "trace" not in e:
            e["trace"] = decision_trace(e, sc)
    out = []
    for stable, margin in rules:
        by: dict = {}
        for e in eps:
            true = e["names"].index(e["object"])
            decs = [dk for dk, _ in e["trace"]]
            if not decs:  # stopped before its first touch (a plan that was not finite)
                continue
            n = next(
                (k + 1 for k in range(len(decs)) if settled(decs[: k + 1], e["trace"][k][1], stable, margin)),
                len(decs),
            )
            by.setdefault(e["label"], []).append((e, n, decs[n - 1] == true, decs[-1] == true))
        for lab, rows in sorted(by.items()):
            k = sum(r[2] for r in rows)
            per_obj: dict = {}
            for e, n, ok, _ in rows:
                per_obj.setdefault(e["object"], []).append((ok, n))
            out.append(
                {
                    "stable": stable,
                    "margin": margin,
                    "label": lab,
                    "n": len(rows),
                    "correct": int(k),
                    "ci95": wilson(int(k), len(rows)),
                    "correct_all_touches": int(sum(r[3] for r in rows)),
                    "touches": float(np.mean([r[1] for r in rows])),
                    "touches_all": float(np.mean([len(r[0]["trace"]) for r in rows])),
                    "changed": sorted(
                        f"{e['object']}/{int(e['seed'])}" for e, _, ok, ok_all in rows if ok != ok_all
                    ),
                    "per_object": {
                        o: {
                            "n": len(v),
                            "correct": int(sum(a for a, _ in v)),
                            "touches": float(np.mean([t for _, t in v])),
                        }
                        for o, v in per_obj.items()
                    },
                }
            )
    return out


def summarise(d: Path, sc=None, stop_settings=(), budget_scopes=None) -> dict:
    """Rates, intervals, calibration, gains and energy per (object, controller label) of the
    episodes in directory ``d``; the confusion matrix per label; exact McNemar tests of info
    against every other label per object (paired by seed) and pooled over the objects (paired by
    object and seed). With ``budget_scopes`` (a list of "all" and object names; needs ``sc``) also
    the recognition rate against the touch budget (:mod:`infoctl.scenarios.finger.budget`) under
    the scenario's ``[belief]`` stop_stable, stop_margin and n_max, printed for those scopes."""
    eps = load_episodes(d)
    if not eps:
        raise ValueError(f"{d}: no episodes")
    for e in eps:
        true = e["names"].index(e["object"])
        e["mean_correct"] = _nearest(e["means"][-1], e["thetas"]) == true
        if sc is not None:
            b = sc.prior()
            _, e["ell"] = decide_by_likelihood(
                sc.decision_gp, zip(e["xs"], e["ys"], strict=True), e["thetas"], b.mean, b.cov
            )
            e["lik_correct"] = int(np.argmax(e["ell"])) == true
    for e in eps:
        mg = float(e.get("max_gain", 0.0))
        e["label"] = e["controller"] + (f" max_gain={mg:g}" if e["controller"] == "info" and mg > 0 else "")
    names = eps[0]["names"]
    rows = []
    groups: dict = {}
    for e in eps:
        groups.setdefault((e["object"], e["label"]), []).append(e)
    for (obj, lab), es in sorted(groups.items(), key=lambda kv: (names.index(kv[0][0]), kv[0][1])):
        k = int(sum(bool(e["correct"]) for e in es))
        km = int(sum(bool(e["mean_correct"]) for e in es))
        kl = int(sum(bool(e.get("lik_correct", False)) for e in es))
        pg = np.concatenate([e["planned_gain"] for e in es])
        xg = np.concatenate([e["executed_gain"] for e in es])
        rows.append(
            {
                "object": obj,
                "controller": lab,
                "n": len(es),
                "correct": k,
                "rate": k / len(es),
                "ci95": wilson(k, len(es)),
                "rate_mean_rule": km / len(es),
                "ci95_mean_rule": wilson(km, len(es)),
                "rate_likelihood_rule": kl / len(es) if sc is not None else None,
                "ci95_likelihood_rule": wilson(kl, len(es)) if sc is not None else None,
                "wrong_seeds_likelihood_rule": sorted(
                    int(e["seed"]) for e in es if not e.get("lik_correct", True)
                ),
                "calibration": float(np.mean([_in_region(e) for e in es])),
                "updates": float(np.mean([len(e["energy"]) for e in es])),
                "energy": float(np.mean([e["energy"].sum() for e in es])),
                "planned_gain_median": float(np.median(pg)) if pg.size else 0.0,
                "planned_gain_max": float(pg.max()) if pg.size else 0.0,
                "executed_gain_median": float(np.median(xg)) if xg.size else 0.0,
                "executed_gain_max": float(xg.max()) if xg.size else 0.0,
                "mean_rule_margin": [round(margins(e)[0], 4) for e in es],
                "likelihood_rule_margin_nats": [round(margins(e)[1], 1) for e in es],
                "final_std": float(np.mean([np.sqrt(np.diag(e["covs"][-1])).mean() for e in es])),
                "seeds": sorted(int(e["seed"]) for e in es),
                "wrong_seeds": sorted(int(e["seed"]) for e in es if not bool(e["correct"])),
            }
        )
    labels = sorted({e["label"] for e in eps})
    confusion = {}
    for lab in labels:
        C = np.zeros((len(names), len(names)), int)
        for e in eps:
            if e["label"] == lab:
                C[names.index(e["object"]), _nearest(e["means"][-1], e["thetas"])] += 1
        confusion[lab + " (mean rule)"] = C.tolist()
    tests = []
    info_labels = [lab for lab in labels if lab.startswith("info")]
    rules = [("mean rule", "mean_correct")] + ([("likelihood rule", "lik_correct")] if sc is not None else [])
    for rule, key in rules:
        for il in info_labels:
            for lab in labels:
                if lab == il:
                    continue
                for obj in names:
                    a = {int(e["seed"]): bool(e[key]) for e in groups.get((obj, il), [])}
                    b = {int(e["seed"]): bool(e[key]) for e in groups.get((obj, lab), [])}
                    common = sorted(set(a) & set(b))
                    if not common:
                        continue
                    mc = mcnemar_exact([a[s] for s in common], [b[s] for s in common])
                    n10, n01, p = mc["only_first"], mc["only_second"], mc["p_value"]
                    tests.append(
                        {"rule": rule, "object": obj, "a": il, "b": lab, "pairs": len(common)}
                        | {"a_only": n10, "b_only": n01, "p": p}
                    )
    # pooled over the objects: every (object, seed) pair that both labels ran, one McNemar test
    # per rule (the per-object tests above have too few pairs to be significant at 3-5 seeds)
    pooled = []
    for rule, key in rules:
        for il in info_labels:
            for lab in labels:
                if lab == il:
                    continue
                a = {(e["object"], int(e["seed"])): bool(e[key]) for e in eps if e["label"] == il}
                b = {(e["object"], int(e["seed"])): bool(e[key]) for e in eps if e["label"] == lab}
                common = sorted(set(a) & set(b))
                if not common:
                    continue
                mc = mcnemar_exact([a[s] for s in common], [b[s] for s in common])
                pooled.append(
                    {"rule": rule, "a": il, "b": lab, "pairs": len(common)}
                    | {"a_rate": float(np.mean([a[s] for s in common]))}
                    | {"b_rate": float(np.mean([b[s] for s in common]))}
                    | {"a_only": mc["only_first"], "b_only": mc["only_second"], "p": mc["p_value"]}
                )
    # energy per episode, paired by (object, seed), of every label against each info label
    energy_tests = []
    for il in info_labels:
        ea = {(e["object"], int(e["seed"])): float(e["energy"].sum()) for e in eps if e["label"] == il}
        for lab in labels:
            if lab == il:
                continue
            eb = {(e["object"], int(e["seed"])): float(e["energy"].sum()) for e in eps if e["label"] == lab}
            common = sorted(set(ea) & set(eb))
            if len(common) < 2:
                continue
            xa, xb = [ea[s] for s in common], [eb[s] for s in common]
            energy_tests.append(
                {"a": il, "b": lab, "pairs": len(common), "a_mean": float(np.mean(xa))}
                | {"b_mean": float(np.mean(xb)), "b_lower": int(np.sum(np.array(xb) < np.array(xa)))}
                | {"p": sign_flip_test(xa, xb)["p_value"]}
            )
    if sc is not None:
        for lab in labels:
            C = np.zeros((len(names), len(names)), int)
            for e in eps:
                if e["label"] == lab:
                    C[names.index(e["object"]), int(np.argmax(e["ell"]))] += 1
            confusion[lab + " (likelihood rule)"] = C.tolist()
    sizes = tuple(k for k in (4, 6, 8, 10) if k <= len(names))
    subsets = subset_rates(eps, sizes) if len(names) > 4 else {}
    subsets_lik = subset_rates(eps, sizes, "likelihood") if len(names) > 4 and sc is not None else {}
    lines = [
        f"{'object':<11}{'controller':<22}{'n':>3}{'mean rule':>10}  {'95% CI':<13}{'lik. rule':>9}  {'95% CI':<13}"
        f"{'calib':>6}{'upd':>5}{'energy':>8}{'gain med':>9}{'max':>7}{'exec med':>9}{'max':>6}  wrong seeds (mean, lik.)"
    ]
    for r in rows:
        lo, hi = r["ci95_mean_rule"]
        lk = r["rate_likelihood_rule"]
        llo, lhi = r["ci95_likelihood_rule"] or (0.0, 1.0)
        wrong_mean = (
            [s for s in r["seeds"] if s in r["wrong_seeds"]] if r["rate"] == r["rate_mean_rule"] else "?"
        )
        lines.append(
            f"{r['object']:<11}{r['controller']:<22}{r['n']:>3}{r['rate_mean_rule']:>10.2f}  [{lo:.2f}, {hi:.2f}]  "
            f"{'-' if lk is None else f'{lk:.2f}':>9}  [{llo:.2f}, {lhi:.2f}]  "
            f"{r['calibration']:>6.2f}{r['updates']:>5.1f}{r['energy']:>8.3f}{r['planned_gain_median']:>9.1f}"
            f"{r['planned_gain_max']:>7.0f}{r['executed_gain_median']:>9.1f}{r['executed_gain_max']:>6.0f}  "
            f"{wrong_mean}, {r['wrong_seeds_likelihood_rule']}"
        )
    for lab in labels:
        es = [e for e in eps if e["label"] == lab]
        k = int(sum(bool(e["correct"]) for e in es))
        lo, hi = wilson(k, len(es))
        pg = np.concatenate([e["planned_gain"] for e in es])
        xg = np.concatenate([e["executed_gain"] for e in es])
        lines.append(
            f"all        {lab:<22}{len(es):>3}{k / len(es):>6.2f}  [{lo:.2f}, {hi:.2f}]  "
            f"calibration {np.mean([_in_region(e) for e in es]):.2f}, energy {np.mean([e['energy'].sum() for e in es]):.3f}, "
            f"gain per plan median {np.median(pg):.1f} max {pg.max():.0f} (executed median {np.median(xg):.1f} "
            f"max {xg.max():.1f}), {np.mean([len(e['energy']) for e in es]):.2f} touches, "
            f"{int(sum(bool(e.get('lik_correct', False)) for e in es))} by the likelihood rule"
        )
    for t in tests:
        if t["a_only"] + t["b_only"]:
            lines.append(
                f"McNemar ({t['rule']}) {t['object']}: {t['a']} vs {t['b']}: {t['pairs']} pairs, "
                f"{t['a_only']} only {t['a']}, {t['b_only']} only {t['b']}, p = {t['p']:.3g}"
            )
    for t in pooled:
        lines.append(
            f"McNemar ({t['rule']}) pooled over objects: {t['a']} {t['a_rate']:.2f} vs {t['b']} {t['b_rate']:.2f} "
            f"on {t['pairs']} (object, seed) pairs, {t['a_only']} only {t['a']}, {t['b_only']} only {t['b']}, "
            f"p = {t['p']:.3g}"
        )
    for t in energy_tests:
        lines.append(
            f"energy per episode, paired by (object, seed): {t['a']} {t['a_mean']:.3f} vs {t['b']} {t['b_mean']:.3f} "
            f"({t['b_mean'] / t['a_mean']:.2f}x) on {t['pairs']} pairs, {t['b']} lower in {t['b_lower']}, "
            f"sign-flip p = {t['p']:.3g}"
        )
    for r in rows:
        lines.append(
            f"margins {r['object']} {r['controller']}: mean rule (theta units) {r['mean_rule_margin']}, "
            f"likelihood rule (nats) {r['likelihood_rule_margin_nats']}"
        )
    for rule, ss in (("mean rule", subsets), ("likelihood rule", subsets_lik)):
        for lab, dd in ss.items():
            lines.append(
                f"objects vs rate ({rule}), {lab}: "
                + ", ".join(
                    f"{k}: {v['rate']:.2f} [{v['ci95'][0]:.2f}, {v['ci95'][1]:.2f}] (n={v['n']})"
                    for k, v in dd.items()
                )
            )
    stops = stop_rules(eps, sc, stop_settings) if sc is not None and stop_settings else []
    for r in stops:
        lo, hi = r["ci95"]
        lines.append(
            f"stop = decision (stable {r['stable']}, margin {r['margin']:g}), {r['label']}: {r['correct']} of {r['n']} "
            f"[{lo:.2f}, {hi:.2f}] in {r['touches']:.2f} touches on average; every touch: {r['correct_all_touches']} "
            f"of {r['n']} in {r['touches_all']:.2f}; decision changed: {r['changed'] or 'none'}"
        )
    budget = None
    if budget_scopes is not None:
        if sc is None:
            raise ValueError("the touch-budget table needs the scenario (its GP scores the touches)")
        for e in eps:
            if "trace" not in e:
                e["trace"] = decision_trace(e, sc)
        bel = sc.config["belief"]
        b = sc.prior()
        prior_decision = RunningDecision(sc.decision_gp, eps[0]["thetas"], b.mean, b.cov).decision
        budget = budget_table(
            eps, prior_decision, int(bel["stop_stable"]), float(bel["stop_margin"]), int(bel["n_max"])
        )
        lines.append(budget_text(budget, list(budget_scopes)))
    return {
        "rows": rows,
        "stop_rules": stops,
        "budget": budget,
        "confusion": confusion,
        "names": names,
        "tests": tests,
        "pooled_tests": pooled,
        "energy_tests": energy_tests,
        "subsets": subsets,
        "subsets_likelihood": subsets_lik,
        "text": "\n".join(lines),
    }
