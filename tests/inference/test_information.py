"""Tests of infoctl.inference.information against independent computations.

References, none of which shares code with the symbolic graph:

- Monte Carlo: theta ~ N(mu, Sigma), then the exact GP posterior at (x, theta) per sample
  (``gp.predict`` for one state; for two states the latent values are drawn jointly from the
  2 x 2 posterior per output), then independent observation noise.
- Gauss-Hermite quadrature over theta (tensor rule, dtheta = 2) of the same conditional moments:
  the integrands are smooth, so the rule converges to round-off and gives a tight reference.
- infoctl.inference.reference: the formulas of MATH.md evaluated term by term in numpy.

Shapes: m (dy,), Phi (dy, dy) with noise, C (dtheta, dy), cross_covariance (dy, dy) without noise.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import solve_triangular

from infoctl.inference import reference
from infoctl.inference.belief import update
from infoctl.inference.gp import GaussianProcess
from infoctl.inference.information import (
    cross_covariance,
    information_model,
    moments,
    mutual_information,
    trajectory_moments,
)
from infoctl.inference.sparse_gp import SparseGaussianProcess

X_TEST = [np.array([0.2, -0.3]), np.array([-0.9, 0.6]), np.array([1.1, 1.0])]


# ---------------------------------------------------------------------------- helpers


def latent_cross(gp, x, x2, thetas):
    """Posterior latent means at (x, theta), (x2, theta) and their covariances, per sample.

    Returns m1, m2 (n, dy), v1, v2, c12 (n, dy): Var g(x), Var g(x2), Cov(g(x), g(x2)) given theta,
    from k(z, z') - k_z^T (K + s^2 I)^{-1} k_z' with gp.kernel and gp.L.
    """
    n = thetas.shape[0]
    z1 = np.hstack([np.tile(x, (n, 1)), thetas])
    z2 = np.hstack([np.tile(x2, (n, 1)), thetas])
    out = np.empty((5, n, gp.dy))
    for a in range(gp.dy):
        k1, k2 = gp.kernel(a, z1, gp.Z), gp.kernel(a, z2, gp.Z)
        w1 = solve_triangular(gp.L[a], k1.T, lower=True)
        w2 = solve_triangular(gp.L[a], k2.T, lower=True)
        s2 = gp.signal_std[a] ** 2
        kxx = np.exp(-0.5 * np.sum(((x - x2) / gp.lengthscales[a, : gp.dx]) ** 2))
        out[0, :, a] = k1 @ gp.beta[a]
        out[1, :, a] = k2 @ gp.beta[a]
        out[2, :, a] = s2 - np.sum(w1**2, 0)
        out[3, :, a] = s2 - np.sum(w2**2, 0)
        out[4, :, a] = s2 * kxx - np.sum(w1 * w2, 0)
    return out


def gauss_hermite(mu, Sigma, n=60):
    """Tensor Gauss-Hermite nodes (n^2, 2) and weights (n^2,) for N(mu, Sigma), dtheta = 2."""
    u, w = np.polynomial.hermite_e.hermegauss(n)
    w = w / w.sum()
    U = np.stack(np.meshgrid(u, u, indexing="ij"), -1).reshape(-1, 2)
    return mu + U @ np.linalg.cholesky(Sigma).T, np.outer(w, w).ravel()


def cov_with_se(A, B):
    """Sample covariance of the columns of A (n, p) and B (n, q), and its asymptotic standard error."""
    da, db = A - A.mean(0), B - B.mean(0)
    prod = da[:, :, None] * db[:, None, :]
    n = A.shape[0]
    return prod.mean(0) * n / (n - 1), prod.std(0) / np.sqrt(n)


def rel_err(a, b):
    return float(np.max(np.abs(np.asarray(a) - np.asarray(b))) / np.max(np.abs(b)))


def mi_logdet_ratio(Phi, C, Sigma):
    J = np.block([[Sigma, C], [C.T, Phi]])
    return -0.5 * (np.linalg.slogdet(J)[1] - np.linalg.slogdet(Phi)[1] - np.linalg.slogdet(Sigma)[1])


def mi_posterior(Phi, C, Sigma):
    post = Sigma - C @ np.linalg.solve(Phi, C.T)
    return 0.5 * np.linalg.slogdet(Sigma)[1] - 0.5 * np.linalg.slogdet(post)[1]


# ---------------------------------------------------------------------------- Monte Carlo


def test_moments_match_monte_carlo(gp, belief):
    mu, Sigma = belief
    x = X_TEST[0]
    m, Phi, C = moments(gp, x, mu, Sigma)
    rng = np.random.default_rng(2024)
    n = 200_000
    th = rng.multivariate_normal(mu, Sigma, n)
    mean, var = gp.predict(np.tile(x, (n, 1)), th)
    y = mean + np.sqrt(var + gp.noise_std**2) * rng.standard_normal((n, gp.dy))
    m_mc, m_se = y.mean(0), y.std(0) / np.sqrt(n)
    Phi_mc, Phi_se = cov_with_se(y, y)
    C_mc, C_se = cov_with_se(th, y)
    z = {
        "m": np.abs(m - m_mc) / m_se,
        "Phi": np.abs(Phi - Phi_mc) / Phi_se,
        "C": np.abs(C - C_mc) / C_se,
    }
    for name, zz in z.items():
        assert zz.max() < 4.5, f"{name}: {zz.max():.2f} standard errors from Monte Carlo"
    # Sensitivity: dropping the observation noise from Phi would be many standard errors off.
    assert np.min(gp.noise_std**2 / np.diag(Phi_se)) > 5


def test_moments_match_quadrature(gp, belief):
    mu, Sigma = belief
    th, w = gauss_hermite(mu, Sigma)
    for x in X_TEST:
        m, Phi, C = moments(gp, x, mu, Sigma)
        mean, var = gp.predict(np.tile(x, (th.shape[0], 1)), th)
        mq = w @ mean
        d = mean - mq
        Phi_q = (w[:, None] * d).T @ d + np.diag(w @ var + gp.noise_std**2)
        C_q = (w[:, None] * (th - mu)).T @ mean
        np.testing.assert_allclose(m, mq, rtol=0, atol=1e-11)
        np.testing.assert_allclose(Phi, Phi_q, rtol=0, atol=1e-11)
        np.testing.assert_allclose(C, C_q, rtol=0, atol=1e-11)


def test_cross_covariance_exact_matches_monte_carlo(gp, belief):
    mu, Sigma = belief
    x, x2 = X_TEST[0], X_TEST[0] + np.array([0.35, -0.25])
    exact = cross_covariance(gp, x, x2, mu, Sigma, form="exact")
    paper = cross_covariance(gp, x, x2, mu, Sigma, form="paper")
    rng = np.random.default_rng(7)
    n = 200_000
    th = rng.multivariate_normal(mu, Sigma, n)
    m1, m2, v1, v2, c12 = latent_cross(gp, x, x2, th)
    v1, v2 = np.maximum(v1, 0.0), np.maximum(v2, 0.0)
    e1, e2 = rng.standard_normal((2, n, gp.dy))
    s1 = np.sqrt(v1)
    r = np.divide(c12, s1, out=np.zeros_like(c12), where=s1 > 0)
    g1 = m1 + s1 * e1
    g2 = m2 + r * e1 + np.sqrt(np.maximum(v2 - r**2, 0.0)) * e2
    y1 = g1 + gp.noise_std * rng.standard_normal((n, gp.dy))
    y2 = g2 + gp.noise_std * rng.standard_normal((n, gp.dy))
    cc_mc, cc_se = cov_with_se(y1, y2)
    z = np.abs(exact - cc_mc) / cc_se
    assert z.max() < 4.5, f"exact cross-covariance {z.max():.2f} standard errors from Monte Carlo"
    # The paper's form drops the epistemic term: Monte Carlo tells them apart at this x2.
    z_paper = np.abs(np.diag(paper - cc_mc)) / np.diag(cc_se)
    assert z_paper.max() > 10


def test_cross_covariance_matches_quadrature(gp, belief):
    mu, Sigma = belief
    th, w = gauss_hermite(mu, Sigma)
    x, x2 = X_TEST[1], X_TEST[1] + np.array([-0.5, 0.3])
    m1, m2, _, _, c12 = latent_cross(gp, x, x2, th)
    d1, d2 = m1 - w @ m1, m2 - w @ m2
    mean_part = (w[:, None] * d1).T @ d2
    epistemic = np.diag(w @ c12)
    exact = cross_covariance(gp, x, x2, mu, Sigma, form="exact")
    paper = cross_covariance(gp, x, x2, mu, Sigma, form="paper")
    np.testing.assert_allclose(exact, mean_part + epistemic, rtol=0, atol=1e-11)
    np.testing.assert_allclose(paper, mean_part, rtol=0, atol=1e-11)
    assert np.min(np.diag(epistemic)) > 1e-3  # the two forms differ here


def test_cross_covariance_tends_to_phi_without_noise(gp, belief):
    mu, Sigma = belief
    for x in X_TEST:
        _, Phi, _ = moments(gp, x, mu, Sigma)
        target = Phi - np.diag(gp.noise_std**2)
        np.testing.assert_allclose(cross_covariance(gp, x, x, mu, Sigma), target, rtol=0, atol=1e-12)
        errs = []
        for h in (1e-2, 1e-3, 1e-4):
            cc = cross_covariance(gp, x, x + h * np.array([0.6, -0.8]), mu, Sigma)
            errs.append(np.max(np.abs(cc - target)))
        # first-order convergence (Phi(x, x2) is smooth in x2): the error shrinks ~10x per step
        assert errs[1] < 0.2 * errs[0] and errs[2] < 0.2 * errs[1]
        assert errs[2] < 1e-4
        # the paper form keeps no epistemic term even for coincident states
        paper = cross_covariance(gp, x, x, mu, Sigma, form="paper")
        assert np.all(np.diag(target - paper) > 0)


# ---------------------------------------------------------------------------- naive reference


@pytest.mark.parametrize("which", ["gp", "gp_scattered"])
def test_symbolic_matches_naive(which, request, belief):
    g = request.getfixturevalue(which)
    mu, Sigma = belief
    for x in X_TEST:
        for got, ref in zip(moments(g, x, mu, Sigma), reference.moments_naive(g, x, mu, Sigma), strict=True):
            assert rel_err(got, ref) < 1e-10
        assert (
            abs(mutual_information(g, x, mu, Sigma) - reference.mutual_information_naive(g, x, mu, Sigma))
            < 1e-10
        )
    x, x2 = X_TEST[0], X_TEST[2]
    for form in ("exact", "paper"):
        got = cross_covariance(g, x, x2, mu, Sigma, form=form)
        ref = reference.phi_naive(g, x, x2, mu, Sigma, same=False, form=form)
        assert rel_err(got, ref) < 1e-10, form
    xs = np.array([[0.1, 0.2], [0.3, 0.1], [0.35, 0.05], [-1.0, 1.2]])
    for form in ("exact", "paper"):
        for got, ref in zip(
            trajectory_moments(g, xs, mu, Sigma, form=form),
            reference.trajectory_moments_naive(g, xs, mu, Sigma, form=form),
            strict=True,
        ):
            assert rel_err(got, ref) < 1e-10, form


def test_symbolic_matches_naive_1d(gp_1d):
    mu, Sigma = np.array([0.1]), np.array([[0.2]])
    for x in ([0.3], [-1.2]):
        for got, ref in zip(
            moments(gp_1d, x, mu, Sigma), reference.moments_naive(gp_1d, np.array(x), mu, Sigma), strict=True
        ):
            assert rel_err(got, ref) < 1e-10


def test_paper_form_is_exact_minus_epistemic(gp, belief):
    mu, Sigma = belief
    x, x2 = X_TEST[0], X_TEST[0] + np.array([0.4, 0.1])
    diff = cross_covariance(gp, x, x2, mu, Sigma, "exact") - cross_covariance(gp, x, x2, mu, Sigma, "paper")
    same = reference.phi_naive(gp, x, x2, mu, Sigma, same=True)  # epistemic + noise on the diagonal
    paper = reference.phi_naive(gp, x, x2, mu, Sigma, same=False, form="paper")
    np.testing.assert_allclose(diff, same - paper - np.diag(gp.noise_std**2), rtol=0, atol=1e-12)
    np.testing.assert_allclose(diff - np.diag(np.diag(diff)), 0.0, atol=1e-14)


def test_trajectory_blocks(gp, belief):
    mu, Sigma = belief
    xs = np.array([[0.1, 0.2], [0.4, -0.1], [-0.7, 0.9]])
    M, Cn, S = trajectory_moments(gp, xs, mu, Sigma)
    dy = gp.dy
    for s, xa in enumerate(xs):
        m, Phi, C = moments(gp, xa, mu, Sigma)
        blk = slice(s * dy, (s + 1) * dy)
        np.testing.assert_allclose(M[blk], m, rtol=0, atol=1e-13)
        np.testing.assert_allclose(Cn[:, blk], C, rtol=0, atol=1e-13)
        np.testing.assert_allclose(S[blk, blk], Phi, rtol=0, atol=1e-13)
        for t, xb in enumerate(xs):
            if t != s:
                cc = cross_covariance(gp, xa, xb, mu, Sigma)
                np.testing.assert_allclose(S[blk, t * dy : (t + 1) * dy], cc, rtol=0, atol=1e-13)
    np.testing.assert_array_equal(S, S.T)
    J = np.block([[Sigma, Cn], [Cn.T, S]])
    assert np.linalg.eigvalsh(J).min() > 0


# ---------------------------------------------------------------------------- structure and limits


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_joint_spd_and_mi_two_ways(gp, make_belief, seed):
    mu, Sigma = make_belief(100 + seed)
    for x in X_TEST:
        m, Phi, C = moments(gp, x, mu, Sigma)
        J = np.block([[Sigma, C], [C.T, Phi]])
        np.testing.assert_array_equal(Phi, Phi.T)
        assert np.linalg.eigvalsh(Phi).min() > 0
        assert np.linalg.eigvalsh(J).min() > 0
        I = mutual_information(gp, x, mu, Sigma)
        assert I >= 0
        assert abs(I - mi_logdet_ratio(Phi, C, Sigma)) < 1e-8
        assert abs(I - mi_posterior(Phi, C, Sigma)) < 1e-8


def test_limit_point_belief(gp):
    mu = np.array([0.2, -0.4])
    Sigma = 1e-10 * np.eye(2)
    for x in X_TEST:
        m, Phi, C = moments(gp, x, mu, Sigma)
        mean, var = gp.predict(x, mu)
        np.testing.assert_allclose(m, mean, rtol=0, atol=1e-8)
        np.testing.assert_allclose(Phi, np.diag(var + gp.noise_std**2), rtol=0, atol=1e-8)
        np.testing.assert_allclose(C, 0.0, atol=1e-8)
        assert 0 <= mutual_information(gp, x, mu, Sigma) < 1e-8


def test_limit_far_from_data(gp, belief):
    mu, Sigma = belief
    shift = 50 * gp.lengthscales[:, : gp.dx].max(0)
    x = X_TEST[0] + shift
    m, Phi, C = moments(gp, x, mu, Sigma)
    np.testing.assert_allclose(m, 0.0, atol=1e-12)
    np.testing.assert_allclose(C, 0.0, atol=1e-12)
    np.testing.assert_allclose(Phi, np.diag(gp.signal_std**2 + gp.noise_std**2), rtol=1e-12, atol=1e-12)
    assert abs(mutual_information(gp, x, mu, Sigma)) < 1e-12
    # and the information is substantial near the data, so the limit is not vacuous
    assert mutual_information(gp, X_TEST[0], mu, Sigma) > 0.05


# ---------------------------------------------------------------------------- derivatives


def test_mi_gradient_and_hessian_match_finite_differences(gp, belief):
    model = information_model(gp)
    p_num = model.pack(model.factors(*belief))
    x = ca.MX.sym("x", gp.dx)
    p = ca.MX.sym("p", model.n_params)
    I = model.mi_expr(x, p)
    H, g = ca.hessian(I, x)
    f = ca.Function("f", [x, p], [I, g, H])
    h = 1e-5
    E = np.eye(gp.dx)
    for x0 in X_TEST:
        I0, g0, H0 = (np.asarray(v) for v in f(x0, p_num))
        g0 = g0.reshape(-1)
        g_fd = np.array(
            [(float(f(x0 + h * e, p_num)[0]) - float(f(x0 - h * e, p_num)[0])) / (2 * h) for e in E]
        )
        H_fd = np.column_stack(
            [
                (np.asarray(f(x0 + h * e, p_num)[1]) - np.asarray(f(x0 - h * e, p_num)[1])).reshape(-1)
                / (2 * h)
                for e in E
            ]
        )
        assert np.max(np.abs(g0 - g_fd)) < 1e-7 * np.abs(g0).max()  # relative: |g| ~ 0.03 here
        assert np.max(np.abs(H0 - H_fd)) < 1e-6 * np.abs(H0).max()
        np.testing.assert_allclose(H0, H0.T, atol=1e-12)
        assert abs(I0.item() - mutual_information(gp, x0, *belief)) < 1e-14


# ---------------------------------------------------------------------------- bad input


def test_bad_belief_and_state(gp, belief):
    mu, Sigma = belief
    x = X_TEST[0]
    with pytest.raises(ValueError, match=r"mu: expected shape \(2,\), got \(3,\)"):
        moments(gp, x, np.zeros(3), Sigma)
    with pytest.raises(ValueError, match=r"Sigma: expected shape \(2, 2\), got \(3, 3\)"):
        moments(gp, x, mu, np.eye(3))
    with pytest.raises(ValueError, match=r"Sigma: not symmetric"):
        moments(gp, x, mu, np.array([[1.0, 0.2], [0.0, 1.0]]))
    with pytest.raises(ValueError, match=r"Sigma: not positive definite"):
        moments(gp, x, mu, np.array([[1.0, 2.0], [2.0, 1.0]]))
    with pytest.raises(ValueError, match=r"Sigma: not positive definite"):
        mutual_information(gp, x, mu, np.zeros((2, 2)))
    with pytest.raises(ValueError, match=r"mu, Sigma: must be finite"):
        moments(gp, x, np.array([np.nan, 0.0]), Sigma)
    with pytest.raises(ValueError, match=r"x: expected shape \(2,\), got \(3,\)"):
        moments(gp, np.zeros(3), mu, Sigma)
    with pytest.raises(ValueError, match=r"x2: expected shape \(2,\), got \(1,\)"):
        cross_covariance(gp, x, np.zeros(1), mu, Sigma)
    with pytest.raises(ValueError, match=r"xs: expected shape \(n, 2\), got \(4,\)"):
        trajectory_moments(gp, np.zeros(4), mu, Sigma)
    with pytest.raises(ValueError, match=r"form: expected one of"):
        trajectory_moments(gp, np.zeros((2, 2)), mu, Sigma, form="exactly")


# ---------------------------------------------------------------------------- properties


@settings(max_examples=25, deadline=None, derandomize=True)
@given(
    gp_seed=st.integers(0, 2**31 - 1),
    belief_seed=st.integers(0, 2**31 - 1),
    scale=st.floats(0.05, 1.5),
    structured=st.booleans(),
    x=st.lists(st.floats(-3.0, 3.0), min_size=2, max_size=2),
)
def test_property_phi_spd_and_mi_nonnegative(
    make_gp, make_belief, gp_seed, belief_seed, scale, structured, x
):
    g = make_gp(gp_seed, n_x=4, n_theta=3, structured=structured)
    mu, Sigma = make_belief(belief_seed, scale=scale)
    m, Phi, C = moments(g, np.array(x), mu, Sigma)
    np.testing.assert_array_equal(Phi, Phi.T)
    assert np.linalg.eigvalsh(Phi).min() > 0
    assert np.all(np.diag(Phi) >= g.noise_std**2 * (1 - 1e-12))
    I = mutual_information(g, np.array(x), mu, Sigma)
    assert I >= 0
    assert abs(I - mi_logdet_ratio(Phi, C, Sigma)) < 1e-8


# ------------------------------------------------------------------ large signal-to-noise ratio


def _linear_trend_gp() -> GaussianProcess:
    """The arm's f1 in miniature: an output linear in a state (f = theta qdot) fitted by an SE
    kernel with a large signal std and a long length-scale (alpha / sigma = 2400, as the arm's)."""
    q, qd, th = np.meshgrid(
        np.linspace(-1.5, 1.5, 6), np.linspace(-15, 15, 8), [1.0, 3.0, 5.0], indexing="ij"
    )
    X = np.column_stack([q.ravel(), qd.ravel()])
    Theta = th.reshape(-1, 1)
    Y = (Theta[:, 0] * X[:, 1] * 0.1)[:, None] + 0.05 * np.random.default_rng(0).standard_normal(
        (X.shape[0], 1)
    )
    return GaussianProcess(X, Theta, Y, [[1.9, 90.0, 5.5]], [115.0], [0.048])


@pytest.mark.parametrize("sparse", [False, True])
def test_moments_of_a_large_alpha_output_against_quadrature(sparse):
    """Phi = sigma^2 + E_theta[var_f] + Var_theta[m_f] by 60-node Gauss-Hermite quadrature over
    theta, with var_f from the GP's Cholesky factors (``predict``): the small latent variance next
    to the data must not be lost to cancellation against alpha^2 = 13225. Also for FITC with half
    the training inputs as inducing inputs (its explicit trace matrix has entries up to 1e4)."""
    gp = _linear_trend_gp()
    if sparse:
        gp = SparseGaussianProcess.from_hyperparameters(
            gp.X, gp.Theta, gp.Y, gp.lengthscales, gp.signal_std, gp.noise_std, n_inducing=gp.N // 2
        )
    nodes, weights = np.polynomial.hermite_e.hermegauss(60)
    weights = weights / weights.sum()
    for mu, var in [(2.9, 0.023), (3.0, 1e-3), (1.2, 0.05)]:
        ths = mu + np.sqrt(var) * nodes
        for x in ([-0.9, 2.4], [0.3, -7.5], [1.5, 15.0]):
            m_f, v_f = gp.predict(np.tile(x, (ths.size, 1)), ths[:, None])
            mean = weights @ m_f[:, 0]
            phi = gp.noise_std[0] ** 2 + weights @ v_f[:, 0] + weights @ (m_f[:, 0] - mean) ** 2
            cov = weights @ ((ths - mu) * (m_f[:, 0] - mean))
            m, Phi, C = moments(gp, np.array(x), [mu], [[var]])
            assert m[0] == pytest.approx(mean, rel=1e-9, abs=1e-9)
            # alpha^2 1e-12: the quadrature's own var_f carries about that round-off
            assert Phi[0, 0] == pytest.approx(phi, abs=1e-8), (mu, var, x)
            assert C[0, 0] == pytest.approx(cov, rel=1e-7, abs=1e-12)


def test_information_of_a_large_alpha_output_is_smooth_in_x():
    """Perturbing x by 1e-12 moves the MI by round-off only (the explicit-inverse quadratic form
    moved it by 1e-4 to 1e-2 on the arm at narrow beliefs)."""
    gp = _linear_trend_gp()
    rng = np.random.default_rng(1)
    for mu, var in [(2.9, 0.023), (3.0, 1e-3)]:
        for _ in range(5):
            x = rng.uniform([-1.5, -15.0], [1.5, 15.0])
            values = [
                mutual_information(gp, x + 1e-12 * rng.standard_normal(2), [mu], [[var]]) for _ in range(4)
            ]
            assert np.ptp(values) < 1e-8 * max(1.0, abs(values[0])), (mu, var, x, values)


def test_api_moments_mi_and_update_shapes(gp, belief):
    mu, S = belief
    rng = np.random.default_rng(1)
    xs, ys = rng.uniform(size=(4, 2)), rng.uniform(size=(4, 3))
    cases = [
        (lambda: moments(gp, np.zeros(3), mu, S), r"x: expected shape \(2,\), got \(3,\)"),
        (lambda: moments(gp, np.zeros((1, 2)), mu, S), r"x: expected shape \(2,\), got \(1, 2\)"),
        (lambda: moments(gp, np.zeros(2), np.zeros(3), S), r"mu: expected shape \(2,\), got \(3,\)"),
        (lambda: moments(gp, np.zeros(2), mu, np.ones(2)), r"Sigma: expected shape \(2, 2\), got \(2,\)"),
        (lambda: moments(gp, np.array([np.nan, 0.0]), mu, S), "x: must be finite"),
        (lambda: mutual_information(gp, np.zeros(1), mu, S), r"x: expected shape \(2,\), got \(1,\)"),
        (lambda: mutual_information(gp, np.zeros(2), [np.nan, 0.0], S), "mu, Sigma: must be finite"),
        (lambda: mutual_information(gp, np.zeros(2), mu, -np.eye(2)), "Sigma: not positive definite"),
        (lambda: update(gp, xs[:, :1], ys, mu, S), r"xs: expected shape \(T\+1, 2\), got \(4, 1\)"),
        (lambda: update(gp, xs[0], ys[0], mu, S), r"xs: expected shape \(T\+1, 2\), got \(2,\)"),
        (
            lambda: update(gp, xs, ys.ravel(), mu, S),
            r"ys: expected shape \(4, 3\) to match xs \(4, 2\), got \(12,\)",
        ),
        (lambda: update(gp, np.where(xs > 0.5, np.nan, xs), ys, mu, S), "xs: must be finite"),
        (lambda: update(gp, xs, np.where(ys > 0.5, np.inf, ys), mu, S), "ys: contains NaN or Inf"),
        (lambda: update(gp, xs, ys, mu, np.eye(3)), r"Sigma: expected shape \(2, 2\), got \(3, 3\)"),
        (lambda: update(gp, xs, ys, mu, S, form="x"), "form: expected one of"),
    ]
    for fn, msg in cases:
        with pytest.raises(ValueError, match=msg):
            fn()
