"""The simulated arm (the 'real' system plans are executed on) and Experiment 1's training set.

The plant integrates the exact equation of motion of :mod:`infoctl.scenarios.arm.dynamics` (sign
and |.| unsmoothed) with semi-implicit Euler sub-steps, and stops the joint at its range.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .dynamics import ArmParams, arm_acceleration, arm_forces

__all__ = ["ArmPlant", "arm_training_data", "qdot_points"]


class ArmPlant:
    """Simulated arm touching object D: the 'real' system on which plans are executed.

    Args: params; D the true damper coefficient; dt control period; sensor_noise (2,) std of
    f1, f2; u_min, u_max (1,) torque limits; substeps per control period.
    """

    def __init__(
        self, params: ArmParams, D: float, dt: float, sensor_noise, u_min, u_max, substeps: int = 10
    ):
        self.params, self.D, self.dt = params, float(D), float(dt)
        self.sensor_noise = np.asarray(sensor_noise, float).reshape(2)
        self.u_min = np.asarray(u_min, float).reshape(1)
        self.u_max = np.asarray(u_max, float).reshape(1)
        self.substeps = int(substeps)

    def observe(self, x: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """y = [f1, f2](x) + noise, (2,)."""
        f1, f2 = arm_forces(self.params, x[0], x[1], self.D)
        return np.array([f1, f2]) + self.sensor_noise * rng.standard_normal(2)

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """One control period with u held (u already within limits): (2,) -> (2,)."""
        p = self.params
        q, qd = float(x[0]), float(x[1])
        h = self.dt / self.substeps
        for _ in range(self.substeps):
            qd += h * arm_acceleration(p, q, qd, float(u[0]), self.D, smooth=False)
            q += h * qd
            if q > p.q_max:
                q, qd = p.q_max, min(qd, 0.0)
            elif q < p.q_min:
                q, qd = p.q_min, max(qd, 0.0)
        return np.array([q, qd])

    def start(self, x0, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Stepwise interface: put the arm at ``x0`` (2,); returns x (2,) and its observation y (2,)."""
        self._x = np.asarray(x0, float).reshape(2).copy()
        return self._x.copy(), self.observe(self._x, rng)

    def advance(self, u, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Stepwise interface: one control period from the current state with ``u`` (clipped to
        the torque limits); returns x (2,), the applied u (1,) and y (2,) at x. ``start`` first."""
        u = np.clip(np.asarray(u, float).reshape(1), self.u_min, self.u_max)
        if not np.all(np.isfinite(u)):
            raise ValueError(f"u: must be finite, got {u}")
        self._x = self.step(self._x, u)
        return self._x.copy(), u, self.observe(self._x, rng)

    def execute(
        self, policy: Callable[[int, np.ndarray], np.ndarray], x0, T: int, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Run ``policy(t, x)`` (clipped to the torque limits) for T periods.

        Returns xs (T+1, 2), us (T, 1) applied inputs, ys (T+1, 2) observations at x_0..x_T.
        """
        xs = np.empty((T + 1, 2))
        us = np.empty((T, 1))
        ys = np.empty((T + 1, 2))
        xs[0] = np.asarray(x0, float)
        ys[0] = self.observe(xs[0], rng)
        for t in range(T):
            u = np.clip(np.asarray(policy(t, xs[t]), float).reshape(1), self.u_min, self.u_max)
            if not np.all(np.isfinite(u)):
                raise ValueError(f"policy returned a non-finite input at t = {t}: {u}")
            us[t] = u
            xs[t + 1] = self.step(xs[t], u)
            ys[t + 1] = self.observe(xs[t + 1], rng)
        return xs, us, ys


def qdot_points(n: int, qdot_range, power: float = 1.0) -> np.ndarray:
    """The training grid's n qdot values (n,), increasing.

    ``power`` p = 1: evenly spaced over ``qdot_range``. p > 1 (the range must be ``[-a, a]``):
    ``a sign(s_j) |s_j|^p`` with ``s_j`` evenly spaced in [-1, 1], denser near qdot = 0. There
    ``sign(dxi_y) = sign(qdot)`` switches, so f2 = -sign(dxi_y) mu' f1 has a kink (slope
    mu' D l |sin q|) and a jump (2 mu' K l cos q) that a squared-exponential kernel smooths over
    about one grid spacing; every motion from rest starts there (docs/method.md, "Calibration on
    the arm").
    """
    lo, hi = float(qdot_range[0]), float(qdot_range[1])
    if power == 1.0:
        return np.linspace(lo, hi, int(n))
    if lo != -hi:
        raise ValueError(f"qdot_range: power {power:g} needs a range [-a, a], got [{lo:g}, {hi:g}]")
    s = np.linspace(-1.0, 1.0, int(n))
    return hi * np.sign(s) * np.abs(s) ** float(power)


def arm_training_data(
    params: ArmParams,
    database,
    grid,
    q_range,
    qdot_range,
    sensor_noise,
    rng: np.random.Generator,
    qdot_power: float = 1.0,
):
    """Experiment 1's training set: a grid in (q, qdot) for every object D.

    The q values are evenly spaced; the qdot values are :func:`qdot_points` with ``qdot_power``.
    Returns X (N, 2), Theta (N, 1), Y (N, 2) with N = grid[0] grid[1] len(database), observations
    from the plant's force model plus sensor noise.
    """
    qs = np.linspace(q_range[0], q_range[1], int(grid[0]))
    qds = qdot_points(int(grid[1]), qdot_range, qdot_power)
    Qg, Qdg = np.meshgrid(qs, qds, indexing="ij")
    Xg = np.c_[Qg.ravel(), Qdg.ravel()]
    X, Th, Y = [], [], []
    noise = np.asarray(sensor_noise, float)
    for D in database:
        f1, f2 = arm_forces(params, Xg[:, 0], Xg[:, 1], D)
        X.append(Xg)
        Th.append(np.full((Xg.shape[0], 1), float(D)))
        Y.append(np.c_[f1, f2] + noise * rng.standard_normal((Xg.shape[0], 2)))
    return np.vstack(X), np.vstack(Th), np.vstack(Y)
