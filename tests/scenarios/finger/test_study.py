"""The finger study's statistics (infoctl.scenarios.finger.study).

References: Wilson intervals from scipy's ``binomtest(...).proportion_ci(method="wilson")``; the
calibration, rates and margins of two hand-made episodes worked out by hand.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import binomtest

from infoctl.scenarios.finger.study import CHI2_95_2D, margins, summarise, wilson


@pytest.mark.parametrize("k,n", [(0, 10), (3, 10), (10, 10), (19, 20)])
def test_wilson_matches_scipy(k, n):
    ci = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    np.testing.assert_allclose(wilson(k, n), (ci.low, ci.high), rtol=1e-9, atol=1e-12)


def _episode(path, obj, seed, mean, cov, recognized):
    names = np.array(["a", "b", "c"])
    thetas = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    np.savez(
        path / f"{obj}_info_{seed}.npz",
        object=np.array(obj), controller=np.array("info"), seed=np.array(seed),
        recognized=np.array(recognized), correct=np.array(recognized == obj), stop_reason=np.array(""),
        names=names, thetas=thetas, means=np.array([[0.5, 0.5], mean]), covs=np.array([np.eye(2), cov]),
        xs=np.zeros((1, 3, 4)), ys=np.zeros((1, 3, 3)), us=np.zeros((1, 2, 2)),
        planned_gain=np.array([7.0]), executed_gain=np.array([5.0]), energy=np.array([0.25]),
        status=np.array(["converged"]), iterations=np.array([3]), max_gain=np.array(5.0),
    )  # fmt: skip


def test_summary_rates_calibration_and_margins(tmp_path):
    # seed 0: mean 0.1 from a's theta with std 0.1: d^2 = 1 < 5.99, inside; seed 1: std 0.01, d^2 = 100
    _episode(tmp_path, "a", 0, [0.1, 0.0], 0.01 * np.eye(2), "a")
    _episode(tmp_path, "a", 1, [0.6, 0.0], 1e-4 * np.eye(2), "b")
    out = summarise(tmp_path)
    (row,) = out["rows"]
    assert row["controller"] == "info max_gain=5" and row["n"] == 2 and row["rate_mean_rule"] == 0.5
    assert row["calibration"] == 0.5 and row["wrong_seeds"] == [1]
    assert row["planned_gain_median"] == 7.0 and row["executed_gain_median"] == 5.0
    assert row["energy"] == 0.25
    assert out["confusion"]["info max_gain=5 (mean rule)"][0] == [1, 1, 0]
    # margins: seed 0: distances a 0.1, b 0.9, c sqrt(1.01): (0.9 - 0.1) / 2 = 0.4; seed 1: (0.4 - 0.6) / 2
    np.testing.assert_allclose(row["mean_rule_margin"], [0.4, -0.1], atol=1e-4)
    assert CHI2_95_2D == pytest.approx(5.991464547107979)
    e = {
        "names": ["a", "b"],
        "object": "b",
        "thetas": np.eye(2),
        "means": [np.array([0.0, 1.0])],
        "ell": np.array([-3.0, -1.0]),
    }
    assert margins(e)[1] == 2.0
