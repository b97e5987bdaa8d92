"""The running likelihood decision and its stopping test (infoctl.inference.database.RunningDecision).

References: the log-likelihoods summed touch by touch with numpy from the GP's own ``predict`` and
scipy's normal log-density, and the prior's log-density from scipy; the settled test on hand-made
scores.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import multivariate_normal, norm

from infoctl.inference.database import RunningDecision, decide_by_likelihood


def _touches(gp, rng, j, thetas, n=3):
    out = []
    for _ in range(n):
        xs = rng.uniform(-1.5, 1.5, (20, gp.dx))
        m, _ = gp.predict(xs, np.tile(thetas[j], (20, 1)))
        out.append((xs, m + 3.0 * gp.noise_std * rng.standard_normal(m.shape)))
    return out


def test_scores_and_decisions_touch_by_touch(gp):
    rng = np.random.default_rng(7)
    thetas = np.unique(gp.Theta, axis=0)
    mu0, S0 = thetas.mean(0), 0.5 * np.eye(gp.dtheta)
    touches = _touches(gp, rng, 1, thetas)
    run = RunningDecision(gp, thetas, mu0, S0)
    ref = np.array([multivariate_normal(mu0, S0).logpdf(th) for th in thetas])
    for k, (xs, ys) in enumerate(touches):
        for i, th in enumerate(thetas):
            m, v = gp.predict(xs, np.tile(th, (xs.shape[0], 1)))
            ref[i] += norm.logpdf(ys, m, np.sqrt(v + np.asarray(gp.noise_std) ** 2)).sum()
        assert run.add(xs, ys) == int(np.argmax(ref))
        # equal up to a constant common to the objects (the prior's normalisation, 2 pi)
        np.testing.assert_allclose(run.ell - run.ell.max(), ref - ref.max(), rtol=1e-10, atol=1e-9)
        s = np.sort(ref)
        assert run.margin == pytest.approx(s[-1] - s[-2], rel=1e-9)
        assert len(run.decisions) == k + 1 and run.decisions[-1] == int(np.argmax(ref))
    idx, ell = decide_by_likelihood(gp, touches, thetas, mu0, S0)
    assert idx == run.decision and np.array_equal(ell, run.ell)


class _Fixed(RunningDecision):
    """Scores given by hand: one row of ell per touch."""

    def __init__(self, rows):
        self.rows, self.decisions, self.ell = list(rows), [], np.zeros(len(rows[0]))

    def add(self, xs=None, ys=None):
        self.ell = np.asarray(self.rows.pop(0), float)
        self.decisions.append(self.decision)
        return self.decisions[-1]


def test_settled_needs_the_same_object_in_a_row_and_the_margin():
    run = _Fixed([[0.0, 5.0, 1.0], [0.0, 2.0, 9.0], [0.0, 4.0, 30.0], [0.0, 60.0, 40.0]])
    run.add()  # object 1, margin 4
    assert run.settled(1, 4.0) and not run.settled(1, 4.1) and not run.settled(2, 0.0)
    run.add()  # object 2, margin 7: changed
    assert not run.settled(2, 0.0) and run.settled(1, 7.0)
    run.add()  # object 2 again, margin 26
    assert run.settled(2, 26.0) and not run.settled(2, 26.5) and not run.settled(3, 0.0)
    run.add()  # object 1: changed again
    assert not run.settled(2, 0.0) and run.decisions == [1, 2, 2, 1] and run.margin == 20.0
    assert RunningDecision.__dict__["margin"].fget(_Fixed([[3.0]])) == float("inf")
