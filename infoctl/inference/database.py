"""The recognition decision as a test between the database objects: ``[belief] decide = "likelihood"``.

The paper recognises the database object nearest to the final belief mean. The belief
``N(mu, Sigma)`` is moment-matched: each update linearises ``g(x, theta)`` in theta under the
belief before it, so under a broad belief the first updates move the mean only part of the way
and shrink ``Sigma`` as if the linearisation were exact; the later updates, with a small
``Sigma``, then move the mean little. The final mean can sit far from the true theta by many
of its own standard deviations, near the boundary between two similar objects, where which side
it lands on depends on round-off-level differences in the plans (docs/method.md, Experiment 2).

The database is a finite set ``theta_1 .. theta_L``, and the GP was trained on every object's
own data at exactly these thetas, so the question "which object?" has a direct answer that
needs no linearisation: the log-likelihood of every observation so far under each object,

    ell_i = log p0(theta_i) + sum_n sum_t sum_a log N(y_nta; m_a(x_nt, theta_i), v_a(x_nt, theta_i) + sigma_a^2),

(the GP's latent mean ``m_a`` and variance ``v_a`` at the known state and object, plus the
observation noise), and the decision ``argmax_i ell_i``. The samples are scored as independent
given the object. They are not (the GP's error is shared by nearby states, and the residuals of
a touch are correlated over about 10 ms on the finger), so ``exp(ell_i)`` normalised is an
overconfident posterior; the argmax does not depend on a common factor on the log-likelihoods,
but a threshold on the normalised probabilities would. The decision is therefore only used at the
end of an episode and the stopping rule stays the paper's.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

__all__ = ["object_log_likelihoods", "decide_by_likelihood"]

_LOG_2PI = float(np.log(2.0 * np.pi))


def object_log_likelihoods(gp, xs, ys, thetas) -> np.ndarray:
    """``sum_t sum_a log N(y_ta; m_a(x_t, theta_i), v_a(x_t, theta_i) + sigma_a^2)`` for each object:
    ``xs`` (n, dx), ``ys`` (n, dy), ``thetas`` (L, dtheta) -> (L,). ``gp``: a full or sparse GP
    (its ``predict`` gives the latent mean and variance)."""
    xs, ys, thetas = (np.asarray(a, float) for a in (xs, ys, thetas))
    if xs.ndim != 2 or ys.shape != (xs.shape[0], gp.dy):
        raise ValueError(f"xs, ys: expected (n, {gp.dx}) and (n, {gp.dy}), got {xs.shape}, {ys.shape}")
    if thetas.ndim != 2 or thetas.shape[1] != gp.dtheta:
        raise ValueError(f"thetas: expected (L, {gp.dtheta}), got {thetas.shape}")
    out = np.empty(thetas.shape[0])
    noise = np.asarray(gp.noise_std, float) ** 2
    for i, th in enumerate(thetas):
        m, v = gp.predict(xs, np.tile(th, (xs.shape[0], 1)))
        s2 = v + noise
        out[i] = -0.5 * float(np.sum((ys - m) ** 2 / s2 + np.log(s2) + _LOG_2PI))
    return out


def decide_by_likelihood(
    gp, touches: Iterable[tuple[np.ndarray, np.ndarray]], thetas, prior_mean, prior_cov
) -> tuple[int, np.ndarray]:
    """The object index ``argmax_i ell_i`` and the scores ``ell`` (L,) (module docstring) for the
    executed touches ``[(xs (T+1, dx), ys (T+1, dy)), ...]`` and the prior ``N(prior_mean,
    prior_cov)`` evaluated at each object's theta."""
    thetas = np.asarray(thetas, float)
    d = thetas - np.asarray(prior_mean, float)
    L = np.linalg.cholesky(np.asarray(prior_cov, float))
    w = np.linalg.solve(L, d.T)
    ell = -0.5 * np.sum(w**2, axis=0) - float(np.log(np.diag(L)).sum())
    for xs, ys in touches:
        ell = ell + object_log_likelihoods(gp, xs, ys, thetas)
    return int(np.argmax(ell)), ell
