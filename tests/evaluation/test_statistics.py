"""infoctl.evaluation.statistics against independent computations: scipy's binomtest (Wilson),
t.interval and ttest_rel, permutation_test (sign flips), the binomial sum enumerated with
math.comb (McNemar), and Monte Carlo draws from the belief (NEES and its 95 % region)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from infoctl.evaluation.statistics import (
    mcnemar_exact,
    mean_interval,
    nees,
    paired_t_test,
    region95,
    sign_flip_test,
    wilson_interval,
)


@pytest.mark.parametrize("k,n", [(0, 1), (0, 10), (3, 10), (10, 10), (7, 9), (50, 137)])
def test_wilson_matches_scipy(k, n):
    ci = stats.binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    assert wilson_interval(k, n) == pytest.approx((ci.low, ci.high), abs=1e-12)


def test_wilson_edge_cases():
    assert wilson_interval(0, 0) is None
    with pytest.raises(ValueError, match="k <= n"):
        wilson_interval(4, 3)


def test_mean_interval_matches_scipy_t():
    x = np.random.default_rng(0).normal(3.0, 2.0, 11)
    m, (lo, hi) = mean_interval(x)
    ref = stats.t.interval(0.95, x.size - 1, loc=x.mean(), scale=stats.sem(x))
    assert m == pytest.approx(x.mean()) and (lo, hi) == pytest.approx(ref, rel=1e-12)
    assert mean_interval([2.0]) == (2.0, None)
    assert mean_interval([None, float("nan")]) == (None, None)


def test_mean_interval_covers_the_mean_95_percent_of_the_time():
    rng = np.random.default_rng(1)
    hits = 0
    for _ in range(2000):
        m, (lo, hi) = mean_interval(rng.normal(2.0, 3.0, 8))
        hits += lo <= 2.0 <= hi
    # Normal data: exact 95 % coverage; 2000 draws give a binomial std of 0.005.
    assert hits / 2000 == pytest.approx(0.95, abs=0.015)


def _mcnemar_by_enumeration(b, c):
    m = b + c
    if m == 0:
        return 1.0
    pk = [math.comb(m, i) / 2**m for i in range(m + 1)]
    obs = pk[b]
    return min(1.0, sum(p for p in pk if p <= obs * (1 + 1e-12)))


@pytest.mark.parametrize("b,c", [(0, 0), (0, 5), (5, 0), (3, 7), (1, 1), (12, 4), (9, 10)])
def test_mcnemar_exact_against_enumeration_and_scipy(b, c):
    a = [True] * b + [False] * c + [True] * 4 + [False] * 3
    bb = [False] * b + [True] * c + [True] * 4 + [False] * 3
    r = mcnemar_exact(a, bb)
    assert (r["only_first"], r["only_second"], r["pairs"]) == (b, c, b + c + 7)
    assert r["p_value"] == pytest.approx(_mcnemar_by_enumeration(b, c), rel=1e-12)
    if b + c:
        assert r["p_value"] == pytest.approx(stats.binomtest(b, b + c, 0.5).pvalue, rel=1e-12)


def test_paired_t_matches_scipy():
    rng = np.random.default_rng(2)
    x = rng.normal(5, 1, 9)
    y = x + rng.normal(0.4, 0.5, 9)
    r = paired_t_test(x, y)
    ref = stats.ttest_rel(x, y)
    assert r["t"] == pytest.approx(ref.statistic, rel=1e-12)
    assert r["p_value"] == pytest.approx(ref.pvalue, rel=1e-10)
    assert paired_t_test([1.0, 2.0], [1.0, 2.0])["p_value"] == 1.0
    assert paired_t_test([1.0], [2.0])["p_value"] is None


def _scipy_sign_flip(x, y):
    """scipy's exact paired permutation test of the mean difference (the independent reference)."""
    return stats.permutation_test(
        (x, y),
        lambda a, b, axis: np.mean(a - b, axis=axis),
        permutation_type="samples",
        n_resamples=np.inf,
        alternative="two-sided",
    )


@pytest.mark.parametrize("n", [2, 5, 10])
def test_sign_flip_matches_scipy_permutation_test(n):
    rng = np.random.default_rng(3 + n)
    x = rng.normal(1, 1, n)
    y = x + rng.normal(0.3, 1.0, n)
    r = sign_flip_test(x, y)
    ref = _scipy_sign_flip(x, y)
    assert r["exact"] and r["p_value"] == pytest.approx(ref.pvalue, rel=1e-12)


def test_sign_flip_beyond_the_exact_limit_draws_close_to_the_enumeration():
    rng = np.random.default_rng(8)
    x = rng.normal(1, 1, 17)
    y = x + rng.normal(0.25, 1.0, 17)
    r = sign_flip_test(x, y)
    ref = _scipy_sign_flip(x, y)
    # 2^16 draws: binomial std of p below 0.002.
    assert not r["exact"] and r["p_value"] == pytest.approx(ref.pvalue, abs=0.008)
    assert sign_flip_test(np.arange(30.0) + 1.0, np.zeros(30))["p_value"] == pytest.approx(1 / 65537)


def test_sign_flip_one_pair_and_none():
    # One pair: the two sign patterns give |d| both, so p = 1.
    assert sign_flip_test([1.0], [3.0])["p_value"] == 1.0
    assert sign_flip_test([], [])["p_value"] is None


def test_nees_and_region_against_monte_carlo():
    rng = np.random.default_rng(4)
    mu = np.array([0.3, -1.0])
    A = rng.normal(size=(2, 2))
    S = A @ A.T + 0.2 * np.eye(2)
    L = np.linalg.cholesky(S)
    thetas = mu + rng.standard_normal((5000, 2)) @ L.T
    e = np.array([nees(mu, S, t) for t in thetas])
    # theta ~ N(mu, Sigma): NEES ~ chi2(2), mean 2, and 95 % of draws inside the region.
    assert e.mean() == pytest.approx(2.0, abs=0.12)  # std of the mean 0.028
    assert np.mean(e <= region95(2)) == pytest.approx(0.95, abs=0.012)  # binomial std 0.003
    assert region95(1) == pytest.approx(1.959963984540054**2)
    d = thetas[0] - mu
    assert nees(mu, S, thetas[0]) == pytest.approx(d @ np.linalg.solve(S, d), rel=1e-10)
