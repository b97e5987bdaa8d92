"""Tests of infoctl.solvers.lqr (the box-QP and the control-limited backward pass) against
independent solutions (Riccati, enumerated active sets, scipy)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from problems import lqr_problem, riccati
from scipy.optimize import minimize

from infoctl.ocp import Derivatives
from infoctl.solvers.lqr import backward_pass, boxqp

# ------------------------------------------------------------------------------------ backward pass


def test_backward_pass_public_helper():
    T = 15
    ocp, A, B, Q, R, S, Qf = lqr_problem(T)
    xs, us, Ks, _ = riccati(A, B, Q, R, S, Qf, ocp.x0, T)
    d = ocp.derivatives(xs, us)
    k, K, dV = backward_pass(d, us, ocp.u_min, ocp.u_max)
    assert k.shape == (T, 2) and K.shape == (T, 2, 3) and dV.shape == (2,)
    np.testing.assert_allclose(k, 0.0, atol=1e-10)  # at the optimum there is no step left
    np.testing.assert_allclose(K, Ks, atol=1e-10)
    # A concave input cost makes Quu indefinite: the pass reports failure instead of raising.
    d.luu = -10.0 * d.luu
    assert backward_pass(d, us, ocp.u_min, ocp.u_max) is None
    assert backward_pass(d, us, ocp.u_min, ocp.u_max, reg=1e6) is not None


def _random_derivatives(rng, T, nx, nu, curvature):
    def sym(n, scale):
        M = rng.standard_normal((T, n, n))
        return scale * (M + M.transpose(0, 2, 1)) / 2

    return Derivatives(
        fx=np.eye(nx) + 0.2 * rng.standard_normal((T, nx, nx)),
        fu=0.5 * rng.standard_normal((T, nx, nu)),
        l=np.zeros(T),
        lx=rng.standard_normal((T, nx)),
        lu=rng.standard_normal((T, nu)),
        lxx=sym(nx, 0.5) + 2.0 * np.eye(nx),
        luu=sym(nu, 0.3) + curvature * np.eye(nu),
        lux=0.3 * rng.standard_normal((T, nu, nx)),
        h=0.0,
        hx=rng.standard_normal(nx),
        hxx=np.eye(nx),
    )


@pytest.mark.parametrize("nu", [1, 2])
@pytest.mark.parametrize("seed", range(6))
def test_compiled_backward_pass_equals_the_python_recursion(nu, seed):
    """The compiled recursion (one CasADi Function) against the Python loop with its box-QP:
    the same steps, gains and expected decrease, and the same failures, with and without bounds,
    indefinite Quu (nu = 1: the box-QP's all-clamped case) and warm starts."""
    rng = np.random.default_rng(seed)
    T, nx = 25, 3
    for curvature in (1.5, 0.2, -0.5):
        d = _random_derivatives(rng, T, nx, nu, curvature)
        us = rng.uniform(-1, 1, (T, nu))
        for lo, hi in ((-np.inf, np.inf), (-1.2, 1.2), (-0.3, 0.8)):
            u_min, u_max = np.full(nu, lo), np.full(nu, hi)
            for reg in (0.0, 0.05, 2.0):
                for warm in (None, rng.uniform(-2, 2, (T, nu))):
                    ref = backward_pass(d, us, u_min, u_max, reg, warm, compiled=False)
                    got = backward_pass(d, us, u_min, u_max, reg, warm)
                    assert (ref is None) == (got is None)
                    if ref is not None:
                        for a, b in zip(got, ref, strict=True):
                            np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9 * max(1, np.abs(b).max()))


@pytest.mark.parametrize("nu", [1, 2])
def test_state_regularization_is_the_proximal_term_on_the_states(nu):
    """regularization="state": the plain recursion on lxx[1:] + lam I, hxx + lam I (x_0 is given),
    compiled and in Python; at lam = 0 it is the unregularised pass."""
    import dataclasses

    rng = np.random.default_rng(7)
    T, nx = 25, 3
    for curvature in (1.5, -0.5):
        d = _random_derivatives(rng, T, nx, nu, curvature)
        us = rng.uniform(-1, 1, (T, nu))
        for lo, hi in ((-np.inf, np.inf), (-0.3, 0.8)):
            u_min, u_max = np.full(nu, lo), np.full(nu, hi)
            for reg in (0.0, 0.05, 2.0, 50.0):
                lxx = d.lxx.copy()
                lxx[1:] += reg * np.eye(nx)
                dp = dataclasses.replace(d, lxx=lxx, hxx=d.hxx + reg * np.eye(nx))
                ref = backward_pass(dp, us, u_min, u_max, 0.0, compiled=False)
                for compiled in (True, False):
                    got = backward_pass(d, us, u_min, u_max, reg, compiled=compiled, regularization="state")
                    assert (ref is None) == (got is None)
                    if ref is not None:
                        for a, b in zip(got, ref, strict=True):
                            np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9 * max(1, np.abs(b).max()))
    with pytest.raises(ValueError, match="regularization"):
        backward_pass(d, us, u_min, u_max, 1.0, regularization="states")


