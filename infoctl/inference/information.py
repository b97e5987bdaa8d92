"""Exact predictive moments of y at a known x under a Gaussian belief, and mutual information.

Notation (``docs/method.md``, "Predictive moments"): belief ``theta ~ N(mu, Sigma)``; GP a has
``alpha_a``, ``sigma_a``, ``Hx_a = diag(ell_x,a^2)``, ``Ht_a = diag(ell_t,a^2)``, ``beta_a``;
``kx_a(x, x_i) = exp(-1/2 (x - x_i)^T Hx_a^{-1} (x - x_i))``.

Every moment is bilinear in the vectors ``kx_a(x) = [kx_a(x, x_i)]_i``; everything else depends
on the belief and the training set only. With ``P`` the (N, G) map of training points to their G
distinct x rows and ``k_a(x)`` = kx_a over those G rows (the arm's 675 points have 225 distinct
x), stacked as the block matrix ``Kx(x) = blockdiag(k_1(x), ..., k_dy(x))`` (dy G, dy):

- ``m(x) = Kx^T v``                       with ``v_a = P^T (beta_a o c_a e_a)``,
- ``C(x)^T = Kx^T V``                     with ``V_a = P^T (beta_a o c_a e_a (theta_i - mu)^T (Sigma + Ht_a)^{-1} Sigma)``,
- ``Phi(x, x') = Kx(x)^T Wm Kx(x') + diag(alpha^2 [exact: kx_a(x, x')] + sigma^2 [s = t] - epistemic_a(x, x'))``
  with the mean part ``Wm_ab = P^T (diag(beta_a) Q_ab diag(beta_b) - (beta_a o c_a e_a)(beta_b o c_b e_b)^T) P``
  and the explained part ``epistemic_a(x, x') = Tr((K_a + sigma_a^2 I)^{-1} Lambda_aa(x, x'))``,

where ``c_a e_ai = alpha_a^2 det(Sigma Ht_a^{-1} + I)^{-1/2} exp(-1/2 (theta_i - mu)^T (Sigma + Ht_a)^{-1} (theta_i - mu))``
(so ``q_ai = c_a e_ai kx_a(x, x_i)``) and ``Q_ab`` is the belief-only factor of
``Lambda_ab(x, x')_ij = Q_ab,ij kx_a(x, x_i) kx_b(x', x_j)``. ``Q`` is computed once per belief on
the L distinct training thetas (one per object) and expanded. These belief factors are the
parameter vector ``p`` of the CasADi Functions, so one symbolic graph serves every belief.

Parameter layout (:meth:`InformationModel.pack`). Only the blocks a <= b are used (``Wm`` is
symmetric). With ``E`` the (N, L) theta indicator, the mean part is
``Wm_ab = B_a Q_ab B_b^T - v_a v_b^T = B_a (Q_ab - ce_a ce_b^T) B_b^T`` with
``B_a = P^T diag(beta_a) E`` (G, L) and ``v_a = B_a ce_a`` (``ce_a`` = c_a e_a on the L thetas;
the (L, L) difference is formed first, so the covariance of the means does not cancel at the
(G, G) level), so every mean block has rank <= r = L: ``Wm_ab = U_ab R_b^T`` with
``U_ab = B_a (Q_ab - ce_a ce_b^T)`` and ``R_b = B_b`` (G, r). When ``2 r < G``
(``InformationModel.lowrank``; the arm: r = 3, G = 225) p holds these factors, and
``sum1((U_ab^T k_a) o (R_b^T k_b))`` costs two (r, G) x (G, T) products instead of a (G, G) x (G, T)
one; otherwise it holds the dense blocks.

The explained part at one state, ``epistemic_a(x, x) = |E_a k_a(x)|^2``, comes from whitened
factors, not from the explicit inverse: with ``Q_aa = C C^T`` and a square root ``F`` of the
trace matrix, ``F^T F = (K_a + sigma_a^2 I)^{-1}`` (full GP: ``L_a^{-1}``; FITC:
:meth:`~infoctl.inference.sparse_gp.SparseGaussianProcess.trace_factor`), ``E_a`` is the (G, G) triangular
QR factor of the stacked ``[F diag(E C_l) P]_l`` (:meth:`InformationModel._epistemic_factors`,
once per belief). A sum of squares of accurate numbers stays accurate where
``alpha_a^2 - epistemic_a`` is a small latent variance of a large-alpha output; the quadratic
form ``k^T ((K + sigma^2 I)^{-1} o Q) k`` in the explicit inverse loses it to cancellation
(docs/method.md, "Measurements behind the code", has the numbers). The trajectory covariance of the belief update takes the epistemic part from
Cholesky solves too (:meth:`InformationModel.epistemic`), per pair of samples.

Mutual information (nats): with ``Ch = Ls^{-1} C``, ``Sigma = Ls Ls^T``,
``I[theta, y | x] = 1/2 logdet Phi - 1/2 logdet(Phi - Ch^T Ch)``
(``= -1/2 log(det Sigma_joint / (det Phi det Sigma))``: ``Phi - C^T Sigma^{-1} C`` is the Schur
complement of Sigma in the joint covariance); both log-determinants from an LDL^T factorisation
of the small (dy, dy) matrices.

Decisions (``docs/method.md``): the observation noise ``sigma_a^2`` is part of ``Phi``; the trajectory
covariance between different samples uses the ``exact`` form (the GP's epistemic
cross-covariance is kept) by default, the ``paper`` form (epistemic term only for the same sample,
s = t) behind ``form="paper"``.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .. import blas
from ..linalg import cho_solve, cholesky, qr, solve_triangular
from .gp import GaussianProcess

__all__ = [
    "InformationModel",
    "BeliefFactors",
    "information_model",
    "moments",
    "cross_covariance",
    "mutual_information",
    "trajectory_moments",
    "check_belief",
    "FORMS",
]

FORMS = ("exact", "paper")


def check_belief(mu, Sigma, dtheta: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Validate a belief: returns (mu (dtheta,), Sigma (dtheta, dtheta), chol(Sigma) lower).

    Raises ValueError naming ``mu`` or ``Sigma`` and the shapes when they do not fit, are not
    finite, or when Sigma is not symmetric positive definite.
    """
    mu_a = np.asarray(mu, dtype=float).reshape(-1) if np.ndim(mu) <= 1 else np.asarray(mu, float)
    if mu_a.shape != (dtheta,):
        raise ValueError(f"mu: expected shape ({dtheta},), got {np.shape(mu)}")
    S = np.asarray(Sigma, dtype=float)
    if S.ndim == 0 and dtheta == 1:
        S = S.reshape(1, 1)
    if S.shape != (dtheta, dtheta):
        raise ValueError(f"Sigma: expected shape ({dtheta}, {dtheta}), got {np.shape(Sigma)}")
    if not (np.all(np.isfinite(mu_a)) and np.all(np.isfinite(S))):
        raise ValueError("mu, Sigma: must be finite")
    if not np.allclose(S, S.T, rtol=1e-10, atol=1e-12 * max(1.0, np.abs(S).max())):
        raise ValueError(f"Sigma: not symmetric (max |Sigma - Sigma^T| = {np.abs(S - S.T).max():g})")
    S = 0.5 * (S + S.T)
    try:
        Ls = cholesky(S, lower=True)
    except np.linalg.LinAlgError:
        raise ValueError(f"Sigma: not positive definite (eigenvalues {np.linalg.eigvalsh(S)})") from None
    if np.any(np.diag(Ls) <= 0):
        raise ValueError("Sigma: not positive definite")
    return mu_a, S, Ls


