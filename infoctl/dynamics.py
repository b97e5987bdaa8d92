"""The one-link arm of Experiment 1: equation of motion, contact forces, and the simulated plant.

Notation: state ``x = [q, qdot]`` (rad, rad/s), input ``u`` joint torque (N m). The arm is a
uniform rod of mass ``m`` and length ``l`` about a horizontal joint; its tip is
``xi = [xi_x, xi_y] = [l cos q, l sin q]`` (q = 0 points along +x into the object, q = -pi/2
hangs down; gravity acts along -y). The object is a spring K and damper D along x and a
dynamic-friction surface mu' along y (``MATH.md``, the paper's Fig. 2):

- ``f1 = -(K xi_x + D dxi_x)``, ``dxi_x = -l sin q qdot``  (normal force on the tip);
- sensed friction ``f2 = -sign(dxi_y) mu' f1``, ``dxi_y = l cos q qdot`` (the paper's formula, the
  observation ``y = [f1, f2]``).

Equation of motion (``I = m l^2 / 3``, centre of mass at l/2, joint damping b):

``I qddot = u - b qdot - m g (l/2) cos q + tau_c``,
``tau_c = xi_x F_y - xi_y F_x`` with ``F_x = f1`` and the friction force on the tip
``F_y = -sign(dxi_y) mu' |f1|``, which opposes sliding whatever the sign of f1 (the paper's f2
is the sensor's reading; where f1 < 0 it points along the motion, so it is not used as the
physical force). The plant uses sign and |.| exactly; the planning model replaces them by
``tanh(v / eps)`` and ``sqrt(f1^2 + eps^2)`` (eps = ``friction_smoothing``) so that its
derivatives exist. The plant integrates with 10 semi-implicit Euler sub-steps per control
period (input held), and stops the joint at the range ``|q| <= pi/2`` (the velocity into the
stop is set to 0); the planning model is one explicit Euler step of ``dt`` (``MATH.md``).

The contact torque depends on D, which is unknown: the planning model uses the estimate
``D_hat`` (the belief mean, clipped to the database range), passed as a parameter.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import casadi as ca
import numpy as np

__all__ = ["ArmParams", "arm_dynamics", "arm_forces", "ArmPlant", "arm_training_data"]


@dataclass(frozen=True)
class ArmParams:
    """Physical parameters of the arm and the object (units: kg, m, s, N)."""

    mass: float
    length: float
    damping: float
    gravity: float
    stiffness: float
    friction: float
    friction_smoothing: float
    q_min: float
    q_max: float

    @property
    def inertia(self) -> float:
        return self.mass * self.length**2 / 3.0


def arm_forces(params: ArmParams, q, qdot, D) -> tuple[np.ndarray, np.ndarray]:
    """Sensed tip forces (f1, f2) of ``MATH.md`` (numpy; broadcasts over q, qdot, D)."""
    l = params.length
    xi_x, dxi_x = l * np.cos(q), -l * np.sin(q) * qdot
    dxi_y = l * np.cos(q) * qdot
    f1 = -(params.stiffness * xi_x + D * dxi_x)
    f2 = -np.sign(dxi_y) * params.friction * f1
    return f1, f2


def _accel(params: ArmParams, q, qdot, u, D, smooth: bool):
    """qddot; ``smooth`` selects the planning model's smoothed friction (works on CasADi too)."""
    l = params.length
    cos, sin = (ca.cos, ca.sin) if smooth else (np.cos, np.sin)
    f1 = -(params.stiffness * l * cos(q) - D * l * sin(q) * qdot)
    vy = l * cos(q) * qdot
    eps = params.friction_smoothing
    if smooth:
        Fy = -ca.tanh(vy / eps) * params.friction * ca.sqrt(f1**2 + eps**2)
    else:
        Fy = -np.sign(vy) * params.friction * abs(f1)
    tau_c = l * cos(q) * Fy - l * sin(q) * f1
    tau_g = params.mass * params.gravity * 0.5 * l * cos(q)
    return (u - params.damping * qdot - tau_g + tau_c) / params.inertia


def arm_dynamics(params: ArmParams, x, u, D_hat, dt: float):
    """Planning model ``x[t+1] = x[t] + dt [qdot, qddot(x, u; D_hat)]`` (CasADi expression).

    x (2, 1), u (1, 1), D_hat scalar: CasADi SX or MX.
    """
    q, qd = x[0], x[1]
    qdd = _accel(params, q, qd, u[0], D_hat, smooth=True)
    return ca.vertcat(q + dt * qd, qd + dt * qdd)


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
            qd += h * _accel(p, q, qd, float(u[0]), self.D, smooth=False)
            q += h * qd
            if q > p.q_max:
                q, qd = p.q_max, min(qd, 0.0)
            elif q < p.q_min:
                q, qd = p.q_min, max(qd, 0.0)
        return np.array([q, qd])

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


def arm_training_data(
    params: ArmParams, database, grid, q_range, qdot_range, sensor_noise, rng: np.random.Generator
):
    """Experiment 1's training set: a grid in (q, qdot) for every object D.

    Returns X (N, 2), Theta (N, 1), Y (N, 2) with N = grid[0] grid[1] len(database), observations
    from the plant's force model plus sensor noise.
    """
    qs = np.linspace(q_range[0], q_range[1], int(grid[0]))
    qds = np.linspace(qdot_range[0], qdot_range[1], int(grid[1]))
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
