"""The gain bound ``[controllers] max_gain`` (infoctl.gain_bound).

References: the bound and the direction are checked entry by entry against the definition
(largest scale in [0, 1] that keeps every entry within g, found here by bisection, not by the
module's formula); the episode's executed inputs are recomputed from the recorded plan, gains and
states, outside the loop; bad values are config errors naming the key.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from infoctl.config import ConfigError
from infoctl.gain_bound import bound_gains, bounded_policy, gain_scale
from infoctl.scenarios import base as scenario

ARM = Path(__file__).resolve().parents[1] / "models" / "arm.toml"


def _bisect_scale(Kt: np.ndarray, g: float) -> float:
    lo, hi = 0.0, 1.0
    if np.abs(Kt).max() <= g:
        return 1.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if np.abs(mid * Kt).max() <= g else (lo, mid)
    return lo


def test_scale_is_the_largest_that_meets_the_bound():
    rng = np.random.default_rng(0)
    K = rng.normal(0.0, 1.0, (40, 2, 4)) * rng.uniform(0.1, 30.0, (40, 1, 1))
    g = 5.0
    s = gain_scale(K, g)
    ref = np.array([_bisect_scale(K[t], g) for t in range(40)])
    np.testing.assert_allclose(s, ref, rtol=1e-12, atol=1e-15)
    Kb = bound_gains(K, g)
    assert np.abs(Kb).max() <= g * (1 + 1e-15)
    assert (s < 1).any() and (s == 1).any()
    # same direction: each bounded K_t is a non-negative multiple of K_t
    for t in range(40):
        c = np.vdot(Kb[t], K[t]) / np.vdot(K[t], K[t])
        np.testing.assert_allclose(Kb[t], c * K[t], rtol=1e-13)
        assert 0 < c <= 1


def test_zero_bound_is_no_bound_and_bad_bounds_are_errors():
    K = np.arange(24.0).reshape(3, 2, 4)
    np.testing.assert_array_equal(bound_gains(K, 0.0), K)
    np.testing.assert_array_equal(gain_scale(np.zeros((2, 1, 2)), 1.0), [1.0, 1.0])
    with pytest.raises(ValueError, match="max_gain"):
        gain_scale(K, -1.0)
    with pytest.raises(ValueError, match="max_gain"):
        gain_scale(K, float("nan"))
    with pytest.raises(ValueError, match=r"K: expected gains \(T, nu, nx\)"):
        gain_scale(K[0], 1.0)


def test_bounded_policy_is_the_scaled_affine_law():
    rng = np.random.default_rng(1)
    T, nu, nx = 5, 2, 4
    u, x, K = rng.normal(size=(T, nu)), rng.normal(size=(T + 1, nx)), 20 * rng.normal(size=(T, nu, nx))
    pol, gmax = bounded_policy(u, x, K, 3.0)
    assert gmax <= 3.0 + 1e-12
    for t in range(T):
        xt = rng.normal(size=nx)
        s = _bisect_scale(K[t], 3.0)
        np.testing.assert_allclose(pol(t, xt), u[t] + s * K[t] @ (xt - x[t]), rtol=1e-9, atol=1e-12)


def _arm_toml(tmp_path: Path, max_gain: str | None) -> Path:
    text = ARM.read_text()
    if max_gain is not None:
        text = re.sub(r"^(pd_low = .*)$", rf"\1\nmax_gain = {max_gain}", text, count=1, flags=re.M)
    p = tmp_path / "arm.toml"
    p.write_text(text)
    return p


@pytest.mark.parametrize("bad", ["-1.0", '"high"'])
def test_bad_max_gain_names_the_key(tmp_path, bad):
    with pytest.raises(ConfigError, match=r"controllers\.max_gain"):
        scenario.load(_arm_toml(tmp_path, bad))


def test_episode_executes_the_bounded_gains(tmp_path):
    """One arm update with max_gain = 0.05: the executed inputs are the clipped bounded policy of
    the recorded plan at the recorded states, and the recorded gain is the bounded one."""
    from infoctl.recognition import run_episode

    sc = scenario.load(_arm_toml(tmp_path, "0.05"))
    assert sc.config["controllers"]["max_gain"] == 0.05
    ep = run_episode(sc, sc.names[0], "info", "ilqr", seed=0, n_max=1, solver_options={"max_iter": 5})
    rec = ep.records[0]
    assert np.abs(rec.plan_K).max() > 0.05  # the bound is active
    assert rec.max_abs_gain <= 0.05 + 1e-12
    lo, hi = sc.config["planning"]["u_min"], sc.config["planning"]["u_max"]
    for t in range(rec.us.shape[0]):
        Kt = rec.plan_K[t]
        s = _bisect_scale(Kt, 0.05)
        u = np.clip(rec.plan_u[t] + s * Kt @ (rec.xs[t] - rec.plan_x[t]), lo, hi)
        np.testing.assert_allclose(rec.us[t], u, rtol=1e-9, atol=1e-12)
    # max_gain = 0 is no bound: the recorded gain is the plan's
    ep0 = run_episode(
        sc, sc.names[0], "info", "ilqr", seed=0, n_max=1, solver_options={"max_iter": 5}, max_gain=0.0
    )
    assert ep0.records[0].max_abs_gain == pytest.approx(np.abs(ep0.records[0].plan_K).max())
    assert scenario.load(ARM).config["controllers"]["max_gain"] == 0.0  # the default
