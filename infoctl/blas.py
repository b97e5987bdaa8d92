"""Dense matrix products by BLAS inside CasADi graphs, with exact derivatives of every order.

CasADi evaluates ``mtimes`` of dense MX matrices with its own sparse loops, and the MI graph of :mod:`infoctl.inference.information` spends nearly all of its time in
the products ``W_ab Kx`` of the (G, G) belief blocks with the (G, T) kernel matrix of a whole
trajectory. :func:`mtimes` computes such a product ``Y = A B`` (``A (m, k)``, ``B (k, n)``, both
dense) as a CasADi :class:`~casadi.Callback` that calls numpy's BLAS.

Derivatives stay symbolic and exact: the product is bilinear, so its forward sensitivity
``dY = dA B + A dB`` and its adjoints ``Abar = Ybar B^T``, ``Bbar = A^T Ybar`` are again products.
The terms with the (large) operand ``A`` go through the same callback (``A dB``, ``A^T Ybar``);
the terms with ``dA`` / ``Ybar B^T`` use CasADi's ``mtimes``. The derivative Functions are
inlined at their call site (``always_inline``), so when ``A`` is a parameter of the graph (its seed
is structurally zero, as for ``W`` when the solvers differentiate with respect to x and u) the
``dA B`` term vanishes from the graph, and an adjoint ``Abar`` that no output uses is never
evaluated. Forward-over-reverse (the Hessians of :mod:`infoctl.ocp`) then runs entirely on BLAS
products. Several forward directions are one product ``A [dB_1, ..., dB_nfwd]``.

Callbacks are kept alive in a module-level cache keyed by shape and transposition, since CasADi
holds only a weak reference to a Python callback.

Threads. The products run on :data:`THREADS` BLAS threads (default 1; numpy's OpenBLAS is set for
the duration of each product and restored): a multi-threaded OpenBLAS spin-waits for a core
that other work holds. Results may differ in the last bits between thread counts (the plan
cost of Experiment 1 moved by 1e-10 relative).
"""

from __future__ import annotations

import ctypes
import glob
import os
from collections.abc import Iterator
from contextlib import contextmanager

import casadi as ca
import numpy as np

__all__ = ["mtimes", "native", "MIN_FLOPS", "THREADS", "set_threads", "limit_threads"]

#: BLAS threads of the callback products (None: leave numpy's OpenBLAS as it is).
THREADS: int | None = 1

#: Products smaller than this (m k n multiply-adds) stay CasADi's own ``mtimes``: below it the
#: Python call overhead (a few microseconds) exceeds what BLAS saves.
MIN_FLOPS = 20_000

#: Called after :func:`set_threads` (the compiled products of :mod:`infoctl.blas_external`
#: register here, so that their OpenBLAS thread setting follows :data:`THREADS`).
THREAD_HOOKS: list = []

_CACHE: dict[tuple[int, int, int, bool], _Product] = {}
_STATE = {"native": False}


@contextmanager
def native() -> Iterator[None]:
    """Build graphs with CasADi's own ``mtimes`` inside this block.

    A callback is opaque to CasADi's sparsity analysis (it reports every output as depending on
    every input), so structure checks (which column depends on which) are made on the same
    expression built natively."""
    old = _STATE["native"]
    _STATE["native"] = True
    try:
        yield
    finally:
        _STATE["native"] = old


def _openblas_threads(package: str = "numpy"):
    """(get, set) of the thread count of the OpenBLAS bundled with ``package`` (numpy's wheel
    and scipy's each ship their own), or None when not found."""
    root = os.path.dirname(os.path.dirname(np.__file__))
    for path in sorted(glob.glob(os.path.join(root, f"{package}.libs", "lib*openblas*.so*"))):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for suffix in ("64_", "_64_", ""):
            for pre in ("scipy_openblas", "openblas"):
                get = getattr(lib, f"{pre}_get_num_threads{suffix}", None)
                put = getattr(lib, f"{pre}_set_num_threads{suffix}", None)
                if get is not None and put is not None:
                    get.restype, get.argtypes = ctypes.c_int, []
                    put.restype, put.argtypes = None, [ctypes.c_int]
                    return get, put
    return None


_THREAD_API = _openblas_threads("numpy")


def limit_threads(n: int | None = None) -> list[str]:
    """Set numpy's and scipy's OpenBLAS to ``n`` threads (default :data:`THREADS`) for the rest
    of the process; returns the packages whose OpenBLAS was set. The command line and its
    worker processes call it.

    The callback products set numpy's OpenBLAS only while they run; everything else (the
    Cholesky, QR and triangular solves of the belief factors and the belief update, on numpy's
    OpenBLAS through :mod:`infoctl.linalg`, scipy's where a GP is fitted, numpy's small products
    in the solvers) would run on every core, and a multi-threaded OpenBLAS spin-waits for the
    core another worker holds.
    """
    n = THREADS if n is None else int(n)
    if n is None:
        return []
    if n < 1:
        raise ValueError(f"limit_threads: expected an integer >= 1, got {n!r}")
    done = []
    for package in ("numpy", "scipy"):
        api = _openblas_threads(package)
        if api is not None:
            api[1](n)
            done.append(package)
    return done


