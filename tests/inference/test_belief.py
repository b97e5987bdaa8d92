"""Tests of infoctl.inference.belief: the trajectory update against brute-force Gaussian conditioning.

Shapes: xs (T+1, dx), ys (T+1, dy) stacked time-major into Y_n ((T+1) dy); mu (dtheta,),
Sigma (dtheta, dtheta).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import solve_triangular

from infoctl.inference import reference
from infoctl.inference.belief import GaussianBelief, update
from infoctl.inference.information import mutual_information, trajectory_moments


def condition(mean, cov, k, y):
    """Condition N(mean, cov) of [theta (k); Y] on Y = y with numpy.linalg.solve: (mu+, Sigma+)."""
    Sxx, Sxy, Syy = cov[:k, :k], cov[:k, k:], cov[k:, k:]
    mu = mean[:k] + Sxy @ np.linalg.solve(Syy, y - mean[k:])
    return mu, Sxx - Sxy @ np.linalg.solve(Syy, Sxy.T)


def joint(M, Cn, S, mu, Sigma):
    return np.concatenate([mu, M]), np.block([[Sigma, Cn], [Cn.T, S]])


def draw_observations(gp, xs, theta, rng):
    """y at the states xs (n, dx) for the object theta: a joint draw of the latent GP posterior at
    (x_t, theta), t = 0..n-1, plus independent noise. (n, dy)."""
    n = xs.shape[0]
    z = np.hstack([xs, np.tile(theta, (n, 1))])
    Y = np.empty((n, gp.dy))
    for a in range(gp.dy):
        k = gp.kernel(a, z, gp.Z)
        w = solve_triangular(gp.L[a], k.T, lower=True)
        Kp = gp.kernel(a, z, z) - w.T @ w
        Lp = np.linalg.cholesky(Kp + 1e-10 * np.eye(n))
        Y[:, a] = k @ gp.beta[a] + Lp @ rng.standard_normal(n) + gp.noise_std[a] * rng.standard_normal(n)
    return Y


def assert_spd(S):
    np.testing.assert_array_equal(S, S.T)
    assert np.linalg.eigvalsh(S).min() > 0


# ---------------------------------------------------------------------------- conditioning


@pytest.mark.parametrize("form", ["exact", "paper"])
def test_update_equals_brute_force_conditioning(gp, belief, form):
    mu, Sigma = belief
    rng = np.random.default_rng(3)
    xs = rng.uniform(-1.5, 1.5, (5, gp.dx))
    ys = rng.normal(0.0, 0.7, (5, gp.dy))
    mu_new, Sigma_new = update(gp, xs, ys, mu, Sigma, form=form)
    # joint moments from the symbolic path and from the naive reference
    for M, Cn, S in (
        trajectory_moments(gp, xs, mu, Sigma, form=form),
        reference.trajectory_moments_naive(gp, xs, mu, Sigma, form=form),
    ):
        mu_bf, Sigma_bf = condition(*joint(M, Cn, S, mu, Sigma), gp.dtheta, ys.reshape(-1))
        np.testing.assert_allclose(mu_new, mu_bf, rtol=0, atol=1e-10 * max(1.0, np.abs(mu_bf).max()))
        np.testing.assert_allclose(Sigma_new, Sigma_bf, rtol=0, atol=1e-10 * np.abs(Sigma_bf).max())
    assert_spd(Sigma_new)


def test_single_sample_update_removes_the_mutual_information(gp, belief):
    """For one sample, 1/2 logdet Sigma - 1/2 logdet Sigma+ is I[theta, y | x] (any y)."""
    mu, Sigma = belief
    for x in ([0.2, -0.3], [-0.9, 0.6]):
        _, Sigma_new = update(gp, np.array([x]), np.array([[0.3, -0.1, 0.2]]), mu, Sigma)
        gain = 0.5 * (np.linalg.slogdet(Sigma)[1] - np.linalg.slogdet(Sigma_new)[1])
        assert abs(gain - mutual_information(gp, x, mu, Sigma)) < 1e-9


def test_update_order_of_samples_does_not_matter(gp, belief):
    mu, Sigma = belief
    rng = np.random.default_rng(4)
    xs = rng.uniform(-1.5, 1.5, (4, gp.dx))
    ys = rng.normal(0.0, 0.7, (4, gp.dy))
    perm = np.array([2, 0, 3, 1])
    a = update(gp, xs, ys, mu, Sigma)
    b = update(gp, xs[perm], ys[perm], mu, Sigma)
    np.testing.assert_allclose(a[0], b[0], rtol=0, atol=1e-11)
    np.testing.assert_allclose(a[1], b[1], rtol=0, atol=1e-11)


def test_long_run_converges_to_true_object(gp):
    rng = np.random.default_rng(5)
    theta_true = np.unique(gp.Theta, axis=0)[1]
    mu, Sigma = np.zeros(gp.dtheta), 0.5**2 * np.eye(gp.dtheta)
    d0 = np.linalg.norm(mu - theta_true)
    dists = []
    for _ in range(30):
        xs = rng.uniform(-1.5, 1.5, (3, gp.dx))
        ys = draw_observations(gp, xs, theta_true, rng)
        mu_new, Sigma_new = update(gp, xs, ys, mu, Sigma)
        assert_spd(Sigma_new)
        assert np.linalg.det(Sigma_new) <= np.linalg.det(Sigma)
        assert np.linalg.eigvalsh(Sigma - Sigma_new).min() > -1e-14  # Sigma+ <= Sigma (Loewner)
        mu, Sigma = mu_new, Sigma_new
        dists.append(np.linalg.norm(mu - theta_true))
    assert dists[-1] < 0.35 * d0
    assert np.mean(dists[-5:]) < 0.35 * d0
    assert np.sqrt(np.linalg.eigvalsh(Sigma).max()) < 0.25  # started at 0.5
    err = mu - theta_true
    assert err @ np.linalg.solve(Sigma, err) < 13.8  # not overconfident (chi^2_2 99.9 % quantile)


def test_gaussian_belief_wrapper(gp, belief):
    mu, Sigma = belief
    b = GaussianBelief(mu, Sigma)
    np.testing.assert_array_equal(b.std, np.sqrt(np.diag(Sigma)))
    assert b.frobenius2 == pytest.approx(np.sum(Sigma**2), rel=1e-15)
    xs, ys = np.array([[0.1, 0.2], [0.5, -0.4]]), np.array([[0.2, 0.1, -0.3], [0.0, 0.4, 0.1]])
    b2 = b.update(gp, xs, ys)
    mu2, S2 = update(gp, xs, ys, mu, Sigma)
    np.testing.assert_array_equal(b2.mean, mu2)
    np.testing.assert_array_equal(b2.cov, S2)
    with pytest.raises(ValueError, match="Sigma: not positive definite"):
        GaussianBelief(np.zeros(2), -np.eye(2))


def test_update_bad_input(gp, belief):
    mu, Sigma = belief
    xs, ys = np.zeros((3, 2)), np.zeros((3, 3))
    with pytest.raises(ValueError, match=r"xs: expected shape \(T\+1, 2\), got \(3, 3\)"):
        update(gp, np.zeros((3, 3)), ys, mu, Sigma)
    with pytest.raises(ValueError, match=r"ys: expected shape \(3, 3\) to match xs \(3, 2\), got \(2, 3\)"):
        update(gp, xs, np.zeros((2, 3)), mu, Sigma)
    with pytest.raises(ValueError, match="ys: contains NaN"):
        update(gp, xs, np.full((3, 3), np.nan), mu, Sigma)
    with pytest.raises(ValueError, match=r"mu: expected shape \(2,\), got \(1,\)"):
        update(gp, xs, ys, np.zeros(1), Sigma)
    with pytest.raises(ValueError, match="Sigma: not symmetric"):
        update(gp, xs, ys, mu, np.array([[1.0, 0.5], [0.0, 1.0]]))


# ---------------------------------------------------------------------------- properties


@settings(max_examples=25, deadline=None, derandomize=True)
@given(
    gp_seed=st.integers(0, 2**31 - 1),
    belief_seed=st.integers(0, 2**31 - 1),
    data_seed=st.integers(0, 2**31 - 1),
    scale=st.floats(0.05, 1.5),
    n=st.integers(1, 6),
    form=st.sampled_from(["exact", "paper"]),
)
def test_property_update_keeps_sigma_spd_and_shrinks_it(
    make_gp, make_belief, gp_seed, belief_seed, data_seed, scale, n, form
):
    g = make_gp(gp_seed, n_x=4, n_theta=3)
    mu, Sigma = make_belief(belief_seed, scale=scale)
    rng = np.random.default_rng(data_seed)
    xs = rng.uniform(-2.0, 2.0, (n, g.dx))
    ys = rng.normal(0.0, 1.0, (n, g.dy))
    mu_new, Sigma_new = update(g, xs, ys, mu, Sigma, form=form)
    assert np.all(np.isfinite(mu_new))
    assert_spd(Sigma_new)
    assert np.linalg.det(Sigma_new) <= np.linalg.det(Sigma) * (1 + 1e-12)
    assert np.linalg.eigvalsh(Sigma - Sigma_new).min() > -1e-12 * np.abs(Sigma).max()
