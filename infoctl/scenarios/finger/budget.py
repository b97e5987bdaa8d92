"""The recognition rate against the touch budget (``scripts/finger_study.py --summary DIR --budget``).

Active recognition is usually compared at a fixed number of touches k: how often is the object
recognised when the robot may touch it at most k times? On a stored episode this needs no re-run.
With the decision-based stopping rule (``[belief] stop = "decision"``, stable ``s``, margin ``m``)
an episode stops after ``n_stop`` touches, and a stopped episode is the prefix of the longer one
(same plans, same random stream), so the episode under a budget of k touches is its first
``min(k, n_stop)`` touches. Two outcomes per budget k = 1 .. n_max:

- **answer**: the likelihood decision (:class:`~infoctl.inference.database.RunningDecision`)
  after ``min(k, n_stop)`` touches is the true object: the decision the robot reports when it has
  to answer after at most k touches, settled or not;
- **settled**: the stopping rule has fired by touch k (``n_stop <= k``, its test true there) and
  the decision it stopped on is the true object: recognised *and* known to be, within k touches;
- **mean**: the paper's rule on the same touches, the object nearest to the belief mean after
  ``min(k, n_stop)`` updates (needs the episode's ``means`` and ``thetas``).

``n_stop`` is replayed from the decision trace (:func:`~infoctl.inference.database.settled`,
the live rule's own test), so episodes run to n_max and episodes run with the rule give the same
table. Per budget and controller: the rate with its Wilson 95 % interval, pooled over the objects
and per object, and McNemar's exact test against the info controller paired by (object, seed)
(pooled) or by seed (per object).
"""

from __future__ import annotations

import numpy as np

from ...evaluation.statistics import mcnemar_exact, wilson_interval
from ...inference.database import settled

__all__ = ["OUTCOMES", "budget_outcomes", "budget_table", "budget_text"]

#: The outcomes per budget (module docstring).
OUTCOMES = ("answer", "settled", "mean")


def budget_outcomes(
    trace: list[tuple[int, float]], true: int, stable: int, margin: float, n_max: int, prior_decision: int
) -> tuple[list[bool], list[bool], int]:
    """``(answer, settled_by, n_stop)`` of one episode for the budgets k = 1 .. n_max (module
    docstring): ``trace`` the decision and margin after each stored touch, ``true`` the object's
    index, ``prior_decision`` the decision before any touch (an episode that stopped before its
    first touch answers with it). ``n_stop`` is the replayed stop (the number of stored touches
    when the rule never fires)."""
    if stable < 1 or n_max < 1:
        raise ValueError(f"budget_outcomes: need stable >= 1 and n_max >= 1, got {stable}, {n_max}")
    decs = [d for d, _ in trace]
    n_fire = next(
        (k + 1 for k in range(len(decs)) if settled(decs[: k + 1], trace[k][1], stable, margin)),
        None,
    )
    n_stop = n_fire if n_fire is not None else len(decs)
    answer, settled_by = [], []
    for k in range(1, n_max + 1):
        n = min(k, n_stop)
        answer.append((decs[n - 1] if n > 0 else prior_decision) == true)
        settled_by.append(n_fire is not None and n_fire <= k and decs[n_fire - 1] == true)
    return answer, settled_by, n_stop


def _rates(outcomes: list[list[bool]], n_max: int) -> list[dict]:
    out = []
    for k in range(n_max):
        v = [o[k] for o in outcomes]
        c = int(sum(v))
        ci = wilson_interval(c, len(v)) or (0.0, 1.0)
        out.append({"k": k + 1, "n": len(v), "correct": c, "rate": c / len(v), "ci95": (ci[0], ci[1])})
    return out


def _mcnemar(a: dict, b: dict, n_max: int) -> list[dict]:
    common = sorted(set(a) & set(b))
    out = []
    for k in range(n_max):
        mc = mcnemar_exact([a[s][k] for s in common], [b[s][k] for s in common])
        out.append(
            {"k": k + 1, "pairs": len(common), "a_only": mc["only_first"], "b_only": mc["only_second"]}
            | {"p": mc["p_value"]}
        )
    return out


