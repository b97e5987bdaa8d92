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

    def start(self, x0, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Stepwise interface: put the plant at ``x0``; returns x (nx,) and its observation y (dy,)."""
        self._x = np.asarray(x0, float).reshape(-1).copy()
        return self._x.copy(), self.user.observe(self._x, self.theta, rng)

    def advance(self, u, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Stepwise interface: one step from the current state with ``u`` (clipped); returns x
        (nx,), the applied u (nu,) and y (dy,) at x. ``start`` first."""
        u = np.clip(np.asarray(u, float).reshape(self.u_min.size), self.u_min, self.u_max)
        if not np.all(np.isfinite(u)):
            raise ValueError(f"u: must be finite, got {u}")
        self._x = self.user.step(self._x, u, self.theta, rng)
        return self._x.copy(), u, self.user.observe(self._x, self.theta, rng)

    def execute(
        self, policy: Callable[[int, np.ndarray], np.ndarray], x0, T: int, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Run ``policy(t, x)`` (clipped) for T steps: xs (T+1, nx), us (T, nu), ys (T+1, dy);
        the same samples as :meth:`start` and T :meth:`advance` calls."""
        x, y = self.start(x0, rng)
        xs, us, ys = [x], [], [y]
        for t in range(T):
            u = np.asarray(policy(t, xs[t]), float)
            if not np.all(np.isfinite(u)):
                raise ValueError(f"policy returned a non-finite input at t = {t}: {u}")
            x, u, y = self.advance(u, rng)
            xs.append(x)
            us.append(u)
            ys.append(y)
        return np.array(xs), np.array(us).reshape(T, self.u_min.size), np.array(ys)
