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
from pathlib import Path
from typing import NamedTuple

import casadi as ca
import numpy as np

from infoctl.function_cache import compiled, content_hash
from infoctl.numpy_call import NumpyCall
from infoctl.ocp import Derivatives

__all__ = [
    "backward_pass",
    "backward_function",
    "backward_call",
    "stage_sizes",
    "backward_step",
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


#: Iterations of the compiled box-QP (:func:`boxqp_expr`): Tassa's projected Newton changes the
#: clamped set at most once per iteration, and a reached cap is his status 1 (a success).
COMPILED_BOXQP_ITERATIONS = 12
#: Armijo backtracking steps of the compiled box-QP (step 0.6^j, j < this; fewer is status 2).
COMPILED_BOXQP_LINE_SEARCH = 30


def _chol_expr(A, n: int):
    """Lower Cholesky factor of the symmetric (n, n) SX ``A`` read from its lower triangle, as
    nested lists, and the number of pivots <= 0 (LAPACK's positive-definiteness test)."""
    L = [[None] * n for _ in range(n)]
    bad = 0
    for j in range(n):
        dj = A[j, j]
        for m in range(j):
            dj = dj - L[j][m] ** 2
        bad = bad + (dj <= 0)
        L[j][j] = ca.sqrt(dj)
        for i in range(j + 1, n):
            sij = A[i, j]
            for m in range(j):
                sij = sij - L[i][m] * L[j][m]
            L[i][j] = sij / L[j][j]
    return L, bad


def _chol_solve_expr(L, B, n: int):
    """``A^{-1} B`` for ``A = L L^T`` (``L`` from :func:`_chol_expr`), B (n, m) SX."""
    y = [None] * n
    for i in range(n):
        r = B[i, :]
        for m in range(i):
            r = r - L[i][m] * y[m]
        y[i] = r / L[i][i]
    z = [None] * n
    for i in reversed(range(n)):
        r = y[i]
        for m in range(i + 1, n):
            r = r - L[m][i] * z[m]
        z[i] = r / L[i][i]
    return ca.vertcat(*z)


def _boxqp_iteration(n: int, line_search: int, min_grad, min_rel_improve, step_dec, armijo) -> ca.Function:
    """One projected-Newton iteration of :func:`boxqp` as a CasADi Function.

    ``it(S, H, g, lower, upper) -> S`` on the state ``S = [x (n); value; old_value; status; done;
    free (n); later]`` (``later``: not the first iteration), with every stopping test of
    :func:`boxqp` in its order. ``H`` is read from its lower triangle. The Armijo backtracking
    is ``line_search`` nested branches (``if_else`` Functions, a C branch each): a trial step
    is evaluated only when every longer one failed (usually the full step passes).
    """
    SX = ca.SX
    S, Hr = SX.sym("S", 2 * n + 5), SX.sym("H", n, n)
    g, lower, upper = SX.sym("g", n), SX.sym("lower", n), SX.sym("upper", n)
    H = ca.blockcat([[Hr[max(i, j), min(i, j)] for j in range(n)] for i in range(n)])
    x, value, old_value, later = S[:n], S[n], S[n + 1], S[2 * n + 4]

    def val(z):
        return ca.dot(z, g) + 0.5 * ca.dot(z, ca.mtimes(H, z))

    def clamp(z):
        return ca.fmin(ca.fmax(z, lower), upper)

    small_gain = ca.logic_and(later, (old_value - value) < min_rel_improve * ca.fabs(old_value))
    grad = g + ca.mtimes(H, x)
    clamped = ca.logic_or(ca.logic_and(x == lower, grad > 0), ca.logic_and(x == upper, grad < 0))
    free_new = 1 - clamped
    all_clamped = 1
    for i in range(n):
        all_clamped = ca.logic_and(all_clamped, clamped[i])
    # the free block, completed by the identity on the clamped rows: the same pivots
    Lf, bad = _chol_expr(H * ca.mtimes(free_new, free_new.T) + ca.diag(clamped), n)
    grad_clamped = g + ca.mtimes(H, x * clamped)
    search = (-_chol_solve_expr(Lf, grad_clamped * free_new, n) - x) * free_new
    sdotg = ca.dot(search, grad)
    code, stopped = SX(0.0), SX(0.0)
    for cond, c in (
        (small_gain, 4),
        (all_clamped, 6),
        (bad > 0, -1),
        (ca.norm_2(grad * free_new) < min_grad, 5),
        (ca.logic_not(sdotg < 0), 0),
    ):
        code = ca.if_else(ca.logic_and(ca.logic_not(stopped), cond), c, code)
        stopped = ca.logic_or(stopped, cond)
    nP = 3 * n + 5
    pre = ca.Function(
        "boxqp_pre",
        [S, Hr, g, lower, upper],
        [ca.vertcat(x, value, search, sdotg, stopped, code, free_new, small_gain)],
    )
    # Armijo backtracking, state L = [x_acc (n); v_acc; found]: the first step 0.6^j that passes
    L, P, st = SX.sym("L", n + 2), SX.sym("P", nP), SX.sym("step")
    xP, vP, sP, dP = P[:n], P[n], P[n + 1 : 2 * n + 1], P[2 * n + 1]
    xc = clamp(xP + st * sP)
    vc = val(xc)
    ok = (vc - vP) / (st * dP) >= armijo
    trial = ca.Function(
        "boxqp_armijo",
        [L, P, Hr, g, lower, upper, st],
        [ca.vertcat(ca.if_else(ok, xc, L[:n]), ca.if_else(ok, vc, L[n]), ok)],
    )
    MX = ca.MX
    Lm, Pm, Hm, gm, lm, um = (
        MX.sym("L", n + 2), MX.sym("P", nP), MX.sym("H", n, n), MX.sym("g", n),
        MX.sym("lower", n), MX.sym("upper", n),
    )  # fmt: skip
    keep = ca.Function("boxqp_armijo_done", [Lm, Pm, Hm, gm, lm, um], [Lm])
    # nested: step j is tried, then step j+1 only if j failed
    rest = keep
    for j in reversed(range(line_search)):
        L1 = trial(Lm, Pm, Hm, gm, lm, um, step_dec**j)
        branch = ca.Function.if_else(f"boxqp_armijo_branch_{j}", keep, rest)
        rest = ca.Function(
            f"boxqp_armijo_{j}", [Lm, Pm, Hm, gm, lm, um], branch.call([L1[n + 1], L1, Pm, Hm, gm, lm, um])
        )
    search_fn = ca.Function.if_else("boxqp_armijo_start", keep, rest)
    # post: the new state from S, P and the line search's L
    Sp, Pp, Lp = SX.sym("S", 2 * n + 5), SX.sym("P", nP), SX.sym("L", n + 2)
    stop_p = ca.logic_or(Pp[2 * n + 2], ca.logic_not(Lp[n + 1]))
    code_p = ca.if_else(Pp[2 * n + 2], Pp[2 * n + 3], 2)  # a failed line search is status 2
    free_p, small_p = Pp[2 * n + 4 : 3 * n + 4], Pp[3 * n + 4]
    post = ca.Function(
        "boxqp_post",
        [Sp, Pp, Lp],
        [
            ca.vertcat(
                ca.if_else(stop_p, Pp[:n], Lp[:n]),
                ca.if_else(stop_p, Pp[n], Lp[n]),
                Pp[n],
                ca.if_else(stop_p, code_p, Sp[n + 2]),
                stop_p,
                ca.if_else(
                    small_p, Sp[n + 4 : 2 * n + 4], free_p
                ),  # the relative-gain stop keeps the free set
                1,
            )
        ],
    )
    Sm = MX.sym("S", 2 * n + 5)
    Pv = pre(Sm, Hm, gm, lm, um)
    Lv = ca.vertcat(Pv[:n], Pv[n], Pv[2 * n + 2])  # found = stopped before the line search: skip it
    Lv = search_fn.call([Lv[n + 1], Lv, Pv, Hm, gm, lm, um])[0]
    return ca.Function("boxqp_iteration", [Sm, Hm, gm, lm, um], [post(Sm, Pv, Lv)])


#: An input this close to its bound (relative to 1 + |u|, a few ulps) is at the bound.
BOUND_SNAP = 8.0 * np.finfo(float).eps


def step_bound(bound: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The bound ``bound - u`` of the step k on an input at ``u``, 0 where u is at the bound to
    round-off. Without the snap an input at ``1 - 1e-16`` leaves the box-QP a free dimension
    whose whole Newton step the projection absorbs: its Armijo search then backtracks to about
    1e-16 (numpy's, ~70 halvings) or gives up at its cap (the compiled one's 30) and keeps the
    input free, so the two passes part (different gains, then different plans)."""
    gap = np.asarray(bound, dtype=float) - u
    return np.where(np.abs(gap) <= BOUND_SNAP * (1.0 + np.abs(u)), 0.0, gap)


def step_bounds_expr(bound, u):
    """:func:`step_bound` as a CasADi expression (the same rule in the compiled pass)."""
    gap = bound - u
    return ca.if_else(ca.fabs(gap) <= BOUND_SNAP * (1.0 + ca.fabs(u)), 0.0, gap)


def boxqp_function(
    n: int,
    *,
    max_iter: int = COMPILED_BOXQP_ITERATIONS,
    line_search: int = COMPILED_BOXQP_LINE_SEARCH,
    min_grad: float = 1e-8,
    min_rel_improve: float = 1e-8,
    step_dec: float = 0.6,
    armijo: float = 0.1,
) -> ca.Function:
    """:func:`boxqp` as a CasADi Function: ``qp(H, g, lower, upper, x0) -> (x, status, free)``.

    The same projected-Newton iteration with the same stopping and active-set rules; the
    iterations after the one that stops are skipped (short-circuit ``if_else``: a branch in the
    generated C code). ``max_iter`` iterations are done at most (then status 1, a success, as in
    :func:`boxqp`) and ``line_search`` backtracking steps (a failed search is status 2).
    ``free`` is 0/1 (n,): the free set of the last active-set test.
    """
    it = _boxqp_iteration(n, line_search, min_grad, min_rel_improve, step_dec, armijo)
    MX = ca.MX
    H, g, lo, hi, x0 = (
        MX.sym("H", n, n),
        MX.sym("g", n),
        MX.sym("lower", n),
        MX.sym("upper", n),
        MX.sym("x0", n),
    )
    Hs = ca.tril(H) + ca.tril(H, False).T  # the lower triangle, as boxqp reads it
    x = ca.fmin(ca.fmax(x0, lo), hi)
    value = ca.dot(x, g) + 0.5 * ca.dot(x, ca.mtimes(Hs, x))
    # (the iteration reads the lower triangle of Hs, which is H's)
    S = ca.vertcat(x, value, 0.0, 1.0, 0.0, MX.ones(n), 0.0)
    Sa, Ha, ga, la, ha = (
        MX.sym("S", 2 * n + 5),
        MX.sym("H", n, n),
        MX.sym("g", n),
        MX.sym("l", n),
        MX.sym("u", n),
    )
    keep = ca.Function("boxqp_done", [Sa, Ha, ga, la, ha], [Sa])
    # nested: iteration i runs, then iteration i+1 only if it did not stop (one C branch per
    # iteration done, none for the iterations skipped)
    rest = keep
    for i in reversed(range(max_iter)):
        S1 = it(Sa, Ha, ga, la, ha)
        branch = ca.Function.if_else(f"boxqp_branch_{i}", keep, rest)
        rest = ca.Function(
            f"boxqp_from_{i}", [Sa, Ha, ga, la, ha], branch.call([S1[n + 3], S1, Ha, ga, la, ha])
        )
    S = rest(S, Hs, g, lo, hi)
    return ca.Function("boxqp", [H, g, lo, hi, x0], [S[:n], S[n + 2], S[n + 4 : 2 * n + 4]])


_BACKWARD_FNS: dict[tuple, ca.Function] = {}
#: This module's source: the compiled backward step is keyed by it (a change rebuilds it).
_SOURCE = Path(__file__).read_bytes()


def backward_step(nx: int, nu: int, bounded: bool = True) -> ca.Function:
    """One stage of :func:`backward_pass` as a CasADi Function; :func:`backward_function` maps it
    over the horizon.

    ``step(V, D (nd,), C (4 nu + 2 nx + 2,)) -> (V, k (nu,), K (nu nx,))`` is one stage of the
    recursion: ``D`` the stage's column-major fx, fu, lx, lu, lxx, luu, lux (:func:`stage_sizes`),
    ``C = [u; k_warm; g; hd; reg; use k_warm; u_min; u_max]`` with ``g`` added to lx and ``hd``
    to the diagonal of lxx.
    ``V`` (nV = nx + nx^2 + 3 + nu) holds Vx, vec(Vxx), dV, a failure count and the k of the
    stage just done (the box-QP's warm start without k_warm). At each stage: the Newton step of
    ``Quu + reg I`` when it is positive definite (LAPACK's test, pivots > 0) and strictly inside
    the box; else (``bounded``) the box-QP :func:`boxqp_expr` from the clamped warm start, with
    feedback on its free inputs only; a stage fails when neither succeeds. With nu = 1 and a
    positive curvature the box-QP's answer is the clipped Newton step, computed directly.
    ``bounded=False`` builds the pass without the box-QP (every stage's step is Newton's).
    """
    SX = ca.SX
    nV = nx + nx * nx + 3 + nu
    V = SX.sym("V", nV)
    Vx, Vxx = V[:nx], ca.reshape(V[nx : nx + nx * nx], nx, nx)
    dV0, dV1, bad = V[nx + nx * nx], V[nx + nx * nx + 1], V[nx + nx * nx + 2]
    k_prev = V[nx + nx * nx + 3 :]
    sizes = stage_sizes(nx, nu)
    D = SX.sym("D", sum(sizes))
    parts, o = [], 0
    for n in sizes:
        parts.append(D[o : o + n])
        o += n
    C = SX.sym("C", 4 * nu + 2 * nx + 2)
    u, kw, gx, hd = C[:nu], C[nu : 2 * nu], C[2 * nu : 2 * nu + nx], C[2 * nu + nx : 2 * nu + 2 * nx]
    c = C[2 * nu + 2 * nx :]
    reg, use_warm, lo, hi = c[0], c[1], c[2 : 2 + nu], c[2 + nu :]
    fx, fu = ca.reshape(parts[0], nx, nx), ca.reshape(parts[1], nx, nu)
    lx, lu = parts[2] + gx, parts[3]
    lxx = ca.reshape(parts[4], nx, nx) + ca.diag(hd)
    luu, lux = ca.reshape(parts[5], nu, nu), ca.reshape(parts[6], nu, nx)
    VxxFx = ca.mtimes(Vxx, fx)
    Qx = lx + ca.mtimes(fx.T, Vx)
    Qxx = lxx + ca.mtimes(fx.T, VxxFx)
    Qu = lu + ca.mtimes(fu.T, Vx)
    Qux = lux + ca.mtimes(fu.T, VxxFx)
    Quu = luu + ca.mtimes(ca.mtimes(fu.T, Vxx), fu)
    QuuF = Quu + reg * SX.eye(nu)
    rhs = ca.horzcat(Qu, Qux)
    Lq, notpd = _chol_expr(QuuF, nu)
    pd = notpd == 0
    sol = -_chol_solve_expr(Lq, rhs, nu)
    kn, Kn = sol[:, 0], sol[:, 1:]
    inside = 1
    for i in range(nu):
        inside = ca.logic_and(inside, ca.logic_and(u[i] + kn[i] > lo[i], u[i] + kn[i] < hi[i]))
    xw = ca.if_else(use_warm, kw, k_prev)
    lo_k, hi_k = step_bounds_expr(lo, u), step_bounds_expr(hi, u)
    if not bounded:
        kt, Kt, fail = kn, Kn, ca.logic_not(pd)
    elif nu == 1:
        # One input: with a positive curvature the box-QP's answer is the clipped Newton step
        # (no feedback where it clips); with curvature <= 0 it is boxqp's first iteration from
        # the clamped warm start, a success only when that is "all clamped".
        kc = ca.fmin(ca.fmax(kn, lo_k), hi_k)
        q = QuuF[0, 0]
        xq = ca.fmin(ca.fmax(xw, lo_k), hi_k)
        gw = Qu + q * xq
        clamped = ca.logic_or(ca.logic_and(xq == lo_k, gw > 0), ca.logic_and(xq == hi_k, gw < 0))
        kt = ca.if_else(pd, ca.if_else(inside, kn, kc), xq)
        Kt = ca.if_else(ca.logic_and(pd, inside), Kn, SX.zeros(1, nx))
        fail = ca.logic_and(ca.logic_not(pd), ca.logic_not(clamped))
    if bounded and nu > 1:
        # The Newton step when it is inside the box, else the box-QP: a branch per stage
        # (short-circuit), so that the box-QP runs only where a bound is active.
        newton = ca.logic_and(pd, inside)
        P = ca.vertcat(ca.vec(QuuF), Qu, ca.vec(Qux), lo_k, hi_k, xw, kn, ca.vec(Kn))
        pre = ca.Function("ilqr_backward_q", [V, D, C], [newton, P])
        MX = ca.MX
        Pm = MX.sym("P", P.numel())
        o = 0
        cut = []
        for n in (nu * nu, nu, nu * nx, nu, nu, nu, nu, nu * nx):
            cut.append(Pm[o : o + n])
            o += n
        Hq, gq, Quxq, loq, hiq, xwq, knq, Knq = cut
        Hq, Quxq = ca.reshape(Hq, nu, nu), ca.reshape(Quxq, nu, nx)
        newton_fn = ca.Function("ilqr_newton", [Pm], [knq, Knq, 0])
        xq, status, free = boxqp_function(nu)(Hq, gq, loq, hiq, xwq)
        # feedback on the free subspace (rows of clamped inputs 0; none when all are clamped)
        Fs, Hs, Qs = SX.sym("free", nu), SX.sym("H", nu, nu), SX.sym("Qux", nu, nx)
        Hsym = ca.tril(Hs) + ca.tril(Hs, False).T
        Lf, _ = _chol_expr(Hsym * ca.mtimes(Fs, Fs.T) + ca.diag(1 - Fs), nu)
        Kf = -_chol_solve_expr(Lf, Qs * ca.repmat(Fs, 1, nx), nu)
        gains = ca.Function("boxqp_gains", [Fs, Hs, Qs], [ca.vec(Kf)])
        qp_fn = ca.Function("ilqr_boxqp", [Pm], [xq, gains(free, Hq, Quxq), status < 1])
        branch = ca.Function.if_else("ilqr_branch", newton_fn, qp_fn)
        kt_s, Kt_s, fail_s = SX.sym("k", nu), SX.sym("K", nu * nx), SX.sym("fail")
        kt, Kt, fail = kt_s, ca.reshape(Kt_s, nu, nx), fail_s
    Quuk = ca.mtimes(Quu, kt)
    dV0n = dV0 + ca.dot(kt, Qu)
    dV1n = dV1 + 0.5 * ca.dot(kt, Quuk)
    Vxn = Qx + ca.mtimes(Kt.T, Quuk + Qu) + ca.mtimes(Qux.T, kt)
    Vxxn = Qxx + ca.mtimes(Kt.T, ca.mtimes(Quu, Kt) + Qux) + ca.mtimes(Qux.T, Kt)
    Vxxn = 0.5 * (Vxxn + Vxxn.T)
    Vn = ca.vertcat(Vxn, ca.vec(Vxxn), dV0n, dV1n, bad + fail, kt)
    if bounded and nu > 1:
        post = ca.Function("ilqr_backward_v", [V, D, C, kt_s, Kt_s, fail_s], [Vn, kt, ca.vec(Kt)])
        Vm, Dm, Cm = ca.MX.sym("V", nV), ca.MX.sym("D", D.numel()), ca.MX.sym("C", C.numel())
        newton_m, P_m = pre(Vm, Dm, Cm)
        k_m, K_m, f_m = branch(newton_m, P_m)
        step = ca.Function("ilqr_backward_step", [Vm, Dm, Cm], post(Vm, Dm, Cm, k_m, K_m, f_m))
    else:
        step = ca.Function("ilqr_backward_step", [V, D, C], [Vn, kt, ca.vec(Kt)])
    return step


def stage_sizes(nx: int, nu: int) -> list[int]:
    """Sizes of fx, fu, lx, lu, lxx, luu, lux (column-major each) in a column of the stage data
    ``D`` of :func:`backward_function`."""
    return [nx * nx, nx * nu, nx, nu, nx * nx, nu * nu, nu * nx]


def _pass_function(nx: int, nu: int, T: int, bounded: bool) -> ca.Function:
    MX = ca.MX
    nd = sum(stage_sizes(nx, nu))
    D, hx, hxx = MX.sym("D", nd, T), MX.sym("hx", nx), MX.sym("hxx", nx * nx)
    U, Kw = MX.sym("U", nu, T), MX.sym("k_warm", nu, T)
    gx, Hd, s = MX.sym("gx", nx, T + 1), MX.sym("Hd", nx, T + 1), MX.sym("s", 2 + 2 * nu)
    rev = list(range(T - 1, -1, -1))
    # the recursion runs over reversed time: D comes reversed, the small rest is reversed here
    C = ca.vertcat(U[:, rev], Kw[:, rev], gx[:, rev], Hd[:, rev], ca.repmat(s, 1, T))
    Ehh = ca.DM(ca.Sparsity.triplet(nx * nx, nx, [i * (nx + 1) for i in range(nx)], list(range(nx))), 1.0)
    V0 = ca.vertcat(hx + gx[:, T], hxx + ca.mtimes(Ehh, Hd[:, T]), MX.zeros(3 + nu))
    Vs, ks, Ks = backward_step(nx, nu, bounded).mapaccum("ilqr_backward", T)(V0, D, C)
    k, Kv = ks[:, rev], Ks[:, rev]
    last = Vs[:, T - 1]
    o = nx + nx * nx
    # Tassa's relative step size, mean over t of max_i |k_i| / (|u_i| + 1)
    rel = ca.fabs(k) / (ca.fabs(U) + 1)
    mx = rel[0, :]
    for i in range(1, nu):
        mx = ca.fmax(mx, rel[i, :])
    check = ca.sum2(ca.sum1(k)) + ca.sum2(ca.sum1(Kv)) + last[o] + last[o + 1]
    return ca.Function(
        "ilqr_backward_pass",
        [D, hx, hxx, U, Kw, gx, Hd, s],
        [k, Kv, last[o : o + 2], last[o + 2], ca.sum2(mx) / T, check],
    )


def backward_function(nx: int, nu: int, T: int, bounded: bool = True) -> ca.Function:
    """The backward pass over T stages as one Function, compiled to C once per
    (nx, nu, T, bounded) and cached across processes (:func:`infoctl.function_cache.compiled`,
    keyed by this module's source):

    ``bw(D (nd, T), hx (nx), hxx (nx^2), U (nu, T), k_warm (nu, T), gx (nx, T+1), Hd (nx, T+1),
    s (2 + 2 nu)) -> (k (nu, T), Kv (nu nx, T), dV (2), fails, gnorm, check)``.

    ``D[:, j]``: stage T-1-j's fx, fu, lx, lu, lxx, luu, lux (:func:`stage_sizes`, column-major;
    reversed time, the recursion's order);
    ``hx``, ``hxx`` (column-major) the terminal cost's; ``gx[:, t]`` is added to the gradient of
    x_t (lx of stage t for t < T, hx for t = T) and ``Hd[:, t]`` to the diagonal of its Hessian
    (the augmented-Lagrangian terms of the state bounds and the proximal state regularisation);
    ``s = [reg, use k_warm, u_min, u_max]``. The recursion is :func:`backward_step` by CasADi's
    ``mapaccum`` over reversed time. Outputs: ``Kv[:, t]`` the column-major ``K[t]``, ``fails``
    the number of failed stages, ``gnorm`` Tassa's ``mean_t max_i |k_i| / (|u_i| + 1)``, and
    ``check`` a sum of every output (finite exactly when they all are, up to overflow).
    """
    key = (nx, nu, T, bool(bounded))
    fn = _BACKWARD_FNS.get(key)
    if fn is not None:
        return fn
    fn = compiled(
        lambda: _pass_function(nx, nu, T, bool(bounded)),
        content_hash("ilqr_backward_pass", _SOURCE, nx, nu, T, bool(bounded)),
    )
    _BACKWARD_FNS[key] = fn
    return fn


_BACKWARD_CALLS: dict[tuple, NumpyCall] = {}


def backward_call(nx: int, nu: int, T: int, bounded: bool = True) -> NumpyCall:
    """:func:`backward_function` called on numpy arrays (:class:`~infoctl.numpy_call.NumpyCall`;
    numpy (T, nd) is CasADi's (nd, T))."""
    key = (nx, nu, T, bool(bounded))
    call = _BACKWARD_CALLS.get(key)
    if call is None:
        call = _BACKWARD_CALLS[key] = NumpyCall(backward_function(*key))
    return call


def _backward_fast(
    d: Derivatives,
    us: np.ndarray,
    u_min: np.ndarray,
    u_max: np.ndarray,
    reg: float,
    k_warm: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """:func:`backward_pass` by :func:`backward_function`; None when the pass fails (a stage
    fails, or anything is not finite)."""
    T, nu = us.shape
    nx = d.hx.shape[0]
    bounded = bool(np.any(np.isfinite(u_min)) or np.any(np.isfinite(u_max)))
    call = backward_call(nx, nu, T, bounded)

    def rows(a):  # (T, r, c) -> (T, r c): column-major blocks, last stage first
        return a[::-1].transpose(0, 2, 1).reshape(T, -1)

    # numpy (T, nd) C-order is the CasADi (nd, T) input
    parts = [rows(d.fx), rows(d.fu), d.lx[::-1], d.lu[::-1], rows(d.lxx), rows(d.luu), rows(d.lux)]
    D = np.concatenate(parts, axis=1)
    kw = np.zeros((T, nu)) if k_warm is None else np.asarray(k_warm, dtype=float)
    s = np.concatenate([[reg, k_warm is not None], u_min, u_max])
    zero = np.zeros((T + 1, nx))
    hxx = np.asarray(d.hxx, dtype=float).ravel("F")
    k, Kv, dV, fails, _, check = call(D, d.hx, hxx, us, kw, zero, zero, s)
    if fails[0] != 0.0 or not np.isfinite(check[0]):
        return None
    return k.reshape(T, nu), Kv.reshape(T, nx, nu).transpose(0, 2, 1).copy(), dV.reshape(2)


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
                    kt = np.minimum(np.maximum(kt, step_bound(u_min, us[t])), step_bound(u_max, us[t]))
                else:
                    sol = None
            if sol is None:
                if not bounded or not np.all(np.isfinite(QuQux)) or not np.all(np.isfinite(QuuF)):
                    return None
                warm = k_warm[t] if k_warm is not None else (k[t + 1] if t + 1 < T else np.zeros(nu))
                res = boxqp(QuuF, Qu, step_bound(u_min, us[t]), step_bound(u_max, us[t]), warm)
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