def _logdet_ldl(A) -> ca.MX:
    """log det of a small symmetric positive definite CasADi matrix by LDL^T (lower triangle)."""
    n = A.shape[0]
    L = [[None] * n for _ in range(n)]
    d = [None] * n
    out = 0
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s = s - L[j][k] ** 2 * d[k]
        d[j] = s
        out = out + ca.log(s)
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s = s - L[i][k] * L[j][k] * d[k]
            L[i][j] = s / d[j]
    return out


def _logdet_entries(A) -> ca.MX:
    """log det of small symmetric positive definite matrices given entrywise (``A[i][j]``, each a
    (1, T) row: T matrices at once) by LDL^T on the lower triangle, elementwise over T."""
    n = len(A)
    L = [[None] * n for _ in range(n)]
    d = [None] * n
    out = 0
    for j in range(n):
        s = A[j][j]
        for k in range(j):
            s = s - L[j][k] ** 2 * d[k]
        d[j] = s
        out = out + ca.log(s)
        for i in range(j + 1, n):
            s = A[i][j]
            for k in range(j):
                s = s - L[i][k] * L[j][k] * d[k]
            L[i][j] = s / d[j]
    return out


@dataclass
class BeliefFactors:
    """Belief-only factors of the moments (see the module docstring).

    Shapes (n = dy G): ``Wm`` (n, n) the mean part; ``Ep`` (dy, G, G) the epistemic
    factors ``E_a`` (``Tr(Kinv_a Lambda_aa) = |E_a k_a|^2``); ``v`` (n,);
    ``V`` (n, dtheta) (C^T = Kx^T V); ``Vh`` (n, dtheta) = ``V Ls^{-T}``; ``Ls`` (dtheta, dtheta)
    Cholesky factor of Sigma; ``U`` {(a, b): (G, r)} for a <= b and ``R`` (dy, G, r): the factors
    ``Wm_ab = U_ab R_b^T`` of the mean blocks (low-rank layout; module docstring).
    """

    mu: np.ndarray
    Sigma: np.ndarray
    Ls: np.ndarray
    Wm: np.ndarray
    Ep: np.ndarray | None
    v: np.ndarray
    V: np.ndarray
    Vh: np.ndarray
    U: dict | None = None
    R: np.ndarray | None = None
    #: the same moments on the L distinct thetas (``mean_basis`` g_a(x) = B_a^T k_a(x), (L,)):
    #: ``m_a = ce_a^T g_a``, ``C[:, a] = S_pre_a^T (ce_a o g_a)``, belief part
    #: ``g_a(x)^T D_ab g_b(x')``; ce (dy, L), S_pre (dy, L, dtheta), D {(a, b): (L, L)}, a <= b
    ce: np.ndarray | None = None
    S_pre: np.ndarray | None = None
    D: dict | None = None
    #: the eigen-factors C_a of Q_aa (:meth:`InformationModel._Q_factor`) by output, filled on first use
    Qf: dict = field(default_factory=dict)


def _moment_points(gp) -> tuple[np.ndarray, np.ndarray]:
    """``(X, Theta)`` of :func:`_moment_inputs` (without the weights: no factor is computed)."""
    provide = getattr(gp, "moment_inputs", None)
    return provide()[:2] if provide is not None else (gp.X, gp.Theta)


def _moment_inputs(gp) -> tuple[np.ndarray, np.ndarray, np.ndarray, Callable]:
    """The inputs, weights and a square root of the trace matrices the moments are built on:
    ``(X (N, dx), Theta (N, dtheta), beta (dy, N), trace_factor)``.

    ``trace_factor(a, B)`` for B (N, k) returns F (r, k) with ``F^T F = B^T Kinv_a B``, from
    triangular solves: for the full GP ``Kinv_a = (K_a + sigma_a^2 I)^{-1}`` and
    ``F = L_a^{-1} B``. A GP object with a ``moment_inputs()`` method provides all four itself
    (the sparse FITC GP of :mod:`infoctl.inference.sparse_gp`: inducing inputs, FITC ``beta`` and a square
    root of ``Kmm^{-1} - Sigma^{-1}``).
    """
    provide = getattr(gp, "moment_inputs", None)
    if provide is not None:
        return provide()

    def trace_factor(a: int, B: np.ndarray) -> np.ndarray:
        return solve_triangular(gp.L[a], B, lower=True)

    return gp.X, gp.Theta, gp.beta, trace_factor


