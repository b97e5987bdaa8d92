"""A bound on the executed feedback gains: the compliance option ``[controllers] max_gain``.

The planner returns the feedforward plan ``(u_bar, x_bar)`` and the LQR gains ``L_t`` of the
plan's own cost, executed as ``pi(t, x) = u_bar_t + L_t (x - x_bar_t)``. The paper calls the touch
compliant because ``|L_t|`` is small. Where the tactile features change over a few millimetres of
indentation the cost's curvature is large and so are the LQR gains. With a bound ``g > 0`` the
executed policy is

    pi_g(t, x) = u_bar_t + s_t L_t (x - x_bar_t),   s_t = min(1, g / max_ij |L_t,ij|),

so that ``max_ij |s_t L_t,ij| <= g`` at every t. The gains are scaled, not clipped entry by entry:
clipping would change the ratio between the angle and the velocity feedback of a joint (the
closed loop's damping) and between the joints; scaling keeps the direction of each correction
and changes only its stiffness. The feedforward plan is unchanged, so the plan stays the OCP's
optimum and the bound costs no extra solve.

The alternatives rejected:

- A larger feedback weight (gains of the cost with ``R + w I``) changes the value function's
  curvature, so every earlier gain changes too, and meeting a given bound needs a search for w
  at every t inside the backward pass.
- A gain-aware cost (a penalty on ``|L_t|`` in J) needs the derivatives of the gains, that is
  the cost's third derivatives, in every iteration, and the max over the entries is not smooth.

``g = 0`` (the default) means no bound.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

__all__ = ["gain_scale", "bound_gains", "bounded_policy"]


def gain_scale(K: np.ndarray, max_gain: float) -> np.ndarray:
    """The factors ``s_t = min(1, g / max_ij |K_t,ij|)`` (T,) of gains ``K`` (T, nu, nx); all ones
    when ``max_gain`` is 0 (no bound)."""
    K = np.asarray(K, float)
    if K.ndim != 3:
        raise ValueError(f"K: expected gains (T, nu, nx), got shape {K.shape}")
    if not (np.isfinite(max_gain) and max_gain >= 0):
        raise ValueError(f"max_gain: expected a finite number >= 0, got {max_gain!r}")
    peak = np.abs(K).reshape(K.shape[0], -1).max(axis=1, initial=0.0)
    if max_gain == 0:
        return np.ones(K.shape[0])
    with np.errstate(divide="ignore"):
        return np.minimum(1.0, max_gain / peak)


def bound_gains(K: np.ndarray, max_gain: float) -> np.ndarray:
    """The executed gains ``s_t K_t`` (T, nu, nx) (see :func:`gain_scale`)."""
    return np.asarray(K, float) * gain_scale(K, max_gain)[:, None, None]


def bounded_policy(
    u: np.ndarray, x: np.ndarray, K: np.ndarray, max_gain: float
) -> tuple[Callable[[int, np.ndarray], np.ndarray], float]:
    """The policy ``pi_g(t, x) = u[t] + s_t K[t] (x - x[t])`` of a plan ``u`` (T, nu),
    ``x`` (T+1, nx), ``K`` (T, nu, nx), and its largest executed gain ``max |s_t K_t|``."""
    u, x = np.asarray(u, float), np.asarray(x, float)
    Kb = bound_gains(K, max_gain)

    def policy(t: int, xt: np.ndarray) -> np.ndarray:
        return u[t] + Kb[t] @ (np.asarray(xt, float) - x[t])

    return policy, float(np.abs(Kb).max(initial=0.0))
