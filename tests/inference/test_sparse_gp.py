"""Sparse FITC GP (infoctl.inference.sparse_gp): equal to the full GP with Z_u = Z, independent formulas,
Monte Carlo moments, files, and the arm at N = 2028 against the full GP."""

from __future__ import annotations

from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from conftest import random_belief, random_gp
from scipy.stats import multivariate_normal

from infoctl.inference import information as inf
from infoctl.inference.sparse_gp import SparseGaussianProcess, select_inducing


def _same_inputs(gp, jitter):
    return SparseGaussianProcess(
        gp.X, gp.Theta, gp.Y, gp.lengthscales, gp.signal_std, gp.noise_std, gp.X, gp.Theta, jitter=jitter
    )


@pytest.mark.parametrize("seed,structured", [(11, True), (12, False)])
def test_inducing_equal_to_training_inputs_reproduce_full_gp(seed, structured):
    # The deviation is O(jitter / sigma^2) (the ridge on Kmm only); with jitter 1e-8 it is ~1e-7.
    gp = random_gp(seed, structured=structured, n_x=7 if structured else 6)
    sg = _same_inputs(gp, 1e-8)
    rng = np.random.default_rng(seed)
    xs = rng.uniform(-1.5, 1.5, (6, gp.dx))
    ts = rng.uniform(-1.0, 1.0, (6, gp.dtheta))
    m1, v1 = gp.predict(xs, ts)
    m2, v2 = sg.predict(xs, ts)
    np.testing.assert_allclose(m2, m1, atol=1e-6)
    np.testing.assert_allclose(v2, v1, atol=1e-6)
    np.testing.assert_allclose(sg.log_marginal_likelihood(), gp.log_marginal_likelihood(), atol=1e-6)
    Kinv = np.stack([np.linalg.inv(gp.L[a] @ gp.L[a].T) for a in range(gp.dy)])
    np.testing.assert_allclose(sg.R, Kinv, atol=1e-5 * np.abs(sg.R).max())
    eye = np.eye(sg.M)
    for a in range(gp.dy):  # the square root the planning graph uses is R's
        F = sg.trace_factor(a, eye)
        np.testing.assert_allclose(F.T @ F, sg.R[a], atol=1e-9 * np.abs(sg.R[a]).max())
    mu, Sigma = random_belief(seed + 1)
    for x in xs[:3]:
        for a, b in zip(inf.moments(sg, x, mu, Sigma), inf.moments(gp, x, mu, Sigma), strict=True):
            np.testing.assert_allclose(a, b, atol=1e-6)
        assert abs(inf.mutual_information(sg, x, mu, Sigma) - inf.mutual_information(gp, x, mu, Sigma)) < 1e-6
    M1, C1, S1 = inf.trajectory_moments(gp, xs, mu, Sigma)
    M2, C2, S2 = inf.trajectory_moments(sg, xs, mu, Sigma)
    np.testing.assert_allclose(M2, M1, atol=1e-6)
    np.testing.assert_allclose(C2, C1, atol=1e-6)
    # Same-sample blocks are the full GP's; between different test samples FITC covaries through
    # the inducing values only (q instead of k: test_fitc_trajectory_covariance), so those
    # blocks equal the full GP's "paper" form plus the Nystrom term, not its exact form.
    dy = gp.dy
    same = np.kron(np.eye(len(xs)), np.ones((dy, dy))) > 0
    np.testing.assert_allclose(S2[same], S1[same], atol=1e-6)


def _fitc_numpy(sg, a, zs):
    """FITC as written: the exact GP with covariance Qnn + Lambda on the data, prior at the test."""
    Z, Zu = sg.Z, sg.Zu
    Kmm = sg.kernel(a, Zu, Zu) + sg.jitter * np.eye(sg.M)
    Kmn = sg.kernel(a, Zu, Z)
    Qnn = Kmn.T @ np.linalg.solve(Kmm, Kmn)
    Lam = np.diag(np.diag(sg.kernel(a, Z, Z) - Qnn)) + sg.noise_std[a] ** 2 * np.eye(sg.N)
    Cov = Qnn + Lam
    Qsn = sg.kernel(a, zs, Zu) @ np.linalg.solve(Kmm, Kmn)
    mean = Qsn @ np.linalg.solve(Cov, sg.Y[:, a])
    var = sg.signal_std[a] ** 2 - np.sum(Qsn * np.linalg.solve(Cov, Qsn.T).T, 1)
    lml = multivariate_normal(np.zeros(sg.N), Cov).logpdf(sg.Y[:, a])
    return mean, var, lml


