"""The decision-based stopping rule ``[belief] stop = "decision"`` of the batch loop.

Reference: an episode run to n_max without it; its touches' likelihood scores recomputed with
numpy from the GP's ``predict``, and the first update at which the rule holds found by hand. The
stopped episode must be that episode's prefix (same touches, same rng stream), stop there and
decide as the recomputed scores do. Bad values: ConfigError naming the key, exit 2 from the CLI.
"""

from __future__ import annotations

import numpy as np
import pytest
from support import main, small_text

from infoctl.config import ConfigError
from infoctl.recognition import run_episode
from infoctl.scenarios import base as scenario

EPS = "eps = 1e-4"


def _scenario(tmp_path, name, extra=""):
    # eps below any reachable ||Sigma||_F^2: the paper's test never stops these episodes
    lik = 'nearest = "euclidean"\ndecide = "likelihood"' + extra
    text = small_text(**{'nearest = "euclidean"': lik, EPS: "eps = 1e-30"})
    p = tmp_path / name
    p.write_text(text)
    return scenario.load(p)


def _scores(sc, ep):
    """The likelihood scores after each touch (up to a constant common to the objects)."""
    prior = sc.prior()
    d = sc.thetas - prior.mean
    ell = -0.5 * np.sum(d * np.linalg.solve(prior.cov, d.T).T, 1)
    out = []
    for r in ep.records:
        for i, th in enumerate(sc.thetas):
            m, v = sc.gp.predict(r.xs, np.tile(th, (r.xs.shape[0], 1)))
            s2 = v + np.asarray(sc.gp.noise_std) ** 2
            ell[i] -= 0.5 * np.sum((r.ys - m) ** 2 / s2 + np.log(2 * np.pi * s2))
        out.append(ell.copy())
    return out


def test_decision_stop_is_the_prefix_where_the_rule_first_holds(tmp_path):
    full_sc = _scenario(tmp_path, "full.toml", "\nstop_stable = 1")  # stop = "sigma"
    n_max = 3
    full = run_episode(full_sc, full_sc.names[1], "pd-low", seed=2, n_max=n_max)
    assert full.updates == n_max and full.stop_reason == f"n_max = {n_max} updates"
    scores = _scores(full_sc, full)
    dec = [int(np.argmax(s)) for s in scores]
    margin = [float(np.diff(np.sort(s)[-2:])[0]) for s in scores]
    assert full.recognized == full_sc.names[dec[-1]]
    for stable in (1, 2):
        # k: the first touch after which the same object was decided `stable` times in a row; a
        # margin threshold between k's margin and the next one's, so the margin holds the stop back
        k = next(n for n in range(stable - 1, n_max) if len(set(dec[n - stable + 1 : n + 1])) == 1)
        assert k + 1 < n_max and margin[k + 1] > margin[k], (dec, margin)
        thr = 0.5 * (margin[k] + margin[k + 1])
        first = next(
            n
            for n in range(stable - 1, n_max)
            if len(set(dec[n - stable + 1 : n + 1])) == 1 and margin[n] >= thr
        )
        sc = _scenario(
            tmp_path,
            f"stop{stable}.toml",
            f'\nstop = "decision"\nstop_margin = {thr!r}\nstop_stable = {stable}',
        )
        ep = run_episode(sc, sc.names[1], "pd-low", seed=2, n_max=n_max)
        assert ep.updates == first + 1, (ep.stop_reason, dec, margin, thr)
        assert ep.stop_reason.startswith(f"decision settled: {sc.names[dec[first]]} after {stable} touches")
        for a, b in zip(ep.records, full.records, strict=False):
            np.testing.assert_array_equal(a.xs, b.xs)
            np.testing.assert_array_equal(a.ys, b.ys)
        assert ep.recognized == sc.names[dec[first]]
    # a margin no touch reaches: every update, the decision of all touches
    sc = _scenario(tmp_path, "never.toml", f'\nstop = "decision"\nstop_margin = {10 * max(margin) + 1.0!r}')
    ep = run_episode(sc, sc.names[1], "pd-low", seed=2, n_max=n_max)
    assert ep.updates == n_max and ep.stop_reason == f"n_max = {n_max} updates"
    assert ep.recognized == full.recognized


@pytest.mark.parametrize(
    "extra,message",
    [
        ('\nstop = "decisive"', "belief.stop: expected one of"),
        ('\nstop = "decision"\nstop_stable = 0', "belief.stop_stable: "),
        ('\nstop = "decision"\nstop_margin = -1.0', "belief.stop_margin: "),
        ('\nstop = "decision"\nstop_margin = nan', "belief.stop_margin: "),
    ],
)
def test_bad_stop_values(tmp_path, extra, message):
    p = tmp_path / "bad.toml"
    p.write_text(
        small_text(**{'nearest = "euclidean"': 'nearest = "euclidean"\ndecide = "likelihood"' + extra})
    )
    with pytest.raises(ConfigError, match=message.replace(".", r"\.")):
        scenario.load(p)


def test_decision_stop_needs_the_likelihood_decision(tmp_path, capsys):
    p = tmp_path / "bad.toml"
    p.write_text(small_text(**{'nearest = "euclidean"': 'nearest = "euclidean"\nstop = "decision"'}))
    code, _, err = main(["plan", p, "--json", tmp_path / "out.json"], capsys)
    assert code == 2 and "Traceback" not in err
    assert err.startswith(f"error: {p}: belief.stop: ") and 'needs belief.decide = "likelihood"' in err, err
