"""OnlineBelief (infoctl.inference.online_belief) against the batch update and Monte Carlo.

References: ``infoctl.update`` (one Cholesky factorisation of the whole joint covariance, built
by ``trajectory_moments``) for the incremental factor; a Monte Carlo joint sample of theta, the GP
posterior at every sample (jointly, per theta) and the noise for the joint moments.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import random_belief, random_gp

import infoctl
from infoctl import OnlineBelief, update
from infoctl.inference.sparse_gp import SparseGaussianProcess


def path(rng, n, dx=2, step=0.15):
    """A smooth random path of n states (n, dx): nearby samples, as a touch has."""
    x0 = rng.uniform(-1.0, 1.0, dx)
    return x0 + np.cumsum(rng.normal(0.0, step, (n, dx)), axis=0)


def observations(gp, xs, theta, rng):
    mean, var = gp.predict(xs, np.tile(theta, (xs.shape[0], 1)))
    return mean + np.sqrt(var + gp.noise_std**2) * rng.standard_normal(mean.shape)


@pytest.mark.parametrize("form", ["exact", "paper"])
def test_one_trajectory_sample_by_sample_equals_batch_update(gp, form):
    mu, Sigma = random_belief(3)
    rng = np.random.default_rng(1)
    xs = path(rng, 9)
    ys = observations(gp, xs, mu, rng)
    ob = OnlineBelief(gp, mu, Sigma, form=form)
    for x, y in zip(xs, ys, strict=True):
        ob.observe(x, y)
    m1, S1 = update(gp, xs, ys, mu, Sigma, form=form)
    np.testing.assert_allclose(ob.mean, m1, rtol=0, atol=1e-9)
    np.testing.assert_allclose(ob.cov, S1, rtol=0, atol=1e-9)
    assert ob.n_samples == ob.n_observed == 9
    # sensitivity: the update moved the belief by far more than the tolerance
    assert np.abs(m1 - mu).max() > 1e-3 and np.abs(S1 - Sigma).max() > 1e-3


def test_two_trajectories_equal_one_batch_update_on_their_concatenation(gp):
    mu, Sigma = random_belief(4)
    rng = np.random.default_rng(2)
    xs1, xs2 = path(rng, 7), path(rng, 6)
    theta = mu + 0.2
    ys1, ys2 = observations(gp, xs1, theta, rng), observations(gp, xs2, theta, rng)
    ob = OnlineBelief(gp, mu, Sigma)
    ob.observe_trajectory(xs1, ys1)  # a block row for the first touch
    for x, y in zip(xs2, ys2, strict=True):  # then one row per sample
        ob.observe(x, y)
    m, S = update(gp, np.vstack([xs1, xs2]), np.vstack([ys1, ys2]), mu, Sigma)
    np.testing.assert_allclose(ob.mean, m, rtol=0, atol=1e-9)
    np.testing.assert_allclose(ob.cov, S, rtol=0, atol=1e-9)
    # the touch-by-touch update (today's "touch" history) differs: the two touches share the
    # GP's error, which only the joint update knows
    ma, Sa = update(gp, xs1, ys1, mu, Sigma)
    mb, Sb = update(gp, xs2, ys2, ma, Sa)
    assert np.abs(Sb - S).max() > 1e-6


def test_sparse_gp_equals_batch_update():
    full = random_gp(7, n_x=8, n_theta=4)
    sg = SparseGaussianProcess.from_hyperparameters(
        full.X, full.Theta, full.Y, full.lengthscales, full.signal_std, full.noise_std, 12, seed=0
    )
    mu, Sigma = random_belief(8)
    rng = np.random.default_rng(5)
    xs = path(rng, 8)
    ys = observations(full, xs, mu, rng)
    ob = OnlineBelief(sg, mu, Sigma)
    for x, y in zip(xs, ys, strict=True):
        ob.observe(x, y)
    m, S = update(sg, xs, ys, mu, Sigma)
    np.testing.assert_allclose(ob.mean, m, rtol=0, atol=1e-9)
    np.testing.assert_allclose(ob.cov, S, rtol=0, atol=1e-9)


def test_window_reanchors_at_the_posterior():
    gp = random_gp(11)
    mu, Sigma = random_belief(3)
    rng = np.random.default_rng(6)
    xs = path(rng, 7)
    ys = observations(gp, xs, mu, rng)
    ob = OnlineBelief(gp, mu, Sigma, max_samples=4)
    for x, y in zip(xs, ys, strict=True):
        ob.observe(x, y)
    # the first 4 samples jointly from the anchor, the last 3 jointly from that posterior
    ma, Sa = update(gp, xs[:4], ys[:4], mu, Sigma)
    mb, Sb = update(gp, xs[4:], ys[4:], ma, Sa)
    np.testing.assert_allclose(ob.mean, mb, rtol=0, atol=1e-9)
    np.testing.assert_allclose(ob.cov, Sb, rtol=0, atol=1e-9)
    assert ob.reanchors == 1 and ob.n_samples == 3 and ob.n_observed == 7
    np.testing.assert_allclose(ob.anchor.mean, ma, rtol=0, atol=1e-9)


def test_joint_moments_agree_with_monte_carlo():
    # theta ~ N(mu, Sigma); per draw the GP posterior at all 3 samples jointly, plus noise: the
    # Gaussian conditioning on the Monte Carlo moments is the reference posterior.
    gp = random_gp(21, dx=1, dtheta=1, dy=1, n_x=6, n_theta=3, noise=(0.05, 0.06))
    mu, Sigma = np.array([0.0]), np.array([[0.3]])
    xs = np.array([[0.1], [0.35], [0.6]])
    rng = np.random.default_rng(9)
    n = 400_000
    th = mu + np.sqrt(Sigma[0, 0]) * rng.standard_normal((n, 1))
    Z = np.concatenate([np.repeat(xs[None], n, 0), np.repeat(th[:, None, :], 3, 1)], -1)  # (n, 3, 2)
    ell = gp.lengthscales[0]
    ks = gp.signal_std[0] ** 2 * np.exp(
        -0.5 * np.sum(((Z[:, :, None, :] - gp.Z[None, None, :, :]) / ell) ** 2, -1)
    )  # (n, 3, N)
    mean = ks @ gp.beta[0]
    from scipy.linalg import solve_triangular

    V = solve_triangular(gp.L[0], ks.reshape(-1, gp.N).T, lower=True).T.reshape(n, 3, gp.N)
    kss = gp.signal_std[0] ** 2 * np.exp(
        -0.5 * np.sum(((Z[:, :, None, :] - Z[:, None, :, :]) / ell) ** 2, -1)
    )
    cov = kss - V @ V.transpose(0, 2, 1) + 1e-12 * np.eye(3)
    f = mean + np.einsum("nij,nj->ni", np.linalg.cholesky(cov), rng.standard_normal((n, 3)))
    Y = f + gp.noise_std[0] * rng.standard_normal((n, 3))
    J = np.cov(np.c_[th, Y].T)
    y_obs = Y[0]
    m_mc = mu + J[0, 1:] @ np.linalg.solve(J[1:, 1:], y_obs - Y.mean(0))
    S_mc = J[0, 0] - J[0, 1:] @ np.linalg.solve(J[1:, 1:], J[1:, 0])
    ob = OnlineBelief(gp, mu, Sigma)
    for x, y in zip(xs, y_obs, strict=True):
        ob.observe(x, np.array([y]))
    paper = OnlineBelief(gp, mu, Sigma, form="paper")
    paper.observe_trajectory(xs, y_obs[:, None])
    assert abs(ob.cov[0, 0] - S_mc) < 0.01 * Sigma[0, 0], (ob.cov, S_mc)
    assert abs(ob.mean[0] - m_mc) < 0.02 * np.sqrt(Sigma[0, 0]), (ob.mean, m_mc)
    # sensitivity: the paper form (no epistemic cross-covariance) is off by more than the tolerance
    assert abs(paper.cov[0, 0] - S_mc) > 0.01 * Sigma[0, 0], (paper.cov, S_mc)


def test_bad_input_names_the_argument(gp):
    mu, Sigma = random_belief(3)
    ob = OnlineBelief(gp, mu, Sigma)
    with pytest.raises(ValueError, match="x: expected shape"):
        ob.observe(np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match="y: expected shape"):
        ob.observe(np.zeros(2), np.zeros(2))
    with pytest.raises(ValueError, match="ys: contains NaN"):
        ob.observe_trajectory(np.zeros((2, 2)), np.full((2, 3), np.nan))
    with pytest.raises(ValueError, match="form"):
        OnlineBelief(gp, mu, Sigma, form="approx")
    with pytest.raises(ValueError, match="max_samples"):
        OnlineBelief(gp, mu, Sigma, max_samples=0)
    with pytest.raises(ValueError, match="Sigma"):
        OnlineBelief(gp, mu, -Sigma)
    assert ob.n_observed == 0
    np.testing.assert_array_equal(ob.mean, mu)
    assert infoctl.OnlineBelief is OnlineBelief


def test_relinearize_conditions_the_prior_on_the_moments_at_the_posterior(gp):
    # reference: the statistical linear regression y = A theta + b + e of the joint Gaussian at
    # the anchor (trajectory_moments), then a Kalman update of the prior with it
    mu, Sigma = random_belief(5)
    rng = np.random.default_rng(11)
    xs = path(rng, 8)
    ys = observations(gp, xs, mu + 0.1, rng)
    ob = OnlineBelief(gp, mu, Sigma)
    ob.observe_trajectory(xs[:5], ys[:5])
    anchor_mu, anchor_S = ob.mean, ob.cov
    ob.relinearize()
    ob.observe_trajectory(xs[5:], ys[5:])
    M, C, S = infoctl.trajectory_moments(gp, xs, anchor_mu, anchor_S)
    A = np.linalg.solve(anchor_S, C).T  # C^T Sigma_a^{-1}
    b = M - A @ anchor_mu
    Omega = S - A @ C
    Kg = np.linalg.solve(A @ Sigma @ A.T + Omega, A @ Sigma).T  # Sigma A^T (A Sigma A^T + Omega)^{-1}
    m_ref = mu + Kg @ (ys.reshape(-1) - A @ mu - b)
    S_ref = Sigma - Kg @ A @ Sigma
    np.testing.assert_allclose(ob.mean, m_ref, rtol=0, atol=1e-8)
    np.testing.assert_allclose(ob.cov, S_ref, rtol=0, atol=1e-8)
    assert ob.relinearizations == 1 and ob.n_samples == 8
    np.testing.assert_array_equal(ob.prior.mean, mu)
    # it differs from the belief anchored at the prior (the moments moved)
    fixed = OnlineBelief(gp, mu, Sigma)
    fixed.observe_trajectory(xs, ys)
    assert np.abs(fixed.cov - ob.cov).max() > 1e-6
