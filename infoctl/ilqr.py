"""Control-limited iLQR (Tassa, Mansard and Todorov 2014) on an :class:`~infoctl.ocp.OCP`.

Notation (as in :mod:`infoctl.ocp`; shapes given everywhere):

- ``T`` horizon, ``nx`` states, ``nu`` inputs; ``xs`` (T+1, nx), ``us`` (T, nu).
- ``k`` (T, nu) feedforward steps and ``K`` (T, nu, nx) feedback gains of the local policy
  ``u_new[t] = clip(u[t] + alpha k[t] + K[t] (x_new[t] - x[t]), u_min, u_max)``.
- ``Q``-function expansion at stage t: ``Qx`` (nx,), ``Qu`` (nu,), ``Qxx`` (nx, nx),
  ``Quu`` (nu, nu), ``Qux`` (nu, nx); value function ``Vx`` (nx,), ``Vxx`` (nx, nx).
- ``dV`` (2,): the expected cost reduction of a step alpha is ``-(alpha dV[0] + alpha^2 dV[1])``.
- ``lam`` is the Levenberg-Marquardt regularisation added to ``Quu``; ``lam_al`` and ``mu_al`` are the
  multipliers and penalty of the augmented Lagrangian that handles the state bounds.

iLQR uses first-order dynamics (``fx``, ``fu``; no second derivatives of ``f``) and the exact cost
gradients and Hessians of :meth:`OCP.derivatives`, evaluated once per iteration by CasADi ``map``.
"""

from __future__ import annotations

import math
import time
from typing import NamedTuple

import casadi as ca
import numpy as np

from infoctl.ocp import OCP, Derivatives, Solution

__all__ = ["solve_ilqr", "backward_pass", "boxqp", "BoxQPResult"]

#: boxqp status codes (>= 1 means success), Tassa's numbering.
BOXQP_MESSAGES = {
    -1: "Hessian of the free subspace is not positive definite",
    0: "no descent direction found",
    1: "maximum number of iterations",
    2: "line search failed (step below min_step)",
    4: "relative improvement below min_rel_improve",
    5: "gradient norm of the free subspace below min_grad",
    6: "all dimensions clamped",
}


class BoxQPResult(NamedTuple):
    """Result of :func:`boxqp`.

    Attributes:
        x: (n,) minimiser.  status: code >= 1 on success (see ``BOXQP_MESSAGES``).
        free: (n,) bool, the dimensions not clamped at a bound.
        chol: (nf, nf) lower Cholesky factor of ``H[free][:, free]`` (nf = free.sum()), or None when no
            factorisation was made (all clamped, or failure).
        iterations: projected-Newton iterations.
    """

    x: np.ndarray
    status: int
    free: np.ndarray
    chol: np.ndarray | None
    iterations: int


def _chol_solve(L: np.ndarray, b: np.ndarray) -> np.ndarray:
    # The blocks are tiny (nu x nu): numpy's dense solve beats scipy's triangular solvers on
    # call overhead, and L only certifies positive definiteness.
    return np.linalg.solve(L.T, np.linalg.solve(L, b))


def boxqp(
    H: np.ndarray,
    g: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    x0: np.ndarray | None = None,
    *,
    max_iter: int = 100,
    min_grad: float = 1e-8,
    min_rel_improve: float = 1e-8,
    step_dec: float = 0.6,
    min_step: float = 1e-22,
    armijo: float = 0.1,
) -> BoxQPResult:
    """Minimise ``1/2 x' H x + g' x`` subject to ``lower <= x <= upper`` by projected Newton.

    Args:
        H: (n, n) Hessian; only its lower triangle is read (it is symmetrised from it).
        g: (n,) gradient.  lower, upper: (n,) bounds (may be infinite).
        x0: (n,) warm start, clamped to the box (default: zeros clamped to the box).
        max_iter, min_grad, min_rel_improve, step_dec, min_step, armijo: Tassa's defaults.

    Returns:
        :class:`BoxQPResult`; ``status < 1`` means failure (``x`` is then the last iterate).
    """
    H = np.asarray(H, dtype=float)
    H = np.tril(H) + np.tril(H, -1).T
    g = np.asarray(g, dtype=float).reshape(-1)
    lower = np.asarray(lower, dtype=float).reshape(-1)
    upper = np.asarray(upper, dtype=float).reshape(-1)
    n = g.shape[0]
    x = np.zeros(n) if x0 is None else np.asarray(x0, dtype=float).reshape(-1).copy()
    x = np.minimum(np.maximum(x, lower), upper)
    clamped = np.zeros(n, dtype=bool)
    free = ~clamped
    chol: np.ndarray | None = None
    value = x @ g + 0.5 * x @ H @ x
    old_value = 0.0
    status = 0
    it = 0
    for it in range(1, max_iter + 1):
        if it > 1 and (old_value - value) < min_rel_improve * abs(old_value):
            status = 4
            break
        old_value = value
        grad = g + H @ x
        old_clamped = clamped
        clamped = ((x == lower) & (grad > 0)) | ((x == upper) & (grad < 0))
        free = ~clamped
        if clamped.all():
            status = 6
            chol = None
            break
        # Refactor only when the active set moved: the Newton system is unchanged otherwise.
        if it == 1 or chol is None or np.any(old_clamped != clamped):
            try:
                chol = np.linalg.cholesky(H[np.ix_(free, free)])
            except np.linalg.LinAlgError:
                chol = None
                status = -1
                break
        if np.linalg.norm(grad[free]) < min_grad:
            status = 5
            break
        # Newton step on the free subspace with the clamped dimensions held at their bounds.
        grad_clamped = g + H @ (x * clamped)
        search = np.zeros(n)
        search[free] = -_chol_solve(chol, grad_clamped[free]) - x[free]
        sdotg = search @ grad
        if not sdotg < 0:
            status = 0
            break
        step = 1.0
        xc = np.minimum(np.maximum(x + step * search, lower), upper)
        vc = xc @ g + 0.5 * xc @ H @ xc
        ok = True
        while (vc - value) / (step * sdotg) < armijo:
            step *= step_dec
            xc = np.minimum(np.maximum(x + step * search, lower), upper)
            vc = xc @ g + 0.5 * xc @ H @ xc
            if step < min_step:
                ok = False
                break
        if not ok:
            status = 2
            break
        x, value = xc, vc
    else:
        status = 1
    return BoxQPResult(x, status, free, chol, it)


