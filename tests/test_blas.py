"""BLAS-backed products inside CasADi graphs (infoctl.blas) against CasADi's own mtimes."""

import casadi as ca
import numpy as np
import pytest

from infoctl import blas


def _graph(mt, G=40, T=15, dx=2, seed=0):
    rng = np.random.default_rng(seed)
    Xu = rng.standard_normal((G, dx))
    X = ca.MX.sym("X", dx, T)
    W = ca.MX.sym("W", G, G)
    d2 = 0
    for j in range(dx):
        d2 = d2 + (ca.repmat(ca.DM(Xu[:, j]), 1, T) - ca.repmat(X[j, :], G, 1)) ** 2
    K = ca.exp(-0.5 * d2)
    # a product with W on the left and one with a transposed operand (W^T K = (K^T W)^T)
    f = ca.sum2(ca.log(1 + ca.sum1(K * mt(W, K)) ** 2)) + ca.sum1(ca.sum2(mt(K.T, W) * K.T))
    g = ca.gradient(f, X)
    H = ca.hessian(f, X)[0]
    gW = ca.gradient(f, W)  # the adjoint of the large operand too
    seeds = ca.horzcat(ca.DM.ones(dx, T), ca.DM(rng.standard_normal((dx, T))))
    Hv = ca.jtimes(g, X, seeds)  # two forward directions over the reverse sweep at once
    HW = ca.jtimes(gW, X, ca.DM.ones(dx, T))  # mixed second derivative
    fn = ca.Function("F", [X, W], [f, g, H, gW, Hv, HW])
    W0 = rng.standard_normal((G, G))
    x0 = rng.standard_normal((dx, T))
    return [np.asarray(o) for o in fn(x0, W0)]


def test_products_and_derivatives_match_casadi_mtimes():
    ref = _graph(ca.mtimes)
    got = _graph(blas.mtimes)
    for a, b in zip(got, ref, strict=True):
        assert a.shape == b.shape
        np.testing.assert_allclose(a, b, rtol=1e-11, atol=1e-11 * max(1.0, np.abs(b).max()))


def test_uses_callbacks_only_for_large_dense_products():
    A = ca.MX.sym("A", 100, 100)
    B = ca.MX.sym("B", 100, 10)
    assert "blas" in str(blas.mtimes(A, B))
    small = ca.MX.sym("s", 3, 3)
    assert "blas" not in str(blas.mtimes(small, small))
    with blas.native():
        assert "blas" not in str(blas.mtimes(A, B))
    assert isinstance(blas.mtimes(ca.DM.ones(2, 2), ca.DM.ones(2, 2)), ca.DM)
    with pytest.raises(ValueError, match="inner dimensions"):
        blas.mtimes(A, ca.MX.sym("C", 99, 10))


def test_limit_threads_sets_numpy_and_scipy_openblas():
    apis = {pkg: blas._openblas_threads(pkg) for pkg in ("numpy", "scipy")}
    found = [pkg for pkg, api in apis.items() if api is not None]
    old = {pkg: apis[pkg][0]() for pkg in found}
    try:
        assert blas.limit_threads(1) == found
        assert all(apis[pkg][0]() == 1 for pkg in found)
        with pytest.raises(ValueError, match="limit_threads"):
            blas.limit_threads(0)
    finally:
        for pkg in found:
            apis[pkg][1](old[pkg])
