"""A 1-DoF gripper squeezing an object: the user's model of models/gripper/gripper.toml.

Written against infoctl's public contract for ``kind = "custom"`` only (README, "Your own
robot"). Units: cm, s, N, kg.

- State ``x = [q, qdot]``: the jaw's position q (cm; the object's surface is at q = 0, q > 0
  squeezes it by q) and velocity. Input ``u``: the motor's force (N).
- Object ``theta = [k, c]``: its stiffness k (N/cm) and damping c (N s/cm). The contact force is
  ``f = max(0, k q + c qdot)`` while q > 0 (the object pushes, it does not pull), 0 otherwise.
- Motion: ``m qddot = u - b qdot - f``, m = 0.1 kg, b = 0.2 N s/cm.
- Sensor: the contact force plus Gaussian noise of std 0.25 N (one observation, dy = 1).

The true plant (:func:`step`) integrates with 10 semi-implicit Euler sub-steps per control period
and the exact contact law; the planning model (:func:`dynamics`) takes one semi-implicit Euler
step of dt with the contact smoothed (softplus of the squeeze, a sigmoid switch for the damper)
so that its derivatives exist.
"""

import casadi as ca
import numpy as np

DT = 0.025  # s, the scenario's planning.dt
MASS = 0.1
DAMPING = 0.2
NOISE = 0.25
EPS = 0.05  # cm, width of the smoothed contact in the planning model

#: The training set's grid: positions and velocities, and the objects' (k, c) grid.
Q_GRID = np.linspace(-0.25, 1.5, 8)
QDOT_GRID = np.linspace(-3.0, 3.0, 4)
K_GRID = (1.0, 2.5, 5.0)
C_GRID = (0.1, 0.25, 0.4)


def contact_force(q, qdot, k, c):
    """The exact contact force (numpy, broadcasts)."""
    return np.where(q > 0, np.maximum(0.0, k * q + c * qdot), 0.0)


def dynamics(x, u, theta):
    """Planning model: one semi-implicit Euler step of DT, smoothed contact (CasADi)."""
    q, qd = x[0], x[1]
    k, c = theta[0], theta[1]
    squeeze = EPS * ca.log(1 + ca.exp(q / EPS))
    inside = 1 / (1 + ca.exp(-q / EPS))
    f = k * squeeze + c * qd * inside
    qd_next = qd + DT * (u[0] - DAMPING * qd - f) / MASS
    return ca.vertcat(q + DT * qd_next, qd_next)


def step(x, u, theta, rng):
    """True plant: 10 semi-implicit Euler sub-steps of the exact contact law."""
    q, qd = float(x[0]), float(x[1])
    k, c = float(theta[0]), float(theta[1])
    h = DT / 10
    for _ in range(10):
        f = float(contact_force(q, qd, k, c))
        qd += h * (float(u[0]) - DAMPING * qd - f) / MASS
        q += h * qd
    return np.array([q, qd])


def observe(x, theta, rng):
    """The force sensor: the contact force plus noise, (1,)."""
    f = contact_force(x[0], x[1], theta[0], theta[1])
    return np.array([f + NOISE * rng.standard_normal()])


def training_data(rng):
    """X (288, 2), Theta (288, 2), Y (288, 1): the sensor on an 8 x 4 grid of (q, qdot) for each
    of the 3 x 3 objects (k, c) of K_GRID x C_GRID."""
    Q, V = np.meshgrid(Q_GRID, QDOT_GRID, indexing="ij")
    Xg = np.c_[Q.ravel(), V.ravel()]
    X, Th, Y = [], [], []
    for k in K_GRID:
        for c in C_GRID:
            X.append(Xg)
            Th.append(np.tile([k, c], (len(Xg), 1)))
            Y.append(contact_force(Xg[:, :1], Xg[:, 1:], k, c) + NOISE * rng.standard_normal((len(Xg), 1)))
    return np.vstack(X), np.vstack(Th), np.vstack(Y)
