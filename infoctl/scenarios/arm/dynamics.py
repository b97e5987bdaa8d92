"""The one-link arm of Experiment 1: equation of motion, contact forces and the planning model.

Notation: state ``x = [q, qdot]`` (rad, rad/s), input ``u`` joint torque (N m). The arm is a
uniform rod of mass ``m`` and length ``l`` about a horizontal joint; its tip is
``xi = [xi_x, xi_y] = [l cos q, l sin q]`` (q = 0 points along +x into the object, q = -pi/2
hangs down; gravity acts along -y). The object is a spring K and damper D along x and a
dynamic-friction surface mu' along y (``docs/method.md``, the paper's Fig. 2):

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
stop is set to 0); the planning model is one explicit Euler step of ``dt`` (``docs/method.md``).

The contact torque depends on D, which is unknown: the planning model uses the estimate
``D_hat`` (the belief mean, clipped to the database range), passed as a parameter.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

__all__ = ["ArmParams", "arm_dynamics", "arm_forces", "arm_acceleration"]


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
    """Sensed tip forces (f1, f2) of ``docs/method.md`` (numpy; broadcasts over q, qdot, D)."""
    l = params.length
    xi_x, dxi_x = l * np.cos(q), -l * np.sin(q) * qdot
    dxi_y = l * np.cos(q) * qdot
    f1 = -(params.stiffness * xi_x + D * dxi_x)
    f2 = -np.sign(dxi_y) * params.friction * f1
    return f1, f2


def arm_acceleration(params: ArmParams, q, qdot, u, D, smooth: bool):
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
    qdd = arm_acceleration(params, q, qd, u[0], D_hat, smooth=True)
    return ca.vertcat(q + dt * qd, qd + dt * qdd)