def set_threads(n: int | None) -> None:
    """BLAS threads of the callback products from now on (None: numpy's own setting)."""
    global THREADS
    if n is not None and int(n) < 1:
        raise ValueError(f"set_threads: expected an integer >= 1 or None, got {n!r}")
    THREADS = None if n is None else int(n)
    for hook in THREAD_HOOKS:
        hook()


class _Product(ca.Callback):
    """``Y = op(A) B`` with ``op(A) = A`` or ``A^T``; A stored (ra, ca_), B (k, n), both dense."""

    def __init__(self, ra: int, ca_: int, n: int, trans: bool) -> None:
        ca.Callback.__init__(self)
        self.ra, self.ca_, self.n, self.trans = ra, ca_, n, trans
        self.m, self.k = (ca_, ra) if trans else (ra, ca_)
        self.construct(f"blas_{'t' if trans else 'n'}_{ra}x{ca_}x{n}", {})

    def get_n_in(self) -> int:
        return 2

    def get_n_out(self) -> int:
        return 1

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self.ra, self.ca_) if i == 0 else ca.Sparsity.dense(self.k, self.n)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(self.m, self.n)

    def has_eval_buffer(self) -> bool:
        return True

    def eval_buffer(self, arg, res) -> int:
        # CasADi buffers are column-major: read them as Fortran-ordered arrays.
        A = np.frombuffer(arg[0], dtype=np.float64).reshape(self.ra, self.ca_, order="F")
        B = np.frombuffer(arg[1], dtype=np.float64).reshape(self.k, self.n, order="F")
        Y = np.frombuffer(res[0], dtype=np.float64).reshape(self.m, self.n, order="F")
        api = _THREAD_API if THREADS is not None else None
        if api is None:
            np.matmul(A.T if self.trans else A, B, out=Y)
            return 0
        old = api[0]()
        if old != THREADS:
            api[1](THREADS)
        try:
            np.matmul(A.T if self.trans else A, B, out=Y)
        finally:
            if old != THREADS:
                api[1](old)
        return 0

    def has_forward(self, nfwd: int) -> bool:
        return True

    def get_forward(self, nfwd, name, inames, onames, opts):
        A = ca.MX.sym("A", self.ra, self.ca_)
        B = ca.MX.sym("B", self.k, self.n)
        Y = ca.MX.sym("Y", self.m, self.n)
        dA = ca.MX.sym("dA", self.ra, self.ca_ * nfwd)
        dB = ca.MX.sym("dB", self.k, self.n * nfwd)
        big = _call(A, dB, self.trans)  # op(A) [dB_1 ... dB_nfwd]: one product
        small = [ca.mtimes(d.T if self.trans else d, B) for d in ca.horzsplit(dA, self.ca_) if d.numel() > 0]
        dY = big + ca.horzcat(*small) if small else big
        return ca.Function(name, [A, B, Y, dA, dB], [dY], inames, onames, {**opts, "always_inline": True})

    def has_reverse(self, nadj: int) -> bool:
        return True

    def get_reverse(self, nadj, name, inames, onames, opts):
        A = ca.MX.sym("A", self.ra, self.ca_)
        B = ca.MX.sym("B", self.k, self.n)
        Y = ca.MX.sym("Y", self.m, self.n)
        Yb = ca.MX.sym("Yb", self.m, self.n * nadj)
        Bb = _call(A, Yb, not self.trans)  # op(A)^T [Ybar_1 ... Ybar_nadj]
        Ab = []
        for yb in ca.horzsplit(Yb, self.n):
            g = ca.mtimes(yb, B.T)  # d/d op(A)
            Ab.append(g.T if self.trans else g)
        return ca.Function(
            name, [A, B, Y, Yb], [ca.horzcat(*Ab), Bb], inames, onames, {**opts, "always_inline": True}
        )


def _call(A, B, trans: bool):
    ra, ca_ = A.shape
    n = B.shape[1]
    key = (ra, ca_, n, trans)
    cb = _CACHE.get(key)
    if cb is None:
        cb = _CACHE[key] = _Product(ra, ca_, n, trans)
    return cb(A, B)


def mtimes(A, B):
    """``A B`` for MX ``A (m, k)``, ``B (k, n)``: by BLAS when both are dense and the product is
    at least :data:`MIN_FLOPS` multiply-adds, otherwise ``casadi.mtimes``. Numeric inputs (DM,
    numpy) and SX go to ``casadi.mtimes`` unchanged."""
    if not (isinstance(A, ca.MX) or isinstance(B, ca.MX)) or isinstance(A, ca.SX) or isinstance(B, ca.SX):
        return ca.mtimes(A, B)
    A, B = ca.MX(A), ca.MX(B)
    m, k = A.shape
    k2, n = B.shape
    if k != k2:
        raise ValueError(f"mtimes: inner dimensions differ, A is {A.shape}, B is {B.shape}")
    if _STATE["native"] or m * k * n < MIN_FLOPS or not (A.is_dense() and B.is_dense()):
        return ca.mtimes(A, B)
    return _call(A, B, False)
