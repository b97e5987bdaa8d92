"""iLQR (infoctl.solvers.ilqr) and direct multiple shooting with IPOPT (infoctl.solvers.shooting) agree.

The two solvers share only the OCP; agreement of their optima is an independent check of both.
Shapes: xs (T+1, nx), us (T, nu), K (T, nu, nx).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from infoctl.ocp import OCP
from infoctl.solvers.ilqr import solve_ilqr
from infoctl.solvers.shooting import solve_ipopt


def box_double_integrator() -> OCP:
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 1)
    f = ca.vertcat(x[0] + 0.1 * x[1], x[1] + 0.1 * u[0])
    l = 0.5 * (x[0] ** 2 + 0.1 * x[1] ** 2 + 0.01 * u[0] ** 2)
    h = 5 * (x[0] ** 2 + x[1] ** 2)
    return OCP(x, u, f, l, h, x0=[1.0, 0.0], horizon=30, u_min=[-0.5], u_max=[0.5])


def pendulum() -> OCP:
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u")
    f = ca.vertcat(x[0] + 0.05 * x[1], x[1] + 0.05 * (-9.81 * ca.sin(x[0]) + u))
    h = 100 * ((x[0] - ca.pi) ** 2 + x[1] ** 2)
    return OCP(x, u, f, 0.01 * u**2, h, x0=[0, 0], horizon=60, u_min=[-5], u_max=[5])


def test_box_double_integrator_same_cost():
    ocp = box_double_integrator()
    u0 = np.zeros((30, 1))
    a, b = solve_ilqr(ocp, u0), solve_ipopt(ocp, u_init=u0)
    assert a.status == b.status == "converged"
    assert abs(a.cost - b.cost) < 1e-6
    # Same plan and the same active set, hence the same clamped (zero) gain rows.
    np.testing.assert_allclose(a.u, b.u, atol=1e-4)
    clamped_a = np.all(a.K == 0, axis=(1, 2))
    clamped_b = np.all(b.K == 0, axis=(1, 2))
    np.testing.assert_array_equal(clamped_a, clamped_b)
    np.testing.assert_allclose(a.K, b.K, atol=1e-2)


def test_pendulum_swing_up_same_cost():
    ocp = pendulum()
    u0 = np.zeros((60, 1))  # the same initial guess for both
    a, b = solve_ilqr(ocp, u0), solve_ipopt(ocp, u_init=u0)
    assert a.status == b.status == "converged"
    assert abs(a.cost - b.cost) <= 0.005 * abs(b.cost)
    for s in (a, b):
        assert abs(s.x[-1, 0] - np.pi) < 0.05
        assert np.abs(s.u).max() <= 5 + 1e-8
