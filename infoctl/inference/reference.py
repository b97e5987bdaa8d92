"""Naive reference: the formulas of ``docs/method.md`` evaluated as written, in numpy.

``Lambda_ab(x, x')`` is rebuilt in full (N, N) for every pair of states, nothing is cached or
factored by structure. This is the baseline that ``infoctl bench`` measures the fast symbolic
path against, and an independent implementation that the tests compare with (the tests also
compare both with Monte Carlo). Shapes as in :mod:`infoctl.inference.information`.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import cho_solve

from .gp import GaussianProcess

__all__ = ["moments_naive", "phi_naive", "mutual_information_naive", "trajectory_moments_naive"]


def _kx(gp: GaussianProcess, a: int, x: np.ndarray) -> np.ndarray:
    ell = gp.lengthscales[a, : gp.dx]
    return np.exp(-0.5 * np.sum(((gp.X - x) / ell) ** 2, 1))


def _q(gp: GaussianProcess, a: int, x, mu, Sigma) -> np.ndarray:
    Ht = np.diag(gp.lengthscales[a, gp.dx :] ** 2)
    dlt = gp.Theta - mu
    quad = np.sum(dlt * np.linalg.solve(Sigma + Ht, dlt.T).T, 1)
    det = np.linalg.det(Sigma @ np.linalg.solve(Ht, np.eye(gp.dtheta)) + np.eye(gp.dtheta))
    return gp.signal_std[a] ** 2 * det**-0.5 * np.exp(-0.5 * quad) * _kx(gp, a, x)


def _lambda(gp: GaussianProcess, a: int, b: int, x, x2, mu, Sigma) -> np.ndarray:
    """Lambda_ab(x, x2) (N, N), the paper's appendix term by term."""
    dt = gp.dtheta
    Ha = np.diag(gp.lengthscales[a, gp.dx :] ** 2)
    Hb = np.diag(gp.lengthscales[b, gp.dx :] ** 2)
    Hab = Ha + Hb
    Pinv = np.linalg.inv(np.linalg.inv(Ha) + np.linalg.inv(Hb))
    det = np.linalg.det((np.linalg.inv(Ha) + np.linalg.inv(Hb)) @ Sigma + np.eye(dt))
    Th = gp.Theta
    diff = Th[:, None, :] - Th[None, :, :]
    e1 = np.einsum("ijk,kl,ijl->ij", diff, np.linalg.inv(Hab), diff)
    tbar = Th[:, None, :] @ (Hb @ np.linalg.inv(Hab)).T + Th[None, :, :] @ (Ha @ np.linalg.inv(Hab)).T
    dm = tbar - mu
    e2 = np.einsum("ijk,kl,ijl->ij", dm, np.linalg.inv(Pinv + Sigma), dm)
    return (
        gp.signal_std[a] ** 2
        * gp.signal_std[b] ** 2
        * det**-0.5
        * np.exp(-0.5 * e1 - 0.5 * e2)
        * np.outer(_kx(gp, a, x), _kx(gp, b, x2))
    )


def moments_naive(gp: GaussianProcess, x, mu, Sigma) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """m (dy,), Phi (dy, dy) with noise, C (dtheta, dy) at x (dx,)."""
    x, mu, Sigma = np.asarray(x, float), np.asarray(mu, float), np.asarray(Sigma, float)
    dy = gp.dy
    m = np.empty(dy)
    C = np.empty((gp.dtheta, dy))
    for a in range(dy):
        qa = _q(gp, a, x, mu, Sigma)
        m[a] = gp.beta[a] @ qa
        Ht = np.diag(gp.lengthscales[a, gp.dx :] ** 2)
        C[:, a] = Sigma @ np.linalg.solve(Sigma + Ht, ((gp.beta[a] * qa)[:, None] * (gp.Theta - mu)).sum(0))
    Phi = phi_naive(gp, x, x, mu, Sigma, same=True, m1=m, m2=m)
    return m, Phi, C


def phi_naive(gp, x, x2, mu, Sigma, same: bool, form: str = "exact", m1=None, m2=None) -> np.ndarray:
    """Phi(x, x2) (dy, dy): with noise and the same-x epistemic term when ``same`` (one sample),
    else the cross-covariance of two samples in the ``exact`` or ``paper`` form (no noise)."""
    dy = gp.dy
    if m1 is None:
        m1 = moments_naive(gp, x, mu, Sigma)[0]
    if m2 is None:
        m2 = moments_naive(gp, x2, mu, Sigma)[0]
    Phi = np.empty((dy, dy))
    for a in range(dy):
        for b in range(dy):
            Lab = _lambda(gp, a, b, x, x2, mu, Sigma)
            Phi[a, b] = gp.beta[a] @ Lab @ gp.beta[b] - m1[a] * m2[b]
            if a == b and (same or form == "exact"):
                Kinv = cho_solve((gp.L[a], True), np.eye(gp.N))
                ell = gp.lengthscales[a, : gp.dx]
                kxx = np.exp(-0.5 * np.sum(((np.asarray(x) - np.asarray(x2)) / ell) ** 2))
                Phi[a, a] += gp.signal_std[a] ** 2 * kxx - np.sum(Kinv * Lab)
            if a == b and same:
                Phi[a, a] += gp.noise_std[a] ** 2
    return Phi


def mutual_information_naive(gp: GaussianProcess, x, mu, Sigma) -> float:
    """-1/2 log(det Sigma_joint / (det Phi det Sigma)) with numpy determinants."""
    m, Phi, C = moments_naive(gp, x, mu, Sigma)
    Sigma = np.atleast_2d(Sigma)
    J = np.block([[Sigma, C], [C.T, Phi]])
    return float(-0.5 * (np.linalg.slogdet(J)[1] - np.linalg.slogdet(Phi)[1] - np.linalg.slogdet(Sigma)[1]))


def trajectory_moments_naive(gp: GaussianProcess, xs, mu, Sigma, form: str = "exact"):
    """M (n dy,), Cn (dtheta, n dy), S (n dy, n dy) for xs (n, dx), time-major."""
    xs = np.asarray(xs, float)
    n, dy = xs.shape[0], gp.dy
    mom = [moments_naive(gp, x, mu, Sigma) for x in xs]
    M = np.concatenate([mm[0] for mm in mom])
    Cn = np.hstack([mm[2] for mm in mom])
    S = np.empty((n * dy, n * dy))
    for s in range(n):
        for t in range(n):
            blk = (
                mom[s][1]
                if s == t
                else phi_naive(gp, xs[s], xs[t], mu, Sigma, same=False, form=form, m1=mom[s][0], m2=mom[t][0])
            )
            S[s * dy : (s + 1) * dy, t * dy : (t + 1) * dy] = blk
    return M, Cn, S
