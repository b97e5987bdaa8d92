"""The recognition rate against the touch budget (infoctl.scenarios.finger.budget).

References: hand-made decision traces whose stops and answers per budget are worked out by hand;
McNemar's p from scipy's exact binomial test on the discordant counts; Wilson intervals from
scipy's ``binomtest(...).proportion_ci(method="wilson")``.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import binomtest

from infoctl.scenarios.finger.budget import budget_outcomes, budget_table, budget_text


def test_outcomes_by_hand():
    # true object 0; stable 2, margin 100. Touch 1: wrong; touches 2-3: right, margin 40 then 150:
    # the rule fires at touch 3. Touches 4-5 are after the stop (a full-length episode): ignored.
    tr = [(1, 20.0), (0, 40.0), (0, 150.0), (1, 30.0), (1, 500.0)]
    ans, sett, n = budget_outcomes(tr, 0, 2, 100.0, 6, prior_decision=1)
    assert n == 3
    assert ans == [False, True, True, True, True, True]
    assert sett == [False, False, True, True, True, True]
    # never settles (margins below 100): stops at the 3 stored touches; answers the last one after
    tr = [(0, 10.0), (0, 50.0), (1, 60.0)]
    ans, sett, n = budget_outcomes(tr, 0, 2, 100.0, 4, prior_decision=0)
    assert n == 3 and ans == [True, True, False, False] and sett == [False] * 4
    # settles on the wrong object at touch 2: the answer stays wrong for every larger budget
    ans, sett, n = budget_outcomes([(1, 10.0), (1, 200.0), (0, 900.0)], 0, 2, 100.0, 3, 1)
    assert n == 2 and ans == [False, False, False] and sett == [False] * 3
    # stopped before its first touch: the prior's decision at every budget
    ans, sett, n = budget_outcomes([], 0, 2, 100.0, 2, prior_decision=0)
    assert n == 0 and ans == [True, True] and sett == [False, False]
    with pytest.raises(ValueError, match="stable"):
        budget_outcomes([], 0, 0, 100.0, 2, 0)


def _ep(obj, seed, label, trace):
    return {"names": ["a", "b"], "object": obj, "seed": seed, "label": label, "trace": trace}


def test_table_rates_and_mcnemar():
    fast = [(0, 300.0), (0, 400.0)]  # a, settled at touch 2
    slow = [(0, 20.0), (0, 50.0), (0, 80.0), (0, 120.0)]  # a, right from touch 1, settled at touch 4
    wrong = [(1, 30.0), (1, 40.0), (0, 60.0), (0, 70.0)]  # a, right from touch 3, never settled
    eps = [_ep("a", s, "info", fast) for s in range(8)]
    eps += [_ep("a", s, "open-loop", slow if s < 5 else wrong) for s in range(8)]
    eps += [_ep("b", 0, "info", [(1, 500.0), (1, 600.0)]), _ep("b", 0, "open-loop", [(0, 5.0), (1, 10.0)])]
    t = budget_table(eps, prior_decision=0, stable=2, margin=100.0, n_max=4)
    ra = t["rates"]["a"]
    assert [v["correct"] for v in ra["info"]["answer"]] == [8, 8, 8, 8]
    assert [v["correct"] for v in ra["open-loop"]["answer"]] == [5, 5, 8, 8]
    assert [v["correct"] for v in ra["open-loop"]["settled"]] == [0, 0, 0, 5]
    assert [v["correct"] for v in ra["info"]["settled"]] == [0, 8, 8, 8]
    assert ra["open-loop"]["touches_to_stop"] == 4.0 and ra["info"]["touches_to_stop"] == 2.0
    # pooled: b's open-loop episode answers a after touch 1 (wrong), b after touch 2 (never settles)
    rall = t["rates"]["all"]["open-loop"]
    assert [v["correct"] for v in rall["answer"]] == [5, 6, 9, 9] and rall["answer"][0]["n"] == 9
    ci = binomtest(5, 9).proportion_ci(confidence_level=0.95, method="wilson")
    np.testing.assert_allclose(rall["answer"][0]["ci95"], (ci.low, ci.high), rtol=1e-9)
    (mc,) = [x for x in t["tests"] if x["scope"] == "a" and x["outcome"] == "settled"]
    # k = 2: info settled on 8 pairs, open-loop on none: 8 / 0 discordant
    k2 = mc["per_k"][1]
    assert (k2["pairs"], k2["a_only"], k2["b_only"]) == (8, 8, 0)
    assert k2["p"] == pytest.approx(binomtest(0, 8, 0.5).pvalue)
    k4 = mc["per_k"][3]
    assert (k4["a_only"], k4["b_only"]) == (3, 0) and k4["p"] == pytest.approx(binomtest(0, 3, 0.5).pvalue)
    (mp,) = [x for x in t["tests"] if x["scope"] == "all" and x["outcome"] == "answer"]
    assert [(v["a_only"], v["b_only"]) for v in mp["per_k"]] == [(4, 0), (3, 0), (0, 0), (0, 0)]
    assert mp["per_k"][2]["p"] == 1.0
    text = budget_text(t, ["all", "a", "missing"])
    assert "budget a settled open-loop: 1: 0/8" in text and "missing" not in text


def test_mean_rule_outcome_follows_the_stop():
    # thetas a = 0, b = 1 (1-D); means after updates 0..4: prior 0.6 (b), then 0.4 (a), 0.7 (b),
    # 0.2 (a), 0.9 (b). The likelihood rule settles at touch 3, so budgets >= 3 keep update 3's mean.
    e = _ep("a", 0, "info", [(0, 200.0), (0, 50.0), (0, 300.0), (1, 900.0)])
    e["means"] = np.array([[0.6], [0.4], [0.7], [0.2], [0.9]])
    e["thetas"] = np.array([[0.0], [1.0]])
    t = budget_table([e], prior_decision=0, stable=2, margin=100.0, n_max=5)
    r = t["rates"]["a"]["info"]
    assert [v["correct"] for v in r["mean"]] == [1, 0, 1, 1, 1]
    assert [v["correct"] for v in r["answer"]] == [1, 1, 1, 1, 1]
    assert [v["correct"] for v in r["settled"]] == [0, 0, 1, 1, 1]
