"""The shared test problems, each defined once, and the independent references they are checked against.

Every solver test builds its OCPs here (``tests/solvers/test_methods.py`` runs each problem
through every solver). Shapes follow :mod:`infoctl.ocp`: xs (T+1, nx), us (T, nu), K (T, nu, nx).

The references never call a solver of the package:

- :func:`riccati`: the finite-horizon discrete Riccati recursion (the exact optimum of an
  unconstrained linear-quadratic problem, gains included);
- :func:`single_shooting`: scipy over the inputs of the condensed problem (L-BFGS-B with the
  input box, or SLSQP with a state bound as well);
- :func:`projected_gradient`: the first-order (KKT) condition of the input box on the condensed
  problem, with CasADi's exact gradient of the unrolled model.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
from scipy.optimize import minimize

from infoctl.inference.gp import GaussianProcess
from infoctl.inference.information import InformationModel
from infoctl.ocp import OCP

# ------------------------------------------------------------------------------------ problems


def double_integrator(
    T: int = 30, *, umax: float = 0.5, x_min=None, x_max=None, running=None, x0=(1.0, 0.0)
) -> OCP:
    """The conformance problem: dt = 0.1, |u| <= umax; ``running(x, u)`` replaces the running cost."""
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 1)
    f = ca.vertcat(x[0] + 0.1 * x[1], x[1] + 0.1 * u[0])
    l = 0.5 * (x[0] ** 2 + 0.1 * x[1] ** 2 + 0.01 * u[0] ** 2) if running is None else running(x, u)
    h = 5 * (x[0] ** 2 + x[1] ** 2)
    return OCP(x, u, f, l, h, x0=list(x0), horizon=T, u_min=[-umax], u_max=[umax], x_min=x_min, x_max=x_max)


def pendulum(T: int = 60, umax: float = 5.0) -> OCP:
    """Swing-up from the bottom to the top (pi, 0), dt = 0.05; |u| <= umax < m g l at the default."""
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u")
    f = ca.vertcat(x[0] + 0.05 * x[1], x[1] + 0.05 * (-9.81 * ca.sin(x[0]) + u))
    h = 100 * ((x[0] - ca.pi) ** 2 + x[1] ** 2)
    return OCP(x, u, f, 0.01 * u**2, h, x0=[0, 0], horizon=T, u_min=[-umax], u_max=[umax])


def unicycle(T: int = 100, boxed: bool = False) -> OCP:
    """crocoddyl's unicycle (``infoctl.standard_problems.unicycle``: costWeights (10, 1), dt 0.1,
    x0 = (-1, -1, 1)); ``boxed``: u in [-1, 1], where it has several local minima."""
    from infoctl.standard_problems import unicycle as make

    return make(boxed, horizon=T)


def reach_running_cost(x, u):
    """Wants the position at 2, beyond the bound pi/2, as the arm's cost pushes past its joint range."""
    return 0.5 * (x[0] - 2.0) ** 2 + 0.01 * x[1] ** 2 + 0.01 * u[0] ** 2


REACH_BOUNDS = ([-np.pi / 2, -np.inf], [np.pi / 2, np.inf])


def reach(T: int = 30, bounded: bool = True, **bounds) -> OCP:
    """The double integrator driven past the position bound pi/2, x0 on the lower bound, |u| <= 5.

    ``bounded``: with the state bounds :data:`REACH_BOUNDS` (``x_min``/``x_max`` override them)."""
    lo, hi = REACH_BOUNDS if bounded else (None, None)
    return double_integrator(
        T,
        running=reach_running_cost,
        x0=(-np.pi / 2, 0.0),
        umax=5.0,
        x_min=bounds.get("x_min", lo),
        x_max=bounds.get("x_max", hi),
    )


def lqr_ocp(A, B, Q, R, S, Qf, x0, T: int, bound: float | None = None) -> OCP:
    """x+ = A x + B u, l = 1/2 x'Qx + 1/2 u'Ru + u'Sx, h = 1/2 x'Qf x, optionally |u_i| <= bound."""
    nx, nu = B.shape
    x, u = ca.SX.sym("x", nx), ca.SX.sym("u", nu)
    l = 0.5 * ca.bilin(ca.DM(Q), x, x) + 0.5 * ca.bilin(ca.DM(R), u, u) + ca.bilin(ca.DM(S), u, x)
    return OCP(
        x,
        u,
        ca.mtimes(ca.DM(A), x) + ca.mtimes(ca.DM(B), u),
        l,
        0.5 * ca.bilin(ca.DM(Qf), x, x),
        x0,
        T,
        u_min=None if bound is None else [-bound] * nu,
        u_max=None if bound is None else [bound] * nu,
    )


