"""A theta of more than two dimensions on the finger (``[finger] dtheta``, models/finger10.toml).

References: the chi-square CDF with 3 degrees of freedom in closed form,
``F(x) = erf(sqrt(x / 2)) - sqrt(2 x / pi) exp(-x / 2)``; the Fisher directions checked against the
generalised eigen-equation ``S_b w = lambda S_w w`` formed here with numpy; the configuration
errors by their messages.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from infoctl.config import ConfigError
from infoctl.scenarios import base as scenario
from infoctl.scenarios.finger.manifold import fit_manifold
from infoctl.scenarios.finger.study import CHI2_95_2D, chi2_95

ROOT = Path(__file__).resolve().parents[3]


def test_chi2_quantile_matches_the_closed_form_cdf():
    q = chi2_95(3)
    cdf = math.erf(math.sqrt(q / 2)) - math.sqrt(2 * q / math.pi) * math.exp(-q / 2)
    assert cdf == pytest.approx(0.95, abs=1e-10)
    assert chi2_95(2) == CHI2_95_2D and 1 - math.exp(-CHI2_95_2D / 2) == pytest.approx(0.95)


def test_three_fisher_directions_solve_the_eigen_equation():
    rng = np.random.default_rng(3)
    L, n, d = 5, 40, 6
    centres = rng.normal(size=(L, d)) * 3.0
    labels = np.repeat(np.arange(L), n)
    Phi = centres[labels] + rng.normal(size=(L * n, d)) * (1.0 + np.arange(d))
    man3 = fit_manifold(Phi, labels, [f"o{i}" for i in range(L)], dim=3)
    man2 = fit_manifold(Phi, labels, [f"o{i}" for i in range(L)], dim=2)
    assert man3.W.shape == (d, 3) and man3.thetas.shape == (L, 3) and man3.embed(Phi[:4]).shape == (4, 3)
    np.testing.assert_allclose(man3.W[:, :2], man2.W, atol=1e-12)
    # the scatter matrices of the standardised descriptors, formed independently
    X = (Phi - Phi.mean(0)) / (Phi.std(0) + 1e-12)
    mus = np.stack([X[labels == i].mean(0) for i in range(L)])
    Sw = sum((X[labels == i] - mus[i]).T @ (X[labels == i] - mus[i]) for i in range(L)) / len(X)
    Sb = sum(n * np.outer(mus[i], mus[i]) for i in range(L)) / len(X)
    lam = np.linalg.eigvals(np.linalg.solve(Sw + 1e-6 * np.eye(d), Sb)).real
    top = np.sort(lam)[::-1][:3]
    for k in range(3):
        w = man3.W[:, k]
        ratio = (w @ Sb @ w) / (w @ (Sw + 1e-6 * np.eye(d)) @ w)
        assert ratio == pytest.approx(top[k], rel=1e-8)
    # the objects' thetas are the mean embeddings, mapped into [0.1, 0.9] with one scale
    Z = man3.embed(Phi)
    for i in range(L):
        np.testing.assert_allclose(Z[labels == i].mean(0), man3.thetas[i], atol=1e-12)
    assert man3.thetas.min() == pytest.approx(0.1) and man3.thetas.max() == pytest.approx(0.9)
    with pytest.raises(ValueError, match="dim"):
        fit_manifold(Phi, labels, [f"o{i}" for i in range(L)], dim=L)


def _toml(tmp_path: Path, **edits: str) -> Path:
    text = (ROOT / "models" / "finger.toml").read_text()
    text = re.sub(
        r'^data = "[^"]*"', f'data = "{(ROOT / "models" / "finger_data.npz").as_posix()}"', text, flags=re.M
    )
    for pat, rep in edits.items():
        text = re.sub(pat, rep, text, flags=re.M)
    p = tmp_path / "finger.toml"
    p.write_text(text)
    return p


def test_dtheta_must_agree_with_the_prior_and_the_artefact(tmp_path):
    three = {r"^sensor_noise = (.*)$": r"sensor_noise = \1\ndtheta = 3"}
    with pytest.raises(ConfigError, match=r"belief\.prior_mean.*3"):
        scenario.load(_toml(tmp_path, **three))
    prior3 = three | {
        r"^prior_mean = .*$": "prior_mean = [0.5, 0.5, 0.5]",
        r"^prior_cov = .*$": "prior_cov = [[0.04, 0, 0], [0, 0.04, 0], [0, 0, 0.04]]",
    }
    with pytest.raises(ConfigError, match=r"finger\.data: .*finger_data\.npz: expected .*Theta \(N, 3\)"):
        scenario.load(_toml(tmp_path, **prior3))
    with pytest.raises(ConfigError, match=r"finger\.dtheta"):
        scenario.load(_toml(tmp_path, **{r"^sensor_noise = (.*)$": r"sensor_noise = \1\ndtheta = 0"}))
