"""One symbolic optimal-control problem, shared by every transcription.

Notation (fixed for the whole package, as in ``docs/method.md``):

- ``x`` state (nx,), ``u`` input (nu,), ``p`` parameters (np,) that are constant over one plan
  (for the info-energy cost: the belief-only matrices and rho(n)).
- ``T`` horizon; a trajectory is ``xs`` (T+1, nx), ``us`` (T, nu).
- ``f(x, u, p)`` dynamics ``x[t+1] = f(x[t], u[t])``; ``l(x, u, p)`` running cost;
  ``h(x, p)`` terminal cost; ``J = h(x_T) + sum_{t<T} l(x_t, u_t)``.
- Bounds ``u_min <= u_t <= u_max`` and ``x_min <= x_t <= x_max`` (t = 1..T; x_0 is given).

The problem is a set of CasADi Functions built once; solvers (``infoctl.solvers.ilqr``,
``infoctl.solvers.shooting``) only ever call these Functions and never see the physics. Derivatives
over a whole trajectory are evaluated by ``Function.map`` over the time steps, not by Python
loops over symbolic expressions.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from . import blas
from .blas_external import blas_identity, externalize, libraries
from .content import source_digest
from .function_cache import cache_enabled, compiled, content_hash, function_bytes, persistent
from .numpy_call import NumpyCall

__all__ = [
    "OCP",
    "Solution",
    "Derivatives",
    "STATUSES",
    "MAPACCUM_MAX_P",
    "map_shared_p",
    "map_used_p",
    "p_entries",
    "serialisable",
]

#: Statuses a solver may report. ``converged`` is the only one that certifies optimality.
STATUSES = ("converged", "max_iterations", "diverged", "infeasible", "failed")


#: Largest number of dynamics parameters that a rollout ``mapaccum`` repeats per time step; with
#: more, the rollout is unrolled so that they are shared.
MAPACCUM_MAX_P = 256


def _as_bound(value, n: int, name: str, default: float) -> np.ndarray:
    if value is None:
        return np.full(n, default)
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise TypeError(f"{name}: expected {n} numbers, got {value!r}") from None
    if arr.size == 1 and n > 1:
        arr = np.full(n, float(arr[0]))
    if arr.shape != (n,):
        raise ValueError(f"{name}: expected shape ({n},), got {np.shape(value)}")
    if np.any(np.isnan(arr)):
        raise ValueError(f"{name}: contains NaN")
    return arr


def map_shared_p(fn: ca.Function, T: int, p_index: int) -> ca.Function:
    """``fn`` mapped over T time steps with input ``p_index`` (the parameters) shared, not
    repeated: a plain ``map`` would copy p T times, which for the belief factors is 1e7+ numbers."""
    return fn.map(f"{fn.name()}_map", "serial", T, [p_index], [])


def p_entries(fn: ca.Function) -> list[int]:
    """Indices of the entries of input 2 (p) of ``fn(x, u, p)`` that its outputs read (CasADi's
    sparsity analysis, on the SX expansion when ``fn`` expands)."""
    if not fn.size1_in(2):
        return []
    try:
        f, sym = fn.expand(), ca.SX
    except RuntimeError:
        f, sym = fn, ca.MX
    args = [sym.sym(n, fn.size1_in(i)) for i, n in enumerate(("x", "u", "p"))]
    outs = f(*args)
    outs = list(outs) if isinstance(outs, list | tuple) else [outs]
    return sorted(set(ca.jacobian_sparsity(ca.vertcat(*[ca.vec(o) for o in outs]), args[2]).get_col()))


def map_used_p(fn: ca.Function, T: int) -> ca.Function:
    """``fn(x, u, p)`` mapped over T steps, passed only the entries of p it depends on.

    Mapping a Function with the full p (the belief factors, ~1e5 numbers) costs a copy of p per
    time step even when the function (e.g. the dynamics) reads one entry. Expanded to SX, the
    used entries are found and the map gets those alone; a function that does not expand falls
    back to :func:`map_shared_p`.
    """
    n_p = fn.size1_in(2)
    try:
        fs = fn.expand()
    except RuntimeError:
        return map_shared_p(fn, T, 2)
    dep = p_entries(fs)
    if len(dep) > n_p // 2:
        return map_shared_p(fn, T, 2)
    xs, us, ps = (ca.SX.sym(n, fn.size1_in(i)) for i, n in enumerate(("x", "u", "p")))
    outs = fs(xs, us, ps)
    outs = list(outs) if isinstance(outs, list | tuple) else [outs]
    psub = ca.vertcat(*[ps[i] for i in dep]) if dep else ca.SX(0, 1)
    small = ca.Function(f"{fn.name()}_small", [xs, us, psub], outs)
    m = small.map(f"{fn.name()}_map", "serial", T, [2], [])
    X, U, P = ca.MX.sym("X", fn.size1_in(0), T), ca.MX.sym("U", fn.size1_in(1), T), ca.MX.sym("p", n_p)
    res = m(X, U, P[dep] if dep else ca.MX(0, 1))
    res = list(res) if isinstance(res, list | tuple) else [res]
    return ca.Function(f"{fn.name()}_map", [X, U, P], res)


def serialisable(value):
    """``value`` (a Function or a tuple of them) with its :mod:`infoctl.blas` callbacks replaced
    by compiled external products (:func:`infoctl.blas_external.externalize`), so that it can
    be cached across processes; ``value`` itself where that is not possible."""
    ext = externalize(value)
    return value if ext is None else ext


def _depends_on(expr, sym) -> bool:
    """``casadi.depends_on``, with a graph search first for MX: an expression whose graph does not
    contain the symbol does not depend on it. (``depends_on`` computes a Jacobian sparsity, which
    through the BLAS callbacks of :mod:`infoctl.blas` is dense: 4.7 GB for the terminal MI cost
    at N = 2028.)"""
    if isinstance(expr, ca.MX) and not any(ca.is_equal(v, sym) for v in ca.symvar(expr)):
        return False
    return bool(ca.depends_on(expr, sym))


def _hessian(expr, z):
    """``(H, g)`` of a scalar expression in the column symbol z (as ``casadi.hessian``).

    MX: forward over reverse with the identity as the n seeds (``jtimes``), dense. ``hessian``
    colours the Hessian's sparsity pattern first, which through the BLAS callbacks of
    :mod:`infoctl.blas` is dense and huge.
    """
    if not isinstance(expr, ca.MX):
        return ca.hessian(expr, z)
    g = ca.gradient(expr, z)
    n = z.numel()
    if n == 0:
        return ca.MX(0, 0), g
    return ca.jtimes(g, z, ca.DM.eye(n)), g


def _check_costs(x, u, running_cost, terminal_cost) -> None:
    for nm, e in (("running_cost", running_cost), ("terminal_cost", terminal_cost)):
        if isinstance(e, ca.SX | ca.MX) and e.numel() != 1:
            raise ValueError(f"{nm}: expected a scalar expression, got shape {e.shape}")
    if isinstance(terminal_cost, ca.SX | ca.MX) and _depends_on(terminal_cost, u):
        raise ValueError("terminal_cost: must depend on x (and p) only, not on u")


def _is_symbol_vector(s) -> bool:
    return isinstance(s, ca.SX | ca.MX) and s.is_column() and s.is_valid_input()


@dataclass
class Derivatives:
    """First- and second-order derivatives of an OCP along a trajectory.

    Shapes: ``fx`` (T, nx, nx), ``fu`` (T, nx, nu), ``l`` (T,), ``lx`` (T, nx), ``lu`` (T, nu),
    ``lxx`` (T, nx, nx), ``luu`` (T, nu, nu), ``lux`` (T, nu, nx), ``h`` float, ``hx`` (nx,),
    ``hxx`` (nx, nx).
    """

    fx: np.ndarray
    fu: np.ndarray
    l: np.ndarray
    lx: np.ndarray
    lu: np.ndarray
    lxx: np.ndarray
    luu: np.ndarray
    lux: np.ndarray
    h: float
    hx: np.ndarray
    hxx: np.ndarray


@dataclass
class Solution:
    """A plan and its local feedback policy ``pi(t, x) = u[t] + K[t] (x - x[t])``.

    Attributes:
        x: (T+1, nx) planned states.  u: (T, nu) planned inputs.  K: (T, nu, nx) feedback gains.
        cost: J of the returned iterate.  cost_history: J after every accepted iteration (first
        entry: the initial guess).  iterations: solver iterations.  status: one of ``STATUSES``.
        solver: ``"ilqr"`` or ``"ipopt"``.  message: solver's own words (IPOPT's return status).
        wall_time_s: total time.  timings: seconds spent per phase (``derivatives``,
        ``backward``, ``forward``, ...).  constraint_violation: max violation of the input and
        state bounds (and, for shooting, of the dynamics gaps).
    """

    x: np.ndarray
    u: np.ndarray
    K: np.ndarray
    cost: float
    cost_history: list[float]
    iterations: int
    status: str
    solver: str
    message: str = ""
    wall_time_s: float = 0.0
    timings: dict[str, float] = field(default_factory=dict)
    constraint_violation: float = 0.0
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def converged(self) -> bool:
        return self.status == "converged"

    def policy(self, t: int, x: np.ndarray) -> np.ndarray:
        """pi(t, x) = u[t] + K[t] (x - x[t]) (not clipped; the caller applies its limits)."""
        return self.u[t] + self.K[t] @ (np.asarray(x, float) - self.x[t])


class OCP:
    """Discrete-time optimal-control problem ``min h(x_T) + sum_t l(x_t, u_t)``.

    Args:
        x, u: CasADi column symbols (SX or MX) of the state (nx) and input (nu).
        dynamics: expression of ``x[t+1]`` in (x, u[, p]), shape (nx, 1).
        running_cost: scalar expression in (x, u[, p]).
        terminal_cost: scalar expression in (x[, p]) (must not depend on u).
        x0: (nx,) initial state.
        horizon: T >= 1.
        u_min, u_max: (nu,) input bounds (None: unbounded).
        x_min, x_max: (nx,) state bounds for x_1..x_T (None: unbounded).
        p: optional CasADi column symbol of parameters that stay fixed during one solve.
        p_value: (np,) value of ``p``; change it with :meth:`with_parameters`, which keeps the
            compiled Functions (and the solvers' caches) of this problem.
        compile: compile the derivative, rollout and cost Functions the solvers call to C with
            the system compiler (:func:`infoctl.function_cache.compiled`, cached on disk by
            :meth:`content_key`; seconds once per problem, then several times faster per call
            on small models). Functions with BLAS products (:mod:`infoctl.blas_external`) or other
            Python callbacks are not compiled (the products already are).
        content: bytes that determine every expression of this problem (dynamics, costs, the
            trajectory cost row), given by a builder that can name them more cheaply than
            CasADi can serialise the expressions (:class:`~infoctl.problem.InfoEnergyProblem`:
            its inputs and the source of the modules that build it); :meth:`content_key` then
            hashes them. The builder must guarantee that equal content means equal expressions.
        costs: instead of ``running_cost`` and ``terminal_cost`` (then both None), a callable
            ``() -> (running_cost, terminal_cost)`` called the first time the costs' expressions
            or Functions (``l``, ``h``, :attr:`symbols`, a Function not in the cache) are needed:
            with ``content`` given, a process whose Functions all come from the cache
            (:meth:`cached_function`) never builds them (checked as the given ones, then).

    Example (a pendulum, solved by both solvers)::

        x, u = ca.SX.sym("x", 2), ca.SX.sym("u")
        f = ca.vertcat(x[0] + 0.05 * x[1], x[1] + 0.05 * (-9.81 * ca.sin(x[0]) + u))
        ocp = OCP(x, u, f, 0.01 * u**2, 100 * ((x[0] - ca.pi) ** 2 + x[1] ** 2),
                  x0=[0, 0], horizon=60, u_min=[-5], u_max=[5])
    """

    def __init__(
        self,
        x,
        u,
        dynamics,
        running_cost,
        terminal_cost,
        x0,
        horizon: int,
        u_min=None,
        u_max=None,
        x_min=None,
        x_max=None,
        p=None,
        p_value=None,
        name: str = "ocp",
        stage_cost_batch=None,
        compile: bool = False,
        content: bytes | None = None,
        costs=None,
    ) -> None:
        for arg, s in (("x", x), ("u", u)):
            if not _is_symbol_vector(s):
                raise TypeError(f"{arg}: expected a CasADi SX or MX column symbol, got {type(s).__name__}")
        if type(u) is not type(x):
            raise TypeError(
                f"u: must be the same symbol type as x ({type(x).__name__}), got {type(u).__name__}"
            )
        for nm, e in (
            ("dynamics", dynamics),
            *((("running_cost", running_cost), ("terminal_cost", terminal_cost)) if costs is None else ()),
        ):
            if not isinstance(e, ca.SX | ca.MX | ca.DM | int | float | np.ndarray | list):
                raise TypeError(f"{nm}: expected a CasADi expression in x and u, got {type(e).__name__}")
            if isinstance(e, ca.SX | ca.MX) and type(e) is not type(x):
                raise TypeError(
                    f"{nm}: expected a {type(x).__name__} expression like x, got {type(e).__name__}"
                )
        if p is None:
            p = type(x).sym("p", 0)
        elif not _is_symbol_vector(p):
            raise TypeError(f"p: expected a CasADi SX or MX column symbol, got {type(p).__name__}")
        self.nx, self.nu, self.np = int(x.numel()), int(u.numel()), int(p.numel())
        if not isinstance(horizon, int | np.integer) or horizon < 1:
            raise ValueError(f"horizon: expected an integer >= 1, got {horizon!r}")
        self.horizon = int(horizon)
        dynamics = type(x)(dynamics) if not isinstance(dynamics, ca.SX | ca.MX) else dynamics
        if dynamics.shape != (self.nx, 1):
            raise ValueError(f"dynamics: expected shape ({self.nx}, 1), got {dynamics.shape}")
        if costs is None:
            _check_costs(x, u, running_cost, terminal_cost)
        elif not callable(costs) or running_cost is not None or terminal_cost is not None:
            raise TypeError(
                "costs: expected a callable () -> (running_cost, terminal_cost), with both given as None"
            )
        self.x0 = _as_bound(x0, self.nx, "x0", 0.0)
        if not np.all(np.isfinite(self.x0)):
            raise ValueError(f"x0: must be finite, got {self.x0}")
        self.u_min = _as_bound(u_min, self.nu, "u_min", -np.inf)
        self.u_max = _as_bound(u_max, self.nu, "u_max", np.inf)
        self.x_min = _as_bound(x_min, self.nx, "x_min", -np.inf)
        self.x_max = _as_bound(x_max, self.nx, "x_max", np.inf)
        for lo, hi, nm in ((self.u_min, self.u_max, "u"), (self.x_min, self.x_max, "x")):
            bad = np.nonzero(lo > hi)[0]
            if bad.size:
                i = int(bad[0])
                raise ValueError(f"{nm}_min[{i}] = {lo[i]} > {nm}_max[{i}] = {hi[i]}")
        self.p_value = _as_bound(p_value, self.np, "p_value", 0.0) if self.np else np.zeros(0)
        # Converting a large numpy parameter vector to a CasADi DM costs milliseconds (the belief
        # factors are ~1e5-1e6 numbers), so every Function call gets this one conversion, made
        # on first use (p_dm): the numpy paths (iLQR, info-mpc's replans) never need it.
        self._p_dm: list = [None]  # shared by the with_x0 copies
        self.name = name
        self.f = ca.Function("f", [x, u, p], [dynamics], ["x", "u", "p"], ["xnext"])
        self._dynamics_sym = (x, u, p, dynamics)
        # l, h and the symbols with the costs: built now, or by ``costs()`` on first use (shared
        # by the with_parameters / with_x0 copies); a full hit of the Function cache never needs them
        self._costs: dict = {"make": costs}
        if costs is None:
            self._build_costs(running_cost, terminal_cost)
        self.compile = bool(compile)
        if content is not None and not isinstance(content, bytes):
            raise TypeError(f"content: expected bytes, got {type(content).__name__}")
        self._content = content
        self._cache: dict = {}
        if stage_cost_batch is not None:
            self.set_stage_cost_batch(stage_cost_batch)

    # ------------------------------------------------------------------ whole-trajectory path
    def set_stage_cost_batch(self, builder) -> None:
        """Use a whole-trajectory form of the running cost for derivatives and costs.

        ``builder(X, U, p)`` returns the (1, T) row ``[l(X[:, t], U[:, t], p)]_t`` for symbols X
        (nx, T), U (nu, T) of the same type as ``x`` (it must equal the running cost column by
        column; e.g. the MI of :meth:`~infoctl.inference.information.InformationModel.mi_expr` accepts a
        (dx, T) matrix). CasADi then sees matrix-matrix products over the trajectory instead of T
        matrix-vector products; the Hessian stays block-diagonal (the cost is separable in t), so
        it is taken by nx + nu forward sweeps over the reverse gradient, one per coordinate of
        all stages at once. Problems built from this one (:meth:`with_parameters`) share it.
        """
        if not callable(builder):
            raise TypeError(
                f"stage_cost_batch: expected a callable (X, U, p) -> (1, T), got {type(builder).__name__}"
            )
        self.clear_stage_cost_batch()
        self._cache["stage_cost_batch"] = builder

    def clear_stage_cost_batch(self) -> None:
        """Back to the per-stage path: drop the trajectory cost and every Function built on it."""
        for k in (
            "stage_cost_batch", "derivative_functions", "derivative_calls", "lmap", "costs_call",
            "batch_functions", "shooting", "ilqr_iteration", "ilqr_forward_call", "ilqr_trial_call",
            "ilqr_data_call", "cost_function", "problem_functions",
            "content_key",
        ):  # fmt: skip
            self._cache.pop(k, None)

    @property
    def stage_cost_batch(self):
        """The whole-trajectory running-cost builder (None: per-stage ``Function.map``)."""
        return self._cache.get("stage_cost_batch")

    def _batch_expr(self, X, U, P):
        """(1, T') row of running costs of the columns of X (nx, T'), U (nu, T'), for T' >= 1."""
        row = self.stage_cost_batch(X, U, P)
        if not isinstance(row, ca.SX | ca.MX):
            row = type(X)(row)
        T = X.shape[1]
        if row.shape == (T, 1) and T > 1:
            row = row.T
        if row.shape != (1, T):
            raise ValueError(f"stage_cost_batch: expected a (1, {T}) row, got shape {row.shape}")
        return row

    def stage_cost_sum(self, X, U, P):
        """Symbolic ``sum_t l(X[:, t], U[:, t], P)`` (the trajectory path when there is one)."""
        if self.stage_cost_batch is not None:
            return ca.sum2(self._batch_expr(X, U, P))
        T = X.shape[1]
        return self.l.map("l_sum", "serial", T, [2], [0])(X, U, P)

    def _batch_functions(self):
        """(cost row Function, cost derivative Function) of the trajectory path, built once."""

        def make():
            x, u, p = self._dynamics_sym[:3]
            T, nx, nu = self.horizon, self.nx, self.nu
            nz = nx + nu
            Zs = type(x).sym("Z", nz, T)
            rowz = self._batch_expr(Zs[:nx, :], Zs[nx:, :], p)
            with blas.native():  # callbacks hide their structure from the sparsity analysis
                rown = self._batch_expr(Zs[:nx, :], Zs[nx:, :], p)
            rows, cols = ca.jacobian_sparsity(rown.T, Zs).get_triplet()
            if any(c // nz != r for r, c in zip(rows, cols, strict=True)):
                raise ValueError(
                    "stage_cost_batch: column t of the cost must depend on X[:, t], U[:, t] only"
                )
            total = ca.sum2(rowz)
            g = ca.gradient(total, Zs)  # (nz, T): per-stage gradients
            # Seed j is 1 on row j of every stage, structurally 0 elsewhere: a u direction then
            # never enters the part of the cost that depends on x only (the MI), and the nz
            # directions go in one forward sweep (one product per BLAS-backed mtimes).
            seeds = ca.horzcat(
                *[ca.DM(ca.Sparsity.triplet(nz, T, [j] * T, list(range(T))), 1.0) for j in range(nz)]
            )
            Hs = ca.jtimes(g, Zs, seeds)  # (nz, nz T), column j T + t = H_t[:, j]

            # to the stacked layout of the mapped Functions: block t at columns t c .. (t+1) c
            def blk(r0, r1, c0, c1):
                c = c1 - c0
                idx = [(c0 + j) * T + t for t in range(T) for j in range(c)]
                return Hs[r0:r1, idx]

            lrow = ca.Function("lbatch", [Zs, p], [rowz])
            lh = ca.Function(
                "lhess_batch",
                [Zs, p],
                [rowz, g[:nx, :], g[nx:, :], blk(0, nx, 0, nx), blk(nx, nz, nx, nz), blk(nx, nz, 0, nx)],
            )
            Xi, Ui = type(x).sym("X", nx, T), type(x).sym("U", nu, T)
            Zi = ca.vertcat(Xi, Ui)
            # inlined (always_inline): one Function per call, not a wrapper calling another
            # (each Function call copies its inputs, p included)
            lrow_xu = ca.Function("lbatch_xu", [Xi, Ui, p], lrow.call([Zi, p], True, False))
            lh_xu = ca.Function("lhess_batch_xu", [Xi, Ui, p], lh.call([Zi, p], True, False))
            return lrow_xu, lh_xu

        return self.cached_function("batch_functions", make)

    # ------------------------------------------------------------------ parameters
    def with_parameters(self, p_value) -> OCP:
        """A copy with new ``p`` values that shares this problem's Functions and solver caches."""
        new = object.__new__(OCP)
        new.__dict__.update(self.__dict__)
        new.p_value = _as_bound(p_value, self.np, "p_value", 0.0)
        if not np.all(np.isfinite(new.p_value)):
            raise ValueError("p_value: must be finite")
        new._p_dm = [None]
        return new

    @property
    def p_dm(self) -> ca.DM:
        """``p_value`` as a CasADi DM, converted once (on first use) per parameter value."""
        if self._p_dm[0] is None:
            self._p_dm[0] = ca.DM(self.p_value)
        return self._p_dm[0]

    def with_x0(self, x0) -> OCP:
        """A copy with another initial state, sharing Functions and caches."""
        new = object.__new__(OCP)
        new.__dict__.update(self.__dict__)
        new.x0 = _as_bound(x0, self.nx, "x0", 0.0)
        return new

    @property
    def symbols(self):
        """(x, u, p, dynamics, running_cost, terminal_cost) as given (for transcriptions)."""
        return self._sym

    def _build_costs(self, running_cost, terminal_cost) -> None:
        x, u, p, dynamics = self._dynamics_sym
        c = self._costs
        c["l"] = ca.Function("l", [x, u, p], [running_cost], ["x", "u", "p"], ["l"])
        c["h"] = ca.Function("h", [x, p], [terminal_cost], ["x", "p"], ["h"])
        c["sym"] = (x, u, p, dynamics, running_cost, terminal_cost)

    def _built_costs(self) -> dict:
        c = self._costs
        if "sym" not in c:
            x, u = self._dynamics_sym[:2]
            lc, tc = c["make"]()
            for nm, e in (("running_cost", lc), ("terminal_cost", tc)):
                if isinstance(e, ca.SX | ca.MX) and type(e) is not type(x):
                    raise TypeError(
                        f"{nm}: expected a {type(x).__name__} expression like x, got {type(e).__name__}"
                    )
            lc, tc = (e if isinstance(e, ca.SX | ca.MX) else type(x)(e) for e in (lc, tc))
            _check_costs(x, u, lc, tc)
            self._build_costs(lc, tc)
        return c

    @property
    def l(self) -> ca.Function:  # noqa: E743 (the paper's l)
        """``l(x, u, p)``, the running cost."""
        return self._built_costs()["l"]

    @property
    def h(self) -> ca.Function:
        """``h(x, p)``, the terminal cost."""
        return self._built_costs()["h"]

    @property
    def _sym(self):
        return self._built_costs()["sym"]

    # ------------------------------------------------------------------ numerics
    def check_inputs(self, us, name: str = "u_init") -> np.ndarray:
        """Validate an input trajectory: returns (T, nu) float array or raises ValueError."""
        try:
            arr = np.asarray(us, dtype=float)
        except (TypeError, ValueError):
            raise TypeError(
                f"{name}: expected a ({self.horizon}, {self.nu}) array of numbers, got {us!r:.60}"
            ) from None
        if arr.ndim == 1 and self.nu == 1 and arr.shape[0] == self.horizon:
            arr = arr[:, None]
        if arr.ndim == 1 and arr.shape == (self.nu,):
            arr = np.tile(arr, (self.horizon, 1))
        if arr.shape != (self.horizon, self.nu):
            raise ValueError(f"{name}: expected shape ({self.horizon}, {self.nu}), got {np.shape(us)}")
        return arr

    def rollout(self, us, x0=None) -> np.ndarray:
        """Open-loop simulation of the model: (T, nu) inputs -> (T+1, nx) states."""
        us = self.check_inputs(us, "us")
        x0 = self.x0 if x0 is None else _as_bound(x0, self.nx, "x0", 0.0)
        call = self.cached(
            "rollout_call", lambda: NumpyCall(self.cached_function("rollout", self._rollout_function))
        )
        X = call(x0, us, self.dynamics_p())[0]
        return np.vstack([x0, X.reshape(self.horizon, self.nx)])

    def dynamics_p_entries(self) -> list[int]:
        """Indices of the entries of p that the dynamics read (CasADi's sparsity analysis).

        For the info-energy OCP that is one or a few dynamics parameters out of ~1e5 belief
        factors: a Function of the dynamics alone is passed these, not p (a call with the whole
        p costs a copy of it)."""

        def make() -> list[int]:
            p, dyn = self._dynamics_sym[2], self._dynamics_sym[3]
            if isinstance(dyn, ca.MX) and not any(ca.is_equal(v, p) for v in ca.symvar(dyn)):
                return []  # p is not in the graph: no sparsity analysis over ~1e5 entries
            if isinstance(dyn, ca.MX) and self.np > MAPACCUM_MAX_P:
                # MX sparsity propagation (ms) instead of the SX expansion with one symbol per
                # entry of p (0.2 s for the arm's 1e5): structural as well, at worst a superset
                return sorted(set(ca.jacobian_sparsity(dyn, p).get_col()))
            return p_entries(self.f)

        return self.cached("dynamics_p_entries", make)

    def dynamics_p(self) -> np.ndarray:
        """The values of :meth:`dynamics_p_entries` in this problem's p."""
        return self.p_value[self.dynamics_p_entries()]

    def dynamics_step(self) -> ca.Function:
        """``f(x, u, p_f)`` with ``p_f = p[dynamics_p_entries()]``, expanded to SX when it can be
        (SX evaluation avoids MX's per-node overhead on the small models we roll out)."""

        def make() -> ca.Function:
            dep = self.dynamics_p_entries()
            x, u, pf = ca.MX.sym("x", self.nx), ca.MX.sym("u", self.nu), ca.MX.sym("p_f", len(dep))
            pfull = ca.MX(self.np, 1)
            if dep:
                pfull[dep] = pf
            step = ca.Function("f_step", [x, u, pf], [self.f(x, u, pfull)], ["x", "u", "p_f"], ["xnext"])
            try:
                return step.expand()
            except RuntimeError:
                return step

        return self.cached("dynamics_step", make)

    def _rollout_function(self) -> ca.Function:
        """``(x0 (nx,), U (nu, T), p_f) -> X[1..T] (nx, T)``: one C-level loop (``mapaccum``)."""
        T, nf = self.horizon, len(self.dynamics_p_entries())
        X0, U, Pf = ca.MX.sym("x0", self.nx), ca.MX.sym("U", self.nu, T), ca.MX.sym("p_f", nf)
        step = self.dynamics_step()
        if nf <= MAPACCUM_MAX_P:
            X = step.mapaccum("rollout_acc", T)(X0, U, ca.repmat(Pf, 1, T))
        else:
            # mapaccum would copy p_f once per step; the unrolled graph shares it.
            xc, xl = X0, []
            for t in range(T):
                xc = step(xc, U[:, t], Pf)
                xl.append(xc)
            X = ca.horzcat(*xl)
        return ca.Function("rollout", [X0, U, Pf], [X])

    def costs(self, xs, us) -> np.ndarray:
        """Per-stage costs (T+1,): l(x_t, u_t) for t < T, then h(x_T)."""
        T = self.horizon
        if self.stage_cost_batch is not None:
            L = self._batch_functions()[0]
        else:
            L = self.cached("lmap", lambda: map_shared_p(self.l, T, 2))
        call = self.cached("costs_call", lambda: (NumpyCall(L), NumpyCall(self.h)))
        xs, us = np.asarray(xs, dtype=float), np.asarray(us, dtype=float)
        lt = call[0](xs[:T], us, self.p_value)[0].reshape(-1)
        return np.append(lt, float(call[1](xs[T], self.p_value)[0][0]))

    def cost_function(self) -> ca.Function:
        """``J(X (nx, T+1), U (nu, T), p)`` as one Function (the trajectory path when there is
        one), for solvers that fuse it into their rollouts."""
        return self.cached("cost_function", lambda: self._problem_functions()[3])

    def _make_cost_function(self) -> ca.Function:
        T = self.horizon
        if self.stage_cost_batch is not None:
            L = self._batch_functions()[0]
        else:
            L = self.cached("lmap", lambda: map_shared_p(self.l, T, 2))
        X, U, P = ca.MX.sym("X", self.nx, T + 1), ca.MX.sym("U", self.nu, T), ca.MX.sym("p", self.np)
        # h inlined: a nested Function with callbacks could not be externalised (serialised)
        hT = self.h.call([X[:, T], P], True, False)[0]
        return ca.Function("J", [X, U, P], [ca.sum2(L(X[:, :T], U, P)) + hT])

    def cost(self, xs, us) -> float:
        """J = h(x_T) + sum_t l(x_t, u_t)."""
        return float(np.sum(self.costs(xs, us)))

    def violation(self, xs, us) -> float:
        """Max violation of the input bounds and of the state bounds on x_1..x_T (>= 0)."""
        xs, us = np.asarray(xs), np.asarray(us)
        with np.errstate(invalid="ignore"):
            v = (
                float(np.max(np.maximum(self.u_min - us, us - self.u_max))),
                float(np.max(np.maximum(self.x_min - xs[1:], xs[1:] - self.x_max))),
            )
        # NaN entries are ignored (as nanmax would; a Python max costs less than nanmax)
        return max([0.0, *(c for c in v if c == c)])

    def content_key(self) -> str | None:
        """A hash of what this problem's built Functions depend on: one Function of the dynamics,
        running and terminal costs (and the trajectory cost row when there is one; one Function,
        so that the constants they share are serialised once) in CasADi's binary serialisation,
        T, the casadi version; None when they do not serialise. A Python callback serialises by its name, so
        :mod:`infoctl.blas` products (a pure function of their shape, which the name holds)
        key correctly; other callbacks' Functions are never stored (see
        :func:`infoctl.function_cache.persistent`)."""

        def make():
            if self._content is not None:
                return content_hash("content key 3 (given by the builder)", self._content, self.horizon)
            x, u, p, dyn, lc, tc = self._sym
            outs = [dyn, lc, tc]
            if self.stage_cost_batch is not None:
                Zs = type(x).sym("Z", self.nx + self.nu, self.horizon)
                outs.append(self._batch_expr(Zs[: self.nx, :], Zs[self.nx :, :], p))
                ins = [x, u, p, Zs]
            else:
                ins = [x, u, p]
            try:
                data = function_bytes(ca.Function("content_key", ins, outs))
            except RuntimeError:
                return None
            return content_hash("content key 2 (binary)", data, self.horizon)

        return self.cached("content_key", make)

    def cached_function(self, key: str, make):
        """:meth:`cached` for a Function (or tuple of them) that is also cached across processes
        (:func:`infoctl.function_cache.persistent`, keyed by :meth:`content_key` and ``key``)."""

        def build():
            ck = self.content_key()
            if ck is None:
                return make()
            if cache_enabled():
                # the BLAS library the external products load is part of what an entry depends on,
                # and so is the code that builds it (this module, the product rewrite, the maker's)
                maker = getattr(getattr(make, "__code__", None), "co_filename", "")
                code = source_digest(("ocp.py", "blas_external.py", "function_cache.py", maker))
                key_ = content_hash(ck, key, blas_identity(), code)
                # native: a large entry loads as a compiled library (OCP(compile=True) has its own)
                value = persistent(
                    key_, lambda: serialisable(make()), files=libraries, native=not self.compile
                )
            else:
                value = make()
            fns = [value] if isinstance(value, ca.Function) else list(value)
            if not self.compile or any(libraries(f.serialize()) for f in fns):
                return value  # (external products are loaded, not code-generated)
            if isinstance(value, ca.Function):
                return compiled(lambda: value, content_hash(ck, key, "c"))
            return tuple(compiled(lambda f=f: f, content_hash(ck, key, "c", i)) for i, f in enumerate(value))

        return self.cached(key, build)

    def cached(self, key: str, make):
        """``make()``, built once per problem and shared by its :meth:`with_parameters` and
        :meth:`with_x0` copies (the solvers keep their compiled Functions here)."""
        if key not in self._cache:
            self._cache[key] = make()
        return self._cache[key]

    def derivative_functions(self):
        """CasADi Functions over the whole trajectory (built once per problem).

        ``dyn_jac(X, U, p) -> (fx, fu)`` with X (nx, T), U (nu, T): fx (nx, nx*T), fu (nx, nu*T);
        ``cost_hess(X, U, p) -> (l, lx, lu, lxx, luu, lux)`` stacked the same way;
        ``term_hess(x, p) -> (h, hx, hxx)``.
        """
        return self.cached("derivative_functions", lambda: self._problem_functions()[:3])

    def _make_derivative_functions(self):
        x, u, p, dyn, lc, tc = self._sym
        fx, fu = ca.jacobian(dyn, x), ca.jacobian(dyn, u)
        nx = self.nx
        fj = ca.Function("fjac", [x, u, p], [fx, fu])
        if self.stage_cost_batch is None:
            z = ca.vertcat(x, u)
            H, g = _hessian(lc, z)
            lh = ca.Function(
                "lhess",
                [x, u, p],
                [lc, g[:nx], g[nx:], H[:nx, :nx], H[nx:, nx:], H[nx:, :nx]],
            )
        Hh, gh = _hessian(tc, x)
        th = ca.Function("thess", [x, p], [tc, gh, Hh])
        T = self.horizon
        if self.stage_cost_batch is not None:
            return map_used_p(fj, T), self._batch_functions()[1], th
        return map_used_p(fj, T), map_shared_p(lh, T, 2), th

    def _problem_functions(self):
        """(dyn_jac, cost_hess, term_hess, J): :meth:`derivative_functions` and
        :meth:`cost_function` built, and cached across processes, as one entry, so that what
        they share (the parameter's dense sparsity pattern, the patterns of its blocks, the
        constants) is stored and deserialised once; asked for by either, it builds both."""
        return self.cached_function(
            "problem_functions", lambda: (*self._make_derivative_functions(), self._make_cost_function())
        )

    def derivative_calls(self) -> tuple[NumpyCall, NumpyCall, NumpyCall]:
        """:meth:`derivative_functions` called on numpy arrays without conversion."""
        return self.cached(
            "derivative_calls", lambda: tuple(NumpyCall(f) for f in self.derivative_functions())
        )

    def derivatives(self, xs, us) -> Derivatives:
        """All derivatives along (xs (T+1, nx), us (T, nu)), by the mapped Functions."""
        fj, lh, th = self.derivative_calls()
        T, nx, nu = self.horizon, self.nx, self.nu
        xs, us = np.asarray(xs, dtype=float), np.asarray(us, dtype=float)
        # numpy (T, n) C-order is the CasADi (n, T) column-major layout: no transposes
        fx, fu = fj(xs[:T], us, self.p_value)
        out = lh(xs[:T], us, self.p_value)
        h, hx, hxx = th(xs[T], self.p_value)

        def stack(a, r, c):  # CasADi (r, c*T) as numpy (c*T, r) -> (T, r, c)
            return a.reshape(T, c, r).transpose(0, 2, 1)

        return Derivatives(
            fx=stack(fx, nx, nx),
            fu=stack(fu, nx, nu),
            l=out[0].reshape(-1),
            lx=out[1].reshape(T, nx),
            lu=out[2].reshape(T, nu),
            lxx=stack(out[3], nx, nx),
            luu=stack(out[4], nu, nu),
            lux=stack(out[5], nu, nx),
            h=float(h.reshape(-1)[0]),
            hx=hx.reshape(nx),
            hxx=hxx.reshape(nx, nx).T,
        )
