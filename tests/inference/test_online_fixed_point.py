"""OnlineBelief.relinearize(iterations, tol): iterated posterior linearisation to its fixed point.

Reference: the statistical linear regression of the joint Gaussian at a belief
(``infoctl.trajectory_moments``) and a Kalman update of the prior with it; at the fixed point one
more such update gives the belief back.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import random_belief, random_gp

import infoctl
from infoctl import OnlineBelief
from infoctl.inference.online_belief import FIXED_POINT_ITERATIONS, FIXED_POINT_TOL


def slr_update(gp, xs, ys, mu0, S0, mu_a, S_a):
    M, C, S = infoctl.trajectory_moments(gp, xs, mu_a, S_a)
    A = np.linalg.solve(S_a, C).T
    Kg = np.linalg.solve(A @ S0 @ A.T + S - A @ C, A @ S0).T
    return mu0 + Kg @ (ys.reshape(-1) - M - A @ (mu0 - mu_a)), S0 - Kg @ A @ S0


def test_relinearize_iterates_to_the_fixed_point():
    gp = random_gp(17)
    mu, Sigma = random_belief(9, scale=0.6)
    rng = np.random.default_rng(4)
    xs = rng.uniform(-1.2, 1.2, (12, gp.dx))
    theta = mu + np.array([0.3, -0.2])
    m_f, v_f = gp.predict(xs, np.tile(theta, (12, 1)))
    ys = m_f + np.sqrt(v_f + gp.noise_std**2) * rng.standard_normal(m_f.shape)
    ob = OnlineBelief(gp, mu, Sigma)
    ob.observe_trajectory(xs, ys)
    one = OnlineBelief(gp, mu, Sigma)
    one.observe_trajectory(xs, ys)
    one.relinearize()
    done = ob.relinearize(FIXED_POINT_ITERATIONS, FIXED_POINT_TOL)
    assert 2 <= done <= FIXED_POINT_ITERATIONS and ob.relinearizations == done
    # the first of them is the single relinearisation
    m1, S1 = slr_update(gp, xs, ys, mu, Sigma, *slr_update(gp, xs, ys, mu, Sigma, mu, Sigma))
    np.testing.assert_allclose(one.mean, m1, rtol=0, atol=1e-8)
    # at the fixed point one more SLR update gives the belief back
    m, S = slr_update(gp, xs, ys, mu, Sigma, ob.mean, ob.cov)
    std = np.sqrt(np.diag(S))
    np.testing.assert_allclose(ob.mean, m, rtol=0, atol=10 * FIXED_POINT_TOL * std.max())
    np.testing.assert_allclose(ob.cov, S, rtol=1e-2)
    assert np.abs(one.mean - ob.mean).max() > 10 * FIXED_POINT_TOL * std.max()  # it moved on
    with pytest.raises(ValueError, match="iterations: expected an integer >= 1"):
        ob.relinearize(0)
    with pytest.raises(ValueError, match="tol: expected a finite number >= 0"):
        ob.relinearize(2, -1.0)
