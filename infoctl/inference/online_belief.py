"""A belief conditioned online on every sample so far: one new block row of a Cholesky factor each.

Notation (``docs/method.md``, "Belief update"): the anchor belief ``theta ~ N(mu_a, Sigma_a)``
(the belief the object was created with); the samples ``(x_1, y_1) .. (x_n, y_n)`` observed so
far, stacked time-major into ``Y_n`` (n dy); under moment matching at the anchor, theta and all
samples are jointly Gaussian with the stacked means ``M_n``, cross-covariance ``C_n``
(dtheta, n dy) and covariance ``S_n`` (n dy, n dy) of
:func:`infoctl.inference.information.trajectory_moments`: the exact cross-covariance between
any two samples, of one touch or of different touches (the GP's error is one function, so two
samples at nearby states share it), and the observation noise on the same sample only. Then

``mu_n = mu_a + C_n S_n^{-1} (Y_n - M_n)``,  ``Sigma_n = Sigma_a - C_n S_n^{-1} C_n^T``,

the batch update :func:`infoctl.inference.belief.update` on the concatenation of every sample.

Incremental form. With ``S_n = L_n L_n^T`` (lower), ``r_n = L_n^{-1} (Y_n - M_n)`` and
``W_n = L_n^{-1} C_n^T`` (n dy, dtheta): ``mu_n = mu_a + W_n^T r_n``, ``Sigma_n = Sigma_a - W_n^T W_n``.
A block of new samples (one sample, or a trajectory) with self-covariance ``S_bb``,
cross-covariance ``S_ob`` to the old samples, means ``M_b`` and ``C_b``, adds one block row to
``L``: ``l = L_n^{-1} S_ob``, ``D D^T = S_bb - l^T l``, and

``r_b = D^{-1} (Y_b - M_b - l^T r_n)``,  ``W_b = D^{-1} (C_b^T - l^T W_n)``,
``mu += W_b^T r_b``,  ``Sigma -= W_b^T W_b``:

O(n^2) per sample (one triangular solve with L_n) plus the new sample's cross-covariances with
the old ones; ``L`` is never refactorised. The per-sample parts of the covariance are kept
(``kx`` rows for the belief part, whitened vectors for the GP's epistemic part:
:meth:`~infoctl.inference.information.InformationModel.epistemic_features`), so a new sample's
cross-covariances are inner products with the stored ones.

Design choices (documented in ``docs/method.md``, "Online belief"):

- **The anchor is fixed.** Every moment is matched at the anchor belief; the factors of the
  anchor are computed once. Moment matching at a newer belief would change every old sample's
  moments, i.e. refactorise.
- **Bounded memory: re-anchoring as a summary.** With ``max_samples`` = K, when a new block would
  make more than K samples, the object re-anchors (:meth:`reanchor`): the current posterior
  becomes the anchor and the old samples are dropped, summarised by it. What this gives up: the
  cross-covariance between the dropped samples and the later ones (the later samples are then
  treated as independent of the dropped ones given theta, so the GP error they share is counted
  again, as the touch-by-touch update does at every touch), in exchange for moments matched at the
  newer, narrower belief. ``max_samples`` None keeps every sample (memory O(n^2) for L).
- **Documented repair** (as :mod:`infoctl.inference.belief`): the noise-free part of ``S_bb - l^T l``
  is positive semi-definite in exact arithmetic; if round-off makes the factorisation fail, its
  negative eigenvalues are clipped at 0 before the noise is added back. Round-off is measured
  against the trace of the noise-free covariance of every kept sample, new and old (below
  ``1e-6 max(1, trace)``, else :class:`BeliefUpdateError`): the batch update measures it against
  the largest eigenvalue of the whole joint covariance, which the trace bounds from above and, for
  the strongly correlated samples of a touch, nearly equals. A Schur complement
  ``S_bb - l^T l`` is a difference of numbers of the size of ``S_bb`` computed through a factor
  of condition number up to ``max S / sigma^2`` (the arm: about 4e7), so for a sample the old ones
  nearly determine (the arm resting at its joint limit, the same state in two touches) its
  round-off is not small against its conditional variance (measured on the arm: -0.003 against
  a noise variance of 0.0023). Where the repair acts, the result differs from the batch update's,
  which repairs the whole joint matrix at once.
"""

from __future__ import annotations

import numpy as np

