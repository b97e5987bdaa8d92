"""Small standard OCPs for benchmarking the solvers against each other and against crocoddyl.

- :func:`unicycle`: crocoddyl's ``ActionModelUnicycle`` (state ``x = [px, py, theta]``, input
  ``u = [v, omega]``, Euler step ``dt = 0.1``: ``px' = px + cos(theta) v dt``,
  ``py' = py + sin(theta) v dt``, ``theta' = theta + omega dt``), running cost
  ``0.5 (w_x^2 |x|^2 + w_u^2 |u|^2)`` with crocoddyl's costWeights ``(w_x, w_u) = (10, 1)``,
  terminal cost ``0.5 w_x^2 |x_T|^2``, ``x0 = [-1, -1, 1]``, ``T = 100``; ``boxed=True`` adds
  ``-1 <= u <= 1`` (both inputs).
- :func:`pendulum`: the README's pendulum swing-up (``nx = 2``, ``nu = 1``, ``|u| <= 4``, T = 80).
"""

from __future__ import annotations

import casadi as ca

from .ocp import OCP

__all__ = ["unicycle", "pendulum", "UNICYCLE_X0", "UNICYCLE_WEIGHTS", "UNICYCLE_DT"]

UNICYCLE_X0 = (-1.0, -1.0, 1.0)
UNICYCLE_WEIGHTS = (10.0, 1.0)
UNICYCLE_DT = 0.1


def unicycle(boxed: bool = False, horizon: int = 100, compile: bool = False) -> OCP:
    """crocoddyl's unicycle as an :class:`OCP` (see the module docstring); u in [-1, 1] if boxed;
    ``compile``: :class:`OCP`'s."""
    x, u = ca.SX.sym("x", 3), ca.SX.sym("u", 2)
    dt = UNICYCLE_DT
    f = ca.vertcat(x[0] + ca.cos(x[2]) * u[0] * dt, x[1] + ca.sin(x[2]) * u[0] * dt, x[2] + u[1] * dt)
    wx, wu = UNICYCLE_WEIGHTS
    lc = 0.5 * (wx**2 * ca.sumsqr(x) + wu**2 * ca.sumsqr(u))
    hc = 0.5 * wx**2 * ca.sumsqr(x)
    lim = 1.0 if boxed else None
    return OCP(
        x,
        u,
        f,
        lc,
        hc,
        x0=list(UNICYCLE_X0),
        horizon=horizon,
        u_min=None if lim is None else [-lim, -lim],
        u_max=None if lim is None else [lim, lim],
        name="unicycle_boxed" if boxed else "unicycle",
        compile=compile,
    )


def pendulum(horizon: int = 80, compile: bool = False) -> OCP:
    """The README's pendulum swing-up: ``theta'' = -9.81 sin(theta) - 0.1 theta' + u``, Euler
    dt = 0.05, ``|u| <= 4``, running cost ``0.01 u^2 + 0.1 (theta - pi)^2``, terminal cost
    ``100 ((theta - pi)^2 + theta'^2)``, ``x0 = 0``."""
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u")
    f = ca.vertcat(x[0] + 0.05 * x[1], x[1] + 0.05 * (-9.81 * ca.sin(x[0]) - 0.1 * x[1] + u))
    return OCP(
        x,
        u,
        f,
        running_cost=0.01 * u**2 + 0.1 * (x[0] - ca.pi) ** 2,
        terminal_cost=100 * ((x[0] - ca.pi) ** 2 + x[1] ** 2),
        x0=[0, 0],
        horizon=horizon,
        u_min=[-4],
        u_max=[4],
        name="pendulum",
        compile=compile,
    )
