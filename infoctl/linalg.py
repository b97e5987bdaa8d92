"""Dense Cholesky factors, triangular solves and QR factors without importing scipy.

``import scipy.linalg`` takes 0.5-0.7 s of a cold ``infoctl plan`` (scipy's array-API layer
imports ``numpy.testing`` and ``numpy.f2py``), for the handful of factorisations the belief and
the GP need. numpy has Cholesky (``np.linalg.cholesky``) and QR but no triangular solve, so
:func:`solve_triangular` calls LAPACK's ``dtrtrs`` (the routine ``scipy.linalg.solve_triangular``
calls) in the OpenBLAS bundled with numpy, through ctypes; where numpy has no bundled OpenBLAS
(another BLAS, another build) it falls back to scipy's, imported only then. :func:`qr` calls
LAPACK's ``dgeqrt`` the same way (twice as fast as numpy's ``dgeqrf`` on the information model's
tall stacks, and without holding the GIL, so that a background thread can factorise while the
control thread runs), numpy's QR where there is no bundled OpenBLAS.

The functions take the subset of scipy's signatures that infoctl uses and raise the same errors:
``ValueError`` for infs or NaNs (``check_finite``), ``numpy.linalg.LinAlgError`` (which is
scipy's) for a matrix that is not positive definite or a zero on a triangle's diagonal.
"""

from __future__ import annotations

import ctypes
import glob
import os

import numpy as np

__all__ = [
    "cholesky",
    "solve_triangular",
    "cho_solve",
    "qr",
    "lapack_trtrs",
    "lapack_geqrt",
    "bundled_openblas",
]

_COL_MAJOR = 102
_TRTRS: list = []  # [the ctypes function or None], looked up once per process
_GEQRT: list = []  # the same for dgeqrt
#: block size of :func:`qr`'s ``dgeqrt`` (the fastest of 32-225 on the arm's (2025, 225) stack)
QR_BLOCK = 32


def bundled_openblas(symbols, pattern: str = "lib*openblas*.so*"):
    """``(path, library, symbol)``: the first OpenBLAS bundled with numpy (a file of
    ``numpy.libs`` matching ``pattern``) that exports one of ``symbols`` (tried in order), or
    None when numpy has none (another BLAS, another build)."""
    root = os.path.dirname(os.path.dirname(np.__file__))
    for path in sorted(glob.glob(os.path.join(root, "numpy.libs", pattern))):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for sym in symbols:
            if hasattr(lib, sym):
                return path, lib, sym
    return None


def _lapacke(name: str, memo: list, args: list):
    """``LAPACKE_<name>_work`` (64-bit integers) of the OpenBLAS bundled with numpy with the
    ctypes ``args`` after its layout argument, looked up once per process (``memo``); None when
    numpy has none."""
    if memo:
        return memo[0]
    fn = None
    found = bundled_openblas(
        (f"scipy_LAPACKE_{name}_work64_", f"LAPACKE_{name}_work64_"), "lib*openblas*64*.so*"
    )
    if found is not None:
        fn = getattr(found[1], found[2])
        fn.restype = ctypes.c_int64
        fn.argtypes = [ctypes.c_int, *args]
    memo.append(fn)
    return fn


_I64, _PTR, _CHR = ctypes.c_int64, ctypes.c_void_p, ctypes.c_char


def lapack_trtrs():
    """``LAPACKE_dtrtrs_work`` of the OpenBLAS bundled with numpy (64-bit integers), or None when
    numpy has none (then :func:`solve_triangular` uses scipy's)."""
    return _lapacke("dtrtrs", _TRTRS, [_CHR, _CHR, _CHR, _I64, _I64, _PTR, _I64, _PTR, _I64])


def lapack_geqrt():
    """``LAPACKE_dgeqrt_work`` of the OpenBLAS bundled with numpy (64-bit integers), or None when
    numpy has none (then :func:`qr` uses numpy's)."""
    return _lapacke("dgeqrt", _GEQRT, [_I64, _I64, _I64, _PTR, _I64, _PTR, _I64, _PTR])


def _finite(a: np.ndarray, check_finite: bool) -> None:
    if check_finite and not np.isfinite(a).all():
        raise ValueError("array must not contain infs or NaNs")


def cholesky(a, lower: bool = True, check_finite: bool = True) -> np.ndarray:
    """The Cholesky factor of the symmetric positive definite ``a`` (read from its lower
    triangle): ``L`` with ``a = L L^T`` (``lower``), else ``L^T``. ``LinAlgError`` when ``a`` is
    not positive definite."""
    a = np.asarray(a, dtype=float)
    _finite(a, check_finite)
    L = np.linalg.cholesky(a)
    return L if lower else L.T.copy()


