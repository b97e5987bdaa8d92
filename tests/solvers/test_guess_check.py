"""The shooting solvers' check of the initial guess: a non-finite running cost, terminal cost or
derivative at the guess is a "failed" status naming it (and the stage), never an exception.
Reference: where the hand-written costs are not finite (log of a negative number, sqrt at 0)."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from infoctl.ocp import OCP
from infoctl.solvers.shooting import solve_fatrop, solve_ipopt


def _ocp(running, terminal):
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u")
    f = ca.vertcat(x[0] + 0.1 * x[1], x[1] + 0.1 * u)
    return OCP(x, u, f, running(x, u), terminal(x), x0=[0.0, 1.0], horizon=5)


CASES = [
    # x_0 = [0, 1]: x[0] is 0 at t = 0 and 0.1 t afterwards (u = 0)
    (
        lambda x, u: ca.log(x[0] - 0.15) + u**2,
        lambda x: ca.sumsqr(x),
        "running cost l(x_t, u_t) is not finite at t=0",
    ),
    (lambda x, u: u**2 + ca.sumsqr(x), lambda x: ca.log(x[0] - 5.0), "terminal cost h(x_T) is not finite"),
    (lambda x, u: ca.sqrt(x[0]) + u**2, lambda x: ca.sumsqr(x), "derivative lx is not finite at t=0"),
]


@pytest.mark.parametrize("solve", [solve_ipopt, solve_fatrop])
@pytest.mark.parametrize(("running", "terminal", "message"), CASES)
def test_a_non_finite_guess_is_a_status_naming_it(solve, running, terminal, message):
    s = solve(_ocp(running, terminal), u_init=np.zeros((5, 1)))
    assert s.status == "failed" and s.message == f"initial guess: {message}"