from ..linalg import cholesky, solve_triangular
from .belief import BeliefUpdateError, GaussianBelief, check_samples
from .gp import GaussianProcess
from .information import FORMS, check_belief, information_model

__all__ = ["FIXED_POINT_ITERATIONS", "FIXED_POINT_TOL", "OnlineBelief"]

#: the fixed point of the relinearisation (:meth:`OnlineBelief.relinearize`) as the batch loop's
#: ``history = "all"`` and info-mpc's final belief take it: at most this many relinearisations,
#: until the mean moves by less than FIXED_POINT_TOL posterior standard deviations (on the arm
#: it is reached in 2-3)
FIXED_POINT_ITERATIONS = 10
FIXED_POINT_TOL = 1e-3


class OnlineBelief:
    """theta ~ N(mean, cov) conditioned jointly on every sample observed so far.

    Args:
        gp: the observation model (full GP or the sparse FITC GP).
        mu: (dtheta,) anchor mean.  Sigma: (dtheta, dtheta) anchor covariance (SPD).
        form: ``"exact"`` (default) or ``"paper"`` cross-covariance between different samples
            (:mod:`infoctl.inference.information`).
        max_samples: None (keep every sample), or K >= 1: re-anchor at the current posterior when
            more than K samples would be kept (module docstring: what that gives up).

    Attributes:
        n_samples: samples in the current window (since the last re-anchoring).
        n_observed: samples observed in total.  reanchors: how many times it re-anchored.
        repairs: how many blocks needed the documented repair (module docstring).
        anchor: the :class:`~infoctl.inference.belief.GaussianBelief` the moments are matched at.
    """

    def __init__(
        self, gp: GaussianProcess, mu, Sigma, form: str = "exact", max_samples: int | None = None
    ) -> None:
        if form not in FORMS:
            raise ValueError(f"form: expected one of {', '.join(FORMS)}, got {form!r}")
        if max_samples is not None and (
            isinstance(max_samples, bool) or int(max_samples) != max_samples or max_samples < 1
        ):
            raise ValueError(f"max_samples: expected None or an integer >= 1, got {max_samples!r}")
        self.gp, self.form = gp, form
        self.max_samples = None if max_samples is None else int(max_samples)
        self.model = information_model(gp)
        self.dx, self.dy, self.dtheta = gp.dx, gp.dy, gp.dtheta
        self.n_observed = 0
        self.reanchors = 0
        self.repairs = 0
        self.relinearizations = 0
        mu, Sigma, _ = check_belief(mu, Sigma, self.dtheta)
        self._set_prior(mu, Sigma)
        self._anchor_at(mu, Sigma)

    def _set_prior(self, mu: np.ndarray, Sigma: np.ndarray) -> None:
        self.prior = GaussianBelief(mu, Sigma)
        self._L0 = cholesky(self.prior.cov, lower=True)

    # ------------------------------------------------------------------ state
    def _anchor_at(self, mu: np.ndarray, Sigma: np.ndarray) -> None:
        m = self.model
        self.anchor = GaussianBelief(mu, Sigma)
        self._fac = m.factors(mu, Sigma, epistemic=False)
        self._mu, self._Sigma = mu.copy(), Sigma.copy()
        self.n_samples = 0
        self._trace = 0.0  # trace of the noise-free covariance of the kept samples (repair scale)
        cap = 64
        dy = self.dy
        self._xs = np.empty((cap, self.dx))
        self._ys = np.empty((cap, dy))
        self._K = np.empty((cap, dy, m.L))  # g_a(x) = B_a^T k_a(x) on the L distinct thetas
        self._F: list[np.ndarray] | None = None  # epistemic vectors per output, (cap, k_a)
        self._d: list[np.ndarray | None] = [None] * dy
        self._L = np.zeros((cap * dy, cap * dy))
        self._r = np.empty(cap * dy)  # z = Lo^{-1} (Y - M)
        self._W = np.empty((cap * dy, self.dtheta))  # H = Lo^{-1} Ch^T
        self._Ch = np.empty((cap * dy, self.dtheta))  # Ch^T = C^T Ls^{-T}, whitened cross-covariance
        self._HtH = np.zeros((self.dtheta, self.dtheta))
        self._Htz = np.zeros(self.dtheta)
        # the parts of the posterior (_posterior) fixed by the prior and the anchor
        La, L0 = self._fac.Ls, self._L0
        T0 = solve_triangular(L0, La, lower=True, check_finite=False)  # L0^{-1} La (I if equal)
        self._T0tT0 = T0.T @ T0
        self._w0 = T0.T @ solve_triangular(L0, self.prior.mean, lower=True, check_finite=False)
        self._La_mu = solve_triangular(La, self.anchor.mean, lower=True, check_finite=False)

    def _grow(self, need: int) -> None:
        cap = self._xs.shape[0]
        if need <= cap:
            return
        new = max(need, 2 * cap)
        dy, n = self.dy, self.n_samples
        xs, K = np.empty((new, self.dx)), np.empty((new, dy, self.model.L))
        ys = np.empty((new, dy))
        xs[:n], K[:n], ys[:n] = self._xs[:n], self._K[:n], self._ys[:n]
        self._xs, self._K, self._ys = xs, K, ys
        if self._F is not None:
            F = []
            for f in self._F:
                g = np.empty((new, f.shape[1]))
                g[:n] = f[:n]
                F.append(g)
            self._F = F
            self._d = [None if d is None else np.r_[d[:n], np.empty(new - n)] for d in self._d]
        L = np.zeros((new * dy, new * dy))
        L[: n * dy, : n * dy] = self._L[: n * dy, : n * dy]
        r, W = np.empty(new * dy), np.empty((new * dy, self.dtheta))
        r[: n * dy], W[: n * dy] = self._r[: n * dy], self._W[: n * dy]
        Ch = np.empty((new * dy, self.dtheta))
        Ch[: n * dy] = self._Ch[: n * dy]
        self._L, self._r, self._W, self._Ch = L, r, W, Ch

    def copy(self) -> OnlineBelief:
        """An independent copy (the same GP and model; its own samples and factor): what a
        background relinearisation works on while this one takes the next samples
        (:mod:`infoctl.online`)."""
        new = object.__new__(OnlineBelief)
        new.__dict__.update(self.__dict__)
        for name in ("_xs", "_ys", "_K", "_L", "_r", "_W", "_Ch", "_mu", "_Sigma", "_HtH", "_Htz"):
            setattr(new, name, getattr(self, name).copy())
        new._F = None if self._F is None else [f.copy() for f in self._F]
        new._d = [None if d is None else d.copy() for d in self._d]
        return new

    @property
    def mean(self) -> np.ndarray:
        """Posterior mean (dtheta,)."""
        return self._mu.copy()

    @property
    def cov(self) -> np.ndarray:
        """Posterior covariance (dtheta, dtheta), symmetric."""
        return 0.5 * (self._Sigma + self._Sigma.T)

    @property
    def belief(self) -> GaussianBelief:
        """The posterior as a :class:`~infoctl.inference.belief.GaussianBelief`."""
        return GaussianBelief(self.mean, self.cov)

    def reanchor(self) -> None:
        """Make the current posterior the prior and the anchor, and drop the samples (summarised
        by it): the bounded-memory step (module docstring)."""
        mu, S = self.mean, self.cov
        self._set_prior(mu, S)
        self._anchor_at(mu, S)
        self.reanchors += 1

    def relinearize(self, iterations: int = 1, tol: float = 0.0) -> int:
        """Match the moments of every kept sample at the current posterior and condition the
        prior on all of them again (posterior linearisation, module docstring): one
        factorisation of the kept samples' covariance, O(n^3), no sample dropped.

        ``iterations`` > 1 repeats it towards its fixed point (the posterior whose own moments
        give it back: iterated posterior linearisation), stopping early once the mean moves by
        less than ``tol`` posterior standard deviations in every coordinate; returns the number
        of relinearisations done. One step from a wide anchor can leave the belief far narrower
        than, and off, its fixed point (docs/method.md, "Online control and history")."""
        if isinstance(iterations, bool) or int(iterations) != iterations or iterations < 1:
            raise ValueError(f"iterations: expected an integer >= 1, got {iterations!r}")
        if not (isinstance(tol, int | float) and not isinstance(tol, bool) and 0.0 <= tol < np.inf):
            raise ValueError(f"tol: expected a finite number >= 0, got {tol!r}")
        done = 0
        for _ in range(int(iterations)):
            before = self.mean
            n = self.n_samples
            xs, ys = self._xs[:n].copy(), self._ys[:n].copy()
            self._anchor_at(self.mean, self.cov)
            if n:
                self._add(xs, ys)
            self.relinearizations += 1
            done += 1
            if np.all(np.abs(self.mean - before) <= tol * np.sqrt(np.diag(self.cov))):
                break
        return done

    # ------------------------------------------------------------------ observations
    def observe(self, x, y) -> None:
        """Condition on one more sample: x (dx,), y (dy,)."""
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        if x.shape != (self.dx,):
            raise ValueError(f"x: expected shape ({self.dx},), got {x.shape}")
        if y.shape != (self.dy,):
            raise ValueError(f"y: expected shape ({self.dy},), got {y.shape}")
        self.observe_trajectory(x[None, :], y[None, :])

    def observe_trajectory(self, xs, ys) -> None:
        """Condition on a block of samples xs (n, dx), ys (n, dy) (one block row of the factor).

        Raises ValueError naming ``xs`` or ``ys`` on bad shapes or non-finite values, and
        :class:`~infoctl.inference.belief.BeliefUpdateError` when the joint covariance is
        indefinite beyond round-off; the belief is then unchanged.
        """
        xs, ys = check_samples(xs, ys, self.dx, self.dy)
        if self.max_samples is not None:
            if xs.shape[0] > self.max_samples:  # a block longer than the window: in pieces
                for k in range(0, xs.shape[0], self.max_samples):
                    self.observe_trajectory(xs[k : k + self.max_samples], ys[k : k + self.max_samples])
                return
            if self.n_samples + xs.shape[0] > self.max_samples:
                self.reanchor()
        self._add(xs, ys)
        self.n_observed += xs.shape[0]

    def _features(self, xs: np.ndarray):
        """Per-sample parts of the moments at the anchor: the L-vectors g (nb, dy, L) of
        :attr:`~infoctl.inference.information.InformationModel.mean_basis`, means M (nb dy,),
        C (dtheta, nb dy) and the epistemic vectors. Everything is computed on the L distinct
        thetas (small forms of accurate numbers), not through the expanded (G, G) blocks."""
        m, fac, dy = self.model, self._fac, self.dy
        nb, Lt = xs.shape[0], m.L
        B = m.mean_basis
        g = np.empty((nb, dy, Lt))
        for a in range(dy):
            d2 = np.sum(((xs[:, None, :] - m.Xu[None, :, :]) / m.ellx[a]) ** 2, -1)
            g[:, a] = np.exp(-0.5 * d2) @ B[a]
        M = np.empty((nb, dy))
        Ct = np.empty((nb, dy, self.dtheta))
        for a in range(dy):
            M[:, a] = g[:, a] @ fac.ce[a]
            Ct[:, a] = (g[:, a] * fac.ce[a]) @ fac.S_pre[a]
        return g, M.reshape(-1), Ct.reshape(nb * dy, self.dtheta).T, m.epistemic_features(xs, fac)

    def _mean_part(self, ga: np.ndarray, gb: np.ndarray) -> np.ndarray:
        """Belief part ``g_a(x_s)^T D_ab g_b(x_t)`` (na dy, nb dy), time-major."""
        D, dy = self._fac.D, self.dy
        na, nb = ga.shape[0], gb.shape[0]
        out = np.empty((na, dy, nb, dy))
        for a in range(dy):
            for b in range(a, dy):
                out[:, a, :, b] = ga[:, a] @ D[(a, b)] @ gb[:, b].T
                if b != a:
                    out[:, b, :, a] = ga[:, b] @ D[(a, b)].T @ gb[:, a].T
        return out.reshape(na * dy, nb * dy)

    def _add(self, xs: np.ndarray, ys: np.ndarray) -> None:
        m, dy, nb, n = self.model, self.dy, xs.shape[0], self.n_samples
        K, M, C, feats = self._features(xs)
        # self block: belief part + epistemic part + noise
        Sbb = self._mean_part(K, K)
        for a, (F, d) in enumerate(feats):
            Ea = m.epistemic_block(a, xs, F, d, form=self.form)
            Sbb[a::dy, a::dy] += 0.5 * (Ea + Ea.T)
        Sbb = 0.5 * (Sbb + Sbb.T)
        noise = np.tile(self.gp.noise_std**2, nb)
        o = n * dy
        if n:
            Sob = self._mean_part(self._K[:n], K)
            for a, (F, _) in enumerate(feats):
                Sob[a::dy, a::dy] += m.epistemic_block(
                    a, self._xs[:n], self._F[a][:n], None, xs, F, form=self.form
                )
        # covariance given theta (linear in theta under the joint Gaussian): Omega = S - Ch^T Ch
        Chb = solve_triangular(self._fac.Ls, C, lower=True, check_finite=False).T  # (nb dy, dtheta)
        Obb = Sbb - Chb @ Chb.T
        if n:
            Oob = Sob - self._Ch[:o] @ Chb.T
            L = self._L[:o, :o]
            lo = solve_triangular(L, Oob, lower=True, check_finite=False)
            schur = Obb - lo.T @ lo
            r_old, W_old = self._r[:o], self._W[:o]
            rhs_r = ys.reshape(-1) - M - lo.T @ r_old
            rhs_W = Chb - lo.T @ W_old
        else:
            lo = np.zeros((0, nb * dy))
            schur = Obb
            rhs_r, rhs_W = ys.reshape(-1) - M, Chb
        schur = 0.5 * (schur + schur.T)
        schur[np.diag_indices_from(schur)] += noise
        try:
            D = cholesky(schur, lower=True, check_finite=False)
        except np.linalg.LinAlgError:
            self.repairs += 1
            scale = self._trace + float(np.trace(Sbb))
            D = cholesky(_project(schur, noise, scale), lower=True, check_finite=False)
        rb = solve_triangular(D, rhs_r, lower=True, check_finite=False)
        Wb = solve_triangular(D, rhs_W, lower=True, check_finite=False)
        # commit
        self._grow(n + nb)
        if self._F is None:
            cap = self._xs.shape[0]
            self._F = [np.empty((cap, F.shape[1])) for F, _ in feats]
            self._d = [None if d is None else np.empty(cap) for _, d in feats]
        e = (n + nb) * dy
        self._xs[n : n + nb], self._K[n : n + nb], self._ys[n : n + nb] = xs, K, ys
        for a, (F, d) in enumerate(feats):
            self._F[a][n : n + nb] = F
            if d is not None:
                self._d[a][n : n + nb] = d
        self._L[o:e, :o] = lo.T
        self._L[o:e, o:e] = D
        self._r[o:e], self._W[o:e], self._Ch[o:e] = rb, Wb, Chb
        self.n_samples = n + nb
        self._trace += float(np.trace(Sbb))
        self._HtH = self._HtH + Wb.T @ Wb
        self._Htz = self._Htz + Wb.T @ rb
        self._posterior()

    def _posterior(self) -> None:
        """Prior N(mu_0, Sigma_0) conditioned on y = A theta + b + e, e ~ N(0, Omega) with
        A = C^T Sigma_a^{-1}, b = M - A mu_a (the anchor's joint Gaussian); with the anchor's
        factor La and Mt = La^T Sigma_0^{-1} La + H^T H (= I + H^T H when the prior is the anchor):
        ``Sigma_n = La Mt^{-1} La^T``, ``mu_n = La Mt^{-1} (La^T Sigma_0^{-1} mu_0 + H^T z + H^T H La^{-1} mu_a)``."""
        La = self._fac.Ls
        # T0 = L0^{-1} La, w0 and La^{-1} mu_a are fixed per anchor (_anchor_at)
        Mt = self._T0tT0 + 0.5 * (self._HtH + self._HtH.T)
        Lp = cholesky(0.5 * (Mt + Mt.T), lower=True, check_finite=False)
        wa = self._HtH @ self._La_mu
        G = solve_triangular(Lp, La.T, lower=True, check_finite=False)  # Lp^{-1} La^T
        self._mu = G.T @ solve_triangular(Lp, self._w0 + self._Htz + wa, lower=True, check_finite=False)
        S = G.T @ G
        self._Sigma = 0.5 * (S + S.T)


def _project(A: np.ndarray, noise: np.ndarray, scale: float) -> np.ndarray:
    """A with its noise-free part projected on the positive semi-definite cone (module docstring);
    ``scale``: the size of the unconditioned block, against which round-off is measured."""
    A0 = A - np.diag(noise)
    w, V = np.linalg.eigh(A0)
    if w.min() < -1e-6 * max(1.0, scale):
        raise BeliefUpdateError(
            f"joint covariance of the new samples given the old ones is indefinite beyond round-off "
            f"(eigenvalue {w.min():.3g}, largest {w.max():.3g})"
        )
    A0 = (V * np.maximum(w, 0.0)) @ V.T
    return 0.5 * (A0 + A0.T) + np.diag(noise)