def lqr_joint_data(seed: int = 0):
    """nx = 3, nu = 2, a random positive-definite joint weight [[Q, S'], [S, R]] (a strong cross
    term), Qf = 2 I, x0 = (1, -0.5, 0.3): (A, B, Q, R, S, Qf, x0)."""
    rng = np.random.default_rng(seed)
    nx, nu = 3, 2
    A = np.eye(nx) + 0.1 * rng.standard_normal((nx, nx))
    B = 0.3 * rng.standard_normal((nx, nu))
    M = rng.standard_normal((nx + nu, nx + nu))
    W = M @ M.T / (nx + nu) + 0.5 * np.eye(nx + nu)
    return A, B, W[:nx, :nx], W[nx:, nx:], W[nx:, :nx], 2.0 * np.eye(nx), np.array([1.0, -0.5, 0.3])


def lqr_problem(T: int = 20, bound: float | None = None, seed: int = 0):
    """The LQR of :func:`lqr_joint_data` as an OCP: (ocp, A, B, Q, R, S, Qf)."""
    A, B, Q, R, S, Qf, x0 = lqr_joint_data(seed)
    return lqr_ocp(A, B, Q, R, S, Qf, x0, T, bound), A, B, Q, R, S, Qf


def lqr_data(nx: int = 3, nu: int = 2, seed: int = 1):
    """A random stabilisable LQR instance with a small cross term: (A, B, Q, R, S, Qf, x0)."""
    rng = np.random.default_rng(seed)
    A = np.eye(nx) + 0.1 * rng.standard_normal((nx, nx))
    B = 0.3 * rng.standard_normal((nx, nu))
    M = rng.standard_normal((nx, nx))
    Q = M @ M.T / nx + 0.1 * np.eye(nx)
    R = np.diag(rng.uniform(0.5, 1.5, nu))
    # Small enough that [[Q, S'], [S, R]] stays positive definite (a convex problem).
    S = 0.05 * rng.standard_normal((nu, nx))
    Qf = 5 * np.eye(nx)
    x0 = rng.standard_normal(nx)
    return A, B, Q, R, S, Qf, x0


# The five-step double integrator of the API-error tests, as symbols and keywords so that a test
# can replace one argument: OCP(**TINY_ARGS | {"x0": ...}).
TINY_X, TINY_U = ca.SX.sym("x", 2), ca.SX.sym("u")
TINY_F = ca.vertcat(TINY_X[0] + 0.1 * TINY_X[1], TINY_X[1] + 0.1 * TINY_U)
TINY_ARGS = dict(
    x=TINY_X,
    u=TINY_U,
    dynamics=TINY_F,
    running_cost=TINY_U**2 + ca.sumsqr(TINY_X),
    terminal_cost=ca.sumsqr(TINY_X),
    x0=[1, 0],
    horizon=5,
)


def tiny() -> OCP:
    """:data:`TINY_ARGS` with |u| <= 1."""
    return OCP(**TINY_ARGS, u_min=[-1], u_max=[1])


def small_information_model(seed: int, n: int) -> InformationModel:
    """The GP-MI model of the MX problems: a GP with dx = 2, dtheta = 2, dy = 2 on n random states
    of 3 random objects (hand-set hyper-parameters), and its InformationModel."""
    rng = np.random.default_rng(seed)
    X = rng.uniform(-1, 1, (n, 2))
    Th = rng.uniform(0, 1, (3, 2))[rng.integers(0, 3, n)]
    Y = np.c_[np.sin(X[:, 0]) * Th[:, 0], X[:, 1] * Th[:, 1]] + 0.05 * rng.standard_normal((n, 2))
    gp = GaussianProcess(X, Th, Y, np.full((2, 4), 0.7), np.ones(2), np.full(2, 0.05))
    return InformationModel(gp)


# ------------------------------------------------------------------------------------ references