class InformationModel:
    """Symbolic moments and MI of one GP, with belief factors as a parameter vector.

    Args:
        gp: the fitted :class:`~infoctl.inference.gp.GaussianProcess`.
        lowrank: the layout of the mean blocks ``Wm_ab`` in p (module docstring); None: low rank
            when ``2 L < G`` (the factors have rank L).

    Attributes:
        G: distinct training x rows; L: distinct training thetas; n = dy G (for a sparse GP,
        :mod:`infoctl.inference.sparse_gp`, the inducing inputs take the training inputs' place).
        beta (dy, N): weights; trace_factor: square roots of the trace matrices (``_moment_inputs``).
        n_params: length of the parameter vector ``p`` (:meth:`pack`).
        moments_fn: CasADi Function ``(x (dx,1), p) -> (m (dy,1), Phi (dy,dy), C (dtheta,dy), I)``.
        mi_fn: CasADi Function ``(x, p) -> I``.
    """

    def __init__(self, gp: GaussianProcess, lowrank: bool | None = None) -> None:
        self.gp = gp
        self.dx, self.dtheta, self.dy = gp.dx, gp.dtheta, gp.dy
        X, Theta = _moment_points(gp)
        self.Xu, self.xi = np.unique(X, axis=0, return_inverse=True)
        self.Tu, self.ti = np.unique(Theta, axis=0, return_inverse=True)
        self.xi, self.ti = self.xi.reshape(-1), self.ti.reshape(-1)
        self.G, self.L = self.Xu.shape[0], self.Tu.shape[0]
        self.n = self.dy * self.G
        N = X.shape[0]
        # (N, G) 0/1 map from training points to their distinct x rows.
        self._P = np.zeros((N, self.G))
        self._P[np.arange(N), self.xi] = 1.0
        self.ellx = gp.lengthscales[:, : self.dx]
        self.ellt = gp.lengthscales[:, self.dx :]
        self.diag_const = gp.signal_std**2 + gp.noise_std**2
        n, dt = self.n, self.dtheta
        dy, G = self.dy, self.G
        self.pairs = [(a, b) for a in range(dy) for b in range(a, dy)]  # the blocks a <= b
        self.rank = self.L
        self.lowrank = 2 * self.rank < G if lowrank is None else bool(lowrank)
        # (N, L) theta indicator; B_a = P^T diag(beta_a) E (G, L) does not depend on the belief.
        E = np.zeros((N, self.L))
        E[np.arange(N), self.ti] = 1.0
        self._E = E
        self._sizes = [("Ep", dy * G * G)]
        if self.lowrank:
            self._sizes += [("U", len(self.pairs) * G * self.rank), ("R", dy * G * self.rank)]
        else:
            self._sizes += [("W", len(self.pairs) * G * G)]
        self._sizes += [("v", n), ("Vh", n * dt), ("Ls", dt * dt)]
        self.n_params = sum(s for _, s in self._sizes)
        self._traj_fns: dict = {}
        self._factor_cache: dict = {}
        self._bases: dict = {}  # (kind, a) -> belief-independent epistemic bases, built lazily

    @functools.cached_property
    def _gp_moment_inputs(self) -> tuple:
        # the weights and trace factors on first use: a loaded GP's factors are then read only
        # when a plan needs more than the cached Functions and parameters (inference.gp_factors)
        return _moment_inputs(self.gp)

    @property
    def beta(self) -> np.ndarray:
        """(dy, N) weights of the GP."""
        return self._gp_moment_inputs[2]

    @property
    def trace_factor(self) -> Callable:
        """Square roots of the trace matrices (``_moment_inputs``)."""
        return self._gp_moment_inputs[3]

    @functools.cached_property
    def _B(self) -> np.ndarray:
        # B_a = P^T diag(beta_a) E (G, L): does not depend on the belief
        return np.stack([self._P.T @ (self.beta[a][:, None] * self._E) for a in range(self.dy)])

    @functools.cached_property
    def _moment_functions(self) -> tuple[ca.Function, ca.Function]:
        # built on first use: a plan whose Functions all come from the cache never needs them
        x = ca.MX.sym("x", self.dx)
        p = ca.MX.sym("p", self.n_params)
        m, Phi, C, I = self.moments_expr(x, p)
        return (
            ca.Function("moments", [x, p], [m, Phi, C, I], ["x", "p"], ["m", "Phi", "C", "I"]),
            ca.Function("mi", [x, p], [I], ["x", "p"], ["I"]),
        )

    @property
    def moments_fn(self) -> ca.Function:
        """``(x (dx, 1), p) -> (m, Phi, C, I)`` (built on first use)."""
        return self._moment_functions[0]

    @property
    def mi_fn(self) -> ca.Function:
        """``(x (dx, 1), p) -> I`` (built on first use)."""
        return self._moment_functions[1]

    # ------------------------------------------------------------------ belief factors
    def factors(self, mu, Sigma, epistemic: bool = True) -> BeliefFactors:
        """Belief-only factors for ``theta ~ N(mu, Sigma)`` (computed once per belief).

        ``epistemic=False`` leaves out the planning graph's epistemic factors ``Ep`` (most of the
        cost): the trajectory covariance of the belief update does
        not use them, and :meth:`pack` refuses such factors. The last two beliefs' factors are
        kept, because one recognition update asks for the same belief's factors three times
        (plan, MI of the executed motion, belief update); the returned arrays are shared, do not
        modify them."""
        mu, Sigma, Ls = check_belief(mu, Sigma, self.dtheta)
        key = (mu.tobytes(), Sigma.tobytes())
        hit = self._factor_cache.get(key)
        if hit is not None and (hit.Ep is not None or not epistemic):
            return hit
        fac = self._factors(mu, Sigma, Ls, epistemic)
        self._remember(key, fac)
        return fac

    def _remember(self, key, fac: BeliefFactors) -> None:
        self._factor_cache[key] = fac
        while len(self._factor_cache) > 2:
            self._factor_cache.pop(next(iter(self._factor_cache)))

    def factor_parts(self, mu, Sigma) -> Iterator[BeliefFactors | None]:
        """:meth:`factors` (with the epistemic factors) in dy pieces: a generator that yields None
        after each output's epistemic factor but the last, then the :class:`BeliefFactors`,
        which :meth:`factors` of the same belief then returns from its cache. An online
        controller advances it one piece per control step, so that no step pays for the whole
        refresh (:mod:`infoctl.online`)."""
        mu, Sigma, Ls = check_belief(mu, Sigma, self.dtheta)
        fac = self._factors(mu, Sigma, Ls, epistemic=False)
        Ep = []
        for a in range(self.dy):
            Ep.append(self._epistemic_factors(a, mu, Sigma, Ls))
            if a < self.dy - 1:
                yield None
        fac = dataclasses.replace(fac, Ep=np.stack(Ep))
        self._remember((mu.tobytes(), Sigma.tobytes()), fac)
        yield fac

    def _factors(self, mu, Sigma, Ls, epistemic: bool) -> BeliefFactors:
        gp = self.gp
        dy, G, dt = self.dy, self.G, self.dtheta
        U: dict = {}
        Tu, ti, P = self.Tu, self.ti, self._P
        ce = np.empty((dy, self.L))  # c_a e_a on distinct thetas
        S_pre = np.empty((dy, self.L, dt))  # rows (theta_l - mu)^T (Sigma + Ht_a)^{-1} Sigma
        for a in range(dy):
            Ht = self.ellt[a] ** 2
            B = cholesky(Sigma + np.diag(Ht), lower=True)
            dlt = (Tu - mu).T  # (dt, L)
            sol = cho_solve((B, True), dlt)  # (Sigma + Ht)^{-1} (theta - mu)
            quad = np.sum(dlt * sol, 0)
            # det(Sigma Ht^{-1} + I) = det(I + Ls^T Ht^{-1} Ls), symmetric positive definite
            M = np.eye(dt) + Ls.T @ (Ls / Ht[:, None])
            logdet = 2 * np.sum(np.log(np.diag(cholesky(M, lower=True))))
            ce[a] = gp.signal_std[a] ** 2 * np.exp(-0.5 * logdet - 0.5 * quad)
            S_pre[a] = (Sigma @ sol).T
        n = self.n
        Wm = np.zeros((n, n))
        v = np.zeros(n)
        V = np.zeros((n, dt))
        beta = self.beta
        bce = [beta[a] * ce[a][ti] for a in range(dy)]  # beta_a o c_a e_a, (N,)
        for a in range(dy):
            sa = slice(a * G, (a + 1) * G)
            v[sa] = P.T @ bce[a]
            V[sa] = P.T @ (bce[a][:, None] * S_pre[a][ti])
        Dm: dict = {}
        for a in range(dy):
            sa = slice(a * G, (a + 1) * G)
            for b in range(a, dy):
                sb = slice(b * G, (b + 1) * G)
                Qs = self._Q(a, b, mu, Sigma, Ls)  # (L, L)
                # Cov_theta of the L kernel factors first (small), then the sandwich: the
                # expanded E[m m^T] - E[m] E[m]^T would cancel at the (G, G) level.
                Dm[(a, b)] = Qs - np.outer(ce[a], ce[b])
                blk = self._B[a] @ Dm[(a, b)] @ self._B[b].T
                Wm[sa, sb] = blk
                Wm[sb, sa] = blk.T
                if self.lowrank:
                    U[(a, b)] = self._B[a] @ (Qs - np.outer(ce[a], ce[b]))
        Wm = 0.5 * (Wm + Wm.T)
        Vh = solve_triangular(Ls, V.T, lower=True).T  # V Ls^{-T}
        Ep = np.stack([self._epistemic_factors(a, mu, Sigma, Ls) for a in range(dy)]) if epistemic else None
        R = self._B.copy() if self.lowrank else None
        return BeliefFactors(
            mu=mu,
            Sigma=Sigma,
            Ls=Ls,
            Wm=Wm,
            Ep=Ep,
            v=v,
            V=V,
            Vh=Vh,
            U=U if self.lowrank else None,
            R=R,
            ce=ce,
            S_pre=S_pre,
            D=Dm,
        )

    @property
    def mean_basis(self) -> np.ndarray:
        """``B`` (dy, G, L), ``B_a = P^T diag(beta_a) E``: ``g_a(x) = B_a^T k_a(x)`` (L,) are the
        per-object sums of the GP weights, on which every moment is a small (L-sized) form
        (:class:`BeliefFactors` ``ce``, ``S_pre``, ``D``): the accurate way to evaluate them, where
        the expanded ``Kx^T Wm Kx`` sums large terms of opposite sign (docs/method.md)."""
        return self._B

    def _epistemic_factors(self, a: int, mu, Sigma, Ls) -> np.ndarray:
        """(G, G) upper-triangular ``E_a`` with ``|E_a k_a(x)|^2 = Tr(Kinv_a Lambda_aa(x, x))``
        (the expected explained variance of output a at x).

        With ``Q_aa = C C^T`` (:meth:`_Q_factor`), ``Lambda_aa(x, x) = sum_l b_l b_l^T`` with
        ``b_l = diag(E C_l) P k_a(x)``, so the trace is ``sum_l |F diag(E C_l) P k_a|^2`` with
        ``F^T F = Kinv_a`` (``trace_factor``), and ``E_a`` is the triangular QR factor of the
        stacked ``[F diag(E C_l) P]_l`` (L r, G). ``F diag(E C_l) P = sum_j C_jl Z_j`` with the
        belief-independent ``Z_j = F diag(e_j) P`` (e_j: column j of E; :meth:`planning_basis`,
        once per GP), so a belief costs a linear combination and one QR, not a triangular solve
        with the (N, N) factor. Factoring the fixed ``[Z_j]_j`` once as well (``Qz Rz``, then
        ``E_a = qr([sum_j C_jl Qz_j]_l) Rz``) would save the QR, but it lost 5e-8 of the arm's
        latent variance next to the data (the quadrature test): its round-off is relative to the
        whole of ``Z``, where the combination's is relative to the weighted sum.
        Models whose basis exceeds :attr:`basis_budget` use :meth:`_epistemic_factors_qr`.
        """
        Zb = self.planning_basis(a)
        if Zb is None:
            return self._epistemic_factors_qr(a, mu, Sigma, Ls)
        C = self._Q_factor(a, mu, Sigma, Ls)  # (L, L), Q_aa = C C^T
        stacked = np.tensordot(C, Zb, axes=(0, 0)).reshape(-1, self.G)  # [sum_j C_jl Z_j]_l
        Rf = qr(stacked, mode="r", check_finite=False)[0]
        G = self.G
        out = np.zeros((G, G))
        out[: min(Rf.shape[0], G)] = Rf[:G]
        return out

    #: memory budget (bytes) of one output's fixed epistemic bases (:meth:`planning_basis`,
    #: :meth:`feature_basis`); larger models keep the per-belief solves
    basis_budget = 64 * 2**20

    def planning_basis(self, a: int):
        """``Z`` (L, r, G) of output a, ``Z_j = trace_factor(a, diag(e_j) P)``, or None when it
        exceeds :attr:`basis_budget`. Built once per GP."""
        key = ("planning", a)
        if key not in self._bases:
            Lt, G = self.L, self.G
            r = self.trace_factor(a, self._P[:, :1]).shape[0]
            if Lt * r * G * 8 > self.basis_budget:
                self._bases[key] = None
            else:
                self._bases[key] = np.stack(
                    [self.trace_factor(a, self._E[:, j : j + 1] * self._P) for j in range(Lt)]
                )
        return self._bases[key]

    def feature_basis(self, a: int):
        """``(W (L r, G), V (L r, G) or None, r)`` of output a for :meth:`epistemic_features`, or
        None beyond :attr:`basis_budget`: full GP ``W_j = L_a^{-1} diag(e_j) P``; FITC
        ``V_j = Lm_a^{-1} diag(e_j) P`` and ``W_j = La_a^{-1} V_j``, stacked over j. A sample's
        whitened vectors are then ``sum_j C_jl W_j k_a(x_s)``: products with fixed matrices
        instead of triangular solves per sample."""
        key = ("features", a)
        if key not in self._bases:
            gp, Lt, G = self.gp, self.L, self.G
            sparse = hasattr(gp, "Lm")
            r = gp.Lm[a].shape[0] if sparse else gp.L[a].shape[0]
            if Lt * r * G * 8 * (2 if sparse else 1) > self.basis_budget:
                self._bases[key] = None
            else:
                rhs = np.hstack([self._E[:, j : j + 1] * self._P for j in range(Lt)])  # (r, L G)
                if sparse:
                    V = solve_triangular(gp.Lm[a], rhs, lower=True, check_finite=False)
                    W = solve_triangular(gp.La[a], V, lower=True, check_finite=False)
                else:
                    V, W = None, solve_triangular(gp.L[a], rhs, lower=True, check_finite=False)

                def stack(A):  # (r, L G) -> (L r, G), block j = rows j r .. (j + 1) r
                    return None if A is None else A.reshape(r, Lt, G).transpose(1, 0, 2).reshape(Lt * r, G)

                self._bases[key] = (stack(W), stack(V), r)
        return self._bases[key]

    def _epistemic_factors_qr(self, a: int, mu, Sigma, Ls) -> np.ndarray:
        """:meth:`_epistemic_factors` from the QR factor of the stacked ``[F diag(E C_l) P]_l``
        (L r, G) per belief: the reference form, for models whose fixed blocks exceed the budget."""
        D = self._E @ self._Q_factor(a, mu, Sigma, Ls)  # (N, L): E C
        N, G, L = D.shape[0], self.G, self.L
        rhs = (D[:, :, None] * self._P[:, None, :]).reshape(N, L * G)  # columns l G + g
        F = self.trace_factor(a, rhs)
        stacked = F.reshape(-1, L, G).transpose(1, 0, 2).reshape(-1, G)  # (L r, G)
        Rf = qr(stacked, mode="r", check_finite=False)[0]
        out = np.zeros((G, G))
        out[: min(Rf.shape[0], G)] = Rf[:G]
        return out

    def _Q_factor(self, a: int, mu, Sigma, Ls) -> np.ndarray:
        """C (L, L) with ``Q_aa = C C^T``: an eigen-factor of the Gram matrix Q_aa, whose negative
        eigenvalues are round-off and clipped to 0."""
        w, U = np.linalg.eigh(self._Q(a, a, mu, Sigma, Ls))
        return U * np.sqrt(np.maximum(w, 0.0))

    def _Q(self, a: int, b: int, mu, Sigma, Ls) -> np.ndarray:
        """Q_ab on the distinct training thetas: (L, L) (``docs/method.md``, the paper's appendix)."""
        gp = self.gp
        Ha, Hb = self.ellt[a] ** 2, self.ellt[b] ** 2
        Tu = self.Tu
        Pab = 1.0 / Ha + 1.0 / Hb  # Ht_a^{-1} + Ht_b^{-1} (diagonal)
        M = np.eye(self.dtheta) + Ls.T @ (Ls * Pab[None, :].T)
        logdet = 2 * np.sum(np.log(np.diag(cholesky(M, lower=True))))
        Hs = Ha + Hb
        dth = Tu[:, None, :] - Tu[None, :, :]  # (L, L, dt)
        e1 = np.sum(dth**2 / Hs, -1)
        tbar = (Hb / Hs) * Tu[:, None, :] + (Ha / Hs) * Tu[None, :, :]  # (L, L, dt)
        R = np.diag(1.0 / Pab) + Sigma
        Rc = cholesky(R, lower=True)
        dm = (tbar - mu).reshape(-1, self.dtheta).T
        e2 = np.sum(dm * cho_solve((Rc, True), dm), 0).reshape(self.L, self.L)
        return gp.signal_std[a] ** 2 * gp.signal_std[b] ** 2 * np.exp(-0.5 * logdet - 0.5 * e1 - 0.5 * e2)

    def pack(self, fac: BeliefFactors) -> np.ndarray:
        """The parameter vector p (n_params,) of the CasADi Functions (column-major blocks, in
        the order of ``_sizes``: the epistemic factors E_aj, then the mean blocks Wm_ab (a <= b)
        as the factors U_ab and R_a (``lowrank``) or dense, then v, Vh, Ls)."""
        G = self.G
        if fac.Ep is None:
            raise ValueError("pack: the factors lack the epistemic factors Ep (made with epistemic=False)")
        if fac.Ep.shape != (self.dy, G, G):
            raise ValueError("pack: the factors do not fit this model (made by another InformationModel?)")
        parts = [fac.Ep[a].ravel("F") for a in range(self.dy)]
        if self.lowrank:
            if fac.U is None or fac.R is None:
                raise ValueError("pack: the factors lack U, R (made by another InformationModel?)")
            parts += [fac.U[ab].ravel("F") for ab in self.pairs]
            parts += [fac.R[a].ravel("F") for a in range(self.dy)]
        else:
            parts += [fac.Wm[a * G : (a + 1) * G, b * G : (b + 1) * G].ravel("F") for a, b in self.pairs]
        parts += [fac.v, fac.Vh.ravel("F"), fac.Ls.ravel("F")]
        return np.concatenate(parts)

    def _unpack(self, p):
        """Symbolic pieces of p: ``Ep`` [E_a (G, G)], the mean blocks as ``U``
        {(a, b): U_ab (G, r)} and ``R`` [R_a (G, r)] (low-rank layout) or ``W`` {(a, b): Wm_ab}
        (dense), ``v`` (n, 1), ``Vh`` (n, dtheta), ``Ls``."""
        out, k = {}, 0
        n, dt, G, r, dy = self.n, self.dtheta, self.G, self.rank, self.dy
        for name, size in self._sizes:
            seg = p[k : k + size]
            k += size
            if name == "Ep":
                out[name] = [ca.reshape(seg[a * G * G : (a + 1) * G * G], G, G) for a in range(dy)]
            elif name in ("W", "U"):
                c = G if name == "W" else r
                out[name] = {
                    ab: ca.reshape(seg[i * G * c : (i + 1) * G * c], G, c) for i, ab in enumerate(self.pairs)
                }
            elif name == "R":
                out[name] = [ca.reshape(seg[a * G * r : (a + 1) * G * r], G, r) for a in range(dy)]
            else:
                out[name] = ca.reshape(seg, *{"v": (n, 1), "Vh": (n, dt), "Ls": (dt, dt)}[name])
        return out

    # ------------------------------------------------------------------ symbolic graph
    def _kx_sym(self, a: int, x):
        """kx_a over the G distinct training x rows: (G, T) for x (dx, T) (T = 1: one state).

        One state: differences per coordinate. T states: the expanded
        ``|X_i|^2 + |x_t|^2 - 2 X_i^T x_t`` (in inputs scaled by the length-scales), one (G, dx) x
        (dx, T) product instead of dx rounds of (G, T) elementwise differences and squares, which
        with their derivatives dominated the finger's (dx = 4) derivative time; the derivatives
        agree to 1e-12 relative. It is not clipped at 0: a round-off negative distance (1e-15) changes the
        kernel by as much, where a clip would zero its curvature at a training state.
        """
        T = x.shape[1]
        if T > 1:
            Xs = self.Xu / self.ellx[a]  # (G, dx)
            xs = x / ca.repmat(ca.DM(self.ellx[a]), 1, T)  # (dx, T)
            ones = ca.DM.ones(self.G, 1)
            # a row spread over G rows as the outer product ones (G, 1) row (1, T): one node (MX
            # repmat of a row makes G nodes, and G adds in reverse)
            d2 = (
                ca.repmat(ca.DM(np.sum(Xs**2, 1)), 1, T)
                + ca.mtimes(ones, ca.sum1(xs**2))
                - 2 * ca.mtimes(ca.DM(Xs), xs)
            )
            return ca.exp(-0.5 * d2)
        d2 = 0
        for j in range(self.dx):
            col = ca.DM(self.Xu[:, j] / self.ellx[a, j])
            row = x[j, :] / float(self.ellx[a, j])
            d2 = d2 + (col - row) ** 2
        return ca.exp(-0.5 * d2)

    def _moment_entries(self, X, p):
        """Per-output pieces of the moments of every column of X (dx, T), each a (1, T) row or
        (dtheta, T) block: ``m[a]``, ``Phi[a][b]`` (a <= b, with noise), ``ChT[a]`` (Ls^{-1} C
        column a, (dtheta, T)), ``S[a][b] = Phi_ab - Ch_a^T Ch_b``, and ``Ls``.

        Per-output blocks ``Phi_ab = k_a^T W_ab k_b`` (W symmetric, so only a <= b), evaluated for
        all T columns at once as ``sum1(K_a * (W_ab K_b))`` (matrix-matrix products).
        """
        q = self._unpack(p)
        dy, G = self.dy, self.G
        K = [self._kx_sym(a, X) for a in range(dy)]
        m = [ca.mtimes(q["v"][a * G : (a + 1) * G].T, K[a]) for a in range(dy)]
        ChT = [ca.mtimes(q["Vh"][a * G : (a + 1) * G, :].T, K[a]) for a in range(dy)]
        RK = [blas.mtimes(q["R"][b].T, K[b]) for b in range(dy)] if self.lowrank else None
        Phi = [[None] * dy for _ in range(dy)]
        S = [[None] * dy for _ in range(dy)]
        for a, b in self.pairs:
            if self.lowrank:
                # Wm_ab = U_ab R_b^T: two skinny products, an (r, T) elementwise product
                ph = ca.sum1(blas.mtimes(q["U"][(a, b)].T, K[a]) * RK[b])
            else:
                ph = ca.sum1(K[a] * blas.mtimes(q["W"][(a, b)], K[b]))
            if a == b:
                # alpha^2 + sigma^2 - Tr(Kinv Lambda) from whitened factors: a sum of squares
                # that is accurate to round-off, where the quadratic form in the explicit inverse
                # loses the small latent variance of a large-alpha output (module docstring).
                explained = ca.sum1(blas.mtimes(q["Ep"][a], K[a]) ** 2)
                ph = (float(self.diag_const[a]) - explained) + ph
            Phi[a][b] = Phi[b][a] = ph
            S[a][b] = S[b][a] = ph - ca.sum1(ChT[a] * ChT[b])
        return {"m": m, "Phi": Phi, "ChT": ChT, "S": S, "Ls": q["Ls"]}

    def moments_expr(self, x, p):
        """Symbolic (m (dy,1), Phi (dy,dy), C (dtheta,dy), I) in x (dx,1) and p (n_params,1).

        Build this inline into a cost so that derivatives are taken with respect to x only.
        """
        e = self._moment_entries(x, p)
        dy = self.dy
        m = ca.vertcat(*e["m"])
        Phi = ca.vertcat(*[ca.horzcat(*e["Phi"][a]) for a in range(dy)])
        C = ca.mtimes(e["Ls"], ca.horzcat(*e["ChT"]))
        I = 0.5 * (_logdet_entries(e["Phi"]) - _logdet_entries(e["S"]))
        return m, Phi, C, I

    def mi_expr(self, x, p):
        """Symbolic I[theta, y | x] (nats) in x (dx,1) and p (n_params,1).

        ``x`` may also be a (dx, T) matrix of T states: the result is then the (1, T) row of the
        MI of every column, evaluated with matrix-matrix products (the whole-trajectory path).
        """
        e = self._moment_entries(x, p)
        return 0.5 * (_logdet_entries(e["Phi"]) - _logdet_entries(e["S"]))

    def trajectory_fn(self, n_samples: int) -> ca.Function:
        """CasADi Function ``(Xt (dx, n_samples), v (n,1), Vh (n,dtheta), Ls, Wm) -> (M (dy n,1), Cn (dtheta, dy n), Sm (dy n, dy n))``.

        Samples are stacked time-major, ``[y_0; y_1; ...]``, as ``Y_n`` of ``docs/method.md``. ``Sm`` is
        the belief part of the covariance, ``Cov_theta(m(x_s, theta), m(x_t, theta)) = Kx_s^T Wm
        Kx_t`` (pass the belief's ``Wm``); the GP's epistemic part and the noise are added by
        :meth:`trajectory_covariance` from Cholesky factors.
        """
        if n_samples in self._traj_fns:
            return self._traj_fns[n_samples]
        dy, dx, nt = self.dy, self.dx, n_samples
        Xt = ca.MX.sym("Xt", dx, nt)
        v, Ls = ca.MX.sym("v", self.n), ca.MX.sym("Ls", self.dtheta, self.dtheta)
        Vh, Wm = ca.MX.sym("Vh", self.n, self.dtheta), ca.MX.sym("Wm", self.n, self.n)
        blocks = []
        for a in range(dy):
            Xs = ca.DM(self.Xu / self.ellx[a])
            Ts = Xt / ca.repmat(ca.DM(self.ellx[a]), 1, nt)
            d2 = (
                ca.repmat(ca.DM(np.sum((self.Xu / self.ellx[a]) ** 2, 1)), 1, nt)
                + ca.repmat(ca.sum1(Ts**2), self.G, 1)
                - 2 * ca.mtimes(Xs, Ts)
            )
            blocks.append(ca.exp(-0.5 * ca.fmax(d2, 0)))  # (G, nt)
        Kbig = ca.diagcat(*blocks)  # (n, dy nt), columns output-major: a nt + t
        perm = [a * nt + t for t in range(nt) for a in range(dy)]  # to time-major: t dy + a
        Kbig = Kbig[:, perm]
        M = ca.mtimes(Kbig.T, v)
        Cn = ca.mtimes(Ls, ca.mtimes(Kbig.T, Vh).T)
        Sm = ca.mtimes(Kbig.T, ca.mtimes(Wm, Kbig))
        Sm = 0.5 * (Sm + Sm.T)
        fn = ca.Function(
            "trajectory_moments",
            [Xt, v, Vh, Ls, Wm],
            [M, Cn, Sm],
            ["Xt", "v", "Vh", "Ls", "Wm"],
            ["M", "Cn", "Sm"],
        )
        self._traj_fns[n_samples] = fn
        return fn

    def epistemic_features(
        self, xs: np.ndarray, fac: BeliefFactors
    ) -> list[tuple[np.ndarray, np.ndarray | None]]:
        """Whitened per-sample vectors of the GP's epistemic covariance, one pair per output a.

        With ``Q_aa = C C^T`` (:meth:`_Q_factor`) and ``B_s = diag(kx_a(x_s, x_i)) E C`` (N, L)
        (E: the training points' theta indicator), ``E_theta[k_s k_t^T] = B_s B_t^T``. Returns
        ``(F (n, k), d)`` per output (k = N L without a basis), rows the samples xs (n, dx), such that

        - full GP (``L = chol(K + sigma^2 I)``, ``F_s = L^{-1} B_s``, ``d`` None):
          ``E_theta[Cov_f(f(x_s), f(x_t))] = alpha^2 kx(x_s, x_t) - <F_s, F_t>``;
        - FITC (:mod:`infoctl.inference.sparse_gp`, ``V_s = Lm^{-1} B_s``, ``F_s = La^{-1} V_s``,
          ``d_s = alpha^2 - |V_s|^2``): test points independent given the inducing values,
          ``<F_s, F_t> + [s = t] d_s``.

        Only the inner products are defined: with a :meth:`feature_basis` the vectors are
        ``R k_a(x_s)`` (k columns, k = min(L r, G)), R the triangular factor of the combined
        basis, which has the same inner products as ``F_s`` in fewer numbers. A sample's vectors
        do not depend on the other samples, so an online belief
        (:mod:`infoctl.inference.online_belief`) computes them once per sample.
        """
        gp, nt = self.gp, xs.shape[0]
        sparse = hasattr(gp, "Lm")
        out = []
        for a in range(self.dy):
            C = fac.Qf.get(a)
            if C is None:
                C = fac.Qf[a] = self._Q_factor(a, fac.mu, fac.Sigma, fac.Ls)
            d2 = np.sum(((xs[:, None, :] - self.Xu[None, :, :]) / self.ellx[a]) ** 2, -1)  # (nt, G)
            basis = self.feature_basis(a)
            if basis is not None:
                # F_s[:, l] = (sum_j C_jl W_j) k_a(x_s) (feature_basis): the combined (r, G)
                # matrices, rows l r .. (l + 1) r, built once per belief and output (fac.Qf)
                W, V, r = basis
                comb = fac.Qf.get(("features", a))
                if comb is None:
                    Lt = self.L

                    def combine(A, C=C, r=r, Lt=Lt):  # (L r, G) -> rows l r + i: sum_j C_jl A_j[i]
                        return (
                            None
                            if A is None
                            else np.tensordot(C, A.reshape(Lt, r, -1), axes=(0, 0)).reshape(Lt * r, -1)
                        )

                    # F_s enters only through inner products <F_s, F_t> = k_s^T A^T A k_t, so
                    # A (L r, G) is replaced by the triangular R of A = Q R (min(L r, G), G):
                    # the same products from a G-vector per sample instead of an L r-vector
                    # (a sample's whitening reads R, not A: arm 0.05 against 0.46 MFlop)
                    comb = fac.Qf[("features", a)] = tuple(
                        None if A is None else qr(A, mode="r", check_finite=False)[0]
                        for A in (combine(W), combine(V))
                    )
                kg = np.exp(-0.5 * d2).T  # (G, nt)
                F = (comb[0] @ kg).T
                d = None if V is None else gp.signal_std[a] ** 2 - np.sum((comb[1] @ kg) ** 2, axis=0)
                out.append((F, d))
                continue
            kx = np.exp(-0.5 * d2)[:, self.xi]  # (nt, N)
            B = kx[:, :, None] * C[self.ti][None, :, :]  # (nt, N, L)
            Nn = B.shape[1]
            rhs = B.transpose(1, 0, 2).reshape(Nn, -1)  # (N, nt L)
            if sparse:
                V = solve_triangular(gp.Lm[a], rhs, lower=True)
                Wv = solve_triangular(gp.La[a], V, lower=True)
                F = Wv.reshape(Nn, nt, -1).transpose(1, 0, 2).reshape(nt, -1)
                d = gp.signal_std[a] ** 2 - np.sum(V.reshape(Nn, nt, -1) ** 2, axis=(0, 2))
            else:
                Fw = solve_triangular(gp.L[a], rhs, lower=True)
                F, d = Fw.reshape(Nn, nt, -1).transpose(1, 0, 2).reshape(nt, -1), None
            out.append((F, d))
        return out

    def epistemic_block(self, a: int, xs, F, d, xs2=None, F2=None, form: str = "exact") -> np.ndarray:
        """``E_theta[Cov_f]`` of output a between the samples xs (n, dx) and xs2 (n2, dx) from
        their :meth:`epistemic_features` ``F``, ``F2`` (``xs2`` None: xs with itself, where
        FITC's ``d`` and the paper form's same-sample terms apply; ``d`` is used only then). ``form="paper"`` keeps
        the same-sample terms only; between two different sets of samples it is then 0."""
        same = xs2 is None
        xs2, F2 = (xs, F) if same else (xs2, F2)
        if form == "paper" and not same:
            return np.zeros((xs.shape[0], xs2.shape[0]))
        if hasattr(self.gp, "Lm"):  # FITC
            Ea = F @ F2.T
            if same:
                Ea[np.diag_indices(xs.shape[0])] += d
        else:
            dd = np.sum(((xs[:, None, :] - xs2[None, :, :]) / self.ellx[a]) ** 2, -1)
            Ea = self.gp.signal_std[a] ** 2 * np.exp(-0.5 * dd) - F @ F2.T
        if form == "paper":
            Ea = np.diag(np.diag(Ea))
        return Ea

    def epistemic(self, xs: np.ndarray, fac: BeliefFactors, form: str = "exact") -> np.ndarray:
        """``E_theta[Cov_f(f(x_s, theta), f(x_t, theta))]`` (dy n, dy n), time-major, no noise,
        from the whitened vectors of :meth:`epistemic_features` (:meth:`epistemic_block`).

        Every inner product is of whitened vectors, so the latent variance ``alpha^2 - |F_s|^2``
        is a difference of two accurate numbers; the quadratic form in the explicit inverse loses
        it when alpha is large. ``form="paper"`` keeps the same-sample blocks only
        (the paper's delta_xx').
        """
        if form not in FORMS:
            raise ValueError(f"form: expected one of {FORMS}, got {form!r}")
        dy, nt = self.dy, xs.shape[0]
        out = np.zeros((nt * dy, nt * dy))
        for a, (F, d) in enumerate(self.epistemic_features(xs, fac)):
            Ea = self.epistemic_block(a, xs, F, d, form=form)
            out[a::dy, a::dy] = 0.5 * (Ea + Ea.T)
        return out

    def trajectory_covariance(self, xs: np.ndarray, fac: BeliefFactors, form: str = "exact"):
        """Stacked moments of the observations at xs (n, dx): ``M`` (dy n,), ``Cn`` (dtheta, dy n),
        ``S`` (dy n, dy n) = belief part (:meth:`trajectory_fn`) + epistemic part
        (:meth:`epistemic`) + observation noise. ``fac`` may lack the planning graph's epistemic
        factors (``factors(..., epistemic=False)``)."""
        M, Cn, Sm = self.trajectory_fn(xs.shape[0])(xs.T, fac.v, fac.Vh, fac.Ls, fac.Wm)
        S = np.asarray(Sm) + self.epistemic(xs, fac, form)
        S[np.diag_indices_from(S)] += np.tile(self.gp.noise_std**2, xs.shape[0])
        return np.asarray(M).reshape(-1), np.asarray(Cn), 0.5 * (S + S.T)

    # ------------------------------------------------------------------ numeric evaluation
    def check_x(self, x, name: str = "x") -> np.ndarray:
        arr = np.asarray(x, dtype=float).reshape(-1) if np.ndim(x) <= 1 else np.asarray(x, float)
        if arr.shape != (self.dx,):
            raise ValueError(f"{name}: expected shape ({self.dx},), got {np.shape(x)}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name}: must be finite")
        return arr

    def check_xs(self, xs, name: str = "xs") -> np.ndarray:
        arr = np.asarray(xs, dtype=float)
        if arr.ndim != 2 or arr.shape[1] != self.dx or arr.shape[0] < 1:
            raise ValueError(f"{name}: expected shape (n, {self.dx}), got {np.shape(xs)}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name}: must be finite")
        return arr


