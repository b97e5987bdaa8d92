"""The paper's info-energy OCP for any CasADi dynamics and any fitted GP (full or FITC).

With the GP observation model ``y = g(x, theta) + eps`` and the belief ``theta ~ N(mu, Sigma)``,
the running and terminal costs are

``l(x, u) = w exp(-rho(n) I[theta, y | x]) + r u^T u + sum_j B (exp(-s (hi_j - x_j)) + exp(-s (x_j - lo_j)))``,
``h(x) = l(x, 0)``, ``rho(n) = rho0 exp(-rho_decay n^2)``,

where ``I`` is the symbolic mutual information of :mod:`infoctl.inference.information` (the GP's
inputs are the first ``dx`` state coordinates), ``w`` the info weight, ``r`` the energy weight
and ``B``, ``s``, ``lo``, ``hi`` the optional exponential barriers. Everything that changes between
plans (the belief factors, rho(n), r and, optionally, parameters ``p_dyn`` of the dynamics) is
the OCP parameter vector ``p = [p_info; rho; r; p_dyn]``, so one set of CasADi Functions (and
the solvers' caches) serves every plan. The running cost is also given to the OCP as a whole-
trajectory row (``OCP.stage_cost_batch``): the MI of all T stages is evaluated with matrix-matrix
products, the fast path of :mod:`infoctl.ocp`.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable

import casadi as ca
import numpy as np

from . import blas
from .content import array_digest, gp_digest, source_digest
from .inference.information import information_model
from .numpy_call import NumpyCall
from .ocp import OCP

__all__ = ["InfoEnergyProblem", "expression_content", "SOURCES"]

#: The modules whose code builds an info-energy problem's expressions and the arrays in them.
SOURCES = (
    "problem.py",
    "ocp.py",
    "blas.py",
    "linalg.py",
    "inference/information.py",
    "inference/gp.py",
    "inference/sparse_gp.py",
)


def expression_content(gp, dynamics: Callable, nx: int, nu: int, n_dyn: int, settings) -> bytes:
    """SHA-256 of what an :class:`InfoEnergyProblem`'s expressions are built from (its OCP's
    ``content``): the GP (class, data, hyper-parameters: the arrays in the MI are computed from
    them), the dynamics (called on symbols of their own and serialised), nx, nu, n_dyn, the
    cost's numeric settings, whether :func:`infoctl.blas.mtimes` makes BLAS products (and from
    which size), the source of :data:`SOURCES` and the numpy version."""
    h = hashlib.sha256(f"infoctl info-energy expressions 1\nnumpy {np.__version__}\n".encode())
    h.update(source_digest(SOURCES))
    gp_digest(h, gp)
    probe = blas.mtimes(ca.MX.sym("a", 64, 64), ca.MX.sym("b", 64, 64))  # native() or BLAS
    array_digest(h, "sizes", [nx, nu, n_dyn, blas.MIN_FLOPS, probe.op()])
    array_digest(h, "settings", np.asarray(settings, dtype=float))
    x, u, pd = ca.MX.sym("x", nx), ca.MX.sym("u", nu), ca.MX.sym("p_dyn", n_dyn)
    f = dynamics(x, u, pd) if n_dyn else dynamics(x, u)
    f = ca.vertcat(*f) if isinstance(f, list | tuple) else ca.MX(f)
    # the text serialisation: for a Function this small it costs less than function_bytes's file
    h.update(ca.Function("dynamics", [x, u, pd], [f]).serialize().encode())
    return h.digest()


def _vector(name: str, value, n: int | None, finite: bool = True) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise TypeError(f"{name}: expected a list of numbers, got {value!r}") from None
    if n is not None and a.size == 1 and n > 1:
        a = np.full(n, float(a[0]))
    if n is not None and a.shape != (n,):
        raise ValueError(f"{name}: expected {n} values, got shape {np.shape(value)}")
    if np.any(np.isnan(a)) or (finite and not np.all(np.isfinite(a))):
        raise ValueError(f"{name}: must be {'finite' if finite else 'free of NaN'}, got {a}")
    return a


def _number(name: str, value, low: float = 0.0, strict: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise TypeError(f"{name}: expected a number, got {value!r}")
    v = float(value)
    if not np.isfinite(v) or (v <= low if strict else v < low):
        raise ValueError(f"{name}: expected a finite number {'>' if strict else '>='} {low:g}, got {value!r}")
    return v


class InfoEnergyProblem:
    """The info-energy OCP of a GP and a dynamics model, parametric in (belief, n, r).

    Args:
        gp: a fitted :class:`~infoctl.GaussianProcess` (or the sparse FITC GP); its inputs are the
            first ``gp.dx`` states.
        dynamics: ``dynamics(x, u)`` -> next state, a CasADi expression (nx, 1) of the MX column
            symbols x (nx,) and u (nu,); with ``n_dyn > 0``: ``dynamics(x, u, p_dyn)``, p_dyn
            (n_dyn,) being set per plan (e.g. a certainty-equivalent object parameter).
        x0: (nx,) initial state.  horizon: T.  u_min, u_max: (nu,) input bounds.
        x_min, x_max: (nx,) hard state bounds of x_1..x_T (None: unbounded).
        r: default energy weight (``ocp(..., r=...)`` overrides it).  info_weight: w.
        rho: rho0.
        rho_decay: rho(n) = rho0 exp(-rho_decay n^2) over the belief updates n (0: constant).
        barrier_lo, barrier_hi: (nx,) positions of the exponential barriers (+-inf or None: none
            on that state).  barrier_weight: B.  barrier_slope: s.
        n_dyn: length of ``p_dyn``.  name: the OCP's name.

    Attributes:
        template: the :class:`~infoctl.OCP` with a zero parameter vector; :meth:`ocp` returns it
            ``with_parameters`` (same compiled Functions).
        model: the :class:`~infoctl.InformationModel` of the GP.
        cost_row: ``(X (nx, T), U (nu, T), p) -> (1, T)`` running costs (the batched cost).
        nx, nu, n_dyn, horizon.
    """

    def __init__(
        self,
        gp,
        dynamics: Callable,
        x0,
        horizon: int,
        u_min,
        u_max,
        x_min=None,
        x_max=None,
        r: float = 0.01,
        info_weight: float = 10.0,
        rho: float = 10.0,
        *,
        rho_decay: float = 0.0,
        barrier_lo=None,
        barrier_hi=None,
        barrier_weight: float = 1.0,
        barrier_slope: float = 10.0,
        n_dyn: int = 0,
        name: str = "info_energy",
    ) -> None:
        if not callable(dynamics):
            raise TypeError(f"dynamics: expected a callable (x, u) -> x_next, got {type(dynamics).__name__}")
        model = information_model(gp)
        x0 = _vector("x0", x0, None)
        nx = x0.size
        u_min = _vector("u_min", u_min, None, finite=False)
        nu = u_min.size
        u_max = _vector("u_max", u_max, nu, finite=False)
        if nx < model.dx:
            raise ValueError(f"x0: the GP's inputs are the first {model.dx} states, but x0 has {nx}")
        if isinstance(n_dyn, bool) or not isinstance(n_dyn, int | np.integer) or n_dyn < 0:
            raise ValueError(f"n_dyn: expected an integer >= 0, got {n_dyn!r}")
        self.r = _number("r", r)
        info_weight = _number("info_weight", info_weight, strict=True)
        self.rho0 = _number("rho", rho, strict=True)
        self.rho_decay = _number("rho_decay", rho_decay)
        barrier_weight = _number("barrier_weight", barrier_weight)
        barrier_slope = _number("barrier_slope", barrier_slope, strict=True)
        lo = np.full(nx, -np.inf) if barrier_lo is None else _vector("barrier_lo", barrier_lo, nx, False)
        hi = np.full(nx, np.inf) if barrier_hi is None else _vector("barrier_hi", barrier_hi, nx, False)
        self.model, self.gp = model, gp
        self.nx, self.nu, self.n_dyn, self.horizon = nx, nu, int(n_dyn), int(horizon)
        npi = model.n_params
        dx = model.dx
        x = ca.MX.sym("x", nx)
        u = ca.MX.sym("u", nu)
        p = ca.MX.sym("p", npi + 2 + self.n_dyn)
        p_dyn = p[npi + 2 :]

        def states(X):
            return X if dx == nx else X[:dx, :]

        def cost_row(X, U, P):
            """(1, T) running costs l(x_t, u_t) of the columns of X (nx, T), U (nu, T); with
            T = 1 it is the stage cost itself, so the per-stage and the whole-trajectory paths
            of infoctl.ocp share one expression."""
            row = info_weight * ca.exp(-P[npi] * model.mi_expr(states(X), P[:npi])) + P[npi + 1] * ca.sum1(
                U**2
            )
            for j in range(nx):
                if np.isfinite(hi[j]):
                    row = row + barrier_weight * ca.exp(-barrier_slope * (hi[j] - X[j, :]))
                if np.isfinite(lo[j]):
                    row = row + barrier_weight * ca.exp(-barrier_slope * (X[j, :] - lo[j]))
            return row

        try:
            f = dynamics(x, u, p_dyn) if self.n_dyn else dynamics(x, u)
        except Exception as e:  # the user's function: say which call failed, keep the cause
            raise ValueError(
                f"dynamics: calling it on CasADi MX symbols failed ({type(e).__name__}: {e})"
            ) from e
        if isinstance(f, list | tuple):
            f = ca.vertcat(*f)
        if not isinstance(f, ca.MX | ca.SX | ca.DM) or f.shape not in ((nx, 1), (1, nx)):
            shape = getattr(f, "shape", None)
            raise ValueError(
                f"dynamics: expected a CasADi expression of shape ({nx}, 1), got {type(f).__name__} {shape}"
            )
        f = ca.MX(f) if isinstance(f, ca.DM) else f
        f = f.T if f.shape == (1, nx) and nx > 1 else f
        if isinstance(f, ca.SX):
            raise TypeError("dynamics: returned an SX expression; build it from the x and u it is given (MX)")
        self.cost_row = cost_row
        self._states = states
        # What the OCP's expressions are built from, so that its content key is a hash of these
        # inputs instead of a serialisation of the expressions (0.1 s per process on the arm)
        content = expression_content(
            gp,
            dynamics,
            nx,
            nu,
            self.n_dyn,
            [npi, info_weight, barrier_weight, barrier_slope, *lo, *hi],
        )
        self.template = OCP(
            x,
            u,
            f,
            None,
            None,
            x0=x0,
            horizon=horizon,
            u_min=u_min,
            u_max=u_max,
            x_min=x_min,
            x_max=x_max,
            p=p,
            p_value=np.zeros(p.numel()),
            name=name,
            stage_cost_batch=cost_row,
            content=content,
            # the MI expressions are built only when a Function is not in the cache; h(x) = l(x, 0)
            costs=lambda: (cost_row(x, u, p), cost_row(x, ca.MX.zeros(nu), p)),
        )
        self._mi_fns: dict[int, NumpyCall] = {}

    # ------------------------------------------------------------------ parameters
    def rho(self, n: int) -> float:
        """rho(n) = rho0 exp(-rho_decay n^2)."""
        return self.rho0 * float(np.exp(-self.rho_decay * n**2))

    def parameters(self, mu, Sigma, n: int = 0, r: float | None = None, p_dyn=None) -> np.ndarray:
        """The OCP parameter vector ``[p_info; rho(n); r; p_dyn]`` for the belief N(mu, Sigma)."""
        r = self.r if r is None else _number("r", r)
        p_info = self.model.pack(self.model.factors(mu, Sigma))
        if p_dyn is None and self.n_dyn:
            raise ValueError(f"p_dyn: the dynamics take {self.n_dyn} parameters; pass p_dyn")
        pd = np.zeros(0) if p_dyn is None else _vector("p_dyn", p_dyn, self.n_dyn)
        return np.concatenate([p_info, [self.rho(n), r], pd])

    def ocp(self, mu, Sigma, n: int = 0, r: float | None = None, p_dyn=None, x0=None) -> OCP:
        """The :class:`~infoctl.OCP` for the belief N(mu (dtheta,), Sigma (dtheta, dtheta)), the
        update index n (rho(n)) and the energy weight r (default: the problem's), with the belief
        as its parameter; ``x0`` replaces the initial state."""
        ocp = self.template.with_parameters(self.parameters(mu, Sigma, n, r, p_dyn))
        return ocp if x0 is None else ocp.with_x0(x0)

    # ------------------------------------------------------------------ information
    def mi_from_parameters(self, xs, p) -> np.ndarray:
        """I[theta, y | x_t] along xs (K, nx) for the parameter vector p of :meth:`parameters`: (K,)."""
        xs = np.asarray(xs, dtype=float)
        if xs.ndim != 2 or xs.shape[1] != self.nx:
            raise ValueError(f"xs: expected shape (K, {self.nx}), got {xs.shape}")
        k = xs.shape[0]
        fn = self._mi_fns.get(k)
        if fn is None:
            Xs = ca.MX.sym("X", self.nx, k)
            pi = ca.MX.sym("p", self.model.n_params)
            # on numpy buffers: no conversion of the ~1e5 belief factors to a DM per call
            fn = self._mi_fns[k] = NumpyCall(
                ca.Function("mi_traj", [Xs, pi], [self.model.mi_expr(self._states(Xs), pi)])
            )
        return fn(np.ascontiguousarray(xs), np.asarray(p, float)[: self.model.n_params])[0].reshape(-1)

    def mutual_information(self, xs, mu, Sigma) -> np.ndarray:
        """I[theta, y | x_t] (nats) along xs (T+1, nx) under the belief N(mu, Sigma): (T+1,)."""
        p_info = self.model.pack(self.model.factors(mu, Sigma))
        return self.mi_from_parameters(xs, p_info)
