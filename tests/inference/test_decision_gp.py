"""The GP of the likelihood decision, ``[belief] decide_gp`` (infoctl.inference.database.decision_gp).

Reference: the full GP's predictive mean and variance written out with numpy solves on the sparse
GP's training set and hyper-parameters, scored with scipy's normal log-density; on a reduced arm
with a FITC GP, the episode's decision is the argmax of those written-out scores of its recorded
touches.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from support import full_gp_loglik

from infoctl.config import ConfigError
from infoctl.inference.database import decision_gp, object_log_likelihoods
from infoctl.inference.gp import GaussianProcess
from infoctl.inference.sparse_gp import SparseGaussianProcess, select_inducing
from infoctl.scenarios import base as scenario

ARM = Path(__file__).resolve().parents[2] / "models" / "arm.toml"


def _sparse(gp: GaussianProcess, M: int) -> SparseGaussianProcess:
    Xu, Tu = select_inducing(gp.X, gp.Theta, M, gp.lengthscales, seed=0)
    return SparseGaussianProcess(gp.X, gp.Theta, gp.Y, gp.lengthscales, gp.signal_std, gp.noise_std, Xu, Tu)


def test_full_decision_gp_of_fitc_scores_as_the_written_out_full_gp(gp):
    sgp = _sparse(gp, 6)
    rng = np.random.default_rng(11)
    xs = rng.uniform(-1.0, 1.0, (8, gp.dx))
    ys = rng.normal(0.0, 1.0, (8, gp.dy))
    thetas = np.unique(gp.Theta, axis=0)
    full = decision_gp(sgp, "full")
    assert isinstance(full, GaussianProcess)
    ref = [full_gp_loglik(sgp, xs, ys, th) for th in thetas]
    np.testing.assert_allclose(object_log_likelihoods(full, xs, ys, thetas), ref, rtol=1e-8)
    # FITC with 6 of the 28 training inputs scores the same samples otherwise: the option matters
    fitc = object_log_likelihoods(sgp, xs, ys, thetas)
    assert np.max(np.abs(fitc - ref)) > 1e-3 * np.max(np.abs(ref))


def test_model_and_full_gps_pass_through(gp):
    sgp = _sparse(gp, 6)
    assert decision_gp(sgp, "model") is sgp
    assert decision_gp(sgp) is sgp  # default: the scenario's GP
    assert decision_gp(gp, "full") is gp  # already the full GP
    with pytest.raises(ValueError, match="decide_gp"):
        decision_gp(sgp, "exact")


def test_scenario_decides_with_the_full_gp(tmp_path, monkeypatch):
    monkeypatch.setenv("INFOCTL_CACHE", str(tmp_path / "cache"))
    text = ARM.read_text().replace("grid = [9, 25]", "grid = [6, 6]")
    text = text.replace("min_noise_ratio = 1e-3", "min_noise_ratio = 1e-3\nsparse_inducing = 30")
    assert "grid = [6, 6]" in text and "sparse_inducing = 30" in text
    lines = text.splitlines()
    i = next(j for j, s in enumerate(lines) if s.startswith("nearest = "))
    lines[i + 1 : i + 1] = ['decide = "likelihood"', 'decide_gp = "full"']
    p = tmp_path / "arm.toml"
    p.write_text("\n".join(lines) + "\n")
    sc = scenario.load(p)
    assert isinstance(sc.gp, SparseGaussianProcess) and isinstance(sc.decision_gp, GaussianProcess)
    assert sc.decision_gp is sc.decision_gp  # built once
    from infoctl import recognition
    from infoctl.inference.database import RunningDecision

    used = []

    class Spy(RunningDecision):
        def __init__(self, gp, *args):
            used.append(gp)
            super().__init__(gp, *args)

    monkeypatch.setattr(recognition, "RunningDecision", Spy)
    ep = recognition.run_episode(sc, sc.names[1], "pd-low", seed=0, n_max=2)
    assert used == [sc.decision_gp]  # the touches were scored with the full GP, not FITC
    prior = sc.prior()
    d = sc.thetas - prior.mean
    ell = -0.5 * np.sum(d * np.linalg.solve(prior.cov, d.T).T, 1)
    ell = ell + [sum(full_gp_loglik(sc.gp, r.xs, r.ys, th) for r in ep.records) for th in sc.thetas]
    assert ep.recognized == sc.names[int(np.argmax(ell))]
    p.write_text(p.read_text().replace('decide_gp = "full"', 'decide_gp = "exact"'))
    with pytest.raises(ConfigError, match=r"belief\.decide_gp"):
        scenario.load(p)
