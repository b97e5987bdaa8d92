"""The true plant of a user's scenario: the module's ``step`` and ``observe`` on one object."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .user import UserModule

__all__ = ["CustomPlant"]


class CustomPlant:
    """The user's plant on the object ``theta`` (dtheta,), inputs clipped to [u_min, u_max]."""

    def __init__(self, user: UserModule, theta, u_min, u_max) -> None:
        self.user = user
        self.theta = np.asarray(theta, float).reshape(-1)
        self.u_min = np.asarray(u_min, float)
        self.u_max = np.asarray(u_max, float)

    def execute(
        self, policy: Callable[[int, np.ndarray], np.ndarray], x0, T: int, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Run ``policy(t, x)`` (clipped) for T steps: xs (T+1, nx), us (T, nu), ys (T+1, dy)."""
        nu = self.u_min.size
        xs = [np.asarray(x0, float).copy()]
        us = []
        ys = [self.user.observe(xs[0], self.theta, rng)]
        for t in range(T):
            u = np.clip(np.asarray(policy(t, xs[t]), float).reshape(nu), self.u_min, self.u_max)
            if not np.all(np.isfinite(u)):
                raise ValueError(f"policy returned a non-finite input at t = {t}: {u}")
            us.append(u)
            xs.append(self.user.step(xs[t], u, self.theta, rng))
            ys.append(self.user.observe(xs[t + 1], self.theta, rng))
        return np.array(xs), np.array(us).reshape(T, nu), np.array(ys)
