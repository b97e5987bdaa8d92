"""The calls of one iLQR iteration as few CasADi Functions on numpy buffers.

Notation as in :mod:`infoctl.solvers.ilqr`: ``T`` horizon, ``nx`` states, ``nu`` inputs; ``xs``
(T+1, nx), ``us`` (T, nu); ``k`` (T, nu) feedforward steps; the gains are carried as ``Kv``
(T, nx, nu), the transpose of ``K[t]`` (nu, nx), which is ``K[t]`` column-major: the layout
every Function here reads and writes, so that no iteration transposes them.

An iteration of :func:`infoctl.solvers.ilqr.solve_ilqr` makes, in the common case, two calls:

- :meth:`IterationCalls.backward`: the control-limited backward pass of
  :func:`infoctl.solvers.lqr.backward_function` (compiled), fed with the stage data in the
  layout the derivative Functions produce it (no numpy reshaping of the derivatives); the
  augmented-Lagrangian gradient and curvature of the state bounds and the proximal state
  regularisation enter as additive diagonal terms.
- :meth:`IterationCalls.trial`: the closed-loop rollout of the line search's first step and the
  derivatives (cost included) at the new iterate, in one call. The step is accepted in most
  iterations and its derivatives are then the next iteration's; a rejected first step costs
  the derivative evaluation, and the later steps of the line search use :meth:`forward`
  (rollout and cost only).

The Functions are compositions of the problem's own Functions (compiled when the OCP is, see
:class:`infoctl.ocp.OCP`'s ``compile``) and the compiled backward pass, built once per problem.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import casadi as ca
import numpy as np

from infoctl.numpy_call import NumpyCall
from infoctl.ocp import MAPACCUM_MAX_P, OCP
from infoctl.solvers.lqr import backward_call

__all__ = ["IterationCalls", "StageData", "rollout_function"]


class StageData(NamedTuple):
    """Derivatives of an OCP along a trajectory in the backward pass's layout.

    Attributes:
        D: (T, nd) row j: column-major fx, fu, lx, lu, lxx, luu, lux of stage T-1-j (the
            backward pass's order)
            (nd = 2 nx^2 + nx nu + nx + nu + nu^2 + nu nx, see
            :func:`infoctl.solvers.lqr.stage_sizes`).
        hx: (nx,) terminal gradient.  hxx: (nx * nx,) terminal Hessian, column-major.
        J: the cost h(x_T) + sum_t l(x_t, u_t) of the trajectory.
    """

    D: np.ndarray
    hx: np.ndarray
    hxx: np.ndarray
    J: float


def rollout_function(ocp: OCP) -> ca.Function:
    """The closed-loop rollout of the line search, built (and compiled with the OCP) once.

    ``roll(x0 (nx,), U (nu, T), X (nx, T), k (nu, T), Kv (nu*nx, T), alpha, p_f, u_min, u_max)
    -> (X_new[1..T] (nx, T), U_new (nu, T))`` with ``u_new[t] = clip(u[t] + alpha k[t] + K[t]
    (x_new[t] - x[t]))``, ``Kv[:, t]`` the column-major ``K[t]`` and ``p_f = ocp.dynamics_p()``
    (the entries of p the dynamics read; for the info-energy OCP one or a few dynamics parameters
    out of ~1e5 belief factors, which are then never copied).

    The step is the OCP's :meth:`~infoctl.ocp.OCP.dynamics_step` under the policy, expanded to
    SX and mapped over t by ``mapaccum`` (building costs the same for any T); with many dynamics
    parameters it is unrolled instead, so that they are shared rather than repeated per step.
    """

    def make() -> ca.Function:
        nx, nu, T = ocp.nx, ocp.nu, ocp.horizon
        nf = len(ocp.dynamics_p_entries())
        x, ur, xr = ca.MX.sym("x", nx), ca.MX.sym("u", nu), ca.MX.sym("xref", nx)
        k, Kv, alpha = ca.MX.sym("k", nu), ca.MX.sym("K", nu * nx), ca.MX.sym("alpha")
        lo, hi, pf = ca.MX.sym("u_min", nu), ca.MX.sym("u_max", nu), ca.MX.sym("p_f", nf)
        un = ca.fmin(ca.fmax(ur + alpha * k + ca.reshape(Kv, nu, nx) @ (x - xr), lo), hi)
        step = ca.Function(
            "ilqr_step", [x, ur, xr, k, Kv, alpha, pf, lo, hi], [ocp.dynamics_step()(x, un, pf), un]
        )
        try:
            step = step.expand()
        except RuntimeError:
            pass
        X0, U, X = ca.MX.sym("x0", nx), ca.MX.sym("U", nu, T), ca.MX.sym("X", nx, T)
        k_, K_ = ca.MX.sym("k", nu, T), ca.MX.sym("K", nu * nx, T)
        A, Pf = ca.MX.sym("alpha"), ca.MX.sym("p_f", nf)
        Lo, Hi = ca.MX.sym("u_min", nu), ca.MX.sym("u_max", nu)
        if nf <= MAPACCUM_MAX_P:
            acc = step.mapaccum("ilqr_rollout", T)
            ones = ca.DM.ones(1, T)
            xs, us = acc(
                X0, U, X, k_, K_, A * ones, ca.repmat(Pf, 1, T), ca.repmat(Lo, 1, T), ca.repmat(Hi, 1, T)
            )
        else:
            # One C-level loop over t per rollout instead of T Python calls into CasADi.
            xc, xl, ul = X0, [], []
            for t in range(T):
                xc, u_t = step(xc, U[:, t], X[:, t], k_[:, t], K_[:, t], A, Pf, Lo, Hi)
                xl.append(xc)
                ul.append(u_t)
            xs, us = ca.horzcat(*xl), ca.horzcat(*ul)
        return ca.Function("ilqr_rollout", [X0, U, X, k_, K_, A, Pf, Lo, Hi], [xs, us])

    return ocp.cached_function("ilqr_rollout_fn", make)


def _total(*parts):
    """The sum of every entry: finite exactly when every entry is (up to overflow)."""
    return sum(ca.sum2(ca.sum1(p)) for p in parts)


def _data_outputs(ocp: OCP, X, U, P):
    """(J, D (nd, T), hx, vec hxx, check) of the derivative Functions at (X (nx, T+1),
    U (nu, T)), MX; D's columns in reversed time; ``check`` sums D, hx and hxx."""
    T, nx, nu = ocp.horizon, ocp.nx, ocp.nu
    fj, lh, th = ocp.derivative_functions()
    fx, fu = fj(X[:, :T], U, P)
    l, lx, lu, lxx, luu, lux = lh(X[:, :T], U, P)
    h, hx, hxx = th(X[:, T], P)
    D = ca.densify(
        ca.vertcat(
            ca.reshape(fx, nx * nx, T), ca.reshape(fu, nx * nu, T), lx, lu,
            ca.reshape(lxx, nx * nx, T), ca.reshape(luu, nu * nu, T), ca.reshape(lux, nu * nx, T),
        )
    )[:, list(range(T - 1, -1, -1))]  # fmt: skip
    hx, hxx = ca.densify(hx), ca.densify(ca.vec(hxx))
    return ca.sum2(l) + h, D, hx, hxx, _total(D, hx, hxx)


def _functions(ocp: OCP) -> dict:
    """The Functions of :class:`IterationCalls` for ``ocp`` (built once per problem)."""

    def make() -> dict:
        T, nx, nu, n_p = ocp.horizon, ocp.nx, ocp.nu, ocp.np
        nf = len(ocp.dynamics_p_entries())
        roll = rollout_function(ocp)
        X0, U, X = ca.MX.sym("x0", nx), ca.MX.sym("U", nu, T), ca.MX.sym("X", nx, T)
        k, Kv, A = ca.MX.sym("k", nu, T), ca.MX.sym("K", nu * nx, T), ca.MX.sym("alpha")
        Pf, Lo, Hi = ca.MX.sym("p_f", nf), ca.MX.sym("u_min", nu), ca.MX.sym("u_max", nu)
        P = ca.MX.sym("p", n_p)
        Xn, Un = roll(X0, U, X, k, Kv, A, Pf, Lo, Hi)
        Xf = ca.horzcat(X0, Xn)
        args = [X0, U, X, k, Kv, A, Pf, Lo, Hi, P]
        J = ocp.cost_function()(Xf, Un, P)
        # fmin/fmax return the non-NaN argument, so a NaN in the policy's inputs could hide
        # behind a bound: the check covers them too.
        given = _total(U, X, k, Kv, A)
        forward = ca.Function("ilqr_forward", args, [Xf, Un, J, _total(Xn, J) + given])
        Jd, D, hx, hxx, check = _data_outputs(ocp, Xf, Un, P)
        trial = ca.Function("ilqr_trial", args, [Xf, Un, Jd, _total(Xn, Jd) + given, D, hx, hxx, check])
        Xd = ca.MX.sym("X", nx, T + 1)
        data = ca.Function("ilqr_data", [Xd, U, P], list(_data_outputs(ocp, Xd, U, P)))
        return {"forward": forward, "trial": trial, "data": data}

    return ocp.cached("ilqr_iteration", make)


class IterationCalls:
    """The Functions of one problem's iLQR iteration (module docstring) on numpy arrays.

    Every method returns None where its result is not finite (NaN or Inf), and never raises on
    numerics (a CasADi evaluation error is a non-finite result)."""

    def __init__(self, ocp: OCP) -> None:
        self.ocp = ocp
        self.fns = fns = _functions(ocp)
        self.forward_call = ocp.cached("ilqr_forward_call", lambda: NumpyCall(fns["forward"]))
        self._trial = ocp.cached("ilqr_trial_call", lambda: NumpyCall(fns["trial"]))
        self._data = ocp.cached("ilqr_data_call", lambda: NumpyCall(fns["data"]))
        self.p_f = ocp.dynamics_p()
        self.bounded = bool(np.any(np.isfinite(ocp.u_min)) or np.any(np.isfinite(ocp.u_max)))
        self._backward = backward_call(ocp.nx, ocp.nu, ocp.horizon, self.bounded)
        self._zero_terms = np.zeros((ocp.horizon + 1, ocp.nx))
        self._s = np.concatenate([[0.0, 1.0], ocp.u_min, ocp.u_max])  # [reg, use k_warm, bounds]

    def bind(self, ocp: OCP) -> bool:
        """Use these calls for ``ocp``, a copy of this problem by :meth:`OCP.with_x0` or
        :meth:`OCP.with_parameters` (the same Functions, horizon and input bounds, other x0 or
        p); False (nothing changed) when ``ocp`` is not one."""
        o = self.ocp
        # the same Functions (shared by the copies; rebuilt after the problem's cache is cleared)
        same = _functions(ocp) is self.fns and ocp.horizon == o.horizon
        if not (same and np.array_equal(ocp.u_min, o.u_min) and np.array_equal(ocp.u_max, o.u_max)):
            return False
        self.p_f = ocp.dynamics_p()
        self.ocp = ocp
        return True

    def _roll(self, call, xs, us, alpha, k, Kv):
        o = self.ocp
        try:
            out = call(o.x0, us, xs[:-1], k, Kv, alpha, self.p_f, o.u_min, o.u_max, o.p_value)
        except RuntimeError:
            return None
        if not math.isfinite(out[3][0]):  # states, cost and the policy's inputs
            return None
        return out

    def forward(self, xs, us, alpha: float, k, Kv) -> tuple[np.ndarray, np.ndarray, float] | None:
        """``(xs_new, us_new, J)`` of the closed-loop rollout of step alpha."""
        out = self._roll(self.forward_call, xs, us, alpha, k, Kv)
        return None if out is None else (out[0], out[1].reshape(self.ocp.horizon, -1), float(out[2][0]))

    def trial(
        self, xs, us, alpha: float, k, Kv
    ) -> tuple[np.ndarray, np.ndarray, float, StageData | None] | None:
        """:meth:`forward` and the :class:`StageData` at the new iterate (None where not finite)."""
        out = self._roll(self._trial, xs, us, alpha, k, Kv)
        if out is None:
            return None
        J = float(out[2][0])
        data = StageData(out[4], out[5], out[6], J) if math.isfinite(out[7][0]) else None
        return out[0], out[1].reshape(self.ocp.horizon, -1), J, data

    def data(self, xs, us) -> StageData | None:
        """:class:`StageData` at (xs, us)."""
        try:
            J, D, hx, hxx, check = self._data(xs, us, self.ocp.p_value)
        except RuntimeError:
            return None
        J = float(J[0])
        return StageData(D, hx, hxx, J) if math.isfinite(J) and math.isfinite(check[0]) else None

    def backward(
        self, data: StageData, us, reg: float, k_warm, gx=None, Hd=None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float] | None:
        """``(k (T, nu), Kv (T, nx, nu), dV (2,), gnorm)`` of the backward pass with
        ``Quu + reg I``, the box-QP warm-started from ``k_warm`` (T, nu); ``gx``, ``Hd``
        (T+1, nx): added to the gradient and the Hessian diagonal of x_t (row 0 must be 0: x_0
        is given); ``gnorm`` Tassa's relative step size of k. None when the pass fails (as
        :func:`infoctl.solvers.lqr.backward_pass`)."""
        o = self.ocp
        z = self._zero_terms
        self._s[0] = reg
        k, Kv, dV, fails, gnorm, check = self._backward(
            data.D, data.hx, data.hxx, us, k_warm, z if gx is None else gx, z if Hd is None else Hd, self._s
        )
        if fails[0] != 0.0 or not math.isfinite(check[0]):
            return None
        return k.reshape(o.horizon, o.nu), Kv.reshape(o.horizon, o.nx, o.nu), dV, float(gnorm[0])
