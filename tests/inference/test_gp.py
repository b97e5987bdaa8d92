"""Tests of infoctl.inference.gp.GaussianProcess against closed forms and direct numpy computations.

Shapes: X (N, dx), Theta (N, dtheta), Y (N, dy), lengthscales (dy, dx + dtheta),
signal_std / noise_std (dy,).
"""

from __future__ import annotations

import numpy as np
import pytest

from infoctl.inference.gp import GP_FILE_VERSION, GaussianProcess, _neg_lml_and_grad

LOG2PI = np.log(2 * np.pi)


def se_kernel(z1, z2, ell, sf):
    """Squared-exponential kernel of two single inputs, written out."""
    return sf**2 * np.exp(-0.5 * np.sum(((np.asarray(z1) - np.asarray(z2)) / ell) ** 2))


def prior_sample(seed, N, dx, dtheta, ell, sf, sn):
    """Data drawn from the GP prior with the given hyper-parameters (one output per row of ell)."""
    rng = np.random.default_rng(seed)
    X = rng.uniform(-2, 2, (N, dx))
    Theta = rng.uniform(-2, 2, (N, dtheta))
    Z = np.hstack([X, Theta])
    Y = np.empty((N, len(sf)))
    for a in range(len(sf)):
        D = (Z[:, None, :] - Z[None, :, :]) / ell[a]
        K = sf[a] ** 2 * np.exp(-0.5 * np.sum(D**2, -1)) + sn[a] ** 2 * np.eye(N)
        Y[:, a] = np.linalg.cholesky(K) @ rng.standard_normal(N)
    return X, Theta, Y


# ---------------------------------------------------------------------------- closed forms


def test_single_point_closed_form():
    X, Theta, Y = np.array([[0.3]]), np.array([[-0.2, 0.5]]), np.array([[1.3, -0.4]])
    ell = np.array([[0.7, 1.1, 0.9], [1.5, 0.6, 0.8]])
    sf, sn = np.array([1.2, 0.5]), np.array([0.3, 0.1])
    gp = GaussianProcess(X, Theta, Y, ell, sf, sn)
    xs, ts = np.array([0.1]), np.array([0.0, 0.2])
    mean, var = gp.predict(xs, ts)
    for a in range(2):
        k = se_kernel(np.r_[xs, ts], np.r_[X[0], Theta[0]], ell[a], sf[a])
        p = sf[a] ** 2 + sn[a] ** 2
        assert mean[a] == pytest.approx(k * Y[0, a] / p, rel=1e-14)
        assert var[a] == pytest.approx(sf[a] ** 2 - k**2 / p, rel=1e-14)
    lml = -0.5 * Y[0] ** 2 / (sf**2 + sn**2) - 0.5 * np.log(sf**2 + sn**2) - 0.5 * LOG2PI
    np.testing.assert_allclose(gp.log_marginal_likelihood(), lml, rtol=1e-14)
    # at the training input: the noise-shrunk observation, the noise-shrunk variance
    mean0, var0 = gp.predict(X[0], Theta[0])
    np.testing.assert_allclose(mean0, sf**2 * Y[0] / (sf**2 + sn**2), rtol=1e-14)
    np.testing.assert_allclose(var0, sf**2 * sn**2 / (sf**2 + sn**2), rtol=1e-12)


def test_two_points_closed_form():
    X, Theta, Y = np.array([[0.0], [1.0]]), np.array([[0.5], [0.2]]), np.array([[0.8], [-0.6]])
    ell, sf, sn = np.array([[0.9, 0.7]]), 1.3, 0.2
    gp = GaussianProcess(X, Theta, Y, ell, [sf], [sn])
    z = np.hstack([X, Theta])
    a, b = sf**2, se_kernel(z[0], z[1], ell[0], sf)
    p, det = a + sn**2, (a + sn**2) ** 2 - b**2
    Kinv = np.array([[p, -b], [-b, p]]) / det  # 2 x 2 inverse by hand
    y = Y[:, 0]
    zs = np.array([0.4, 0.1])
    ks = np.array([se_kernel(zs, z[0], ell[0], sf), se_kernel(zs, z[1], ell[0], sf)])
    mean, var = gp.predict(zs[:1], zs[1:])
    assert mean[0] == pytest.approx(ks @ Kinv @ y, rel=1e-13)
    assert var[0] == pytest.approx(a - ks @ Kinv @ ks, rel=1e-13)
    lml = -0.5 * y @ Kinv @ y - 0.5 * np.log(det) - LOG2PI
    assert gp.log_marginal_likelihood()[0] == pytest.approx(lml, rel=1e-13)