# ------------------------------------------------------------------------------------ boxqp


def enumerated_boxqp(H, g, lo, hi):
    """Solve the convex box-QP by trying every active set: each dimension free, at lo, or at hi."""
    n = len(g)
    best, best_v = None, np.inf
    for combo in itertools.product((0, 1, 2), repeat=n):
        if any((c == 1 and np.isinf(lo[i])) or (c == 2 and np.isinf(hi[i])) for i, c in enumerate(combo)):
            continue
        x = np.zeros(n)
        fixed = np.array([c != 0 for c in combo])
        x[fixed] = [lo[i] if combo[i] == 1 else hi[i] for i in range(n) if fixed[i]]
        fr = ~fixed
        if fr.any():
            x[fr] = np.linalg.solve(H[np.ix_(fr, fr)], -(g[fr] + H[np.ix_(fr, fixed)] @ x[fixed]))
        if np.all(x >= lo - 1e-12) and np.all(x <= hi + 1e-12):
            v = 0.5 * x @ H @ x + g @ x
            if v < best_v:
                best, best_v = x, v
    return best


def test_boxqp_matches_enumeration_and_scipy():
    rng = np.random.default_rng(7)
    for _ in range(60):
        n = int(rng.integers(1, 5))
        M = rng.standard_normal((n, n))
        H = M @ M.T + 0.05 * np.eye(n)
        g = 3.0 * rng.standard_normal(n)
        lo, hi = -rng.uniform(0.0, 1.0, n), rng.uniform(0.0, 1.0, n)
        lo[rng.random(n) < 0.2] = -np.inf
        x0 = rng.uniform(-2, 2, n)
        res = boxqp(H, g, lo, hi, x0)
        assert res.status >= 1
        ref = enumerated_boxqp(H, g, lo, hi)
        np.testing.assert_allclose(res.x, ref, atol=1e-7)
        sp = minimize(
            lambda x, H=H, g=g: 0.5 * x @ H @ x + g @ x,
            np.zeros(n),
            jac=lambda x, H=H, g=g: H @ x + g,
            bounds=[(None if np.isinf(a) else a, b) for a, b in zip(lo, hi, strict=True)],
            method="L-BFGS-B",
            options={"ftol": 1e-15, "gtol": 1e-12},
        )
        np.testing.assert_allclose(res.x, sp.x, atol=1e-5)
        assert np.all(res.x >= lo) and np.all(res.x <= hi)
        # The factor returned is the free block's: it gives the feedback rows.
        if res.chol is not None:
            Hf = H[np.ix_(res.free, res.free)]
            np.testing.assert_allclose(res.chol @ res.chol.T, Hf, atol=1e-10)


def test_boxqp_reads_lower_triangle_and_reports_indefinite():
    H = np.array([[2.0, 99.0], [0.5, 1.0]])  # upper triangle is garbage
    g = np.array([-1.0, 1.0])
    lo, hi = np.full(2, -1.0), np.full(2, 1.0)
    sym = np.array([[2.0, 0.5], [0.5, 1.0]])
    np.testing.assert_allclose(boxqp(H, g, lo, hi).x, boxqp(sym, g, lo, hi).x)
    np.testing.assert_allclose(boxqp(H, g, lo, hi).x, enumerated_boxqp(sym, g, lo, hi), atol=1e-9)
    res = boxqp(np.array([[1.0, 0.0], [0.0, -1.0]]), np.array([0.1, 0.1]), lo, hi)
    assert res.status == -1
    # All dimensions clamped needs no factorisation, so it succeeds even when H is indefinite.
    res = boxqp(np.array([[-1.0, 0.0], [0.0, -1.0]]), np.array([1.0, -1.0]), lo, hi, np.array([-1.0, 1.0]))
    assert res.status == 6 and np.array_equal(res.x, [-1.0, 1.0])
