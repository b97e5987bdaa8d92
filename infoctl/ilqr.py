"""Control-limited iLQR (Tassa, Mansard and Todorov 2014) on an :class:`~infoctl.ocp.OCP`.

Notation (as in :mod:`infoctl.ocp`; shapes given everywhere):

- ``T`` horizon, ``nx`` states, ``nu`` inputs; ``xs`` (T+1, nx), ``us`` (T, nu).
- ``k`` (T, nu) feedforward steps and ``K`` (T, nu, nx) feedback gains of the local policy
  ``u_new[t] = clip(u[t] + alpha k[t] + K[t] (x_new[t] - x[t]), u_min, u_max)``.
- ``Q``-function expansion at stage t: ``Qx`` (nx,), ``Qu`` (nu,), ``Qxx`` (nx, nx),
  ``Quu`` (nu, nu), ``Qux`` (nu, nx); value function ``Vx`` (nx,), ``Vxx`` (nx, nx).
- ``dV`` (2,): the expected cost reduction of a step alpha is ``-(alpha dV[0] + alpha^2 dV[1])``.
- ``lam`` is the Levenberg-Marquardt regularisation, added to ``Quu`` (``regularization="control"``)
  or as a proximal term ``lam/2 |x_t - x_t^old|^2`` on the states (``"state"``); ``lam_al`` and
  ``mu_al`` are the multipliers and penalty of the augmented Lagrangian that handles the state bounds.

iLQR uses first-order dynamics (``fx``, ``fu``; no second derivatives of ``f``) and the exact cost
gradients and Hessians of :meth:`OCP.derivatives`, evaluated once per iteration by CasADi ``map``.
The backward pass runs as one compiled CasADi ``mapaccum`` (:func:`_backward_function`; the
whole algorithm, box-QP included, for one input, and the passes without an active bound for
more), the Python recursion with :func:`boxqp` otherwise; the closed-loop rollout is one
``mapaccum`` too (:func:`_forward_function`).
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import NamedTuple

import casadi as ca
import numpy as np

from infoctl.ocp import _MAPACCUM_MAX_P, OCP, Derivatives, Solution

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


_BACKWARD_FNS: dict[tuple[int, int, int], ca.Function] = {}


def _backward_function(nx: int, nu: int, T: int) -> ca.Function:
    """The common case of :func:`backward_pass` as one compiled CasADi Function (cached per shape).

    ``bwd(V0 (nV,), D (nd, T), C (2 + 2 nu, T)) -> (V (nV, T), k (nu, T), K (nu nx, T))`` runs
    the recursion over the columns of ``D`` (stage data, last stage first: column-major fx, fu,
    lx, lu, lxx, luu, lux, u, k_warm) with ``C`` the repeated (reg, use k_warm, u_min, u_max).
    ``V`` (nV = nx + nx^2 + 3 + nu) holds Vx, vec(Vxx), dV, a failure count and the k of the
    stage just done (the box-QP's warm start without k_warm). Failures are the stages that need
    :func:`boxqp` beyond what is done here: with nu > 1 every stage where ``Quu + reg I`` is not
    positive definite (LAPACK's Cholesky test, pivots > 0) or the Newton step leaves the box.
    With nu = 1 the box-QP is done here exactly: a positive curvature gives the clipped Newton
    step (no feedback where it clips), a curvature <= 0 succeeds only when the clamped warm start
    sits at a bound with the gradient pushing outward (Tassa's "all clamped"), else it fails.
    With a count of 0 the result is that of :func:`backward_pass` (the same operations in
    compiled form); otherwise the caller runs the Python recursion.
    """
    key = (nx, nu, T)
    fn = _BACKWARD_FNS.get(key)
    if fn is not None:
        return fn
    SX = ca.SX
    nV = nx + nx * nx + 3 + nu
    V = SX.sym("V", nV)
    Vx, Vxx = V[:nx], ca.reshape(V[nx : nx + nx * nx], nx, nx)
    dV0, dV1, bad = V[nx + nx * nx], V[nx + nx * nx + 1], V[nx + nx * nx + 2]
    k_prev = V[nx + nx * nx + 3 :]
    sizes = [nx * nx, nx * nu, nx, nu, nx * nx, nu * nu, nu * nx, nu, nu]
    D = SX.sym("D", sum(sizes))
    parts, o = [], 0
    for n in sizes:
        parts.append(D[o : o + n])
        o += n
    fx, fu = ca.reshape(parts[0], nx, nx), ca.reshape(parts[1], nx, nu)
    lx, lu = parts[2], parts[3]
    lxx, luu, lux = ca.reshape(parts[4], nx, nx), ca.reshape(parts[5], nu, nu), ca.reshape(parts[6], nu, nx)
    u, kw = parts[7], parts[8]
    C = SX.sym("C", 2 + 2 * nu)
    reg, use_warm, lo, hi = C[0], C[1], C[2 : 2 + nu], C[2 + nu :]
    VxxFx = ca.mtimes(Vxx, fx)
    Qx = lx + ca.mtimes(fx.T, Vx)
    Qxx = lxx + ca.mtimes(fx.T, VxxFx)
    Qu = lu + ca.mtimes(fu.T, Vx)
    Qux = lux + ca.mtimes(fu.T, VxxFx)
    Quu = luu + ca.mtimes(ca.mtimes(fu.T, Vxx), fu)
    QuuF = Quu + reg * SX.eye(nu)
    rhs = ca.horzcat(Qu, Qux)
    if nu == 1:
        q = QuuF[0, 0]
        pd = q > 0
        sol = -rhs / q
        kt = sol[:, 0]
        unew = u + kt
        inside = ca.logic_and(unew > lo, unew < hi)
        kt = ca.if_else(inside, kt, ca.fmin(ca.fmax(kt, lo - u), hi - u))
        # curvature <= 0: boxqp's first iteration from the clamped warm start
        xw = ca.fmin(ca.fmax(ca.if_else(use_warm, kw, k_prev), lo - u), hi - u)
        gw = Qu + q * xw
        clamped = ca.logic_or(ca.logic_and(xw == lo - u, gw > 0), ca.logic_and(xw == hi - u, gw < 0))
        fail = ca.logic_and(ca.logic_not(pd), ca.logic_not(clamped))
        kt = ca.if_else(pd, kt, xw)
        Kt = ca.if_else(ca.logic_and(pd, inside), sol[:, 1:], SX.zeros(1, nx))
    else:
        # Cholesky QuuF = L L^T (pivots > 0 is LAPACK's test), then the two triangular solves.
        L = [[None] * nu for _ in range(nu)]
        fail = 0
        for j in range(nu):
            dj = QuuF[j, j]
            for m in range(j):
                dj = dj - L[j][m] ** 2
            fail = fail + (dj <= 0)
            L[j][j] = ca.sqrt(dj)
            for i in range(j + 1, nu):
                sij = QuuF[i, j]
                for m in range(j):
                    sij = sij - L[i][m] * L[j][m]
                L[i][j] = sij / L[j][j]
        y = [None] * nu
        for i in range(nu):
            r = rhs[i, :]
            for m in range(i):
                r = r - L[i][m] * y[m]
            y[i] = r / L[i][i]
        z = [None] * nu
        for i in reversed(range(nu)):
            r = y[i]
            for m in range(i + 1, nu):
                r = r - L[m][i] * z[m]
            z[i] = r / L[i][i]
        sol = -ca.vertcat(*z)
        kt = sol[:, 0]
        unew = u + kt
        outside = 0
        for i in range(nu):
            outside = outside + ca.logic_not(ca.logic_and(unew[i] > lo[i], unew[i] < hi[i]))
        fail = fail + outside
        Kt = sol[:, 1:]
    Quuk = ca.mtimes(Quu, kt)
    dV0n = dV0 + ca.dot(kt, Qu)
    dV1n = dV1 + 0.5 * ca.dot(kt, Quuk)
    Vxn = Qx + ca.mtimes(Kt.T, Quuk + Qu) + ca.mtimes(Qux.T, kt)
    Vxxn = Qxx + ca.mtimes(Kt.T, ca.mtimes(Quu, Kt) + Qux) + ca.mtimes(Qux.T, Kt)
    Vxxn = 0.5 * (Vxxn + Vxxn.T)
    Vn = ca.vertcat(Vxn, ca.vec(Vxxn), dV0n, dV1n, bad + fail, kt)
    step = ca.Function("ilqr_backward_step", [V, D, C], [Vn, kt, ca.vec(Kt)])
    fn = step.mapaccum("ilqr_backward", T)
    _BACKWARD_FNS[key] = fn
    return fn


def _backward_fast(
    d: Derivatives,
    us: np.ndarray,
    u_min: np.ndarray,
    u_max: np.ndarray,
    reg: float,
    k_warm: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """:func:`backward_pass` by :func:`_backward_function`; None when a stage needs the box-QP
    (or anything is not finite), for the caller to run the Python recursion."""
    T, nu = us.shape
    nx = d.hx.shape[0]
    fn = _backward_function(nx, nu, T)

    def cols(a):  # (T, r, c) -> (r c, T), column-major blocks, last stage first
        return a[::-1].transpose(0, 2, 1).reshape(T, -1).T

    D = np.concatenate(
        [
            cols(d.fx), cols(d.fu), d.lx[::-1].T, d.lu[::-1].T, cols(d.lxx), cols(d.luu), cols(d.lux),
            us[::-1].T, np.zeros((nu, T)) if k_warm is None else np.asarray(k_warm, dtype=float)[::-1].T,
        ]
    )  # fmt: skip
    C = np.repeat(np.concatenate([[reg, k_warm is not None], u_min, u_max])[:, None], T, axis=1)
    V0 = np.concatenate([d.hx, np.asarray(d.hxx, dtype=float).ravel("F"), np.zeros(3 + nu)])
    Vs, ks, Ks = fn(V0, D, C)
    Vlast = np.asarray(Vs[:, -1]).reshape(-1)
    if Vlast[nx + nx * nx + 2] != 0.0:
        return None
    k = np.asarray(ks).T[::-1].copy()
    K = np.asarray(Ks).T.reshape(T, nx, nu)[::-1].transpose(0, 2, 1).copy()
    dV = Vlast[nx + nx * nx : nx + nx * nx + 2].copy()
    if not (np.all(np.isfinite(k)) and np.all(np.isfinite(K)) and np.all(np.isfinite(dV))):
        return None
    return k, K, dV


def _check_regularization(value) -> None:
    if value not in ("control", "state"):
        raise ValueError(f"regularization: expected 'control' or 'state', got {value!r}")


def backward_pass(
    d: Derivatives,
    us: np.ndarray,
    u_min: np.ndarray,
    u_max: np.ndarray,
    reg: float = 0.0,
    k_warm: np.ndarray | None = None,
    compiled: bool = True,
    regularization: str = "control",
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Control-limited Riccati recursion of iLQR along a trajectory.

    Args:
        d: derivatives along the trajectory (``fx`` (T, nx, nx), ``fu`` (T, nx, nu), ``lx`` (T, nx),
            ``lu`` (T, nu), ``lxx`` (T, nx, nx), ``luu`` (T, nu, nu), ``lux`` (T, nu, nx), ``hx`` (nx,),
            ``hxx`` (nx, nx)); ``d.l`` and ``d.h`` are not used.
        us: (T, nu) inputs of the trajectory (the step ``k`` is bounded by ``u_min - us``, ``u_max - us``).
        u_min, u_max: (nu,) input bounds (may be infinite).
        reg: regularisation ``lam >= 0``; see ``regularization``.
        k_warm: (T, nu) warm start of the box-QP at each stage (e.g. the previous iteration's ``k``);
            default: the step just computed for stage t+1 (zeros at T-1).
        compiled: first try the recursion as one compiled CasADi Function
            (:func:`_backward_function`, about 10 times faster than the Python loop); it is the
            whole pass with nu = 1 (its result, or its failure, is returned) and, with nu > 1,
            covers passes where no stage needs the box-QP; otherwise (or with
            ``compiled=False``) the Python recursion below runs.
        regularization: ``"control"``: ``lam`` is added to ``Quu`` (Tassa's ``regType = 1``) and the
            value function is updated with the unregularised ``Quu``. ``"state"``: a proximal term
            ``lam/2 |dx_t|^2`` on every state x_1..x_T (``lam I`` added to ``lxx[1:]`` and ``hxx``),
            solved exactly by the recursion (the Levenberg-Marquardt step in the metric of the
            state deviations; Tassa's ``regType = 2`` adds ``lam I`` to ``V_xx`` stage by stage
            without carrying it into the value function).

    Returns:
        ``(k (T, nu), K (T, nu, nx), dV (2,))``, with the rows of ``K[t]`` of inputs clamped at a bound set
        to 0; or None when the pass fails (``Quu`` of the free inputs not positive definite, the box-QP
        failing, or a non-finite number).
    """
    us = np.asarray(us, dtype=float)
    T, nu = us.shape
    nx = d.hx.shape[0]
    _check_regularization(regularization)
    if regularization == "state" and reg > 0:
        lxx = d.lxx.copy()
        lxx[1:] += reg * np.eye(nx)  # x_0 is given: no deviation to penalise
        d = dataclasses.replace(d, lxx=lxx, hxx=np.asarray(d.hxx, dtype=float) + reg * np.eye(nx))
        reg = 0.0
    u_min = np.broadcast_to(np.asarray(u_min, dtype=float), (nu,))
    u_max = np.broadcast_to(np.asarray(u_max, dtype=float), (nu,))
    if compiled:
        with np.errstate(all="ignore"):
            res = _backward_fast(d, us, u_min, u_max, reg, k_warm)
        # With nu = 1 the compiled pass is the whole algorithm (box-QP included): its failure is
        # the Python recursion's failure too, so that is not run again.
        if res is not None or nu == 1:
            return res
    bounded = bool(np.any(np.isfinite(u_min)) or np.any(np.isfinite(u_max)))
    k = np.zeros((T, nu))
    K = np.zeros((T, nu, nx))
    dV = np.zeros(2)
    Vx = np.asarray(d.hx, dtype=float).copy()
    Vxx = np.asarray(d.hxx, dtype=float).copy()
    eye = reg * np.eye(nu)
    # Per-stage numpy calls on tiny matrices are overhead-bound: transpose once, and carry
    # [Qu | Qux] as one (nu, 1+nx) block so each stage does one solve.
    fxT = d.fx.transpose(0, 2, 1)
    fuT = d.fu.transpose(0, 2, 1)
    lu_lux = np.concatenate([d.lu[:, :, None], d.lux], axis=2)
    with np.errstate(all="ignore"):
        for t in range(T - 1, -1, -1):
            VxxFx = Vxx @ d.fx[t]
            Qx = d.lx[t] + fxT[t] @ Vx
            Qxx = d.lxx[t] + fxT[t] @ VxxFx
            QuQux = lu_lux[t] + fuT[t] @ np.column_stack([Vx, VxxFx])
            Qu, Qux = QuQux[:, 0], QuQux[:, 1:]
            Quu = d.luu[t] + fuT[t] @ Vxx @ d.fu[t]
            QuuF = Quu + eye
            if nu == 1:
                # A scalar Quu: positive definiteness and the solve without LAPACK's call overhead.
                q = float(QuuF[0, 0])
                sol = -QuQux / q if q > 0 else None
            else:
                try:
                    np.linalg.cholesky(QuuF)  # the positive-definiteness test
                    sol = -np.linalg.solve(QuuF, QuQux)
                except np.linalg.LinAlgError:
                    sol = None
            if sol is not None:
                # Unconstrained Newton step first: when it stays inside the box it is the box-QP's
                # solution with every input free, at a fraction of the projected-Newton cost.
                kt = sol[:, 0]
                unew = us[t] + kt
                if not bounded or np.all((unew > u_min) & (unew < u_max)):
                    K[t] = sol[:, 1:]
                elif nu == 1:
                    # One input with positive curvature: the box-QP solution is the clipped Newton
                    # step, clamped (so no feedback) at the bound.
                    kt = np.minimum(np.maximum(kt, u_min - us[t]), u_max - us[t])
                else:
                    sol = None
            if sol is None:
                if not bounded or not np.all(np.isfinite(QuQux)) or not np.all(np.isfinite(QuuF)):
                    return None
                warm = k_warm[t] if k_warm is not None else (k[t + 1] if t + 1 < T else np.zeros(nu))
                res = boxqp(QuuF, Qu, u_min - us[t], u_max - us[t], warm)
                if res.status < 1:
                    return None
                kt = res.x
                if res.chol is not None:
                    K[t][res.free] = -_chol_solve(res.chol, Qux[res.free])
            k[t] = kt
            Kt = K[t]
            Quuk = Quu @ kt
            dV[0] += kt @ Qu
            dV[1] += 0.5 * kt @ Quuk
            Vx = Qx + Kt.T @ (Quuk + Qu) + Qux.T @ kt
            Vxx = Qxx + Kt.T @ (Quu @ Kt + Qux) + Qux.T @ Kt
            Vxx = 0.5 * (Vxx + Vxx.T)
    if not (np.all(np.isfinite(k)) and np.all(np.isfinite(K)) and np.all(np.isfinite(dV))):
        return None
    return k, K, dV


# ---------------------------------------------------------------------------------------- solver
_DEFAULTS: dict[str, object] = {
    "max_iter": 500,
    "tol_fun": 1e-7,
    "tol_grad": 1e-4,
    "lambda_init": 1.0,
    "dlambda_init": 1.0,
    "lambda_factor": 1.6,
    "lambda_min": 1e-6,
    "lambda_max": 1e10,
    "lambda_grad": 1e-5,
    "z_min": 0.0,
    "alphas": tuple(10.0 ** np.linspace(0.0, -3.0, 11)),
    "state_tol": 1e-4,
    "mu_al_init": 1.0,
    "mu_al_factor": 10.0,
    "mu_al_max": 1e10,
    "al_decrease": 0.25,
    "al_max_outer": 20,
    "al_tol_init": 300.0,
    "al_tol_factor": 0.1,
    "final_gains": True,
    "gains": "plain",
    "regularization": "control",
    "state_fallback": True,
}

#: Tassa's MATLAB option names, accepted as aliases.
_ALIASES = {
    "maxIter": "max_iter",
    "tolFun": "tol_fun",
    "tolGrad": "tol_grad",
    "lambda": "lambda_init",
    "dlambda": "dlambda_init",
    "lambdaFactor": "lambda_factor",
    "lambdaMin": "lambda_min",
    "lambdaMax": "lambda_max",
    "zMin": "z_min",
    "Alpha": "alphas",
}


def _options(given: dict) -> dict:
    opt = dict(_DEFAULTS)
    for key, value in given.items():
        name = _ALIASES.get(key, key)
        if name not in _DEFAULTS:
            valid = ", ".join(sorted(_DEFAULTS))
            raise TypeError(f"solve_ilqr: unknown option {key!r} (valid: {valid})")
        opt[name] = value
    if int(opt["max_iter"]) < 1:
        raise ValueError(f"max_iter: expected an integer >= 1, got {opt['max_iter']!r}")
    opt["max_iter"] = int(opt["max_iter"])
    if opt["gains"] not in ("plain", "augmented"):
        raise ValueError(f"gains: expected 'plain' or 'augmented', got {opt['gains']!r}")
    _check_regularization(opt["regularization"])
    opt["alphas"] = tuple(float(a) for a in np.atleast_1d(np.asarray(opt["alphas"], dtype=float)))
    if not opt["alphas"] or min(opt["alphas"]) <= 0:
        raise ValueError(f"alphas: expected positive step sizes, got {opt['alphas']!r}")
    return opt


def _forward_function(ocp: OCP) -> ca.Function:
    """One CasADi Function for the whole closed-loop forward pass, built once per problem.

    ``fw(x0 (nx,), U (nu, T), X (nx, T), k (nu, T), Kv (nu*nx, T), alpha, p_f, u_min, u_max)
    -> (X_new[1..T] (nx, T), U_new (nu, T))`` with ``Kv[:, t]`` the column-major ``K[t]`` and
    ``p_f = ocp.dynamics_p()``, the entries of p the dynamics read (for the info-energy OCP one
    or a few dynamics parameters out of ~1e5 belief factors, which are then never copied).

    The step is the OCP's :meth:`~infoctl.ocp.OCP.dynamics_step` under the policy, expanded to
    SX and mapped over t by ``mapaccum`` (building costs the same for any T); with many dynamics
    parameters it is unrolled instead, so that they are shared rather than repeated per step.
    """

    def make() -> ca.Function:
        nx, nu, T = ocp.nx, ocp.nu, ocp.horizon
        nf = len(ocp.dynamics_p_entries())
        x, ur, xr = ca.MX.sym("x", nx), ca.MX.sym("u", nu), ca.MX.sym("xref", nx)
        k, Kv, alpha = ca.MX.sym("k", nu), ca.MX.sym("K", nu * nx), ca.MX.sym("alpha")
        lo, hi, pf = ca.MX.sym("u_min", nu), ca.MX.sym("u_max", nu), ca.MX.sym("p_f", nf)
        un = ca.fmin(ca.fmax(ur + alpha * k + ca.reshape(Kv, nu, nx) @ (x - xr), lo), hi)
        step = ca.Function(
            "ilqr_step", [x, ur, xr, k, Kv, alpha, pf, lo, hi], [ocp.dynamics_step()(x, un, pf), un]
        )
        try:
            step = step.expand()
        except RuntimeError:
            pass
        X0, U, X = ca.MX.sym("x0", nx), ca.MX.sym("U", nu, T), ca.MX.sym("X", nx, T)
        k_, K_ = ca.MX.sym("k", nu, T), ca.MX.sym("K", nu * nx, T)
        A, Pf = ca.MX.sym("alpha"), ca.MX.sym("p_f", nf)
        Lo, Hi = ca.MX.sym("u_min", nu), ca.MX.sym("u_max", nu)
        if nf <= _MAPACCUM_MAX_P:
            acc = step.mapaccum("ilqr_rollout", T)
            ones = ca.DM.ones(1, T)
            xs, us = acc(
                X0, U, X, k_, K_, A * ones, ca.repmat(Pf, 1, T), ca.repmat(Lo, 1, T), ca.repmat(Hi, 1, T)
            )
        else:
            # One C-level loop over t per rollout instead of T Python calls into CasADi.
            xc, xl, ul = X0, [], []
            for t in range(T):
                xc, u_t = step(xc, U[:, t], X[:, t], k_[:, t], K_[:, t], A, Pf, Lo, Hi)
                xl.append(xc)
                ul.append(u_t)
            xs, us = ca.horzcat(*xl), ca.horzcat(*ul)
        return ca.Function("ilqr_forward", [X0, U, X, k_, K_, A, Pf, Lo, Hi], [xs, us])

    return ocp._mapped("ilqr_forward", make)


class _AugmentedLagrangian:
    """PHR augmented Lagrangian of the state box on x_1..x_T (x_0 is given and not constrained).

    With ``g = x - x_max`` (upper) and ``g = x_min - x`` (lower), the term added to J is
    ``sum 1/(2 mu) (max(0, lam + mu g)^2 - lam^2)``. Multipliers ``lam_up``, ``lam_lo`` are (T, nx).
    """

    def __init__(self, ocp: OCP, mu: float) -> None:
        T, nx = ocp.horizon, ocp.nx
        self.up = np.isfinite(ocp.x_max)
        self.lo = np.isfinite(ocp.x_min)
        # Infinite bounds become 0 under the masks, so no inf - inf appears.
        self.x_max = np.where(self.up, ocp.x_max, 0.0)
        self.x_min = np.where(self.lo, ocp.x_min, 0.0)
        self.lam_up = np.zeros((T, nx))
        self.lam_lo = np.zeros((T, nx))
        self.mu = float(mu)

    def _shifted(self, xs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x = xs[1:]
        cu = np.where(self.up, self.lam_up + self.mu * (x - self.x_max), 0.0)
        cl = np.where(self.lo, self.lam_lo + self.mu * (self.x_min - x), 0.0)
        return cu, cl

    def cost(self, xs: np.ndarray) -> float:
        cu, cl = self._shifted(xs)
        s = np.maximum(cu, 0.0) ** 2 - self.lam_up**2 + np.maximum(cl, 0.0) ** 2 - self.lam_lo**2
        return float(np.sum(s) / (2.0 * self.mu))

    def augment(self, d: Derivatives, xs: np.ndarray) -> Derivatives:
        """``d`` with the AL gradient and (generalised) Hessian added to lx, lxx (t >= 1), hx, hxx."""
        cu, cl = self._shifted(xs)
        grad = np.maximum(cu, 0.0) - np.maximum(cl, 0.0)  # (T, nx), rows for x_1..x_T
        curv = self.mu * ((cu > 0).astype(float) + (cl > 0).astype(float))
        T, nx = grad.shape
        lx = d.lx.copy()
        lxx = d.lxx.copy()
        lx[1:] += grad[:-1]
        idx = np.arange(nx)
        lxx[1:, idx, idx] += curv[:-1]
        hxx = d.hxx.copy()
        hxx[idx, idx] += curv[-1]
        return Derivatives(
            fx=d.fx,
            fu=d.fu,
            l=d.l,
            lx=lx,
            lu=d.lu,
            lxx=lxx,
            luu=d.luu,
            lux=d.lux,
            h=d.h,
            hx=d.hx + grad[-1],
            hxx=hxx,
        )

    def estimate(self, xs: np.ndarray) -> dict[str, np.ndarray]:
        """The first-order multiplier estimates max(0, lam + mu g) at ``xs``, (T, nx) each."""
        cu, cl = self._shifted(xs)
        return {"lower": np.maximum(cl, 0.0), "upper": np.maximum(cu, 0.0)}

    def update(self, xs: np.ndarray) -> None:
        cu, cl = self._shifted(xs)
        self.lam_up = np.maximum(cu, 0.0)
        self.lam_lo = np.maximum(cl, 0.0)


def _finite_derivatives(d: Derivatives) -> bool:
    arrays = (d.fx, d.fu, d.lx, d.lu, d.lxx, d.luu, d.lux, d.hx, d.hxx)
    return all(np.all(np.isfinite(a)) for a in arrays) and math.isfinite(d.h)


class _ILQR:
    """State of one solve: the current iterate, its derivatives, the regularisation and counters."""

    def __init__(self, ocp: OCP, opt: dict, us: np.ndarray) -> None:
        self.ocp, self.opt = ocp, opt
        self.T, self.nx, self.nu = ocp.horizon, ocp.nx, ocp.nu
        self.timings = {"derivatives": 0.0, "backward": 0.0, "forward": 0.0}
        self.counts = {
            "derivatives": 0,
            "backward": 0,
            "backward_failures": 0,
            "forward": 0,
            "nonfinite": 0,
            "rejected": 0,
        }
        self.fw = _forward_function(ocp)
        self.p_f = ocp.dynamics_p()
        self.lam = float(opt["lambda_init"])
        self.dlam = float(opt["dlambda_init"])
        self.regularization = str(opt["regularization"])
        self.switched_at: int | None = None  # iteration of the switch to the state regularisation
        self.iterations = 0
        self.al: _AugmentedLagrangian | None = None
        self.us = us
        self.xs = np.empty((self.T + 1, self.nx))
        self.J = math.nan  # true cost of the iterate
        self.J_al = 0.0  # augmented-Lagrangian term of the iterate
        self.d: Derivatives | None = None  # raw derivatives at the iterate (None: not evaluated)
        self.prev: tuple | None = None  # last iterate, for when derivatives at a new one are not finite
        self.k = np.zeros((self.T, self.nu))
        self.K = np.zeros((self.T, self.nu, self.nx))
        self.K_current = False  # K was computed at the current iterate
        self.history: list[float] = []
        self.message = ""

    # -------------------------------------------------------------- numerics, never raising
    def rollout(self, alpha: float, k: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        t0 = time.perf_counter()
        try:
            Kv = K.transpose(0, 2, 1).reshape(self.T, -1).T  # column-major K[t], stacked over t
            X, U = self.fw(
                self.ocp.x0, self.us.T, self.xs[:-1].T, k.T, Kv, alpha, self.p_f,
                self.ocp.u_min, self.ocp.u_max,
            )  # fmt: skip
            xs = np.vstack([self.ocp.x0, np.asarray(X).T])
            # fmin/fmax return the non-NaN argument, so a NaN input could hide behind a bound.
            us = np.clip(np.asarray(U).T, self.ocp.u_min, self.ocp.u_max)
        except RuntimeError:
            return None
        finally:
            self.timings["forward"] += time.perf_counter() - t0
        if not (np.all(np.isfinite(xs)) and np.all(np.isfinite(us))):
            return None
        return xs, us

    def true_cost(self, xs: np.ndarray, us: np.ndarray) -> float:
        t0 = time.perf_counter()
        try:
            c = float(np.sum(self.ocp.costs(xs, us)))
        except RuntimeError:
            c = math.nan
        self.timings["forward"] += time.perf_counter() - t0
        return c if math.isfinite(c) else math.nan

    def derivatives(self, xs: np.ndarray, us: np.ndarray) -> Derivatives | None:
        t0 = time.perf_counter()
        self.counts["derivatives"] += 1
        try:
            d = self.ocp.derivatives(xs, us)
        except RuntimeError:
            d = None
        self.timings["derivatives"] += time.perf_counter() - t0
        return d if d is not None and _finite_derivatives(d) else None

    def augmented(self, d: Derivatives) -> Derivatives:
        return d if self.al is None else self.al.augment(d, self.xs)

    def backward(self, d: Derivatives, reg: float) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        t0 = time.perf_counter()
        self.counts["backward"] += 1
        res = backward_pass(
            d, self.us, self.ocp.u_min, self.ocp.u_max, reg, self.k,
            regularization=self.regularization,
        )  # fmt: skip
        self.timings["backward"] += time.perf_counter() - t0
        if res is None:
            self.counts["backward_failures"] += 1
        return res

    # -------------------------------------------------------------- regularisation schedule
    def increase(self) -> bool:
        """Raise lambda; False when it passes lambda_max."""
        f = self.opt["lambda_factor"]
        self.dlam = max(self.dlam * f, f)
        self.lam = max(self.lam * self.dlam, self.opt["lambda_min"])
        return self.lam <= self.opt["lambda_max"]

    def decrease(self) -> None:
        f = self.opt["lambda_factor"]
        self.dlam = min(self.dlam / f, 1.0 / f)
        # Below lambda_min the regularisation is switched off, as in Tassa's code.
        self.lam = self.lam * self.dlam if self.lam > self.opt["lambda_min"] else 0.0

    # -------------------------------------------------------------- the algorithm
    def start(self) -> bool:
        """Roll out and cost the initial guess; False (with a message) when it is not finite."""
        zeros_K = np.zeros((self.T, self.nu, self.nx))
        self.xs[:] = 0.0
        out = self.rollout(0.0, np.zeros((self.T, self.nu)), zeros_K)
        if out is None:
            # Still return the states of the initial guess (with their NaN) as the best iterate.
            try:
                with np.errstate(all="ignore"):
                    self.xs = self.ocp.rollout(self.us)
            except RuntimeError:
                self.xs[:] = np.nan
            self.message = "the rollout of u_init is not finite (NaN or Inf)"
            return False
        self.xs, self.us = out
        self.J = self.true_cost(self.xs, self.us)
        if not math.isfinite(self.J):
            self.message = "the cost of u_init's rollout is not finite (NaN or Inf)"
            return False
        self.history.append(self.J)
        return True

    def inner(self, tol_grad: float | None = None, tol_fun: float | None = None) -> str:
        """iLQR on J (+ the AL term) from the current iterate; returns a status.

        ``tol_grad``, ``tol_fun``: the stopping tolerances of this solve (default: the options')."""
        opt = self.opt
        tol_grad = float(opt["tol_grad"] if tol_grad is None else tol_grad)
        tol_fun = float(opt["tol_fun"] if tol_fun is None else tol_fun)
        while self.iterations < opt["max_iter"]:
            self.iterations += 1
            if self.d is None:
                d = self.derivatives(self.xs, self.us)
                if d is None:
                    if self.prev is None:
                        self.message = "the derivatives at u_init's rollout are not finite (NaN or Inf)"
                        return "failed"
                    # The accepted step landed where the model has no derivatives: undo it.
                    self.xs, self.us, self.d, self.J, self.lam, self.dlam = self.prev
                    self.J_al = self.al.cost(self.xs) if self.al is not None else 0.0
                    self.prev = None
                    self.history.pop()
                    self.counts["rejected"] += 1
                    if not self.increase():
                        self.message = "lambda > lambda_max after non-finite derivatives"
                        return "diverged"
                    continue
                self.d = d
            da = self.augmented(self.d)
            while True:
                res = self.backward(da, self.lam)
                if res is not None:
                    break
                if not self.increase():
                    if self.regularization == "control" and opt["state_fallback"]:
                        # lambda on Quu cannot bound the growth of Vxx through locally unstable
                        # dynamics and a concave cost; the proximal term on the states can.
                        self.regularization, self.switched_at = "state", self.iterations
                        self.lam, self.dlam = float(opt["lambda_init"]), float(opt["dlambda_init"])
                        continue
                    self.message = "lambda > lambda_max in the backward pass (Quu not positive definite)"
                    return "diverged"
            k, K, dV = res
            self.k, self.K, self.K_current = k, K, True
            gnorm = self.gnorm(k)
            if gnorm < tol_grad and self.lam >= opt["lambda_grad"]:
                # A large lambda also makes k small, so Tassa's test needs lambda < lambda_grad; at a
                # stationary point that would leave only failing line searches until "diverged",
                # so the step is checked once more without regularisation.
                res0 = self.backward(da, 0.0)
                if res0 is not None and self.gnorm(res0[0]) < tol_grad:
                    k, K, dV = res0
                    self.k, self.K = k, K
                    gnorm = self.gnorm(k)
                    self.lam = 0.0
            if gnorm < tol_grad and self.lam < opt["lambda_grad"]:
                self.decrease()
                self.message = f"gradient criterion {gnorm:.3g} < tol_grad"
                return "converged"
            J_old = self.J + self.J_al
            accepted = None
            for alpha in opt["alphas"]:
                self.counts["forward"] += 1
                out = self.rollout(alpha, k, K)
                J_new = math.nan if out is None else self.true_cost(*out)
                if not math.isfinite(J_new):
                    self.counts["nonfinite"] += 1
                    continue
                J_al_new = self.al.cost(out[0]) if self.al is not None else 0.0
                dcost = J_old - (J_new + J_al_new)
                expected = -alpha * (dV[0] + alpha * dV[1])
                z = dcost / expected if expected > 0 else float(np.sign(dcost))
                if z > opt["z_min"]:
                    accepted = (out, J_new, J_al_new, dcost)
                    break
            if accepted is None:
                if not self.increase():
                    self.message = "lambda > lambda_max: no step of the line search reduced the cost"
                    return "diverged"
                continue
            (xs, us), J_new, J_al_new, dcost = accepted
            # The regularisation before the decrease goes with the previous iterate, so that undoing
            # a step also undoes the decrease (otherwise lambda cycles instead of growing).
            self.prev = (self.xs, self.us, self.d, self.J, self.lam, self.dlam)
            self.decrease()
            self.xs, self.us, self.J, self.J_al = xs, us, J_new, J_al_new
            self.d, self.K_current = None, False
            self.history.append(J_new)
            if dcost < tol_fun:
                self.message = f"cost change {dcost:.3g} < tol_fun"
                return "converged"
        self.message = f"max_iter = {opt['max_iter']} iterations reached"
        return "max_iterations"

    def gnorm(self, k: np.ndarray) -> float:
        """Tassa's relative step size: mean over t of max_i abs(k[t, i]) / (abs(u[t, i]) + 1)."""
        return float(np.mean(np.max(np.abs(k) / (np.abs(self.us) + 1.0), axis=1)))

    def final_gains(self) -> None:
        """Gains at the returned iterate when the last backward pass was at the previous one."""
        plain = self.opt["gains"] == "plain" and self.al is not None
        if (self.K_current and not plain) or not self.opt["final_gains"]:
            return
        d = self.d if self.d is not None else self.derivatives(self.xs, self.us)
        if d is None:
            return
        self.d = d
        # "plain": the LQR policy of the OCP's own cost about the plan, without the AL penalty's
        # curvature (which only enforces the state box during the solve and would otherwise make
        # the gains stiff next to a bound); the same definition as IPOPT's gains.
        da = d if plain else self.augmented(d)
        # Unregularised first: that is the local LQR policy of the plan (what IPOPT's gains use).
        base = max(self.lam, self.opt["lambda_min"])
        for reg in (0.0, *(base * 10.0**j for j in range(12))):
            res = self.backward(da, reg)
            if res is not None:
                self.K, self.K_current = res[1], True
                return


def solve_ilqr(ocp: OCP, u_init: np.ndarray, *, warm_start: Solution | None = None, **options) -> Solution:
    """Control-limited iLQR, with an augmented-Lagrangian outer loop for finite state bounds.

    Args:
        ocp: the problem (horizon T, nx states, nu inputs).
        u_init: (T, nu) initial inputs (also (T,) when nu = 1, or (nu,) repeated over t); clipped to
            ``[u_min, u_max]`` before the first rollout.
        warm_start: a previous iLQR :class:`Solution` of a problem with the same T and nx whose AL
            multipliers ``info["al_multipliers"]`` and penalty ``info["mu_al"]`` start this solve
            (instead of zero multipliers and ``mu_al_init``); give its plan as ``u_init`` as well.
            Without state bounds there is nothing to warm-start and it is ignored. Replanning
            from the arm's own optimum takes 1-2 iterations instead of 15: with zero
            multipliers the first AL iteration leaves the optimum for the penalty problem's.
        **options: see the table; Tassa's MATLAB names (``maxIter``, ``tolFun``, ``tolGrad``, ``lambda``,
            ``dlambda``, ``lambdaFactor``, ``lambdaMin``, ``lambdaMax``, ``zMin``, ``Alpha``) are accepted.

    ================  ======================  ==========================================================
    option            default                 meaning
    ================  ======================  ==========================================================
    max_iter          500                     iLQR iterations in total (over all AL outer iterations)
    tol_fun           1e-7                    stop when an accepted step reduces the cost by less
    tol_grad          1e-4                    stop when mean_t max_i abs(k_i) / (abs(u_i) + 1) < tol_grad
    lambda_grad       1e-5                    ... and lambda < lambda_grad
    lambda_init       1.0                     initial regularisation lambda (added to Quu)
    dlambda_init      1.0                     initial multiplicative change of lambda
    lambda_factor     1.6                     growth factor of the change of lambda
    lambda_min        1e-6                    below it lambda is set to 0 on success
    lambda_max        1e10                    above it the solve stops, status ``"diverged"``
    z_min             0.0                     accept a step when actual / expected reduction > z_min
    alphas            10**linspace(0,-3,11)   line-search steps on the feedforward k
    state_tol         1e-4                    allowed violation of the state bounds (AL stop)
    mu_al_init        1.0                     initial AL penalty mu
    mu_al_factor      10.0                    mu growth when the violation did not drop enough
    mu_al_max         1e10                    mu is not raised beyond this
    al_decrease       0.25                    "enough": violation <= al_decrease * previous violation
    al_max_outer      20                      AL outer iterations; then status ``"infeasible"``
    al_tol_init       300.0                   inner tolerances of the first AL outer iteration:
                                              tol_grad and tol_fun times al_tol_init (>= 1)
    al_tol_factor     0.1                     ... multiplied by this after each outer iteration
                                              (loose early, tight at the end; the solve only
                                              stops on an inner solve at tol_grad, tol_fun;
                                              1.0, 1.0: every inner solve at tol_grad, tol_fun.
                                              Arm: 21 instead of 31 iterations, J within 1e-7)
    gains             "plain"                 final K from the OCP's cost ("plain", the policy IPOPT's
                                              gains also give) or with the AL terms ("augmented")
    final_gains       True                    when the last accepted step ended the solve, evaluate
                                              the derivatives once more and recompute K at the plan
    regularization    "control"               where lambda goes: "control" (Quu + lambda I, Tassa's
                                              regType 1) or "state" (lambda/2 |dx_t|^2 on x_1..x_T,
                                              a proximal term on the state trajectory; arm at
                                              T = 400: 40 instead of 99 iterations)
    state_fallback    True                    with "control": when the backward pass fails at
                                              lambda_max, go on with "state" from the current
                                              iterate (``info["regularization_switched_at"]``)
                                              instead of stopping "diverged"
    ================  ======================  ==========================================================

    Algorithm (Tassa et al. 2014, with the choices where it is silent):

    - Each iteration: derivatives at the iterate (one :meth:`OCP.derivatives` call), then
      :func:`backward_pass` with ``Quu + lambda I`` (or the state term of ``regularization="state"``;
      raise lambda and redo until it succeeds), then a
      backtracking line search over ``alphas`` with one mapped rollout and one mapped cost per step.
      A rollout or cost with NaN/Inf is a rejected step; no accepted step raises lambda.
    - A step whose new iterate has non-finite derivatives is undone (with its lambda decrease) and
      lambda raised, so the returned plan always has finite derivatives (and gains).
    - The gradient test needs lambda < lambda_grad because a large lambda shrinks k too; when it holds
      with a larger lambda, the step is recomputed unregularised (no derivative call) and the test
      repeated on it, so that a stationary initial guess converges instead of "diverging".
    - The returned ``K`` is computed at the returned plan, unregularised when ``Quu`` allows it
      (``final_gains``); this may cost one more derivative call than iterations.
    - State bounds (finite ``x_min``/``x_max``): the inner iLQR minimises J plus the PHR term of
      :class:`_AugmentedLagrangian` (its gradient and Hessian added to ``lx, lxx, hx, hxx``); after each
      converged inner solve, stop if the violation is <= ``state_tol``, else update the multipliers
      ``lam <- max(0, lam + mu g)`` and multiply ``mu`` by ``mu_al_factor`` unless the violation fell
      below ``al_decrease`` times the previous one. The next inner solve starts from the plan and
      lambda of the last one. The inner tolerances start at ``al_tol_init`` times ``tol_grad``,
      ``tol_fun`` and shrink by ``al_tol_factor`` per outer iteration; a loose inner solve that
      meets the state bounds is continued at the tight tolerances (same multipliers) before the
      solve stops, so the stopping test is the same as without the schedule. ``cost_history`` holds the true J, which may rise between outer
      iterations as the plan is pushed into the box.

    Returns:
        :class:`~infoctl.ocp.Solution` with ``x`` (T+1, nx), ``u`` (T, nu), ``K`` (T, nu, nx) (policy
        ``u[t] + K[t] (x - x[t])``; rows of inputs clamped at a bound are 0), ``cost`` the true J (no AL
        term), ``cost_history`` J of the initial guess and of every accepted step, ``status`` one of
        ``converged``, ``max_iterations``, ``diverged``, ``infeasible`` (state bounds still violated by
        more than ``state_tol`` after ``al_max_outer`` AL iterations) or ``failed`` (the initial guess
        gives a non-finite rollout, cost or derivatives; the initial guess is returned), a ``message``,
        ``timings`` (seconds in ``derivatives``, ``backward``, ``forward``), and ``info`` with
        ``lambda``, ``outer_iterations``, ``mu_al``, ``al_history`` (violation after each outer
        iteration), ``al_multipliers`` (``{"lower", "upper"}``, (T, nx) each, the multipliers of
        x_min <= x_t and x_t <= x_max for t = 1..T, 0 where a bound is infinite),
        ``regularization`` (the one in use at the end) and ``regularization_switched_at``
        (``state_fallback``'s iteration, or None) and call counts.

    Raises:
        ValueError: ``u_init`` of the wrong shape or not finite; an invalid option value; a
            ``warm_start`` that is not an iLQR solution of this problem's shape.
        TypeError: an unknown option.
    """
    t_start = time.perf_counter()
    opt = _options(options)
    warm = _warm_multipliers(ocp, warm_start)
    us = ocp.check_inputs(u_init, "u_init")
    if not np.all(np.isfinite(us)):
        raise ValueError("u_init: contains NaN or Inf")
    us = np.clip(us, ocp.u_min, ocp.u_max)
    s = _ILQR(ocp, opt, us)
    info: dict = {"outer_iterations": 0}
    if not s.start():
        status = "failed"
    elif not (np.any(np.isfinite(ocp.x_min)) or np.any(np.isfinite(ocp.x_max))):
        status = s.inner()
    else:
        status = _outer_loop(s, info, warm)
        info["al_multipliers"] = s.al.estimate(s.xs)
    if status != "failed":
        s.final_gains()
    with np.errstate(invalid="ignore"):
        violation = ocp.violation(s.xs, s.us)
    cost = s.J if status != "failed" else s.true_cost(s.xs, s.us)
    info["lambda"] = s.lam
    info["regularization"] = s.regularization
    info["regularization_switched_at"] = s.switched_at
    if s.switched_at is not None:
        s.message = f"{s.message} (state regularisation from iteration {s.switched_at})"
    info.update({f"n_{name}": n for name, n in s.counts.items()})
    return Solution(
        x=s.xs,
        u=s.us,
        K=s.K,
        cost=float(cost),
        cost_history=list(s.history),
        iterations=s.iterations,
        status=status,
        solver="ilqr",
        message=s.message,
        wall_time_s=time.perf_counter() - t_start,
        timings=dict(s.timings),
        constraint_violation=violation,
        info=info,
    )


def _state_violation(ocp: OCP, xs: np.ndarray) -> float:
    with np.errstate(invalid="ignore"):
        v = np.maximum(ocp.x_min - xs[1:], xs[1:] - ocp.x_max)
    return float(max(0.0, np.nanmax(v)))


def _warm_multipliers(ocp: OCP, warm_start: Solution | None) -> tuple | None:
    """(lower, upper, mu) of a previous iLQR solution for this problem's AL; None if none apply."""
    if warm_start is None:
        return None
    if not isinstance(warm_start, Solution) or warm_start.solver != "ilqr":
        got = getattr(warm_start, "solver", type(warm_start).__name__)
        raise ValueError(f"warm_start: expected an iLQR Solution, got {got!r}")
    mult = warm_start.info.get("al_multipliers")
    if mult is None:
        return None  # solved without state bounds: nothing to carry over
    shape = (ocp.horizon, ocp.nx)
    lower, upper = (np.asarray(mult[k], dtype=float) for k in ("lower", "upper"))
    if lower.shape != shape or upper.shape != shape:
        raise ValueError(
            f"warm_start: expected AL multipliers of shape {shape} (T, nx) for this problem, "
            f"got {lower.shape} and {upper.shape}"
        )
    mu = float(warm_start.info.get("mu_al", math.nan))
    if not (np.all(np.isfinite(lower)) and np.all(np.isfinite(upper)) and np.isfinite(mu) and mu > 0):
        raise ValueError("warm_start: its AL multipliers or penalty mu_al are not finite and positive")
    return lower, upper, mu


def _outer_loop(s: _ILQR, info: dict, warm: tuple | None = None) -> str:
    """PHR augmented Lagrangian around the inner iLQR; the state box is the only constraint."""
    opt = s.opt
    s.al = _AugmentedLagrangian(s.ocp, opt["mu_al_init"] if warm is None else warm[2])
    if warm is not None:
        s.al.lam_lo = np.where(s.al.lo, np.maximum(warm[0], 0.0), 0.0)
        s.al.lam_up = np.where(s.al.up, np.maximum(warm[1], 0.0), 0.0)
    s.J_al = s.al.cost(s.xs)
    history: list[float] = []
    info.update(al_history=history)
    prev_violation = math.inf
    status = "infeasible"
    # Inner tolerances: tol_grad and tol_fun times ``scale``, which starts at al_tol_init and is
    # multiplied by al_tol_factor after each outer iteration until it reaches 1.
    scale = max(1.0, float(opt["al_tol_init"]))
    for outer in range(1, int(opt["al_max_outer"]) + 1):
        info["outer_iterations"] = outer
        status = s.inner(opt["tol_grad"] * scale, opt["tol_fun"] * scale)
        violation = _state_violation(s.ocp, s.xs)
        history.append(violation)
        info["mu_al"] = s.al.mu
        if status != "converged":
            s.message = f"AL outer iteration {outer}: {s.message}"
            return status
        if violation <= opt["state_tol"] and scale == 1.0:
            s.message = f"{s.message}; state bounds met to {violation:.2g} after {outer} AL iteration(s)"
            return "converged"
        scale = max(1.0, scale * float(opt["al_tol_factor"]))
        if violation <= opt["state_tol"]:
            # Feasible at a loose tolerance: finish the inner solve at the tight one, with the
            # same multipliers (the stop is then the same test as without the schedule).
            scale = 1.0
            continue
        s.al.update(s.xs)
        if violation > opt["al_decrease"] * prev_violation:
            s.al.mu = min(s.al.mu * opt["mu_al_factor"], opt["mu_al_max"])
        prev_violation = violation
        # The AL term changed: the iterate's cost and the steps computed for the old one are stale.
        s.J_al = s.al.cost(s.xs)
        s.K_current = False
    s.message = f"state bounds violated by {violation:.3g} > state_tol after {outer} AL iterations"
    return "infeasible"