def test_five_points_against_numpy():
    rng = np.random.default_rng(31)
    X, Theta, Y = rng.normal(size=(5, 2)), rng.normal(size=(5, 1)), rng.normal(size=(5, 2))
    ell, sf, sn = rng.uniform(0.5, 1.5, (2, 3)), np.array([0.8, 1.7]), np.array([0.05, 0.4])
    gp = GaussianProcess(X, Theta, Y, ell, sf, sn)
    Z = np.hstack([X, Theta])
    Xs, Ts = rng.normal(size=(4, 2)), rng.normal(size=(4, 1))
    Zs = np.hstack([Xs, Ts])
    mean, var = gp.predict(Xs, Ts)
    for a in range(2):
        K = np.array([[se_kernel(zi, zj, ell[a], sf[a]) for zj in Z] for zi in Z])
        Ks = np.array([[se_kernel(zi, zj, ell[a], sf[a]) for zj in Z] for zi in Zs])
        A = np.linalg.inv(K + sn[a] ** 2 * np.eye(5))
        np.testing.assert_allclose(mean[:, a], Ks @ A @ Y[:, a], rtol=1e-11, atol=1e-13)
        np.testing.assert_allclose(var[:, a], sf[a] ** 2 - np.sum((Ks @ A) * Ks, 1), rtol=1e-10, atol=1e-13)
        lml = (
            -0.5 * Y[:, a] @ A @ Y[:, a]
            - 0.5 * np.linalg.slogdet(K + sn[a] ** 2 * np.eye(5))[1]
            - 2.5 * LOG2PI
        )
        assert gp.log_marginal_likelihood()[a] == pytest.approx(lml, rel=1e-12)
    # single and batch predictions agree
    m0, v0 = gp.predict(Xs[2], Ts[2])
    np.testing.assert_allclose(m0, mean[2], rtol=1e-15)
    np.testing.assert_allclose(v0, var[2], rtol=1e-15)


# ---------------------------------------------------------------------------- fitting


TRUE_ELL = np.array([[0.8, 1.5, 0.6], [1.2, 0.7, 1.0]])
TRUE_SF = np.array([1.0, 2.0])
TRUE_SN = np.array([0.1, 0.3])


@pytest.fixture(scope="module")
def prior_data():
    return prior_sample(8, 150, 2, 1, TRUE_ELL, TRUE_SF, TRUE_SN)


@pytest.fixture(scope="module")
def fitted(prior_data):
    return GaussianProcess.fit(*prior_data, restarts=2, seed=0)


def test_fit_recovers_hyperparameters(fitted):
    ratio = fitted.lengthscales / TRUE_ELL
    assert np.all((ratio > 0.5) & (ratio < 2)), ratio
    assert np.all((fitted.signal_std / TRUE_SF > 0.5) & (fitted.signal_std / TRUE_SF < 2))
    assert np.all((fitted.noise_std / TRUE_SN > 0.5) & (fitted.noise_std / TRUE_SN < 2))


def test_fit_lml_at_least_true_lml(prior_data, fitted):
    true = GaussianProcess(*prior_data, TRUE_ELL, TRUE_SF, TRUE_SN)
    assert np.all(fitted.log_marginal_likelihood() >= true.log_marginal_likelihood() - 1e-6)


def test_fit_is_a_local_optimum(prior_data, fitted):
    """The gradient of the negative LML vanishes at the fitted (interior) hyper-parameters."""
    X, Theta, Y = prior_data
    Z = np.hstack([X, Theta])
    D2 = np.stack([(Z[:, d : d + 1] - Z[:, d : d + 1].T) ** 2 for d in range(3)])
    for a in range(2):
        params = np.log(np.r_[fitted.lengthscales[a], fitted.signal_std[a], fitted.noise_std[a]])
        nlml, grad = _neg_lml_and_grad(params, D2, Y[:, a])
        assert nlml == pytest.approx(-fitted.log_marginal_likelihood()[a], rel=1e-12)
        assert np.max(np.abs(grad)) < 1e-2


