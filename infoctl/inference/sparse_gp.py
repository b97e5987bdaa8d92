"""Sparse GP observation model: FITC with inducing inputs (as PILCO's gp1), one GP per output a.

Notation as :mod:`infoctl.inference.gp` (``docs/method.md``), plus M inducing inputs ``Z_u = [X_u, Theta_u]``
(a subset of the training inputs, :func:`select_inducing`), ``Kmm_a = k_a(Z_u, Z_u) + jitter I``
(the only ridge: on the inducing matrix, :data:`DEFAULT_JITTER` = 1e-6 in output units^2, as PILCO
gp1), ``Kmn_a = k_a(Z_u, Z)``, ``Qnn_a = Kmn_a^T Kmm_a^{-1} Kmn_a``.

FITC (fully independent training conditional): the training targets are modelled as
``y_a ~ N(0, Qnn_a + Lambda_a)`` with the diagonal ``Lambda_a = diag(Knn_a - Qnn_a) + sigma_a^2 I``.
With ``Sigma_a = Kmm_a + Kmn_a Lambda_a^{-1} Knm_a`` (M x M):

- ``beta_a = Sigma_a^{-1} Kmn_a Lambda_a^{-1} y_a`` (M,), predictive mean ``k_a(z, Z_u) beta_a``;
- latent predictive variance ``alpha_a^2 - k_a(z, Z_u) R_a k_a(Z_u, z)`` with the trace matrix
  ``R_a = Kmm_a^{-1} - Sigma_a^{-1}`` (the FITC prediction keeps the exact prior variance at the
  test point, as PILCO gp1 does);
- log marginal likelihood ``log N(y_a | 0, Qnn_a + Lambda_a)``.

The same approximation serves training (``beta``, the likelihood) and prediction, and the moment
formulas of :mod:`infoctl.inference.information` are unchanged with ``Z_u`` in place of the training
inputs, ``beta_a`` as above and ``R_a`` in place of ``(K_a + sigma_a^2 I)^{-1}``
(:meth:`SparseGaussianProcess.moment_inputs`). With ``Z_u = Z`` (M = N) the model is the full GP
up to O(jitter / sigma^2): ``Lambda = sigma^2 I`` and ``R = (K + sigma^2 I)^{-1}``.

Between two different samples of a trajectory (the belief update), FITC's latent covariance is
``k(z_s, Z_u) Sigma_a^{-1} k(Z_u, z_t)``: test points, like training points, are independent given
the inducing values (:meth:`infoctl.inference.information.InformationModel.epistemic`). The exact kernel
``k(z_s, z_t)`` there would mix the full GP's prior with FITC's and is not a covariance (seen:
an indefinite joint of theta and the observations at N = 2028). With ``Z_u = Z`` the same-sample
blocks equal the full GP's; the cross-sample ones are FITC's, not the full GP's.

Numerics of the trajectory covariance (the belief update): on the arm at N = 2028, M = 300,
output f1 has alpha = 115 (its hyper-parameters from the 675-point fit model a function linear
in qdot with ell_qdot = 92) and a latent variance of 1e-4 near the data. As a quadratic form in
the explicit R (entries up to 8.9e3; the full GP's inverse: up to 422) it erred by up to 1.8,
and 2 of 3 recognition episodes stopped on an indefinite joint covariance; from the Cholesky
factors (:meth:`infoctl.inference.information.InformationModel.epistemic`) it agrees with
:meth:`SparseGaussianProcess.predict` to 4e-10 and all three episodes complete. The planning
graph's single-state moments take R as ``(S Lm^{-1})^T (S Lm^{-1})`` with S the eigen-factor of
``I - A^{-1}`` (:meth:`SparseGaussianProcess.trace_factor`; A >= I, so I - A^{-1} has entries
bounded by 1 and is formed to round-off), compressed once per belief to (G, G) QR factors
(``InformationModel._epistemic_factors``).

Numerics (Cholesky solves only, PILCO's scaling): ``Lm = chol(Kmm)``, ``V = Lm^{-1} Kmn``,
``Vs = V Lambda^{-1/2}``, ``A = I + Vs Vs^T = La La^T``, so that ``Sigma = Lm A Lm^T``; then
``beta = Lm^{-T} A^{-1} Vs Lambda^{-1/2} y``, ``R = Lm^{-T} (I - A^{-1}) Lm^{-1}`` and the
predictive variance ``alpha^2 - |Lm^{-1} k|^2 + |La^{-1} Lm^{-1} k|^2``. One-off cost O(N M^2)
per output, O(M^2) per prediction; no N x N matrix is ever formed.

Hyper-parameters: :meth:`SparseGaussianProcess.fit` takes them from a full-GP fit
(:meth:`infoctl.inference.gp.GaussianProcess.fit`, maximum marginal likelihood) on a seeded random subset
of at most ``n_fit`` training points (all of them when N <= n_fit); the FITC likelihood is not
optimised (it is reported by :meth:`~SparseGaussianProcess.log_marginal_likelihood`).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ..linalg import cholesky, solve_triangular
from .gp import (
    DATA_KEYS,
    GaussianProcess,
    as_array,
    data_arrays,
    query_points,
    read_versioned_npz,
    set_data,
    sqdist,
)

__all__ = ["SparseGaussianProcess", "select_inducing", "SPARSE_GP_FILE_VERSION", "DEFAULT_JITTER"]

#: Version of the ``.npz`` layout written by :meth:`SparseGaussianProcess.save`.
SPARSE_GP_FILE_VERSION = 1
#: Ridge added to the diagonal of every ``Kmm_a`` (output units^2), as PILCO gp1.
DEFAULT_JITTER = 1e-6


def _farthest_points(P: np.ndarray, m: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of m rows of P chosen by farthest-point traversal (greedy k-center) from a
    seeded random first row; ties go to the lowest index."""
    n = P.shape[0]
    idx = np.empty(m, dtype=int)
    idx[0] = int(rng.integers(n))
    d = np.sum((P - P[idx[0]]) ** 2, 1)
    for k in range(1, m):
        idx[k] = int(np.argmax(d))
        d = np.minimum(d, np.sum((P - P[idx[k]]) ** 2, 1))
    return idx


