"""The finger study's McNemar test pooled over the objects (infoctl.scenarios.finger.study).

Reference: scipy's exact two-sided binomial test of the discordant pairs, ``binomtest(k, m, 0.5)``,
and rates counted by hand on hand-made episodes.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import binomtest

from infoctl.scenarios.finger.study import summarise

NAMES = np.array(["a", "b", "c"])
THETAS = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])


def _episode(path, obj, ctl, seed, recognized):
    mean = THETAS[list(NAMES).index(recognized)]
    np.savez(
        path / f"{obj}_{ctl}_{seed}.npz",
        object=np.array(obj), controller=np.array(ctl), seed=np.array(seed),
        recognized=np.array(recognized), correct=np.array(recognized == obj), stop_reason=np.array(""),
        names=NAMES, thetas=THETAS, means=np.array([[0.5, 0.5], mean]),
        covs=np.array([np.eye(2), 0.01 * np.eye(2)]),
        xs=np.zeros((1, 3, 4)), ys=np.zeros((1, 3, 3)), us=np.zeros((1, 2, 2)),
        planned_gain=np.array([1.0]), executed_gain=np.array([1.0]), energy=np.array([0.5]),
        status=np.array(["converged"]), iterations=np.array([3]), max_gain=np.array(0.0),
    )  # fmt: skip


def test_pooled_mcnemar_pairs_by_object_and_seed(tmp_path):
    # info right on all 9 (object, seed) pairs; open-loop wrong on 7 of them (two per object on a
    # and b, three on c); one extra open-loop episode (seed 3) has no info partner and is not paired
    wrong = {"a": "b", "b": "c", "c": "a"}
    for obj in "abc":
        for seed in range(3):
            _episode(tmp_path, obj, "info", seed, obj)
            bad = seed < (3 if obj == "c" else 2)
            _episode(tmp_path, obj, "open-loop", seed, wrong[obj] if bad else obj)
    _episode(tmp_path, "a", "open-loop", 3, "a")
    out = summarise(tmp_path)
    (t,) = [t for t in out["pooled_tests"] if t["b"] == "open-loop"]
    assert (t["pairs"], t["a_only"], t["b_only"]) == (9, 7, 0)
    assert t["a_rate"] == 1.0 and t["b_rate"] == pytest.approx(2 / 9)
    assert t["p"] == pytest.approx(binomtest(0, 7, 0.5).pvalue, rel=1e-12)
    # no single object reaches p < 0.05 (3 pairs each), the pooled test does
    per_object = [x["p"] for x in out["tests"] if x["b"] == "open-loop"]
    assert min(per_object) > 0.05 and t["p"] < 0.05
    assert "pooled over objects" in out["text"]