def solve_triangular(a, b, lower: bool = False, trans=0, check_finite: bool = True) -> np.ndarray:
    """``X`` with ``op(a) X = b`` for the triangular (n, n) ``a`` (its lower triangle when
    ``lower``; ``op`` transposes when ``trans`` is 1 or ``"T"``), ``b`` (n,) or (n, k), as
    ``scipy.linalg.solve_triangular``. ``LinAlgError`` for a zero on the diagonal."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    transposed = trans in (1, "T", "C")
    if trans not in (0, 1, "N", "T", "C"):
        raise ValueError(f"trans: expected 0, 1, 'N', 'T' or 'C', got {trans!r}")
    if a.ndim != 2 or a.shape[0] != a.shape[1]:
        raise ValueError(f"a: expected a square matrix, got shape {a.shape}")
    if b.ndim not in (1, 2) or b.shape[0] != a.shape[0]:
        raise ValueError(f"b: expected shape ({a.shape[0]},) or ({a.shape[0]}, k), got {b.shape}")
    _finite(a, check_finite)
    _finite(b, check_finite)
    fn = lapack_trtrs()
    if fn is None:
        from scipy.linalg import solve_triangular as scipy_solve

        return scipy_solve(a, b, lower=lower, trans=trans, check_finite=False)
    n = a.shape[0]
    x = np.array(b.reshape(n, -1), dtype=float, order="F", copy=True)  # dtrtrs overwrites it
    if n == 0 or x.shape[1] == 0:
        return x.reshape(b.shape)
    if a.flags.f_contiguous:
        uplo, op = (b"L" if lower else b"U"), (b"T" if transposed else b"N")
    else:  # a C-ordered matrix is its transpose in column-major order
        a = np.ascontiguousarray(a)
        uplo, op = (b"U" if lower else b"L"), (b"N" if transposed else b"T")
    info = fn(_COL_MAJOR, uplo, op, b"N", n, x.shape[1], a.ctypes.data, n, x.ctypes.data, n)
    if info > 0:
        raise np.linalg.LinAlgError(f"singular matrix: resolution failed at diagonal {info - 1}")
    if info < 0:  # an argument LAPACK rejects: a bug here, not bad input
        raise RuntimeError(f"dtrtrs: illegal value in argument {-info}")
    return x.reshape(b.shape)


def cho_solve(c_and_lower, b, check_finite: bool = True) -> np.ndarray:
    """``X`` with ``A X = b`` from the Cholesky factor ``(c, lower)`` of ``A`` (``c c^T`` when
    ``lower``, else ``c^T c``): two triangular solves, as ``scipy.linalg.cho_solve``."""
    c, lower = c_and_lower
    y = solve_triangular(c, b, lower=lower, trans=0 if lower else 1, check_finite=check_finite)
    return solve_triangular(c, y, lower=lower, trans=1 if lower else 0, check_finite=False)


def qr(a, mode: str = "r", check_finite: bool = True) -> tuple[np.ndarray]:
    """``(R,)``, the triangular factor (min(m, n), n) of ``a = Q R`` (Householder QR), as
    ``scipy.linalg.qr(a, mode="r")`` (whose extra rows are zeros); only ``mode="r"``.

    LAPACK ``dgeqrt`` (the compact-WY QR with recursive panels, block :data:`QR_BLOCK`) of
    numpy's bundled OpenBLAS through ctypes: about twice as fast as ``dgeqrf`` (numpy's) on the
    tall (L r, G) stacks of :mod:`infoctl.inference.information` (arm (2025, 225): 12.6 against
    24 ms), the same Householder reflectors (R equal to round-off), and, being a ctypes call, it
    releases the GIL (numpy's QR holds it). Falls back to numpy's where there is no bundled
    OpenBLAS."""
    if mode != "r":
        raise ValueError(f"mode: only 'r' is supported, got {mode!r}")
    a = np.asarray(a, dtype=float)
    _finite(a, check_finite)
    fn = lapack_geqrt() if a.ndim == 2 else None
    if fn is None or min(a.shape) == 0:
        return (np.linalg.qr(a, mode="r"),)
    m, n = a.shape
    k = min(m, n)
    nb = min(QR_BLOCK, k)
    f = np.array(a, order="F", copy=True)  # dgeqrt overwrites it with R and the reflectors
    T = np.empty((nb, k), order="F")
    work = np.empty(nb * n)
    info = fn(_COL_MAJOR, m, n, nb, f.ctypes.data, m, T.ctypes.data, nb, work.ctypes.data)
    if info != 0:  # an argument LAPACK rejects: a bug here, not bad input
        raise RuntimeError(f"dgeqrt: illegal value in argument {-info}")
    return (np.triu(f[:k]),)
