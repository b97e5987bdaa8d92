"""The database decision ``[belief] decide = "likelihood"`` (infoctl.inference.database).

References: the GP predictive mean and variance written out with numpy solves on a small random
GP and scipy's normal log-density; data drawn from one object's GP mean are decided for that
object; on the arm, the episode's decision equals the argmax recomputed from its recorded touches.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from support import full_gp_loglik

from infoctl.config import ConfigError
from infoctl.inference.database import decide_by_likelihood, object_log_likelihoods
from infoctl.scenarios import base as scenario

ARM = Path(__file__).resolve().parents[2] / "models" / "arm.toml"


def test_log_likelihoods_match_the_written_out_gp(gp):
    rng = np.random.default_rng(3)
    xs = rng.uniform(-1.0, 1.0, (6, gp.dx))
    ys = rng.normal(0.0, 1.0, (6, gp.dy))
    thetas = np.unique(gp.Theta, axis=0)
    ell = object_log_likelihoods(gp, xs, ys, thetas)
    ref = [full_gp_loglik(gp, xs, ys, th) for th in thetas]
    np.testing.assert_allclose(ell, ref, rtol=1e-8)
    with pytest.raises(ValueError, match="thetas"):
        object_log_likelihoods(gp, xs, ys, thetas[:, :1])


def test_data_of_one_object_are_decided_for_it(gp):
    rng = np.random.default_rng(4)
    thetas = np.unique(gp.Theta, axis=0)
    for j in range(len(thetas)):
        touches = []
        for _ in range(2):
            xs = rng.uniform(-1.5, 1.5, (30, gp.dx))
            m, _ = gp.predict(xs, np.tile(thetas[j], (30, 1)))
            touches.append((xs, m + gp.noise_std * rng.standard_normal(m.shape)))
        idx, ell = decide_by_likelihood(gp, touches, thetas, thetas.mean(0), np.eye(gp.dtheta))
        assert idx == j, ell


def test_episode_decides_by_likelihood(tmp_path):
    text = re.sub(r"^(nearest = .*)$", r'\1\ndecide = "likelihood"', ARM.read_text(), count=1, flags=re.M)
    p = tmp_path / "arm.toml"
    p.write_text(text)
    sc = scenario.load(p)
    from infoctl.recognition import run_episode

    ep = run_episode(sc, sc.names[1], "pd-low", seed=0, n_max=2)
    prior = sc.prior()
    touches = [(r.xs, r.ys) for r in ep.records]
    ell = sum(object_log_likelihoods(sc.gp, xs, ys, sc.thetas) for xs, ys in touches)
    d = sc.thetas - prior.mean
    ell = ell - 0.5 * np.sum(d * np.linalg.solve(prior.cov, d.T).T, 1)
    assert ep.recognized == sc.names[int(np.argmax(ell))]
    bad = re.sub(r'^decide = "likelihood"', 'decide = "vote"', text, flags=re.M)
    p.write_text(bad)
    with pytest.raises(ConfigError, match=r"belief\.decide"):
        scenario.load(p)
