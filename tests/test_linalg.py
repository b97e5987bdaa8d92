"""infoctl.linalg (LAPACK through numpy's OpenBLAS) against scipy.linalg and the defining
identities, and the plan path's imports (no scipy.linalg)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import scipy.linalg as sl

from infoctl import linalg


def spd(n: int, seed: int) -> np.ndarray:
    A = np.random.default_rng(seed).standard_normal((n, n))
    return A @ A.T + n * np.eye(n)


def test_the_bundled_lapack_is_found():
    # numpy's wheel bundles OpenBLAS (CI installs the wheel): the fallback must not hide a miss
    assert linalg.lapack_trtrs() is not None


@pytest.mark.parametrize("n, k", [(1, 1), (7, 3), (120, 40)])
def test_solve_triangular_matches_scipy_and_solves(n, k):
    rng = np.random.default_rng(n)
    L = sl.cholesky(spd(n, n), lower=True)
    B = rng.standard_normal((n, k))
    for lower in (True, False):
        T = L if lower else L.T
        for trans in (0, 1, "N", "T"):
            for M in (T, np.asfortranarray(T), T[:, ::-1][:, ::-1]):
                X = linalg.solve_triangular(M, B, lower=lower, trans=trans)
                ref = sl.solve_triangular(T, B, lower=lower, trans=trans)
                np.testing.assert_allclose(X, ref, rtol=1e-12, atol=1e-14 * np.abs(ref).max())
                op = T.T if trans in (1, "T") else T
                np.testing.assert_allclose(op @ X, B, atol=1e-10)
                x = linalg.solve_triangular(M, B[:, 0], lower=lower, trans=trans)
                assert x.shape == (n,)
                np.testing.assert_allclose(x, ref[:, 0], rtol=1e-12, atol=1e-14 * np.abs(ref).max())


def test_solve_triangular_reads_only_its_triangle():
    L = sl.cholesky(spd(5, 1), lower=True)
    junk = L + np.triu(np.full((5, 5), 7.0), 1)
    b = np.arange(5.0)
    np.testing.assert_allclose(
        linalg.solve_triangular(junk, b, lower=True), sl.solve_triangular(L, b, lower=True)
    )


def test_cholesky_cho_solve_and_qr_match_scipy():
    S = spd(30, 2)
    L = linalg.cholesky(S)
    np.testing.assert_allclose(L, sl.cholesky(S, lower=True), rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(linalg.cholesky(S, lower=False), sl.cholesky(S), rtol=1e-13, atol=1e-13)
    B = np.random.default_rng(3).standard_normal((30, 4))
    for c, lower in ((L, True), (L.T, False)):
        X = linalg.cho_solve((c, lower), B)
        np.testing.assert_allclose(X, sl.cho_solve((c, lower), B), rtol=1e-12)
        np.testing.assert_allclose(S @ X, B, atol=1e-10)
    for shape in ((40, 6), (6, 40)):
        A = np.random.default_rng(4).standard_normal(shape)
        (R,) = linalg.qr(A, mode="r")
        ref = sl.qr(A, mode="r")[0]
        assert R.shape == (min(shape), shape[1])
        np.testing.assert_allclose(R, ref[: min(shape)], atol=1e-12)
        np.testing.assert_allclose(R.T @ R, A.T @ A, atol=1e-10)  # A = Q R, Q orthonormal


def test_errors_are_scipys():
    with pytest.raises(np.linalg.LinAlgError, match="diagonal 1"):
        linalg.solve_triangular(np.diag([1.0, 0.0, 2.0]), np.ones(3), lower=True)
    with pytest.raises(np.linalg.LinAlgError):
        linalg.cholesky(-np.eye(3))
    for bad in (np.array([[1.0, 0.0], [np.nan, 1.0]]),):
        with pytest.raises(ValueError, match="infs or NaNs"):
            linalg.solve_triangular(bad, np.ones(2), lower=True)
        with pytest.raises(ValueError, match="infs or NaNs"):
            linalg.cholesky(bad)
    with pytest.raises(ValueError, match="b: expected shape"):
        linalg.solve_triangular(np.eye(3), np.ones(4), lower=True)
    with pytest.raises(ValueError, match="mode"):
        linalg.qr(np.eye(2), mode="full")


def test_the_inference_modules_do_not_import_scipy_linalg():
    code = (
        "import sys, infoctl.recognition, infoctl.scenarios.base, infoctl.inference.sparse_gp; "
        "print('scipy.linalg' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_without_a_bundled_lapack_scipy_solves(monkeypatch):
    monkeypatch.setattr(linalg, "lapack_trtrs", lambda: None)
    L = sl.cholesky(spd(6, 5), lower=True)
    B = np.random.default_rng(6).standard_normal((6, 2))
    X = linalg.solve_triangular(L, B, lower=True, trans="T")
    np.testing.assert_allclose(L.T @ X, B, atol=1e-12)