def test_neg_lml_gradient_matches_finite_differences():
    X, Theta, Y = prior_sample(9, 30, 1, 2, np.array([[0.9, 0.5, 1.3]]), np.array([1.4]), np.array([0.2]))
    Z = np.hstack([X, Theta])
    D2 = np.stack([(Z[:, d : d + 1] - Z[:, d : d + 1].T) ** 2 for d in range(3)])
    rng = np.random.default_rng(10)
    h = 1e-6
    for _ in range(3):
        params = np.log(np.r_[rng.uniform(0.4, 2.0, 3), rng.uniform(0.5, 2.0), rng.uniform(0.05, 0.5)])
        f0, g = _neg_lml_and_grad(params, D2, Y[:, 0])
        fd = np.array(
            [
                (
                    _neg_lml_and_grad(params + h * e, D2, Y[:, 0])[0]
                    - _neg_lml_and_grad(params - h * e, D2, Y[:, 0])[0]
                )
                / (2 * h)
                for e in np.eye(params.size)
            ]
        )
        np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-6 * max(1.0, abs(f0)))


def test_fit_deterministic_with_seed():
    data = prior_sample(14, 40, 1, 1, np.array([[0.7, 1.2]]), np.array([1.0]), np.array([0.15]))
    a = GaussianProcess.fit(*data, restarts=3, seed=5)
    b = GaussianProcess.fit(*data, restarts=3, seed=5)
    np.testing.assert_array_equal(a.lengthscales, b.lengthscales)
    np.testing.assert_array_equal(a.signal_std, b.signal_std)
    np.testing.assert_array_equal(a.noise_std, b.noise_std)


def test_fit_respects_noise_floor_and_bad_arguments():
    rng = np.random.default_rng(15)
    X, Theta = rng.uniform(-1, 1, (20, 1)), rng.uniform(-1, 1, (20, 1))
    Y = np.sin(3 * X) + np.cos(2 * Theta)  # noiseless: the fit would drive sigma to 0
    gp = GaussianProcess.fit(X, Theta, Y, restarts=1, min_noise_ratio=1e-2)
    assert gp.noise_std[0] >= 1e-2 * Y.std() * (1 - 1e-9)
    with pytest.raises(ValueError, match="restarts: expected an integer >= 1, got 0"):
        GaussianProcess.fit(X, Theta, Y, restarts=0)
    with pytest.raises(ValueError, match=r"X, Theta, Y: need the same number of rows"):
        GaussianProcess.fit(X, Theta, Y[:-1])
    Yn = Y.copy()
    Yn[3, 0] = np.nan
    with pytest.raises(ValueError, match=r"Y: contains NaN or Inf \(first at index \(3, 0\)\)"):
        GaussianProcess.fit(X, Theta, Yn)


def test_duplicated_training_inputs():
    rng = np.random.default_rng(16)
    X, Theta = rng.uniform(-1, 1, (12, 2)), rng.uniform(-1, 1, (12, 1))
    X, Theta = np.vstack([X, X, X]), np.vstack([Theta, Theta, Theta])  # every input three times
    Y = np.sin(X[:, :1] * 2) + Theta + 0.1 * rng.standard_normal((36, 1))  # conflicting repeats
    gp = GaussianProcess.fit(X, Theta, Y, restarts=2, seed=0)
    mean, var = gp.predict(rng.uniform(-1, 1, (10, 2)), rng.uniform(-1, 1, (10, 1)))
    assert np.all(np.isfinite(mean)) and np.all(np.isfinite(var)) and np.all(var >= 0)
    assert np.all(np.isfinite(gp.log_marginal_likelihood()))
    # hand-set hyper-parameters with a tiny noise are still factorisable
    gp2 = GaussianProcess(X, Theta, Y, [[1.0, 1.0, 1.0]], [1.0], [1e-3])
    assert np.all(np.isfinite(gp2.predict(X[:3], Theta[:3])[0]))


# ---------------------------------------------------------------------------- files