def backward_pass(
    d: Derivatives,
    us: np.ndarray,
    u_min: np.ndarray,
    u_max: np.ndarray,
    reg: float = 0.0,
    k_warm: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Control-limited Riccati recursion of iLQR along a trajectory.

    Args:
        d: derivatives along the trajectory (``fx`` (T, nx, nx), ``fu`` (T, nx, nu), ``lx`` (T, nx),
            ``lu`` (T, nu), ``lxx`` (T, nx, nx), ``luu`` (T, nu, nu), ``lux`` (T, nu, nx), ``hx`` (nx,),
            ``hxx`` (nx, nx)); ``d.l`` and ``d.h`` are not used.
        us: (T, nu) inputs of the trajectory (the step ``k`` is bounded by ``u_min - us``, ``u_max - us``).
        u_min, u_max: (nu,) input bounds (may be infinite).
        reg: regularisation ``lam >= 0`` added to ``Quu`` (Tassa's ``regType = 1``); the value function
            is updated with the unregularised ``Quu``.
        k_warm: (T, nu) warm start of the box-QP at each stage (e.g. the previous iteration's ``k``);
            default: the step just computed for stage t+1 (zeros at T-1).

    Returns:
        ``(k (T, nu), K (T, nu, nx), dV (2,))``, with the rows of ``K[t]`` of inputs clamped at a bound set
        to 0; or None when the pass fails (``Quu`` of the free inputs not positive definite, the box-QP
        failing, or a non-finite number).
    """
    us = np.asarray(us, dtype=float)
    T, nu = us.shape
    nx = d.hx.shape[0]
    u_min = np.broadcast_to(np.asarray(u_min, dtype=float), (nu,))
    u_max = np.broadcast_to(np.asarray(u_max, dtype=float), (nu,))
    bounded = bool(np.any(np.isfinite(u_min)) or np.any(np.isfinite(u_max)))
    k = np.zeros((T, nu))
    K = np.zeros((T, nu, nx))
    dV = np.zeros(2)
    Vx = np.asarray(d.hx, dtype=float).copy()
    Vxx = np.asarray(d.hxx, dtype=float).copy()
    eye = reg * np.eye(nu)
    with np.errstate(all="ignore"):
        for t in range(T - 1, -1, -1):
            fx, fu = d.fx[t], d.fu[t]
            Qx = d.lx[t] + fx.T @ Vx
            Qu = d.lu[t] + fu.T @ Vx
            VxxFx = Vxx @ fx
            Qxx = d.lxx[t] + fx.T @ VxxFx
            Qux = d.lux[t] + fu.T @ VxxFx
            Quu = d.luu[t] + fu.T @ Vxx @ fu
            if not (np.all(np.isfinite(Quu)) and np.all(np.isfinite(Qux)) and np.all(np.isfinite(Qu))):
                return None
            QuuF = Quu + eye
            if bounded:
                warm = k_warm[t] if k_warm is not None else (k[t + 1] if t + 1 < T else np.zeros(nu))
                res = boxqp(QuuF, Qu, u_min - us[t], u_max - us[t], warm)
                if res.status < 1:
                    return None
                kt = res.x
                if res.chol is not None:
                    K[t][res.free] = -_chol_solve(res.chol, Qux[res.free])
            else:
                try:
                    L = np.linalg.cholesky(QuuF)
                except np.linalg.LinAlgError:
                    return None
                sol = -_chol_solve(L, np.column_stack([Qu, Qux]))
                kt = sol[:, 0]
                K[t] = sol[:, 1:]
            k[t] = kt
            Kt = K[t]
            dV[0] += kt @ Qu
            dV[1] += 0.5 * kt @ Quu @ kt
            Vx = Qx + Kt.T @ (Quu @ kt) + Kt.T @ Qu + Qux.T @ kt
            Vxx = Qxx + Kt.T @ Quu @ Kt + Kt.T @ Qux + Qux.T @ Kt
            Vxx = 0.5 * (Vxx + Vxx.T)
    if not (np.all(np.isfinite(k)) and np.all(np.isfinite(K)) and np.all(np.isfinite(dV))):
        return None
    return k, K, dV