def test_fitc_against_independent_formula():
    gp = random_gp(5, n_x=6, n_theta=3)
    Xu, Tu = select_inducing(gp.X, gp.Theta, 9, gp.lengthscales, seed=1)
    assert Xu.shape == (9, gp.dx) and len(np.unique(Xu, axis=0)) == 3  # 3 x rows times 3 thetas
    sg = SparseGaussianProcess(gp.X, gp.Theta, gp.Y, gp.lengthscales, gp.signal_std, gp.noise_std, Xu, Tu)
    rng = np.random.default_rng(0)
    xs, ts = rng.uniform(-1.5, 1.5, (5, gp.dx)), rng.uniform(-1.0, 1.0, (5, gp.dtheta))
    mean, var = sg.predict(xs, ts)
    lml = sg.log_marginal_likelihood()
    for a in range(gp.dy):
        m_ref, v_ref, l_ref = _fitc_numpy(sg, a, np.hstack([xs, ts]))
        np.testing.assert_allclose(mean[:, a], m_ref, rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(var[:, a], v_ref, rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(lml[a], l_ref, rtol=1e-10)
    # the scattered rule (no product structure)
    g2 = random_gp(6, n_x=6, n_theta=4, structured=False)
    Xu2, Tu2 = select_inducing(g2.X, g2.Theta, 7, g2.lengthscales, seed=2)
    assert Xu2.shape == (7, g2.dx)
    rows = {tuple(r) for r in g2.Z}
    assert all(tuple(r) in rows for r in np.hstack([Xu2, Tu2]))
    np.testing.assert_array_equal(select_inducing(g2.X, g2.Theta, 7, g2.lengthscales, seed=2)[0], Xu2)


def test_sparse_moments_against_monte_carlo():
    gp = random_gp(7, n_x=8, n_theta=4)
    sg = SparseGaussianProcess.from_hyperparameters(
        gp.X, gp.Theta, gp.Y, gp.lengthscales, gp.signal_std, gp.noise_std, 12, seed=0
    )
    mu, Sigma = random_belief(8)
    x = np.array([0.3, -0.4])
    m, Phi, C = inf.moments(sg, x, mu, Sigma)
    rng = np.random.default_rng(0)
    n = 40000
    th = rng.multivariate_normal(mu, Sigma, n)
    fm, fv = sg.predict(np.tile(x, (n, 1)), th)  # FITC posterior given theta
    dev = fm - fm.mean(0)
    mc = {
        "m": (fm, fm.mean(0)),
        "Phi": (
            dev[:, :, None] * dev[:, None, :] + np.einsum("na,ab->nab", fv, np.eye(sg.dy)),
            np.cov(fm.T, bias=True) + np.diag(fv.mean(0) + sg.noise_std**2),
        ),
        "C": ((th - th.mean(0))[:, :, None] * dev[:, None, :], None),
    }
    mc["C"] = (mc["C"][0], mc["C"][0].mean(0))
    for name, got in (("m", m), ("Phi", Phi), ("C", C)):
        samples, est = mc[name]
        se = samples.std(0) / np.sqrt(n)
        assert np.all(np.abs(got - est) < 4 * se + 1e-9), (name, got, est, se)
    assert inf.mutual_information(sg, x, mu, Sigma) >= 0


def test_save_load_roundtrip(tmp_path):
    gp = random_gp(3)
    sg = SparseGaussianProcess.from_hyperparameters(
        gp.X, gp.Theta, gp.Y, gp.lengthscales, gp.signal_std, gp.noise_std, 8, seed=4, jitter=1e-7
    )
    f = tmp_path / "sgp.npz"
    sg.save(f)
    back = SparseGaussianProcess.load(f)
    assert back.jitter == sg.jitter
    np.testing.assert_array_equal(back.Zu, sg.Zu)
    np.testing.assert_array_equal(back.beta, sg.beta)
    gp.save(tmp_path / "full.npz")
    with pytest.raises(ValueError, match="not an infoctl sparse GP file"):
        SparseGaussianProcess.load(tmp_path / "full.npz")
    (tmp_path / "bad.npz").write_bytes(b"garbage")
    with pytest.raises(ValueError):
        SparseGaussianProcess.load(tmp_path / "bad.npz")
    with pytest.raises(ValueError, match="jitter"):
        SparseGaussianProcess(
            gp.X, gp.Theta, gp.Y, gp.lengthscales, gp.signal_std, gp.noise_std, gp.X, gp.Theta, 0.0
        )


def test_arm_n2000_mi_close_to_full_gp():
    from infoctl.bench import _dense_gp
    from infoctl.scenarios import base as scn

    s = scn.load("models/arm.toml")
    full = _dense_gp(s, 26)  # 26 x 26 x 3 = 2028 points, hyper-parameters of the 675 fit
    sg = SparseGaussianProcess.from_hyperparameters(
        full.X, full.Theta, full.Y, full.lengthscales, full.signal_std, full.noise_std, 300, seed=0
    )
    assert sg.M == 300 and sg.N == 2028
    b = s.prior()
    xs = s.plan_ocp(b, 0).rollout(s.u_init())

    def mi(g):
        m = inf.information_model(g)
        p = ca.DM(m.pack(m.factors(b.mean, b.cov)))
        X = ca.MX.sym("X", m.dx, xs.shape[0])
        return np.asarray(ca.Function("f", [X], [m.mi_expr(X, p)])(xs.T)).reshape(-1)

    I_full, I_sparse = mi(full), mi(sg)
    assert abs(I_sparse.sum() - I_full.sum()) < 0.05 * I_full.sum()
    big = I_full > 0.05 * I_full.max()
    assert np.all(np.abs(I_sparse[big] - I_full[big]) < 0.05 * I_full[big])


def test_scenario_selects_sparse_gp(tmp_path, monkeypatch):
    from infoctl.config import ConfigError
    from infoctl.inference.gp import GaussianProcess
    from infoctl.scenarios import base as scn
    from infoctl.scenarios.base import validate

    monkeypatch.setenv("INFOCTL_CACHE", str(tmp_path / "cache"))
    text = Path("models/arm.toml").read_text().replace("grid = [9, 25]", "grid = [6, 6]")
    assert "grid = [6, 6]" in text
    f = tmp_path / "arm_sparse.toml"
    f.write_text(text.replace("min_noise_ratio = 1e-3", "min_noise_ratio = 1e-3\nsparse_inducing = 30"))
    s = scn.load(f)
    assert isinstance(s.gp, SparseGaussianProcess) and s.gp.M == 30 and s.gp.N == 108
    again = scn.load(f)  # from the cache (its own file name and key)
    np.testing.assert_array_equal(again.gp.beta, s.gp.beta)
    assert len(list((tmp_path / "cache").glob("arm-sgp-*.npz"))) == 1
    ocp = s.plan_ocp(s.prior(), 0)
    mi = s.problem.mutual_information(ocp.rollout(s.u_init()), ocp.p_value)
    assert np.all(np.isfinite(mi)) and mi.max() > 0
    f.write_text(text)
    assert isinstance(scn.load(f).gp, GaussianProcess)  # default 0: the full GP
    import tomllib

    raw = tomllib.loads(text)
    raw["gp"]["sparse_inducing"] = -1
    with pytest.raises(ConfigError, match="sparse_inducing"):
        validate(raw)
    raw["gp"]["sparse_inducing"] = 300
    raw["training"]["grid"] = [58, 58]  # 10092 points: too many for the full GP, fine for FITC
    assert validate(raw)["gp"]["sparse_inducing"] == 300
    raw["gp"]["sparse_inducing"] = 0
    with pytest.raises(ConfigError, match="training points"):
        validate(raw)


def test_fitc_trajectory_covariance():
    # Known theta (Sigma -> 0): the latent joint covariance of a trajectory's samples under FITC
    # is k_sm Sigma_u^{-1} k_mt + delta_st (alpha^2 - q_ss) (test points independent given the
    # inducing values), computed here from the Cholesky factors; S must equal it plus the noise.
    gp = random_gp(21, structured=False, n_x=8)
    idx = np.random.default_rng(0).choice(gp.N, 12, replace=False)
    sg = SparseGaussianProcess(
        gp.X, gp.Theta, gp.Y, gp.lengthscales, gp.signal_std, gp.noise_std, gp.X[idx], gp.Theta[idx]
    )
    rng = np.random.default_rng(1)
    n = 5
    xs = rng.uniform(-1.5, 1.5, (n, gp.dx))
    theta = rng.uniform(-1.0, 1.0, gp.dtheta)
    _, _, S = inf.trajectory_moments(sg, xs, theta, 1e-10 * np.eye(gp.dtheta))
    dy = gp.dy
    ref = np.zeros((n * dy, n * dy))
    z = np.column_stack([xs, np.tile(theta, (n, 1))])
    from scipy.linalg import solve_triangular

    for a in range(dy):
        v = solve_triangular(sg.Lm[a], sg.kernel(a, sg.Zu, z), lower=True)
        w = solve_triangular(sg.La[a], v, lower=True)
        cov = w.T @ w + np.diag(sg.signal_std[a] ** 2 - np.sum(v**2, 0))
        ref[a::dy, a::dy] = cov + sg.noise_std[a] ** 2 * np.eye(n)
    np.testing.assert_allclose(S, ref, atol=1e-7 * np.abs(ref).max())
    # and under an uncertain belief the joint stays positive definite
    mu, Sigma = random_belief(22)
    _, _, S = inf.trajectory_moments(sg, rng.uniform(-1.5, 1.5, (30, gp.dx)), mu, Sigma)
    assert np.linalg.eigvalsh(S).min() > 0


@pytest.mark.parametrize("sparse", [False, True])
def test_trajectory_covariance_accurate_when_the_signal_is_large(sparse):
    # The arm's f1 has alpha = 115 and a latent variance of 1e-4 near the data; the joint of a
    # trajectory must then still be the GP's own predictive covariance (here at a known theta,
    # Sigma -> 0), computed independently: for the full GP by Cholesky solves against the
    # training covariance, for FITC from its factors. Through the explicit inverse in p the
    # same quantities erred by up to 1.8 (FITC, N = 2028).
    from scipy.linalg import cho_solve, solve_triangular

    from infoctl.inference.gp import GaussianProcess

    # 90 points, long length-scales (ill-conditioned K, as the arm's ell_qdot = 92). Measured:
    # error here 3e-7; through the explicit inverse 1.7e-4 (full GP) and 0.1 (FITC), against a
    # smallest variance of 3.9e-4.
    base = random_gp(31, structured=True, n_x=30, n_theta=3, dy=2, dtheta=1)
    gp = GaussianProcess(
        base.X, base.Theta, base.Y, base.lengthscales * 8.0, np.array([115.0, 9.0]), np.array([0.05, 0.05])
    )
    if sparse:
        idx = np.random.default_rng(2).choice(gp.N, gp.N // 2, replace=False)
        gp = SparseGaussianProcess(
            gp.X, gp.Theta, gp.Y, gp.lengthscales, gp.signal_std, gp.noise_std, gp.X[idx], gp.Theta[idx]
        )
    n = 6
    xs = gp.X[:: gp.N // n][:n] + 0.01  # next to the data, where the variance is small
    theta = gp.Theta[0]
    _, _, S = inf.trajectory_moments(gp, xs, theta, 1e-12 * np.eye(1))
    z = np.column_stack([xs, np.tile(theta, (n, 1))])
    dy = gp.dy
    for a in range(dy):
        ks = gp.kernel(a, z, z)
        if sparse:
            v = solve_triangular(gp.Lm[a], gp.kernel(a, gp.Zu, z), lower=True)
            w = solve_triangular(gp.La[a], v, lower=True)
            ref = w.T @ w + np.diag(gp.signal_std[a] ** 2 - np.sum(v**2, 0))
        else:
            kz = gp.kernel(a, gp.Z, z)
            ref = ks - kz.T @ cho_solve((gp.L[a], True), kz)
        got = S[a::dy, a::dy] - gp.noise_std[a] ** 2 * np.eye(n)
        assert np.diag(ref).min() < 1e-2 * gp.signal_std[a] ** 2  # the cancellation regime
        np.testing.assert_allclose(got, ref, atol=1e-5)