def information_model(gp: GaussianProcess) -> InformationModel:
    """The (cached) :class:`InformationModel` of a GP: built once per GP object."""
    model = getattr(gp, "_information_model", None)
    if model is None:
        model = InformationModel(gp)
        gp._information_model = model
    return model


def _params(gp, mu, Sigma) -> tuple[InformationModel, ca.DM]:
    model = information_model(gp)
    return model, ca.DM(model.pack(model.factors(mu, Sigma)))


def moments(gp: GaussianProcess, x, mu, Sigma) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact moments of y at known x under theta ~ N(mu, Sigma).

    Args: x (dx,), mu (dtheta,), Sigma (dtheta, dtheta) symmetric positive definite.
    Returns: m (dy,), Phi (dy, dy) including the observation noise, C (dtheta, dy) = Cov[theta, y].
    """
    model, p = _params(gp, mu, Sigma)
    x = model.check_x(x)
    m, Phi, C, _ = model.moments_fn(x, p)
    return np.asarray(m).reshape(-1), np.asarray(Phi), np.asarray(C).reshape(model.dtheta, model.dy)


def mutual_information(gp: GaussianProcess, x, mu, Sigma) -> float:
    """I[theta, y | x] in nats, for x (dx,), mu (dtheta,), Sigma (dtheta, dtheta)."""
    model, p = _params(gp, mu, Sigma)
    x = model.check_x(x)
    return float(model.mi_fn(x, p))


def cross_covariance(gp: GaussianProcess, x, x2, mu, Sigma, form: str = "exact") -> np.ndarray:
    """Phi(x, x2) (dy, dy) between the observations at two samples, without observation noise.

    ``form="exact"`` keeps the GP's epistemic cross-covariance; ``"paper"`` drops it (the paper's
    delta_xx'). Both treat x and x2 as two different samples.
    """
    model = information_model(gp)
    fac = model.factors(mu, Sigma, epistemic=False)
    xs = np.stack([model.check_x(x, "x"), model.check_x(x2, "x2")])
    _, _, S = model.trajectory_covariance(xs, fac, form)
    dy = model.dy
    return S[:dy, dy:]


def trajectory_moments(gp: GaussianProcess, xs, mu, Sigma, form: str = "exact"):
    """Stacked moments of a trajectory's observations.

    Args: xs (n, dx); mu (dtheta,); Sigma (dtheta, dtheta).
    Returns: M (n dy,), Cn (dtheta, n dy), S (n dy, n dy), time-major ``[y_0; y_1; ...]``,
    S with the observation noise.
    """
    model = information_model(gp)
    fac = model.factors(mu, Sigma, epistemic=False)
    xs = model.check_xs(xs)
    return model.trajectory_covariance(xs, fac, form)