def riccati(A, B, Q, R, S, Qf, x0, T: int):
    """Finite-horizon discrete Riccati recursion for l = 1/2 x'Qx + 1/2 u'Ru + u'Sx, h = 1/2 x'Qf x:
    (xs, us, K (T, nu, nx), J*)."""
    nx, nu = B.shape
    P = np.array(Qf, dtype=float)
    K = np.zeros((T, nu, nx))
    for t in range(T - 1, -1, -1):
        H = R + B.T @ P @ B
        G = S + B.T @ P @ A
        K[t] = -np.linalg.solve(H, G)
        P = Q + A.T @ P @ A + G.T @ K[t]
        P = 0.5 * (P + P.T)
    xs = np.zeros((T + 1, nx))
    us = np.zeros((T, nu))
    xs[0] = x0
    for t in range(T):
        us[t] = K[t] @ xs[t]
        xs[t + 1] = A @ xs[t] + B @ us[t]
    x0 = np.asarray(x0, dtype=float)
    return xs, us, K, 0.5 * x0 @ P @ x0


def _condensed(ocp: OCP):
    """The cost of the inputs alone (the model unrolled from x0) with its exact gradient, and the
    first state coordinate x_t[0], t = 1..T, with its Jacobian, as CasADi Functions of v (T nu,)."""
    T, nu = ocp.horizon, ocp.nu
    v = ca.SX.sym("v", T * nu)
    x, J, xs = ca.DM(ocp.x0), 0, []
    for t in range(T):
        ut = v[t * nu : (t + 1) * nu]
        J += ocp.l(x, ut, ocp.p_value)
        x = ocp.f(x, ut, ocp.p_value)
        xs.append(x[0])
    J += ocp.h(x, ocp.p_value)
    fJ = ca.Function("J", [v], [J, ca.gradient(J, v)])
    pos = ca.vertcat(*xs)
    fg = ca.Function("g", [v], [pos, ca.jacobian(pos, v)])
    return fJ, fg


def single_shooting(ocp: OCP, u0: np.ndarray, state_upper: float | None = None):
    """Independent reference: scipy over the inputs of the condensed problem (exact gradients by
    CasADi on the unrolled model), optionally with ``x_t[0] <= state_upper`` for t = 1..T."""
    T, nu = ocp.horizon, ocp.nu
    fJ, fg = _condensed(ocp)

    def fun(w):
        c, g = fJ(w)
        return float(c), np.asarray(g).reshape(-1)

    bounds = [(ocp.u_min[i % nu], ocp.u_max[i % nu]) for i in range(T * nu)]
    if state_upper is None:
        opts = {"maxiter": 20000, "ftol": 1e-15, "gtol": 1e-11}
        return minimize(fun, u0.reshape(-1), jac=True, method="L-BFGS-B", bounds=bounds, options=opts)
    cons = {
        "type": "ineq",
        "fun": lambda w: state_upper - np.asarray(fg(w)[0]).reshape(-1),
        "jac": lambda w: -np.asarray(fg(w)[1]),
    }
    opts = {"maxiter": 1000, "ftol": 1e-13}
    return minimize(
        fun, u0.reshape(-1), jac=True, method="SLSQP", bounds=bounds, constraints=[cons], options=opts
    )


def projected_gradient(ocp: OCP, u: np.ndarray) -> np.ndarray:
    """The KKT residual of the input box at u (T, nu) on the condensed problem: the gradient of
    the cost in u with the components that push against an active bound removed, (T, nu).

    It is zero at a local optimum of a problem with input bounds only."""
    fJ, _ = _condensed(ocp)
    g = np.asarray(fJ(np.asarray(u, dtype=float).reshape(-1))[1]).reshape(u.shape)
    lo, hi = np.broadcast_to(ocp.u_min, u.shape), np.broadcast_to(ocp.u_max, u.shape)
    # Descent is -g: at the upper bound a negative g only asks to go higher, at the lower a positive.
    at_hi = np.isfinite(hi) & (hi - u <= 1e-5 * np.maximum(1.0, np.abs(hi))) & (g < 0)
    at_lo = np.isfinite(lo) & (u - lo <= 1e-5 * np.maximum(1.0, np.abs(lo))) & (g > 0)
    return np.where(at_hi | at_lo, 0.0, g)
