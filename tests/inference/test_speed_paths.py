"""Fast paths of infoctl.inference.information (per-output blocks, whole-trajectory MI, the
low-rank layout of p) vs the naive reference formulas of infoctl.inference.reference."""

import casadi as ca
import numpy as np
import pytest
from conftest import small_gp

from infoctl.inference.gp import GaussianProcess
from infoctl.inference.information import information_model
from infoctl.inference.reference import moments_naive, mutual_information_naive


@pytest.mark.parametrize("seed,dy,dtheta", [(0, 2, 1), (1, 1, 2), (2, 3, 1)])
def test_moments_and_mi_vs_naive(seed, dy, dtheta):
    gp = small_gp(seed, dy, dtheta)
    m = information_model(gp)
    mu, Sig = np.full(dtheta, 0.1), np.diag(np.full(dtheta, 0.3))
    p = m.pack(m.factors(mu, Sig))
    rng = np.random.default_rng(seed)
    xs = rng.uniform(-1, 1, (5, 2))
    for x in xs:
        mm, Phi, C, I = m.moments_fn(x, p)
        mn, Pn, Cn = moments_naive(gp, x, mu, Sig)
        np.testing.assert_allclose(np.asarray(mm).ravel(), mn, rtol=1e-9, atol=1e-10)
        np.testing.assert_allclose(np.asarray(Phi), Pn, rtol=1e-9, atol=1e-10)
        np.testing.assert_allclose(np.asarray(C), Cn, rtol=1e-9, atol=1e-10)
        assert abs(float(I) - mutual_information_naive(gp, x, mu, Sig)) < 1e-9
    # the whole-trajectory form: one (1, T) row equals the per-state values
    X = ca.MX.sym("X", 2, xs.shape[0])
    P = ca.MX.sym("p", m.n_params)
    row = ca.Function("r", [X, P], [m.mi_expr(X, P)])(xs.T, p)
    per = [float(m.mi_fn(x, p)) for x in xs]
    np.testing.assert_allclose(np.asarray(row).ravel(), per, rtol=1e-12, atol=1e-13)


@pytest.mark.parametrize("dy", [2, 3])
def test_low_rank_and_dense_layouts_of_p_agree(dy):
    """The off-diagonal blocks W_ab = U_ab R_b^T (low-rank p) against the dense blocks and the
    naive formulas: moments, MI and the trajectory moments (which rebuild the full W)."""
    from infoctl.inference.information import InformationModel

    gp = small_gp(4, dy, 1)
    mu, Sig = np.array([0.1]), np.array([[0.3]])
    models = [InformationModel(gp, lowrank=True), InformationModel(gp, lowrank=False)]
    assert models[0].lowrank and not models[1].lowrank
    assert models[0].n_params <= models[1].n_params
    xs = np.random.default_rng(4).uniform(-1, 1, (4, 2))
    outs = []
    for m in models:
        fac = m.factors(mu, Sig)
        p = m.pack(fac)
        mom = [np.concatenate([np.asarray(a).ravel() for a in m.moments_fn(x, p)]) for x in xs]
        traj = [np.ravel(a) for a in m.trajectory_covariance(xs, fac)]
        outs.append((np.array(mom), traj))
    np.testing.assert_allclose(outs[0][0], outs[1][0], rtol=1e-11, atol=1e-12)
    for a, b in zip(outs[0][1], outs[1][1], strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-11, atol=1e-12)
    for x, row in zip(xs, outs[0][0], strict=True):
        mn, Pn, Cn = moments_naive(gp, x, mu, Sig)
        np.testing.assert_allclose(row[:dy], mn, rtol=1e-9, atol=1e-10)
        np.testing.assert_allclose(row[dy : dy + dy * dy], np.ravel(Pn, "F"), rtol=1e-9, atol=1e-10)
        assert abs(row[-1] - mutual_information_naive(gp, x, mu, Sig)) < 1e-9


def test_mi_gradient_hessian_vs_fd_of_naive():
    from infoctl.bench import _mi_derivative_fn, naive_mi_derivatives

    gp = small_gp(3)
    m = information_model(gp)
    mu, Sig = np.array([0.2]), np.array([[0.4]])
    p = m.pack(m.factors(mu, Sig))
    xs = np.array([[0.1, -0.3], [0.5, 0.2], [-0.4, 0.6]])
    I, g, Hc = (np.asarray(a) for a in _mi_derivative_fn(m, 3)(xs.T, p))
    for t, x in enumerate(xs):
        f0, gn, Hn = naive_mi_derivatives(gp, x, mu, Sig, h=1e-4)
        H = np.column_stack([Hc[:, j * 3 + t] for j in range(2)])
        assert abs(I[0, t] - f0) < 1e-9
        assert np.abs(g[:, t] - gn).max() < 1e-6 * max(1, np.abs(gn).max())
        assert np.abs(H - Hn).max() < 1e-4 * max(1, np.abs(H).max())


def test_trajectory_kernel_derivatives_equal_the_single_state_ones(make_gp, belief):
    """The T-state path expands |X_i - x|^2 (one product); the single-state path takes
    differences. At training states themselves (kernel 1, largest curvature) and next to them,
    with dx = 4 and inputs far from the origin (20 length-scales: |X|^2 ~ 1e3, where the
    expansion cancels most), MI values, gradients and Hessians agree."""
    base = make_gp(7, dx=4, dtheta=2, dy=3, n_x=6, n_theta=3)
    gp = GaussianProcess(
        base.X + 20.0, base.Theta, base.Y, base.lengthscales, base.signal_std, base.noise_std
    )
    m = information_model(gp)
    p = m.pack(m.factors(*belief))
    xs = np.vstack([gp.X[:3], gp.X[3:6] + 1e-7, gp.X[:2] + 0.3])  # (T, 4)
    T = xs.shape[0]
    X = ca.MX.sym("X", 4, T)
    P = ca.MX.sym("p", m.n_params)
    total = ca.sum2(m.mi_expr(X, P))
    g, H = ca.gradient(total, X), ca.hessian(total, X)[0]
    row, grad, hess = ca.Function("f", [X, P], [m.mi_expr(X, P), g, H])(xs.T, p)
    x1 = ca.MX.sym("x", 4)
    i1 = m.mi_expr(x1, P)
    single = ca.Function("s", [x1, P], [i1, ca.gradient(i1, x1), ca.hessian(i1, x1)[0]])
    hess = np.asarray(hess)
    for t, x in enumerate(xs):
        v, gt, Ht = (np.asarray(a) for a in single(x, p))
        assert np.asarray(row)[0, t] == pytest.approx(v.item(), rel=1e-10, abs=1e-12)
        np.testing.assert_allclose(np.asarray(grad)[:, t], gt.ravel(), rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(hess[4 * t : 4 * t + 4, 4 * t : 4 * t + 4], Ht, rtol=1e-8, atol=1e-9)