def select_inducing(X, Theta, M: int, lengthscales, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """M inducing inputs ``(X_u (M', dx), Theta_u (M', dtheta))``, a subset of the distinct training inputs.

    Rule (deterministic given ``seed``): distances are measured in inputs scaled by the smallest
    length-scale of each input dimension over the outputs (``min_a ell_a``), and rows are picked by
    farthest-point traversal (greedy k-center) from a first row drawn by
    ``numpy.random.default_rng(seed)``.

    - Product training sets (every distinct x row occurs with every one of the L distinct thetas,
      as the arm's grids): ``M // L`` distinct x rows are picked and crossed with all L thetas,
      so M' = L (M // L) and the inducing set keeps the block structure that
      :mod:`infoctl.inference.information` exploits (few distinct x rows).
    - Otherwise: M rows of the distinct training inputs ``[x, theta]``.

    M at least the number of distinct inputs returns all of them (in ``np.unique`` order).
    """
    X, Theta = as_array("X", X, 2), as_array("Theta", Theta, 2)
    ell = as_array("lengthscales", lengthscales, 2)
    if not isinstance(M, int | np.integer) or M < 1:
        raise ValueError(f"M: expected an integer >= 1, got {M!r}")
    dx = X.shape[1]
    scale = ell.min(0)
    rng = np.random.default_rng(seed)
    Xd, xi = np.unique(X, axis=0, return_inverse=True)
    Td, ti = np.unique(Theta, axis=0, return_inverse=True)
    G, L = Xd.shape[0], Td.shape[0]
    pairs = np.unique(xi.reshape(-1) * L + ti.reshape(-1))
    if pairs.size == G * L and M >= L:
        mx = min(M // L, G)
        sel = np.arange(G) if mx == G else np.sort(_farthest_points(Xd / scale[:dx], mx, rng))
        return np.repeat(Xd[sel], L, axis=0), np.tile(Td, (sel.size, 1))
    Zd = np.unique(np.hstack([X, Theta]), axis=0)
    if M >= Zd.shape[0]:
        sel = np.arange(Zd.shape[0])
    else:
        sel = np.sort(_farthest_points(Zd / scale, M, rng))
    return Zd[sel, :dx], Zd[sel, dx:]


class SparseGaussianProcess:
    """FITC GPs, one per output, on inputs ``z = [x; theta]`` with inducing inputs ``Z_u``.

    Args:
        X, Theta, Y: training data as :class:`~infoctl.inference.gp.GaussianProcess`.
        lengthscales, signal_std, noise_std: hyper-parameters as there.
        Xu: (M, dx), Thetau: (M, dtheta) inducing inputs (distinct rows; M <= N is usual, any M
            works). jitter: ridge on ``Kmm`` (> 0).

    Attributes:
        the :class:`~infoctl.inference.gp.GaussianProcess` ones (X, Theta, Y, Z, N, dx, dtheta, dy,
        lengthscales, signal_std, noise_std) and Xu, Thetau, Zu, M, jitter; beta (dy, M);
        R (dy, M, M) trace matrices ``Kmm^{-1} - Sigma^{-1}``; S (dy, M, M) with
        ``R = (S Lm^{-1})^T (S Lm^{-1})`` (:meth:`trace_factor`); Lm, La (dy, M, M) Cholesky factors
        of ``Kmm`` and ``A``; Lam (dy, N) the FITC diagonal ``Lambda``.
    """

    def __init__(
        self, X, Theta, Y, lengthscales, signal_std, noise_std, Xu, Thetau, jitter: float = DEFAULT_JITTER
    ) -> None:
        set_data(self, X, Theta, Y, lengthscales, signal_std, noise_std)
        X, Theta, Y, sf, sn = self.X, self.Theta, self.Y, self.signal_std, self.noise_std
        Xu, Thetau = as_array("Xu", Xu, 2), as_array("Thetau", Thetau, 2)
        if Xu.shape[0] != Thetau.shape[0] or Xu.shape[1] != X.shape[1] or Thetau.shape[1] != Theta.shape[1]:
            raise ValueError(
                f"Xu, Thetau: expected (M, {X.shape[1]}) and (M, {Theta.shape[1]}), got {Xu.shape}, {Thetau.shape}"
            )
        if Xu.shape[0] < 1:
            raise ValueError("Xu: no inducing inputs")
        jitter = float(jitter)
        if not np.isfinite(jitter) or jitter <= 0:
            raise ValueError(f"jitter: must be a finite number > 0, got {jitter}")
        self.Xu, self.Thetau, self.jitter = Xu, Thetau, jitter
        self.Zu = np.hstack([Xu, Thetau])
        M = self.M = Xu.shape[0]
        dy, N = self.dy, self.N
        self.Lm = np.empty((dy, M, M))
        self.La = np.empty((dy, M, M))
        self.R = np.empty((dy, M, M))
        self.S = np.empty((dy, M, M))
        self.beta = np.empty((dy, M))
        self.Lam = np.empty((dy, N))
        self._lml = np.empty(dy)
        eye = np.eye(M)
        for a in range(dy):
            Kmm = self.kernel(a, self.Zu, self.Zu) + jitter * eye
            try:
                Lm = cholesky(Kmm, lower=True)
            except np.linalg.LinAlgError as e:
                raise ValueError(
                    f"Kmm + jitter I of output {a} is not positive definite (jitter {jitter:g})"
                ) from e
            V = solve_triangular(Lm, self.kernel(a, self.Zu, self.Z), lower=True)  # (M, N)
            lam = np.maximum(sf[a] ** 2 - np.sum(V**2, 0), 0.0) + sn[a] ** 2  # (N,)
            Vs = V / np.sqrt(lam)
            La = cholesky(eye + Vs @ Vs.T, lower=True)
            ys = Y[:, a] / np.sqrt(lam)
            w = solve_triangular(La, Vs @ ys, lower=True)  # La^{-1} Vs Lambda^{-1/2} y
            self.beta[a] = solve_triangular(
                Lm, solve_triangular(La, w, lower=True, trans="T"), lower=True, trans="T"
            )
            # R = Lm^{-T} (I - A^{-1}) Lm^{-1}; A >= I, so La^{-1} has norm <= 1 and I - A^{-1}
            # (eigenvalues in [0, 1)) is formed to round-off in absolute terms: its eigen-factor S
            # keeps the moments' explained variance accurate where R's entries (up to 1e4) do not.
            Ai = solve_triangular(La, eye, lower=True)
            ev, U = np.linalg.eigh(eye - Ai.T @ Ai)
            self.S[a] = np.sqrt(np.clip(ev, 0.0, 1.0))[:, None] * U.T
            F = self.S[a] @ solve_triangular(Lm, eye, lower=True)  # S Lm^{-1}
            self.R[a] = F.T @ F
            self.Lm[a], self.La[a], self.Lam[a] = Lm, La, lam
            # log N(y | 0, Qnn + Lambda): logdet = sum log Lambda + logdet A (determinant lemma)
            self._lml[a] = (
                -0.5 * (ys @ ys - w @ w)
                - 0.5 * np.sum(np.log(lam))
                - np.sum(np.log(np.diag(La)))
                - 0.5 * N * np.log(2 * np.pi)
            )

    # ------------------------------------------------------------------ kernel
    def kernel(self, a: int, Z1: np.ndarray, Z2: np.ndarray) -> np.ndarray:
        """k_a(Z1, Z2): (n, dz), (m, dz) -> (n, m)."""
        ell = self.lengthscales[a]
        return self.signal_std[a] ** 2 * np.exp(-0.5 * sqdist(Z1 / ell, Z2 / ell))

    def moment_inputs(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, Callable]:
        """What :class:`infoctl.inference.information.InformationModel` needs: ``(X_u, Theta_u, beta,
        trace_factor)``, the inducing inputs in place of the training inputs and a square root
        of ``R_a`` (:meth:`trace_factor`) in place of one of ``(K_a + sigma_a^2 I)^{-1}``."""
        return self.Xu, self.Thetau, self.beta, self.trace_factor

    def trace_factor(self, a: int, B: np.ndarray) -> np.ndarray:
        """``S_a Lm_a^{-1} B`` (M, k) for B (M, k): ``F^T F = B^T R_a B``, from a triangular solve and
        the (M, M) factor ``S_a`` of ``I - A_a^{-1}`` (attribute ``S``), not from the explicit R."""
        return self.S[a] @ solve_triangular(self.Lm[a], B, lower=True)

    # ------------------------------------------------------------------ prediction
    def predict(self, x, theta) -> tuple[np.ndarray, np.ndarray]:
        """FITC latent predictive mean and variance at known (x, theta) (O(M^2) per point).

        Args: x (dx,) or (n, dx); theta (dtheta,) or (n, dtheta).
        Returns: mean, var: (dy,) each, or (n, dy) for a batch. ``var`` excludes the noise.
        """
        z, single = query_points(x, theta, self.dx, self.dtheta)
        mean = np.empty((z.shape[0], self.dy))
        var = np.empty((z.shape[0], self.dy))
        for a in range(self.dy):
            ks = self.kernel(a, self.Zu, z)  # (M, n)
            mean[:, a] = ks.T @ self.beta[a]
            v = solve_triangular(self.Lm[a], ks, lower=True)
            w = solve_triangular(self.La[a], v, lower=True)
            var[:, a] = np.maximum(self.signal_std[a] ** 2 - np.sum(v**2, 0) + np.sum(w**2, 0), 0.0)
        return (mean[0], var[0]) if single else (mean, var)

    def log_marginal_likelihood(self) -> np.ndarray:
        """FITC log p(y_a | Z) = log N(y_a | 0, Qnn_a + Lambda_a) per output: (dy,)."""
        return self._lml.copy()

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_hyperparameters(
        cls,
        X,
        Theta,
        Y,
        lengthscales,
        signal_std,
        noise_std,
        n_inducing: int,
        seed: int = 0,
        jitter: float = DEFAULT_JITTER,
    ) -> SparseGaussianProcess:
        """FITC with given hyper-parameters and inducing inputs by :func:`select_inducing`."""
        Xu, Tu = select_inducing(X, Theta, n_inducing, lengthscales, seed)
        return cls(X, Theta, Y, lengthscales, signal_std, noise_std, Xu, Tu, jitter)

    @classmethod
    def fit(
        cls,
        X,
        Theta,
        Y,
        n_inducing: int,
        n_fit: int = 675,
        restarts: int = 3,
        seed: int = 0,
        min_noise_ratio: float = 1e-3,
        jitter: float = DEFAULT_JITTER,
    ) -> SparseGaussianProcess:
        """FITC whose hyper-parameters come from a full-GP fit on a subset.

        The subset: all points when N <= n_fit, else ``n_fit`` rows drawn without replacement by
        ``numpy.random.default_rng(seed)``; the fit is :meth:`GaussianProcess.fit` (same bounds,
        ``restarts``, ``seed``, ``min_noise_ratio``). Inducing inputs: :func:`select_inducing`
        with ``seed``.
        """
        X, Theta, Y = as_array("X", X, 2), as_array("Theta", Theta, 2), as_array("Y", Y, 2)
        N = X.shape[0]
        if N <= n_fit:
            sub = np.arange(N)
        else:
            sub = np.sort(np.random.default_rng(seed).choice(N, n_fit, replace=False))
        full = GaussianProcess.fit(
            X[sub], Theta[sub], Y[sub], restarts=restarts, seed=seed, min_noise_ratio=min_noise_ratio
        )
        return cls.from_hyperparameters(
            X, Theta, Y, full.lengthscales, full.signal_std, full.noise_std, n_inducing, seed, jitter
        )

    # ------------------------------------------------------------------ files
    def save(self, path) -> None:
        """Write a versioned ``.npz`` (data, hyper-parameters, inducing inputs, jitter) atomically."""
        from ..results import write_npz

        write_npz(
            {
                "version": SPARSE_GP_FILE_VERSION,
                "kind": "infoctl.SparseGaussianProcess",
                **data_arrays(self),
                "Xu": self.Xu,
                "Thetau": self.Thetau,
                "jitter": self.jitter,
            },
            path,
        )

    @classmethod
    def load(cls, path) -> SparseGaussianProcess:
        """Read a file written by :meth:`save`; ValueError on another kind or version or a corrupt file."""
        keys = (*DATA_KEYS, "Xu", "Thetau", "jitter")
        arrays = read_versioned_npz(
            path, "infoctl.SparseGaussianProcess", SPARSE_GP_FILE_VERSION, keys, "sparse GP"
        )
        arrays["jitter"] = float(arrays["jitter"])
        return cls(**arrays)
