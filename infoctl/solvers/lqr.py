"""The LQR kernel shared by every transcription: Tassa's box-QP and the control-limited backward pass.

Notation (as in :mod:`infoctl.ocp`): ``T`` horizon, ``nx`` states, ``nu`` inputs; ``us`` (T, nu);
``k`` (T, nu) feedforward steps and ``K`` (T, nu, nx) feedback gains; the Q-function expansion at
stage t ``Qx`` (nx,), ``Qu`` (nu,), ``Qxx`` (nx, nx), ``Quu`` (nu, nu), ``Qux`` (nu, nx); the value
function ``Vx`` (nx,), ``Vxx`` (nx, nx); ``dV`` (2,) the expected reduction
``-(alpha dV[0] + alpha^2 dV[1])`` of a step alpha.

iLQR (:mod:`infoctl.solvers.ilqr`) runs :func:`backward_pass` in every iteration; direct multiple
shooting (:mod:`infoctl.solvers.shooting`) runs it once at the optimum for the feedback gains, so
both solvers' policies ``u[t] + K[t] (x - x[t])`` mean the same thing. The pass runs as one
compiled CasADi ``mapaccum`` (:func:`backward_function`; the whole algorithm, box-QP included,
for one input, and the passes without an active bound for more), the Python recursion with
:func:`boxqp` otherwise.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import casadi as ca
import numpy as np

from infoctl.ocp import Derivatives

__all__ = [
    "backward_pass",
    "backward_function",
    "boxqp",
    "BoxQPResult",
    "BOXQP_MESSAGES",
    "check_regularization",
]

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


def backward_function(nx: int, nu: int, T: int) -> ca.Function:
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
    """:func:`backward_pass` by :func:`backward_function`; None when a stage needs the box-QP
    (or anything is not finite), for the caller to run the Python recursion."""
    T, nu = us.shape
    nx = d.hx.shape[0]
    fn = backward_function(nx, nu, T)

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


def check_regularization(value) -> None:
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
            (:func:`backward_function`, faster than the Python loop); it is the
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
    check_regularization(regularization)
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