def test_save_load_round_trip_bit_exact(gp, tmp_path):
    path = tmp_path / "sub" / "gp.npz"
    gp.save(path)
    assert sorted(p.name for p in path.parent.iterdir()) == ["gp.npz"]  # no temporary left
    g2 = GaussianProcess.load(path)
    for name in ("X", "Theta", "Y", "lengthscales", "signal_std", "noise_std", "L", "beta"):
        a, b = getattr(gp, name), getattr(g2, name)
        assert a.dtype == b.dtype and a.shape == b.shape
        np.testing.assert_array_equal(a, b, err_msg=name)
    x, t = np.array([[0.3, -0.2]]), np.array([[0.1, 0.4]])
    for u, v in zip(gp.predict(x, t), g2.predict(x, t), strict=True):
        np.testing.assert_array_equal(u, v)


def _write_npz(path, **arrays):
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)


def test_load_rejects_other_files(gp, tmp_path):
    good = tmp_path / "gp.npz"
    gp.save(good)
    fields = dict(X=gp.X, Theta=gp.Theta, Y=gp.Y, lengthscales=gp.lengthscales)
    fields |= dict(signal_std=gp.signal_std, noise_std=gp.noise_std)

    other = tmp_path / "v2.npz"
    _write_npz(other, version=GP_FILE_VERSION + 1, kind="infoctl.GaussianProcess", **fields)
    with pytest.raises(
        ValueError, match=rf"GP file version {GP_FILE_VERSION + 1}, this infoctl reads version"
    ):
        GaussianProcess.load(other)

    foreign = tmp_path / "foreign.npz"
    _write_npz(foreign, a=np.zeros(3))
    with pytest.raises(ValueError, match="not an infoctl GP file"):
        GaussianProcess.load(foreign)

    lacking = tmp_path / "lacking.npz"
    _write_npz(lacking, version=GP_FILE_VERSION, kind="infoctl.GaussianProcess", X=gp.X, Theta=gp.Theta)
    with pytest.raises(ValueError, match="GP file lacks Y, lengthscales, signal_std, noise_std"):
        GaussianProcess.load(lacking)

    single = tmp_path / "single.npy"
    np.save(single, np.zeros(3))
    with pytest.raises(ValueError, match="not an infoctl GP file"):
        GaussianProcess.load(single)

    raw = good.read_bytes()
    bad = tmp_path / "bad.npz"
    for cut in (10, len(raw) // 2, len(raw) - 20):
        bad.write_bytes(raw[:cut])
        with pytest.raises(ValueError, match=r"bad\.npz: corrupted GP file"):
            GaussianProcess.load(bad)
    bad.write_bytes(b"\x00" * 8 + raw[8:])  # damaged header
    with pytest.raises(ValueError, match=r"bad\.npz: corrupted GP file"):
        GaussianProcess.load(bad)
    mid = len(raw) // 2
    bad.write_bytes(raw[:mid] + bytes(b ^ 0xFF for b in raw[mid : mid + 40]) + raw[mid + 40 :])
    with pytest.raises(ValueError, match=r"bad\.npz: "):
        GaussianProcess.load(bad)
    with pytest.raises(ValueError, match=r"missing\.npz: cannot read GP file"):
        GaussianProcess.load(tmp_path / "missing.npz")


# ---------------------------------------------------------------------------- bad input


def test_constructor_bad_input():
    X, Theta, Y = np.zeros((5, 2)), np.zeros((5, 1)), np.zeros((4, 1))
    ell, sf, sn = np.ones((1, 3)), [1.0], [0.1]
    with pytest.raises(
        ValueError, match=r"X, Theta, Y: need the same number of rows, got \(5, 2\), \(5, 1\), \(4, 1\)"
    ):
        GaussianProcess(X, Theta, Y, ell, sf, sn)
    X, Y = np.linspace(0, 1, 10).reshape(5, 2), np.ones((5, 1))
    with pytest.raises(ValueError, match=r"lengthscales: expected shape \(1, 3\), got \(1, 2\)"):
        GaussianProcess(X, Theta, Y, np.ones((1, 2)), sf, sn)
    with pytest.raises(ValueError, match=r"lengthscales: expected shape \(1, 3\), got \(2, 3\)"):
        GaussianProcess(X, Theta, Y, np.ones((2, 3)), sf, sn)
    with pytest.raises(ValueError, match=r"signal_std: expected shape \(1,\), got \(2,\)"):
        GaussianProcess(X, Theta, Y, ell, [1.0, 2.0], sn)
    with pytest.raises(ValueError, match=r"noise_std: must be > 0, got 0"):
        GaussianProcess(X, Theta, Y, ell, sf, [0.0])
    with pytest.raises(ValueError, match=r"lengthscales: must be > 0, got -1"):
        GaussianProcess(X, Theta, Y, -ell, sf, sn)
    Xn = X.copy()
    Xn[2, 1] = np.nan
    with pytest.raises(ValueError, match=r"X: contains NaN or Inf \(first at index \(2, 1\)\)"):
        GaussianProcess(Xn, Theta, Y, ell, sf, sn)
    with pytest.raises(ValueError, match=r"Theta: contains NaN or Inf"):
        GaussianProcess(X, np.full((5, 1), np.inf), Y, ell, sf, sn)
    with pytest.raises(ValueError, match=r"Y: expected a 2-d array, got shape \(5, 1, 1\)"):
        GaussianProcess(X, Theta, Y[:, :, None], ell, sf, sn)
    with pytest.raises(ValueError, match="X: no training data"):
        GaussianProcess(np.zeros((0, 2)), np.zeros((0, 1)), np.zeros((0, 1)), ell, sf, sn)


def test_predict_bad_input(gp):
    with pytest.raises(ValueError, match=r"x, theta: expected \(n, 2\) and \(n, 2\), got \(3,\), \(2,\)"):
        gp.predict(np.zeros(3), np.zeros(2))
    with pytest.raises(ValueError, match=r"x, theta: expected \(n, 2\) and \(n, 2\), got \(4, 2\), \(3, 2\)"):
        gp.predict(np.zeros((4, 2)), np.zeros((3, 2)))


def test_api_training_data_and_files(tmp_path):
    rng = np.random.default_rng(0)
    X, Th, Y = rng.uniform(size=(10, 2)), rng.uniform(size=(10, 1)), rng.uniform(size=(10, 1))
    Xi = X.copy()
    Xi[2, 1] = np.inf
    Tn = Th.copy()
    Tn[4, 0] = np.nan
    cases = [
        (
            lambda: GaussianProcess.fit(Xi, Th, Y),
            ValueError,
            r"X: contains NaN or Inf \(first at index \(2, 1\)\)",
        ),
        (
            lambda: GaussianProcess.fit(X, Tn, Y),
            ValueError,
            r"Theta: contains NaN or Inf \(first at index \(4, 0\)\)",
        ),
        (lambda: GaussianProcess.fit("abc", Th, Y), TypeError, "X: expected a numeric array, got str"),
        (
            lambda: GaussianProcess.fit(X[:, :, None], Th, Y),
            ValueError,
            r"X: expected a 2-d array, got shape \(10, 2, 1\)",
        ),
        (
            lambda: GaussianProcess.fit(X, Th[:9], Y),
            ValueError,
            r"need the same number of rows, got \(10, 2\), \(9, 1\), \(10, 1\)",
        ),
        (lambda: GaussianProcess.fit(X[:0], Th[:0], Y[:0]), ValueError, "X: no training data"),
        (
            lambda: GaussianProcess.fit(X, Th, Y, min_noise_ratio=0.0),
            ValueError,
            r"min_noise_ratio: expected a number in \(0, 1\), got 0.0",
        ),
        (
            lambda: GaussianProcess.fit(X, Th, Y, min_noise_ratio="1e-3"),
            TypeError,
            "min_noise_ratio: expected a number, got str",
        ),
        (
            lambda: GaussianProcess.fit(X, Th, Y, restarts=True),
            ValueError,
            "restarts: expected an integer >= 1, got True",
        ),
        (
            lambda: GaussianProcess(
                np.vstack([X, X]), np.vstack([Th, Th]), np.vstack([Y, Y]), [[1, 1, 1]], [1], [1e-12]
            ),
            ValueError,
            r"K \+ noise_std\^2 I of output 0 is not positive definite \(noise_std 1e-12\)",
        ),
    ]
    for fn, exc, msg in cases:
        with pytest.raises(exc, match=msg):
            fn()
    # duplicated inputs with different observations: the noise term absorbs them (fit floors sigma)
    gp = GaussianProcess.fit(np.vstack([X, X]), np.vstack([Th, Th]), np.vstack([Y, Y + 0.1]), restarts=1)
    assert gp.N == 20 and gp.noise_std[0] >= 1e-3 * np.vstack([Y, Y + 0.1]).std() * (1 - 1e-9)
    assert np.all(np.isfinite(gp.predict(X, Th)[0]))
