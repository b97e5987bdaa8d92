"""Statistics of an evaluation: intervals, paired controller comparisons, belief calibration.

- Recognition rate k / n with the 95 % Wilson score interval
  ``(p + z^2/2n -+ z sqrt(p (1 - p)/n + z^2/4n^2)) / (1 + z^2/n)``, ``z = Phi^-1(0.975)``.
- Means (energy, updates, interaction time) with the 95 % Student-t interval
  ``xbar -+ t_{0.975, n-1} s / sqrt(n)`` (none for n < 2).
- Two controllers on the same seeds: McNemar's exact test on the discordant pairs (b episodes
  recognised by A only, c by B only): two-sided ``p = min(1, 2 P[Bin(b + c, 1/2) <= min(b, c)])``;
  and on the paired differences d of energy the paired t-test ``t = dbar / (s_d / sqrt(n))`` and
  the exact sign-flip permutation test (all 2^n sign patterns of d; ``p`` the fraction whose
  ``|sum|`` is at least the observed one; beyond 16 pairs 2^16 seeded draws, ``p = (hits + 1) /
  (draws + 1)``).
- Calibration of the final belief ``N(mu, Sigma)`` against the true theta: the normalised
  estimation error squared ``NEES = (mu - theta)^T Sigma^-1 (mu - theta)`` (a Cholesky solve;
  chi^2 with dim theta degrees of freedom when the belief is calibrated) and whether theta lies
  in the 95 % region ``NEES <= chi2_{0.95}(dim theta)``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy import linalg, stats

__all__ = [
    "Z95",
    "wilson_interval",
    "mean_interval",
    "mcnemar_exact",
    "paired_t_test",
    "sign_flip_test",
    "nees",
    "region95",
    "SIGN_FLIP_EXACT_MAX",
]

#: Phi^-1(0.975), the two-sided 95 % normal quantile.
Z95 = float(stats.norm.ppf(0.975))

#: Up to this many pairs the sign-flip test enumerates all 2^n patterns; above it, it draws
#: 2^16 patterns from a fixed seed (0) so that the p-value is still reproducible.
SIGN_FLIP_EXACT_MAX = 16


def wilson_interval(k: int, n: int, z: float = Z95) -> tuple[float, float] | None:
    """Wilson score interval of a proportion k / n; None for n = 0."""
    if n <= 0:
        return None
    if not 0 <= k <= n:
        raise ValueError(f"wilson_interval: need 0 <= k <= n, got k = {k}, n = {n}")
    p = k / n
    den = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, centre - half), min(1.0, centre + half)


def mean_interval(x: Sequence[float], level: float = 0.95) -> tuple[float | None, tuple[float, float] | None]:
    """(mean, Student-t interval) of the finite values of x; (None, None) when there are none,
    (mean, None) for a single value."""
    a = np.asarray([v for v in x if v is not None], float)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return None, None
    m = float(a.mean())
    if a.size < 2:
        return m, None
    half = float(stats.t.ppf(0.5 + level / 2, a.size - 1) * a.std(ddof=1) / math.sqrt(a.size))
    return m, (m - half, m + half)


def mcnemar_exact(a: Sequence[bool], b: Sequence[bool]) -> dict:
    """McNemar's exact test of paired outcomes a[i], b[i] (recognised or not on the same seed)."""
    a, b = np.asarray(a, bool), np.asarray(b, bool)
    if a.shape != b.shape:
        raise ValueError(f"mcnemar_exact: paired outcomes differ in length, {a.size} and {b.size}")
    n01, n10 = int(np.sum(a & ~b)), int(np.sum(~a & b))
    m = n01 + n10
    p = 1.0 if m == 0 else min(1.0, 2.0 * float(stats.binom.cdf(min(n01, n10), m, 0.5)))
    return {"pairs": int(a.size), "only_first": n01, "only_second": n10, "p_value": p}


def paired_t_test(x: Sequence[float], y: Sequence[float]) -> dict:
    """Paired t-test of x[i] - y[i]; p None when it is undefined (n < 2 or all differences equal)."""
    d = np.asarray(x, float) - np.asarray(y, float)
    n = d.size
    out = {"pairs": int(n), "mean_difference": float(d.mean()) if n else None, "t": None, "p_value": None}
    if n < 2:
        return out
    s = float(d.std(ddof=1))
    if s == 0.0:
        out["p_value"] = 1.0 if d[0] == 0.0 else 0.0
        return out
    t = float(d.mean() / (s / math.sqrt(n)))
    out["t"], out["p_value"] = t, float(2.0 * stats.t.sf(abs(t), n - 1))
    return out


def sign_flip_test(x: Sequence[float], y: Sequence[float]) -> dict:
    """Exact sign-flip permutation test of the paired differences (n <= SIGN_FLIP_EXACT_MAX),
    seeded Monte Carlo with 2^16 patterns beyond (``exact`` says which)."""
    d = np.asarray(x, float) - np.asarray(y, float)
    n = d.size
    if n == 0:
        return {"pairs": 0, "p_value": None, "exact": True}
    obs = abs(d.sum())
    if n <= SIGN_FLIP_EXACT_MAX:
        bits = (np.arange(2**n)[:, None] >> np.arange(n)) & 1
        exact = True
    else:
        bits = np.random.default_rng(0).integers(0, 2, (2**16, n))
        exact = False
    sums = np.abs((1 - 2 * bits) @ d)
    # Ties within round-off of the observed sum count as "at least as extreme".
    tol = 1e-12 * max(1.0, float(np.abs(d).sum()))
    hits = int(np.sum(sums >= obs - tol))
    # Drawn patterns: (hits + 1) / (draws + 1), the observed pattern counted once (never p = 0).
    p = hits / len(bits) if exact else (hits + 1) / (len(bits) + 1)
    return {"pairs": int(n), "p_value": float(p), "exact": exact}


def nees(mean, cov, theta) -> float:
    """(mu - theta)^T Sigma^-1 (mu - theta) by a Cholesky solve (Sigma symmetrised)."""
    mean, theta = np.atleast_1d(np.asarray(mean, float)), np.atleast_1d(np.asarray(theta, float))
    S = np.atleast_2d(np.asarray(cov, float))
    S = 0.5 * (S + S.T)
    e = mean - theta
    L = linalg.cholesky(S, lower=True)
    w = linalg.solve_triangular(L, e, lower=True)
    return float(w @ w)


def region95(dim: int) -> float:
    """The NEES bound of the 95 % region of a dim-dimensional Gaussian: chi2_{0.95}(dim)."""
    return float(stats.chi2.ppf(0.95, dim))
