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
but a threshold on the normalised probabilities would. So the decision-based stopping rule,
``[belief] stop = "decision"`` (:class:`RunningDecision`), stops on the decision's stability over
touches and a margin ``ell_best - ell_second`` in these inflated nats, with its threshold measured
on the scenario's own episodes (docs/method.md, Experiment 2), never on ``exp(ell)`` as a probability.

Which GP scores the touches (``[belief] decide_gp``, :func:`decision_gp`): the scenario's own GP
(``model``, the default), or ``full``, the full GP on the same training set with the same
hyper-parameters. With a sparse FITC GP (``[gp] sparse_inducing = M > 0``) the two differ: FITC is
there for the planning's speed (the MI graph is O(M^2) per state instead of O(N^2)), while the
decision is not in any optimisation loop (one O(N) prediction per sample and object), so it can
afford the GP that FITC approximates. With a full GP the option changes nothing.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from .gp import GaussianProcess

__all__ = [
    "object_log_likelihoods",
    "decide_by_likelihood",
    "RunningDecision",
    "settled",
    "decision_gp",
    "DECISION_GPS",
]

#: ``[belief] decide_gp`` values (module docstring).
DECISION_GPS = ("model", "full")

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


def decision_gp(gp, which: str = "model"):
    """The GP the likelihood decision scores the touches with (``[belief] decide_gp``): ``gp`` itself
    for ``"model"`` or when ``gp`` is a full :class:`~infoctl.inference.gp.GaussianProcess`; for
    ``"full"`` and a sparse GP, the full GP on its training set ``(X, Theta, Y)`` with its
    hyper-parameters (one Cholesky factorisation per output, O(N^3))."""
    if which not in DECISION_GPS:
        raise ValueError(f"decide_gp: expected one of {', '.join(DECISION_GPS)}, got {which!r}")
    if which == "model" or isinstance(gp, GaussianProcess):
        return gp
    return GaussianProcess(gp.X, gp.Theta, gp.Y, gp.lengthscales, gp.signal_std, gp.noise_std)


def decide_by_likelihood(
    gp, touches: Iterable[tuple[np.ndarray, np.ndarray]], thetas, prior_mean, prior_cov
) -> tuple[int, np.ndarray]:
    """The object index ``argmax_i ell_i`` and the scores ``ell`` (L,) (module docstring) for the
    executed touches ``[(xs (T+1, dx), ys (T+1, dy)), ...]`` and the prior ``N(prior_mean,
    prior_cov)`` evaluated at each object's theta."""
    run = RunningDecision(gp, thetas, prior_mean, prior_cov)
    for xs, ys in touches:
        run.add(xs, ys)
    return run.decision, run.ell


class RunningDecision:
    """The likelihood decision after every touch of an episode: the scores ``ell`` (L,) summed
    touch by touch from ``log p0(theta_i)``, and the decision after each touch.

    :meth:`settled` is the decision-based stopping rule: the same object decided after each of the
    last ``stable`` touches, and after the last one a margin ``ell_best - ell_second >= margin``
    (nats, module docstring: inflated by the correlated residuals, so ``margin`` is a threshold
    measured on episodes, not a probability)."""

    def __init__(self, gp, thetas, prior_mean, prior_cov):
        self.gp = gp
        self.thetas = np.asarray(thetas, float)
        d = self.thetas - np.asarray(prior_mean, float)
        L = np.linalg.cholesky(np.asarray(prior_cov, float))
        w = np.linalg.solve(L, d.T)
        self.ell = -0.5 * np.sum(w**2, axis=0) - float(np.log(np.diag(L)).sum())
        #: the decision after each touch so far
        self.decisions: list[int] = []

    def add(self, xs, ys) -> int:
        """Score one touch ``xs`` (n, dx), ``ys`` (n, dy); the decision after it."""
        self.ell = self.ell + object_log_likelihoods(self.gp, xs, ys, self.thetas)
        self.decisions.append(self.decision)
        return self.decisions[-1]

    @property
    def decision(self) -> int:
        return int(np.argmax(self.ell))

    @property
    def margin(self) -> float:
        """``ell_best - ell_second`` (nats; inf with a single object)."""
        if self.ell.size < 2:
            return float("inf")
        s = np.sort(self.ell)
        return float(s[-1] - s[-2])

    def settled(self, stable: int, margin: float) -> bool:
        """Whether the last ``stable`` touches gave the same decision and the margin is >= ``margin``."""
        return settled(self.decisions, self.margin, stable, margin)


def settled(decisions: list[int], current_margin: float, stable: int, margin: float) -> bool:
    """The stopping test of ``[belief] stop = "decision"`` on the decisions after each touch so far
    and the last touch's margin (nats): the last ``stable`` decisions are one object and
    ``current_margin >= margin``."""
    last = decisions[-stable:]
    return len(last) == stable and len(set(last)) == 1 and current_margin >= margin
