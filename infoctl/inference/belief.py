"""Gaussian belief over the object parameter and its update from an executed trajectory.

Notation (``docs/method.md``, "Belief update"): belief ``theta ~ N(mu, Sigma)``; executed states
``x_0..x_T`` (T+1, dx), observations ``y_0..y_T`` (T+1, dy), stacked time-major into
``Y_n`` ((T+1) dy). With the stacked moments ``M_n``, ``C_n`` (dtheta, (T+1) dy) and ``S_n``
((T+1) dy, (T+1) dy) of :func:`infoctl.inference.information.trajectory_moments`:

``mu+ = mu + C_n S_n^{-1} (Y_n - M_n)``,  ``Sigma+ = Sigma - C_n S_n^{-1} C_n^T``.

Both come from one Cholesky factorisation of the joint covariance
``[[S_n, C_n^T], [C_n, Sigma]] = L L^T``: with ``L = [[L11, 0], [L21, L22]]``,
``C_n S_n^{-1} (Y_n - M_n) = L21 (L11^{-1} (Y_n - M_n))`` and ``Sigma+ = L22 L22^T``, which is
symmetric positive semi-definite by construction (positive definite when the factorisation
succeeds), so round-off cannot make the posterior indefinite.

Documented repair (the only jitter-like step): the noise-free part of the joint covariance,
``J0 = J - diag(noise, 0)``, is positive semi-definite in exact arithmetic, but its epistemic
terms ``alpha^2 kx - Tr((K + sigma^2 I)^{-1} Lambda)`` are differences of nearly equal numbers,
so for a long, smooth trajectory round-off can leave ``J`` slightly indefinite. When the
Cholesky factorisation fails, ``J0`` is replaced by its nearest positive semi-definite matrix
in the Frobenius norm (eigenvalues clipped at 0) before the noise is added back; the size of the
change is bounded by the clipped eigenvalues, which are at round-off level relative to ``J0``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..linalg import cholesky, solve_triangular
from .gp import GaussianProcess
from .information import check_belief, trajectory_moments

__all__ = ["GaussianBelief", "update", "BeliefUpdateError", "check_samples"]


def check_samples(xs, ys, dx: int, dy: int, n: str = "n") -> tuple[np.ndarray, np.ndarray]:
    """Observed samples as float arrays: states ``xs`` (n, dx) and observations ``ys`` (n, dy),
    n >= 1, both finite; ValueError naming the argument and the expected shape (its row count
    called ``n`` in the message) otherwise."""
    xs = np.asarray(xs, dtype=float)
    ys = np.asarray(ys, dtype=float)
    if xs.ndim != 2 or xs.shape[1] != dx or xs.shape[0] < 1:
        raise ValueError(f"xs: expected shape ({n}, {dx}), got {xs.shape}")
    if ys.shape != (xs.shape[0], dy):
        raise ValueError(f"ys: expected shape ({xs.shape[0]}, {dy}) to match xs {xs.shape}, got {ys.shape}")
    if not np.all(np.isfinite(xs)):
        raise ValueError("xs: must be finite")
    if not np.all(np.isfinite(ys)):
        raise ValueError("ys: contains NaN or Inf")
    return xs, ys


class BeliefUpdateError(ValueError):
    """The joint covariance of a trajectory was not positive definite."""


@dataclass(frozen=True)
class GaussianBelief:
    """theta ~ N(mean, cov): mean (dtheta,), cov (dtheta, dtheta) symmetric positive definite."""

    mean: np.ndarray
    cov: np.ndarray

    def __post_init__(self) -> None:
        mu = np.asarray(self.mean, float).reshape(-1)
        mu, S, _ = check_belief(mu, self.cov, mu.size)
        object.__setattr__(self, "mean", mu)
        object.__setattr__(self, "cov", S)

    @property
    def std(self) -> np.ndarray:
        """Marginal standard deviations (dtheta,)."""
        return np.sqrt(np.diag(self.cov))

    @property
    def frobenius2(self) -> float:
        """||Sigma||_F^2, the stopping criterion of the recognition loop."""
        return float(np.sum(self.cov**2))

    def update(self, gp: GaussianProcess, xs, ys, form: str = "exact") -> GaussianBelief:
        return GaussianBelief(*update(gp, xs, ys, self.mean, self.cov, form=form))


def _project_joint(J: np.ndarray, n: int, noise: np.ndarray) -> np.ndarray:
    """J with its noise-free part projected on the positive semi-definite cone (see the module)."""
    d = np.zeros(J.shape[0])
    d[:n] = noise
    J0 = J - np.diag(d)
    w, V = np.linalg.eigh(J0)
    if w.min() < -1e-6 * max(1.0, w.max()):
        raise BeliefUpdateError(
            f"joint covariance of theta and the observations is indefinite beyond round-off "
            f"(eigenvalue {w.min():.3g}, largest {w.max():.3g})"
        )
    J0 = (V * np.maximum(w, 0.0)) @ V.T
    return 0.5 * (J0 + J0.T) + np.diag(d)


def update(gp: GaussianProcess, xs, ys, mu, Sigma, form: str = "exact") -> tuple[np.ndarray, np.ndarray]:
    """Trajectory belief update of ``docs/method.md``.

    Args:
        gp: the observation model.  xs: (T+1, dx) executed states.  ys: (T+1, dy) observations.
        mu: (dtheta,).  Sigma: (dtheta, dtheta) SPD.  form: ``"exact"`` or ``"paper"``
        (cross-covariance between samples, see :mod:`infoctl.inference.information`).
    Returns:
        mu_new (dtheta,), Sigma_new (dtheta, dtheta) symmetric positive definite.
    """
    mu, Sigma, _ = check_belief(mu, Sigma, gp.dtheta)
    xs, ys = check_samples(xs, ys, gp.dx, gp.dy, "T+1")
    M, Cn, S = trajectory_moments(gp, xs, mu, Sigma, form=form)
    n = S.shape[0]
    J = np.zeros((n + gp.dtheta, n + gp.dtheta))
    J[:n, :n] = S
    J[n:, :n] = Cn
    J[:n, n:] = Cn.T
    J[n:, n:] = Sigma
    J = 0.5 * (J + J.T)
    try:
        L = cholesky(J, lower=True)
    except np.linalg.LinAlgError:
        L = cholesky(_project_joint(J, n, np.tile(gp.noise_std**2, xs.shape[0])), lower=True)
    L11, L21, L22 = L[:n, :n], L[n:, :n], L[n:, n:]
    r = solve_triangular(L11, ys.reshape(-1) - M, lower=True)
    mu_new = mu + L21 @ r
    Sigma_new = L22 @ L22.T
    return mu_new, 0.5 * (Sigma_new + Sigma_new.T)