def budget_table(eps: list[dict], prior_decision: int, stable: int, margin: float, n_max: int) -> dict:
    """The budget table of episodes ``eps`` (dicts with ``names``, ``object``, ``seed``, ``label``
    and ``trace``, as :func:`~infoctl.scenarios.finger.study.summarise` builds them): per scope
    ("all" pooled over the objects, or an object's name) and controller label, the answer and
    settled rates per budget; per scope, baseline label and info label, McNemar per budget."""
    per: dict = {}
    for e in eps:
        true = e["names"].index(e["object"])
        ans, sett, n_stop = budget_outcomes(e["trace"], true, stable, margin, n_max, prior_decision)
        key = (e["object"], int(e["seed"]))
        mean = None
        if "means" in e:
            near = np.argmin(np.linalg.norm(e["means"][:, None, :] - e["thetas"][None], axis=-1), axis=1)
            mean = [bool(near[min(k, n_stop)] == true) for k in range(1, n_max + 1)]
        for scope in ("all", e["object"]):
            d = per.setdefault(scope, {}).setdefault(
                e["label"], {"answer": {}, "settled": {}, "mean": {}, "n_stop": []}
            )
            d["answer"][key], d["settled"][key] = ans, sett
            if mean is not None:
                d["mean"][key] = mean
            d["n_stop"].append(n_stop)
    rates: dict = {}
    tests: list[dict] = []
    for scope, by_label in per.items():
        for lab, d in sorted(by_label.items()):
            rates.setdefault(scope, {})[lab] = {
                o: _rates(list(d[o].values()), n_max) for o in OUTCOMES if d[o]
            } | {"touches_to_stop": float(np.mean(d["n_stop"]))}
        for il in (lab for lab in sorted(by_label) if lab.startswith("info")):
            for lab in sorted(by_label):
                if lab == il:
                    continue
                for outcome in OUTCOMES:
                    a, b = by_label[il][outcome], by_label[lab][outcome]
                    if set(a) & set(b):
                        tests.append(
                            {
                                "scope": scope,
                                "outcome": outcome,
                                "a": il,
                                "b": lab,
                                "per_k": _mcnemar(a, b, n_max),
                            }
                        )
    return {"stable": stable, "margin": margin, "n_max": n_max, "rates": rates, "tests": tests}


def budget_text(table: dict, scopes: list[str]) -> str:
    """The table's lines for the scopes ``scopes`` ("all" and object names): per scope, outcome and
    label the rate at k = 1 .. n_max with its interval, then per baseline McNemar's p per k."""
    n_max = table["n_max"]
    lines = [
        f"recognition against the touch budget k (stop = decision, stable {table['stable']}, "
        f"margin {table['margin']:g}; answer: the decision after min(k, n_stop) touches; settled: "
        "the rule fired by touch k on the true object; mean: the nearest object to the belief mean "
        "after min(k, n_stop) updates); rate [Wilson 95 %] per k = 1 .. "
        f"{n_max}; McNemar exact p against info per k, paired by (object, seed) / seed"
    ]
    for scope in scopes:
        if scope not in table["rates"]:
            continue
        for outcome in OUTCOMES:
            for lab, r in table["rates"][scope].items():
                if outcome not in r:
                    continue
                cells = "  ".join(
                    f"{v['k']}: {v['correct']}/{v['n']} [{v['ci95'][0]:.2f}, {v['ci95'][1]:.2f}]"
                    for v in r[outcome]
                )
                lines.append(f"budget {scope} {outcome} {lab}: {cells}")
            for t in table["tests"]:
                if t["scope"] == scope and t["outcome"] == outcome:
                    cells = "  ".join(
                        f"{v['k']}: {v['a_only']}/{v['b_only']} p={v['p']:.2g}" for v in t["per_k"]
                    )
                    lines.append(
                        f"budget {scope} {outcome} McNemar {t['a']} vs {t['b']} ({t['per_k'][0]['pairs']} pairs): {cells}"
                    )
    return "\n".join(lines)
