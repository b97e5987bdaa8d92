"""Direct multiple shooting of an :class:`~infoctl.ocp.OCP`, solved by IPOPT through CasADi.

Notation (as in :mod:`infoctl.ocp`): state ``x`` (nx,), input ``u`` (nu,), parameters ``p``
(np,), horizon ``T``; a trajectory is ``xs`` (T+1, nx), ``us`` (T, nu).

Transcription. The decision vector is ordered stage by stage,
``w = [x_0; u_0; x_1; u_1; ...; x_{T-1}; u_{T-1}; x_T]`` (:func:`stage_layout`), and so are the
constraints (gap t follows gap t-1): the order fatrop's structure detection needs, used for
IPOPT as well (the same NLP, one transcription for both NLP solvers). The NLP is::

    min_w   h(x_T, p) + sum_{t<T} l(x_t, u_t, p)
    s.t.    x_{t+1} - f(x_t, u_t, p) = 0            t = 0..T-1   (the "gaps", g (nx*T,))
            x_0 = ocp.x0                            (equal variable bounds)
            x_min <= x_t <= x_max                   t = 1..T     (variable bounds)
            u_min <= u_t <= u_max                   t = 0..T-1   (variable bounds)

All time steps are evaluated by ``Function.map`` (no Python loop over symbolic calls). ``p`` is
the NLP parameter of ``casadi.nlpsol``, and ``x0`` and the bounds enter only through the variable
bounds, so one solver object serves every :meth:`OCP.with_parameters` / :meth:`OCP.with_x0` copy
of a problem: it is built once per set of options and cached in ``ocp.cached("shooting", ...)``.

Without expansion (MX models with big parameters, e.g. the GP belief factors) the objective is
the OCP's trajectory-level cost row when it has one (``OCP.stage_cost_batch``: matrix-matrix
products over all t) and the exact Hessian of the Lagrangian is supplied to ``nlpsol``
(``hess_lag``), assembled from the per-stage blocks the OCP's derivative Functions compute (the
cost is separable in t and each gap is linear in x_{t+1}, so the Hessian is block-diagonal in the
stages). CasADi's own exact Hessian of that graph took minutes and gigabytes to build for
Experiment 1 (T = 100, ~2e5 parameters); the assembled one takes about a second.

Feedback gains ``K`` (T, nu, nx) are those of the LQR of the linearisation about the returned
optimum, from :func:`infoctl.solvers.lqr.backward_pass` (the same box-clamped backward pass iLQR uses:
rows of inputs that sit on a bound are zero), so both solvers' policies mean the same thing.
"""

from __future__ import annotations

import time
from typing import Any

import casadi as ca
import numpy as np

from infoctl.numpy_call import NumpyCall
from infoctl.ocp import OCP, Derivatives, Solution, map_used_p
from infoctl.solvers.lqr import backward_pass
from infoctl.solvers.options import HESSIANS, FatropOptions, IpoptOptions

__all__ = [
    "solve_ipopt",
    "solve_fatrop",
    "IpoptOptions",
    "FatropOptions",
    "IPOPT_STATUS",
    "FATROP_STATUS",
    "map_status",
    "EXPAND_MAX_PARAMS",
    "stage_layout",
]

#: IPOPT return status (``solver.stats()["return_status"]``) -> our status (``infoctl.ocp.STATUSES``).
#: Any string not listed here (including CasADi errors) maps to ``"failed"``.
IPOPT_STATUS: dict[str, str] = {
    "Solve_Succeeded": "converged",
    "Solved_To_Acceptable_Level": "converged",
    "Maximum_Iterations_Exceeded": "max_iterations",
    "Maximum_CpuTime_Exceeded": "max_iterations",
    "Maximum_WallTime_Exceeded": "max_iterations",
    "Infeasible_Problem_Detected": "infeasible",
    "Diverging_Iterates": "diverged",
    # Restoration_Failed is not a certificate of infeasibility (IPOPT reaches it just as often on
    # badly scaled or numerically stuck feasible problems), so it is a failure, not "infeasible".
    "Restoration_Failed": "failed",
    "Search_Direction_Becomes_Too_Small": "failed",
    "User_Requested_Stop": "failed",
    "Feasible_Point_Found": "failed",
    "Error_In_Step_Computation": "failed",
    "Not_Enough_Degrees_Of_Freedom": "failed",
    "Invalid_Problem_Definition": "failed",
    "Invalid_Option": "failed",
    "Invalid_Number_Detected": "failed",
    "Unrecoverable_Exception": "failed",
    "NonIpopt_Exception_Thrown": "failed",
    "Insufficient_Memory": "failed",
    "Internal_Error": "failed",
}

#: ``expand=None`` expands an MX model only up to this many parameters (see :func:`solve_ipopt`).
EXPAND_MAX_PARAMS = 10_000


def map_status(return_status: str) -> str:
    """Our status for an IPOPT ``return_status`` string (unknown strings -> ``"failed"``)."""
    return IPOPT_STATUS.get(return_status, "failed")


class _LastIterate(ca.Callback):
    """IPOPT iteration callback that remembers the last iterate ``w`` and objective.

    ``nlpsol`` returns the last iterate for every IPOPT return status, but not when CasADi raises;
    this copy is what :func:`solve_ipopt` returns then ("never raise, return the last iterate").
    """

    def __init__(self, nw: int, ng: int, npar: int) -> None:
        ca.Callback.__init__(self)
        self.nw, self.ng, self.npar = nw, ng, npar
        self.reset()
        self.construct("last_iterate", {})

    def reset(self) -> None:
        self.w: np.ndarray | None = None
        self.objs: list[float] = []

    def get_n_in(self) -> int:
        return ca.nlpsol_n_out()

    def get_n_out(self) -> int:
        return 1

    def get_name_in(self, i: int) -> str:
        return ca.nlpsol_out(i)

    def get_name_out(self, i: int) -> str:
        return "ret"

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        n = ca.nlpsol_out(i)
        size = {"f": 1, "x": self.nw, "lam_x": self.nw, "g": self.ng, "lam_g": self.ng, "lam_p": self.npar}
        return ca.Sparsity.dense(size.get(n, 0), 1)

    def eval(self, arg):
        self.w = np.array(arg[0], dtype=float).reshape(-1)
        self.objs.append(float(arg[1]))
        return [0]


def _options_key(**opts) -> tuple:
    """A hashable key of the options that are baked into the nlpsol object."""
    extra = opts.pop("ipopt_options") or {}
    return tuple(sorted(opts.items())) + (("ipopt_options", tuple(sorted(extra.items()))),)


def _build(ocp: OCP, key: tuple, opts: dict[str, Any]) -> dict[str, Any]:
    """Build the transcription and its nlpsol object (once per problem and option set).

    Returns a dict with ``solver``, ``callback``, ``gaps`` (numeric Function of the gaps, for the
    reported constraint violation), ``expanded`` (whether the SX expansion succeeded) and
    ``expand_error`` (why not, if it was requested and failed).
    """
    T, nx, nu, npar = ocp.horizon, ocp.nx, ocp.nu, ocp.np
    Z, xT = ca.MX.sym("Z", nx + nu, T), ca.MX.sym("xT", nx)
    X, U = ca.horzcat(Z[:nx, :], xT), Z[nx:, :]
    P = ca.MX.sym("p", npar)
    w = ca.vertcat(ca.vec(Z), xT)
    F = _dynamics_map(ocp)
    gaps = ca.vec(X[:, 1:] - F(X[:, :T], U, P))

    def nlp_stage():
        # Input 2 (p) is shared by all time steps (reduce_in) rather than repeated T times; the
        # running cost is summed inside the map (reduce_out). Built only to be expanded: mapping
        # an MX l with a ~2e5-entry p alone takes seconds.
        L = ocp.l.map("l_sum", "serial", T, [2], [0])
        return {"x": w, "p": P, "f": L(X[:, :T], U, P) + ocp.h(X[:, T], P), "g": gaps}

    # Without expansion: the objective from the trajectory-level cost row (matrix-matrix
    # products) and the exact Hessian of the Lagrangian assembled from per-stage blocks.
    # ... and the gaps as one SX Function of w and the few entries of p the dynamics read
    gaps_mx = _sx_gaps(ocp, w, P, gaps)
    nlp_traj = {"x": w, "p": P, "f": ocp.stage_cost_sum(X[:, :T], U, P) + ocp.h(X[:, T], P), "g": gaps_mx}

    callback = _LastIterate(w.numel(), gaps.numel(), npar)
    verbose = opts["verbose"]
    plugin = opts.get("plugin", "ipopt")
    base: dict[str, Any] = {
        "print_time": bool(verbose),
        # NaN warnings of the function evaluations go to stderr; the status reports them instead.
        "show_eval_warnings": bool(verbose),
        "iteration_callback": callback,
        # lam_p would be the gradient of the Lagrangian in p (the ~2e5 belief factors): a
        # function CasADi would build and evaluate for an output nobody reads.
        "calc_lam_p": False,
    }
    if plugin == "fatrop":
        base.update(
            {
                # the stage structure (nx, nu per stage) from the stage-wise order of w and g
                "structure_detection": "auto",
                "equality": [True] * int(gaps.numel()),
                "fatrop.print_level": 10 if verbose else 0,
                "fatrop.max_iter": int(opts["max_iter"]),
                "fatrop.tol": float(opts["tol"]),
            }
        )
        if opts["warm"]:
            # casadi's fatrop interface passes the primal start only (lam_x0, lam_g0 are not
            # read), and from mu_init = 0.1 the barrier pushes a converged plan away again (on the
            # arm to another local minimum): the same small barrier and bound push as IPOPT's
            # warm start, so that a plan at a minimum stays there
            base.update({"fatrop.mu_init": 1e-6, "fatrop.bound_push": 1e-9})
        prefix = "fatrop"
    else:
        base.update(
            {
                "ipopt.print_level": 5 if verbose else 0,
                "ipopt.sb": "yes",
                "ipopt.max_iter": int(opts["max_iter"]),
                "ipopt.tol": float(opts["tol"]),
                "ipopt.hessian_approximation": HESSIANS[opts["hessian"]],
                # IPOPT relaxes the bounds by bound_relax_factor * max(1, |bound|) (default 1e-8);
                # a smaller relaxation keeps the returned inputs within 1e-8 of their bounds (they
                # are clipped as well). It is not 0 because x_0 may sit on a state bound with the
                # dynamics then forcing x_1 onto it too: an exactly empty interior would stall the
                # barrier method.
                "ipopt.bound_relax_factor": float(opts["bound_relax_factor"]),
                "ipopt.honor_original_bounds": "yes",
            }
        )
        prefix = "ipopt"
        if opts["warm"]:
            # Multipliers are used only when IPOPT is told to; small pushes keep the warm start
            # from being pushed away from the bounds it came from.
            base.update(
                {
                    "ipopt.warm_start_init_point": "yes",
                    "ipopt.warm_start_bound_push": 1e-9,
                    "ipopt.warm_start_slack_bound_push": 1e-9,
                    "ipopt.warm_start_mult_bound_push": 1e-9,
                    "ipopt.mu_init": 1e-6,
                }
            )
    for k, v in (opts["ipopt_options"] or {}).items():
        base[k if "." in k else f"{prefix}.{k}"] = v

    expanded, expand_error = False, ""
    solver = None
    fatrop_callbacks: dict = {}
    if opts["expand"]:
        try:
            solver = ca.nlpsol(f"{ocp.name}_ms", plugin, nlp_stage(), {**base, "expand": True})
            expanded = True
        except RuntimeError as e:  # MX nodes without an SX form (e.g. linear solves) do not expand
            expand_error = str(e).strip().splitlines()[-1]
    if solver is None and plugin == "fatrop":
        # fatrop takes no assembled Hessian (nlpsol's hess_lag), and CasADi's own Hessian of an
        # MX graph with big parameters is the build of minutes the assembled one avoids: the
        # cost enters as a callback whose jacobians are the OCP's gradient and stage Hessians.
        j_cb, fatrop_callbacks = _cost_callbacks(ocp)
        nlp_cb = {"x": w, "p": P, "f": j_cb(w), "g": gaps_mx}
        solver = ca.nlpsol(f"{ocp.name}_ms", plugin, nlp_cb, {**base, "expand": False})
    if solver is None:
        extra: dict[str, Any] = {"expand": False}
        if opts["hessian"] == "exact":
            extra["hess_lag"] = _hess_lag(ocp, F)
        solver = ca.nlpsol(f"{ocp.name}_ms", plugin, nlp_traj, {**base, **extra})

    Xn, Un, Pn = ca.MX.sym("X", nx, T + 1), ca.MX.sym("U", nu, T), ca.MX.sym("p", npar)
    gap_fun = ca.Function("gaps", [Xn, Un, Pn], [Xn[:, 1:] - F(Xn[:, :T], Un, Pn)])
    return {
        "key": key,
        "solver": solver,
        "callback": callback,
        "gaps": gap_fun,
        "expanded": expanded,
        "expand_error": expand_error,
        "fatrop_callbacks": fatrop_callbacks,
    }


def _sx_gaps(ocp: OCP, w: ca.MX, P: ca.MX, gaps: ca.MX) -> ca.MX:
    """The gaps ``x_{t+1} - f(x_t, u_t)`` of the stage-wise ``w`` as a call of one SX Function
    of ``(w, p[dynamics_p_entries])``, so that CasADi's jacobian and Hessian of the constraints
    are SX Functions of few inputs (one evaluation each per iteration) rather than MX graphs over
    the map; ``gaps`` (the MX map's) where the dynamics do not expand."""
    T, nx, nu = ocp.horizon, ocp.nx, ocp.nu
    nz = nx + nu
    step = ocp.dynamics_step()
    if not step.is_a("SXFunction"):
        return gaps
    dep = ocp.dynamics_p_entries()
    ws, pf = ca.SX.sym("w", w.numel()), ca.SX.sym("p_f", len(dep))
    Z = ca.reshape(ws[: nz * T], nz, T)
    X = ca.horzcat(Z[:nx, :], ws[nz * T :])
    nxt = step.map("f_gaps", "serial", T, [2], [])(X[:, :T], Z[nx:, :], pf)
    gaps = ca.Function("gaps_sx", [ws, pf], [ca.vec(X[:, 1:] - nxt)])
    return gaps(w, P[dep] if dep else ca.MX(0, 1))


def _dynamics_map(ocp: OCP) -> ca.Function:
    """``F(X (nx, T), U (nu, T), p) -> (nx, T)`` next states, built once per problem. The
    dynamics read few entries of p (the arm: one of ~2e5), and the map is passed only those:
    a map with the whole p shared takes seconds to build for the belief factors."""
    return ocp.cached("shooting_fmap", lambda: map_used_p(ocp.f, ocp.horizon))


def _hess_lag(ocp: OCP, F: ca.Function) -> ca.Function:
    """The exact Hessian of the Lagrangian ``lam_f J + lam_g^T g`` of the transcription, as
    ``nlpsol``'s ``hess_lag``: ``(x = w, p, lam_f, lam_g) -> upper triangle (nw, nw)`` (IPOPT's
    interface asserts ``is_triu``).

    The cost is separable over t and the gaps ``x_{t+1} - f(x_t, u_t)`` are linear in
    ``x_{t+1}``, so the Hessian is block-diagonal in the stages: block t on (x_t, u_t) is
    ``lam_f d2 l_t - sum_i lam_g[t, i] d2 f_i(x_t, u_t)``, and x_T gets ``lam_f d2 h``. The cost
    blocks come from the OCP's trajectory derivative Function (``ocp.derivative_functions``,
    the same lxx, luu, lux as iLQR's), the dynamics blocks from a map over t of the Hessian of
    ``lam^T f`` (few parameters: only the entries of p the dynamics read are passed). CasADi's
    own Hessian of the whole Lagrangian (colouring over the ~2e5-parameter graph) is avoided.
    """
    T, nx, nu = ocp.horizon, ocp.nx, ocp.nu
    nz, nw = nx + nu, nx * (T + 1) + nu * T
    xs, us, ps = ocp.symbols[:3]
    Sym = type(xs)
    # Second derivatives of -lam^T f (the gap is x_{t+1} - f) w.r.t. z = (x, u) at one stage,
    # with lam passed next to u so that the map of (x, [u; lam], p) can drop the unused p.
    z, lam = Sym.sym("z", nz), Sym.sym("lam", nx)
    fz = ocp.f(z[:nx], z[nx:], ps)
    Hd, _ = ca.hessian(-ca.dot(lam, fz), z)
    xa, ula = Sym.sym("x", nx), Sym.sym("ul", nu + nx)
    Hd = ca.Function("dyn_hess_z", [z, lam, ps], [Hd])(ca.vertcat(xa, ula[:nu]), ula[nu:], ps)
    dh = ca.Function("dyn_hess", [xa, ula, ps], [Hd[:nx, :nx], Hd[nx:, nx:], Hd[nx:, :nx]])
    DH = map_used_p(dh, T)
    _, cost_hess, term_hess = ocp.derivative_functions()

    W, P = ca.MX.sym("w", nw), ca.MX.sym("p", ocp.np)
    lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", nx * T)
    Zw = ca.reshape(W[: nz * T], nz, T)
    X, U = ca.horzcat(Zw[:nx, :], W[nz * T :]), Zw[nx:, :]
    Lg = ca.reshape(lam_g, nx, T)
    c = cost_hess(X[:, :T], U, P)  # l, lx, lu, lxx (nx, nx T), luu (nu, nu T), lux (nu, nx T)
    d = DH(X[:, :T], ca.vertcat(U, Lg), P)
    hxx = term_hess(X[:, T], P)[2]
    vals = ca.vertcat(
        ca.vec(lam_f * c[3] + d[0]),
        ca.vec(lam_f * c[4] + d[1]),
        ca.vec(lam_f * c[5] + d[2]),
        ca.vec(lam_f * hxx),
    )
    rows, cols, src = _hess_pattern(T, nx, nu)
    sp = ca.Sparsity.triplet(nw, nw, rows.tolist(), cols.tolist())
    return ca.Function(
        "hess_lag",
        [W, P, lam_f, lam_g],
        [ca.MX(sp, vals[src.tolist()])],
        ["x", "p", "lam_f", "lam_g"],
        ["hess_gamma_x_x"],
    )


def _hess_pattern(T: int, nx: int, nu: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Upper-triangle entries (row, col in w) of the stage blocks, in column-major order, and
    where each one sits in ``vals = [vec(Hxx); vec(Huu); vec(Hux); vec(Hxx_T)]`` of
    :func:`_hess_lag` (Hxx (nx, nx T), Huu (nu, nu T), Hux (nu, nx T) stacked by t)."""
    nz = nx + nu  # x_t at w[t nz:], u_t at w[t nz + nx:] (stage_layout)
    r, c, s = [], [], []
    o_uu, o_ux = nx * nx * T, nx * nx * T + nu * nu * T
    o_T = o_ux + nu * nx * T
    for t in range(T):
        for j in range(nx):
            for i in range(j + 1):  # xx: (i, t nx + j) of Hxx
                r.append(t * nz + i), c.append(t * nz + j), s.append((t * nx + j) * nx + i)
        for j in range(nu):
            for i in range(nx):  # x_t, u_t: (j, t nx + i) of Hux = d2 / du_j dx_i
                r.append(t * nz + i), c.append(t * nz + nx + j), s.append(o_ux + (t * nx + i) * nu + j)
            for i in range(j + 1):  # uu: (i, t nu + j) of Huu
                r.append(t * nz + nx + i), c.append(t * nz + nx + j), s.append(o_uu + (t * nu + j) * nu + i)
    for j in range(nx):
        for i in range(j + 1):
            r.append(T * nz + i), c.append(T * nz + j), s.append(o_T + j * nx + i)
    rows, cols, src = np.array(r), np.array(c), np.array(s)
    order = np.lexsort((rows, cols))  # column-major: the nonzero order of a CasADi Sparsity
    return rows[order], cols[order], src[order]


def stage_layout(T: int, nx: int, nu: int) -> tuple[np.ndarray, np.ndarray]:
    """Where the states and inputs sit in the stage-wise decision vector
    ``w = [x_0; u_0; ...; x_{T-1}; u_{T-1}; x_T]``: index arrays ix (T+1, nx) and iu (T, nu),
    ``w[ix] = xs``, ``w[iu] = us``."""
    nz = nx + nu
    ix = np.vstack([np.arange(T)[:, None] * nz + np.arange(nx), T * nz + np.arange(nx)[None, :]])
    iu = np.arange(T)[:, None] * nz + nx + np.arange(nu)
    return ix, iu


def _initial_guess(ocp: OCP, u_init, x_init) -> tuple[np.ndarray, np.ndarray]:
    """(xs (T+1, nx), us (T, nu)) from whichever of u_init / x_init is given (validated).

    Inputs are clipped to the bounds (missing ones are zeros, clipped); missing states are the
    model's rollout of the inputs. ``xs[0]`` is always ``ocp.x0`` (it is fixed in the NLP).
    """
    T, nx = ocp.horizon, ocp.nx
    if u_init is None:
        us = np.clip(np.zeros((T, ocp.nu)), ocp.u_min, ocp.u_max)
    else:
        # IPOPT would move the guess into the bounds anyway; clipping first keeps the rolled-out
        # states consistent with the inputs it starts from (a gap-free initial trajectory).
        us = np.clip(ocp.check_inputs(u_init, "u_init"), ocp.u_min, ocp.u_max)
    if x_init is None:
        with np.errstate(invalid="ignore"):
            xs = ocp.rollout(us)
    else:
        xs = np.array(x_init, dtype=float)
        if xs.shape != (T + 1, nx):
            raise ValueError(f"x_init: expected shape ({T + 1}, {nx}), got {np.shape(x_init)}")
        xs[0] = ocp.x0
    return xs, us


def _check_guess(ocp: OCP, xs: np.ndarray, us: np.ndarray, keep: dict | None = None) -> str:
    """'' if f, l, h and their derivatives are finite at the guess, else what is not (and where).
    ``keep``: a dict that receives the derivatives at the guess (``keep["d"]``)."""
    T = ocp.horizon
    for name, arr in (("u_init", us), ("x_init", xs)):
        bad = np.argwhere(~np.isfinite(arr))
        if bad.size:
            return f"initial guess: {name} is not finite at t={int(bad[0, 0])} (NaN or Inf)"
    F = _dynamics_map(ocp)
    with np.errstate(all="ignore"):
        fx = np.asarray(F(xs[:T].T, us.T, ocp.p_dm)).T
        # the derivative Functions give the stage costs too (l, h): no separate cost evaluation
        d = ocp.derivatives(xs, us)
    bad = np.argwhere(~np.isfinite(fx))
    if bad.size:
        return f"initial guess: dynamics f(x_t, u_t) is not finite at t={int(bad[0, 0])}"
    bad = np.nonzero(~np.isfinite(d.l))[0]
    if bad.size:
        return f"initial guess: running cost l(x_t, u_t) is not finite at t={int(bad[0])}"
    if not np.isfinite(d.h):
        return "initial guess: terminal cost h(x_T) is not finite"
    # sqrt or norm at 0 give finite values but NaN derivatives: IPOPT would stop at once with
    # Invalid_Number_Detected, so name the culprit here instead.
    if keep is not None:
        keep["d"] = d
    for name in ("fx", "fu", "lx", "lu", "lxx", "luu", "lux", "hx", "hxx"):
        arr = np.asarray(getattr(d, name))
        if not np.all(np.isfinite(arr)):
            where = "" if name[0] == "h" else f" at t={int(np.argwhere(~np.isfinite(arr))[0, 0])}"
            return f"initial guess: derivative {name} is not finite{where}"
    return ""


def _gains(
    ocp: OCP, xs: np.ndarray, us: np.ndarray, d: Derivatives | None = None
) -> tuple[np.ndarray, dict[str, Any]]:
    """K (T, nu, nx) of the box-clamped LQR about (xs, us), by iLQR's own backward pass.

    At a strict local optimum ``Quu`` is positive definite on the free inputs and ``reg = 0``
    works; otherwise (a saddle or a poorly converged iterate) the smallest of a few
    regularisations that succeeds is used and reported, and if none does, K is zero. ``d``: the
    derivatives at (xs, us) when the caller has them.
    """
    d = ocp.derivatives(xs, us) if d is None else d
    for reg in (0.0, 1e-8, 1e-6, 1e-4, 1e-2, 1.0):
        out = backward_pass(d, us, ocp.u_min, ocp.u_max, reg=reg)
        if out is not None:
            return np.asarray(out[1], dtype=float).reshape(ocp.horizon, ocp.nu, ocp.nx), {"gain_reg": reg}
    return np.zeros((ocp.horizon, ocp.nu, ocp.nx)), {"gain_reg": None, "gain_error": "backward pass failed"}


def solve_ipopt(
    ocp: OCP,
    u_init=None,
    x_init=None,
    *,
    warm_start: Solution | None = None,
    options: IpoptOptions | None = None,
    **kw,
) -> Solution:
    """Solve ``ocp`` by direct multiple shooting with IPOPT (see the module docstring).

    Args:
        ocp: the problem; its ``p_value``, ``x0`` and bounds are read at every call, everything
            else is compiled once into a cached solver (``ocp.cached("shooting", ...)``).
        u_init: (T, nu) initial inputs (also (nu,), or (T,) when nu = 1), clipped to the bounds.
            None: zeros clipped to the bounds.
        x_init: (T+1, nx) initial states; ``x_init[0]`` is replaced by ``ocp.x0``. None: the
            model's rollout of the (clipped) ``u_init``.
        hessian: ``"exact"`` (default) or ``"limited-memory"`` (IPOPT's L-BFGS; cheaper per
            iteration when the exact Hessian of the model is expensive, e.g. a big GP).
        expand: expand the NLP's MX graph into SX (``nlpsol``'s ``expand``). None (default,
            "auto"): expand SX models always (their Functions are SX already, the expansion only
            inlines the map) and MX models with at most ``EXPAND_MAX_PARAMS`` parameters and no
            whole-trajectory cost (``OCP.stage_cost_batch``: the info-energy cost, whose GP
            products expand into a graph that is slower to build and to evaluate). A
            bigger ``p`` means big matrix parameters (the GP belief factors), where every
            matrix product would become one SX node per scalar operation, replicated over the
            T steps of the map: build time and memory grow like T n^2 while the evaluation gains
            little over MX's dense products (docs/method.md has the measurements). True: always try (worth it when one problem
            is replanned many times and its build fits in memory);
            False: never. MX nodes without an SX form (linear solves, ``inv``, external
            Functions) make the expansion fail; the solver is then built from MX
            (``info["expanded"]`` False, ``info["expand_error"]`` says why).
        max_iter, tol: IPOPT's ``max_iter`` and ``tol``.
        verbose: IPOPT's iteration log (print_level 5) and CasADi's timings/warnings.
        bound_relax_factor: IPOPT's bound relaxation (default 1e-10, so inputs end within 1e-8
            of their bounds before the final clip).
        warm_start: a previous :class:`Solution` of this problem (same T, nx, nu) whose IPOPT
            multipliers ``info["lam_x"]``, ``info["lam_g"]`` start this solve (IPOPT's
            ``warm_start_init_point``). Give its trajectory as ``u_init``/``x_init`` as well.
        ipopt_options: further IPOPT options (``{"mu_strategy": "adaptive"}``; keys without a
            dot get the ``ipopt.`` prefix).

    Returns:
        :class:`Solution` with ``solver="ipopt"``, ``x`` (T+1, nx), ``u`` (T, nu) clipped to the
        input bounds, ``K`` (T, nu, nx), ``cost = ocp.cost(x, u)``, ``cost_history`` (IPOPT's
        objective at every iterate, iterate 0 first), ``iterations``, ``status``, ``message``
        (IPOPT's ``return_status``, or the error), ``constraint_violation`` (max of the bound
        violation and the largest dynamics gap |x_{t+1} - f(x_t, u_t)|), ``timings``
        (``build``: 0 when the cached solver is reused, ``solve``, ``gains``) and ``info``
        (``return_status``, ``lam_x`` (nw,), ``lam_g`` (nx*T,), ``w`` (nw,), ``expanded``,
        ``expand_error``, ``built``, ``dynamics_gap``, ``u_violation_before_clip``,
        ``gain_reg``).

    Status mapping (``IPOPT_STATUS``; ``return_status`` -> ``status``):

        =====================================  ================
        Solve_Succeeded                        converged
        Solved_To_Acceptable_Level             converged
        Maximum_Iterations_Exceeded            max_iterations
        Maximum_CpuTime_Exceeded               max_iterations
        Maximum_WallTime_Exceeded              max_iterations
        Infeasible_Problem_Detected            infeasible
        Diverging_Iterates                     diverged
        Restoration_Failed                     failed (not a proof of infeasibility)
        Search_Direction_Becomes_Too_Small     failed
        User_Requested_Stop                    failed
        Feasible_Point_Found                   failed
        Error_In_Step_Computation              failed
        Not_Enough_Degrees_Of_Freedom          failed
        Invalid_Problem_Definition             failed
        Invalid_Option                         failed
        Invalid_Number_Detected                failed
        Unrecoverable_Exception                failed
        NonIpopt_Exception_Thrown              failed
        Insufficient_Memory                    failed
        Internal_Error                         failed
        anything else, a CasADi RuntimeError,  failed
        a non-finite initial guess
        =====================================  ================

    Never raises from inside CasADi: on an error the last iterate (or the initial guess) is
    returned with status ``"failed"``. Raises ValueError for malformed ``u_init``, ``x_init``,
    ``hessian`` or ``warm_start``.
    """
    o = options if options is not None else IpoptOptions.from_options(kw)
    opts = {
        "plugin": "ipopt",
        "hessian": o.hessian,
        "expand": o.expand,
        "max_iter": o.max_iter,
        "tol": o.tol,
        "verbose": o.verbose,
        "bound_relax_factor": o.bound_relax_factor,
        "ipopt_options": dict(o.ipopt_options or {}),
    }
    return _solve(ocp, u_init, x_init, warm_start, opts)


def _solve(ocp: OCP, u_init, x_init, warm_start: Solution | None, opts: dict[str, Any]) -> Solution:
    """The shared body of :func:`solve_ipopt` and :func:`solve_fatrop` (``opts["plugin"]``)."""
    t_start = time.perf_counter()
    plugin = opts["plugin"]
    T, nx, nu = ocp.horizon, ocp.nx, ocp.nu
    nw, ng = nx * (T + 1) + nu * T, nx * T
    xs0, us0 = _initial_guess(ocp, u_init, x_init)

    lam_x0 = lam_g0 = None
    if warm_start is not None:
        lam_x0 = np.asarray(warm_start.info.get("lam_x", np.zeros(0)), dtype=float).reshape(-1)
        lam_g0 = np.asarray(warm_start.info.get("lam_g", np.zeros(0)), dtype=float).reshape(-1)
        if lam_x0.shape != (nw,) or lam_g0.shape != (ng,):
            raise ValueError(
                f"warm_start: expected multipliers lam_x ({nw},) and lam_g ({ng},) of this problem, "
                f"got {lam_x0.shape} and {lam_g0.shape}"
            )

    expand = opts["expand"]
    if expand is None:
        # an MX cost given as a whole-trajectory row (the GP's MI) is matrix products over the
        # training set: as SX, one node per scalar product, slower to build and to evaluate
        small = ocp.np <= EXPAND_MAX_PARAMS and ocp.stage_cost_batch is None
        expand = isinstance(ocp.symbols[0], ca.SX) or small
    opts = {**opts, "expand": bool(expand), "warm": warm_start is not None}
    key = _options_key(horizon=T, **opts)
    cache = ocp.cached("shooting", dict)
    built = key not in cache
    t0 = time.perf_counter()
    if built:
        try:
            cache[key] = _build(ocp, key, opts)
        except RuntimeError as e:  # e.g. an unknown entry of ipopt_options; nothing is cached
            msg = f"CasADi error while building the solver: {str(e).strip().splitlines()[-1]}"
            return Solution(
                x=xs0,
                u=us0,
                K=np.zeros((T, nu, nx)),
                cost=float("nan"),
                cost_history=[],
                iterations=0,
                status="failed",
                solver=plugin,
                message=msg,
                wall_time_s=time.perf_counter() - t_start,
                timings={"build": time.perf_counter() - t0, "solve": 0.0, "gains": 0.0},
                constraint_violation=float("nan"),
            )
    entry = cache[key]
    t_build = time.perf_counter() - t0 if built else 0.0
    info: dict[str, Any] = {
        "expanded": entry["expanded"],
        "expand_error": entry["expand_error"],
        "built": built,
    }

    def result(xs, us, status, message, iterations, history, timings, extra) -> Solution:
        return Solution(
            x=xs,
            u=us,
            K=extra.pop("K", np.zeros((T, nu, nx))),
            cost=extra.pop("cost", float("nan")),
            cost_history=history,
            iterations=iterations,
            status=status,
            solver=plugin,
            message=message,
            wall_time_s=time.perf_counter() - t_start,
            timings=timings,
            constraint_violation=extra.pop("violation", float("nan")),
            info={**info, **extra},
        )

    keep: dict = {}
    problem = _check_guess(ocp, xs0, us0, keep)
    if problem:
        return result(xs0, us0, "failed", problem, 0, [], {"build": t_build, "solve": 0.0, "gains": 0.0}, {})

    # Variable bounds: x_0 fixed (IPOPT treats lbx == ubx as a parameter), x_1..x_T and u boxed.
    ix, iu = stage_layout(T, nx, nu)
    lbx, ubx, w0 = np.empty(nw), np.empty(nw), np.empty(nw)
    lbx[ix], ubx[ix] = (
        np.vstack([ocp.x0, np.tile(ocp.x_min, (T, 1))]),
        np.vstack([ocp.x0, np.tile(ocp.x_max, (T, 1))]),
    )
    lbx[iu], ubx[iu] = np.tile(ocp.u_min, (T, 1)), np.tile(ocp.u_max, (T, 1))
    w0[ix], w0[iu] = xs0, us0
    args: dict[str, Any] = {"x0": w0, "p": ocp.p_dm, "lbx": lbx, "ubx": ubx, "lbg": 0.0, "ubg": 0.0}
    if lam_x0 is not None:
        args.update(lam_x0=lam_x0, lam_g0=lam_g0)

    solver, callback = entry["solver"], entry["callback"]
    callback.reset()
    fatrop_cb = entry["fatrop_callbacks"]
    memo = fatrop_cb.get("memo")
    for cb in fatrop_cb.get("keep", ()):
        cb.problem = ocp
    if memo is not None:
        # the cost callbacks' first stage derivatives are the guess check's (same w and p)
        memo.clear()
        memo.update(w=w0.copy(), p=ocp.p_value, xs=xs0, d=keep["d"])
        fatrop_cb["last_cost"].clear()
        fatrop_cb["history"].clear()
        fatrop_cb["failure"].clear()
    t0 = time.perf_counter()
    error = ""
    try:
        out = solver(**args)
        stats = solver.stats()
        w = np.asarray(out["x"], dtype=float).reshape(-1)
        info["lam_x"] = np.asarray(out["lam_x"], dtype=float).reshape(-1)
        info["lam_g"] = np.asarray(out["lam_g"], dtype=float).reshape(-1)
        return_status = str(stats.get("return_status", "unknown"))
        iterations = int(stats.get("iter_count", len(callback.objs)))
        history = [float(v) for v in stats.get("iterations", {}).get("obj", callback.objs)]
        if not history and fatrop_cb:
            history = [c for _, c in fatrop_cb["history"]]
    except RuntimeError as e:  # CasADi errors (e.g. an exception in an evaluation) -> "failed"
        error = f"CasADi error: {str(e).strip().splitlines()[-1]}"
        w = callback.w if callback.w is not None else w0
        return_status, iterations, history = "error", max(len(callback.objs) - 1, 0), list(callback.objs)
    t_solve = time.perf_counter() - t0
    failure = fatrop_cb.get("failure") or {}
    if failure:  # the callbacks' exception, not CasADi's report of it
        error = f"the cost's {failure['name']} evaluation raised {failure['error']}"
    info["return_status"] = return_status
    info["w"] = w

    xs = w[ix].copy()
    u_raw = w[iu]
    with np.errstate(invalid="ignore"):
        over = np.maximum(ocp.u_min - u_raw, u_raw - ocp.u_max)
    info["u_violation_before_clip"] = float(max(0.0, np.nanmax(over, initial=0.0)))
    us = np.clip(u_raw, ocp.u_min, ocp.u_max)
    if error:
        status = "failed"
    elif plugin == "fatrop":
        unified = str(stats.get("unified_return_status", ""))
        status = FATROP_STATUS.get(unified, "failed")
        if status == "failed" and iterations >= opts["max_iter"]:
            status = "max_iterations"  # fatrop's flag 1, which CasADi reports as unknown
        message = f"fatrop return flag {return_status} ({unified})"
    else:
        status = map_status(return_status)
    if error or plugin != "fatrop":
        message = error or return_status

    timings = {"build": t_build, "solve": t_solve, "gains": 0.0}
    extra: dict[str, Any] = {}
    if np.all(np.isfinite(xs)) and np.all(np.isfinite(us)):
        gap = np.asarray(entry["gaps"](xs.T, us.T, ocp.p_dm), dtype=float)
        info["dynamics_gap"] = float(np.max(np.abs(gap))) if gap.size else 0.0
        extra["violation"] = max(ocp.violation(xs, us), info["dynamics_gap"])
        extra["cost"] = ocp.cost(xs, us)
        t0 = time.perf_counter()
        d_last = None
        if memo is not None and memo.get("p") is ocp.p_value:
            wf = np.empty(nw)
            wf[ix], wf[iu] = xs, us
            if np.array_equal(memo["w"], wf):  # fatrop's last derivatives are at the solution
                d_last = memo["d"]
        try:
            with np.errstate(all="ignore"):
                K, gain_info = _gains(ocp, xs, us, d_last)
        except Exception as e:  # noqa: BLE001 (the derivatives that failed inside the solve)
            if not error:
                raise
            K, gain_info = np.zeros((T, nu, nx)), {"gain_reg": None, "gain_error": f"{type(e).__name__}: {e}"}
        timings["gains"] = time.perf_counter() - t0
        extra["K"] = K
        extra.update(gain_info)
    else:
        status = "failed" if status == "converged" else status
    if memo is not None:
        memo.clear()  # nothing of this solve is reused by the next one
        fatrop_cb["last_cost"].clear()
        fatrop_cb["history"].clear()
    return result(xs, us, status, message, iterations, history, timings, extra)


#: CasADi's ``unified_return_status`` of a fatrop solve (fatrop's own ``return_status`` is an
#: integer flag) -> our status; anything else is ``"failed"``.
FATROP_STATUS: dict[str, str] = {
    "SOLVER_RET_SUCCESS": "converged",
    "SOLVER_RET_LIMITED": "max_iterations",
    "SOLVER_RET_INFEASIBLE": "infeasible",
}


def solve_fatrop(
    ocp: OCP,
    u_init=None,
    x_init=None,
    *,
    warm_start: Solution | None = None,
    options: FatropOptions | None = None,
    **kw,
) -> Solution:
    """Solve ``ocp`` by the same direct-multiple-shooting NLP as :func:`solve_ipopt`, with
    fatrop (the structure-exploiting interior-point solver inside casadi >= 3.6) as NLP solver.

    The NLP is ordered stage by stage (module docstring) and fatrop finds its stage structure
    itself (``structure_detection="auto"``; the gaps are declared equalities). Arguments and
    result as :func:`solve_ipopt` (``solver="fatrop"``, the gains from the shared backward pass),
    with options ``expand``, ``max_iter``, ``tol``, ``verbose`` and ``fatrop_options`` (further
    fatrop options; keys without a dot get the ``fatrop.`` prefix). ``warm_start``: a previous
    Solution of this problem (give its plan as ``u_init``/``x_init``); casadi's fatrop interface
    takes no initial multipliers, so a warm start is the plan with IPOPT's warm-start barrier
    (``mu_init`` 1e-6, bound push 1e-9) instead of fatrop's 0.1, which moves a converged plan
    away (its multipliers are checked for shape and passed, and casadi ignores them). fatrop's
    ``return_status`` maps by ``FATROP_STATUS``; its failures (and CasADi's) are statuses, never
    exceptions. ``cost_history``: fatrop calls
    no iteration callback, so it is the objective at every point where fatrop asks for the
    gradient (its accepted iterates, iterate 0 first) when the cost enters as callbacks (the
    info-energy problems), and empty for an expanded problem.
    """
    o = options if options is not None else FatropOptions.from_options(kw)
    opts = {
        "plugin": "fatrop",
        "hessian": "exact",
        "expand": o.expand,
        "max_iter": o.max_iter,
        "tol": o.tol,
        "verbose": o.verbose,
        "bound_relax_factor": 0.0,
        "ipopt_options": dict(o.fatrop_options or {}),
    }
    return _solve(ocp, u_init, x_init, warm_start, opts)


class _Numeric(ca.Callback):
    """``w -> out`` of the stage-wise NLP evaluated by numpy code, with a jacobian given by
    another such callback (or none): how fatrop, which takes no ``hess_lag``, gets the cost's
    gradient and assembled block-diagonal Hessian without CasADi differentiating the cost graph.

    The parameters are not an input: the callbacks evaluate ``problem`` (set by ``_solve`` to
    the solve's OCP, whose ``p_value`` they read, before the solver runs). Passing the ~1e5 belief factors through
    every callback call and declaring their (zero) jacobian blocks cost CasADi most of a fatrop
    solve on the arm. Arguments and results go through CasADi's buffers (no DM conversion)."""

    def __init__(
        self,
        name: str,
        nw: int,
        npar: int,
        sp_out: ca.Sparsity,
        fn,
        jac=None,
        jac_sparsity=None,
        failure: dict | None = None,
    ) -> None:
        ca.Callback.__init__(self)
        self.nw, self.npar, self.sp_out, self.fn, self.jac = nw, npar, sp_out, fn, jac
        self.jac_sparsity = jac_sparsity
        self.problem: OCP | None = None
        self.failure = failure if failure is not None else {}
        self.construct(name, {"enable_fd": False})

    def get_n_in(self) -> int:
        return 1

    def get_n_out(self) -> int:
        return 1

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense(self.nw, 1)

    def get_sparsity_out(self, i: int) -> ca.Sparsity:
        return self.sp_out

    def has_eval_buffer(self) -> bool:
        return True

    def eval_buffer(self, arg, res) -> int:
        # An exception in the cost code is not a trial point to back off from: fatrop retried
        # such an evaluation about 2,000 times (and CasADi printed each traceback). The first
        # one is kept for the solve's status and every later evaluation fails at once.
        if self.failure:
            return 1
        try:
            w = np.frombuffer(arg[0], dtype=np.float64).copy()
            out = np.frombuffer(res[0], dtype=np.float64)
            out[:] = np.asarray(self.fn(w, self.problem), dtype=float).reshape(-1)
        except Exception as e:  # noqa: BLE001 (reported as the solve's status)
            self.failure.update(name=self.name(), error=f"{type(e).__name__}: {e}")
            return 1
        return 0

    def has_jacobian(self) -> bool:
        return self.jac is not None

    def has_jac_sparsity(self, oind: int, iind: int) -> bool:
        return self.jac_sparsity is not None

    def get_jac_sparsity(self, oind: int, iind: int, symmetric: bool) -> ca.Sparsity:
        # Without it CasADi takes the jacobian as dense: the Hessian of the Lagrangian was then
        # dense (nw^2 entries, nw forward directions per evaluation) instead of block-diagonal.
        return self.jac_sparsity

    def get_jacobian(self, name, inames, onames, opts):
        w = ca.MX.sym("w", self.nw)
        out = ca.MX.sym("out", self.sp_out)
        return ca.Function(name, [w, out], [self.jac(w)], inames, onames)


def _cost_callbacks(ocp: OCP) -> tuple[ca.Callback, dict]:
    """J(w, p) as a :class:`_Numeric` chain: J -> gradient -> block-diagonal Hessian, each by the
    OCP's own numeric Functions (the trajectory cost row and derivative Functions); and what the
    solver's entry keeps (the callbacks and their memo of stage derivatives)."""
    T, nx, nu, npar = ocp.horizon, ocp.nx, ocp.nu, ocp.np
    nz, nw = nx + nu, nx * (T + 1) + nu * T
    ix, iu = stage_layout(T, nx, nu)
    J = NumpyCall(ocp.cost_function())
    rows, cols, _ = _hess_pattern(T, nx, nu)
    # the full symmetric pattern (the upper triangle mirrored)
    r = np.concatenate([rows, cols[rows != cols]])
    c = np.concatenate([cols, rows[rows != cols]])
    sp_h = ca.Sparsity.triplet(nw, nw, r.tolist(), c.tolist())
    hr, hc = (np.asarray(v) for v in sp_h.get_triplet())

    def split(w):
        return w[ix], w[iu]

    # CasADi's Hessian of the Lagrangian evaluates the gradient and the Hessian callbacks in
    # several sweeps at one w (the colours of the block pattern): the stage derivatives are
    # computed once per w and shared (and with the solve's guess check and final gains, which
    # evaluate them at the first and the last iterate: ``_solve`` fills and clears the memo).
    memo: dict = {}

    def stage_derivatives(w, problem):
        if memo.get("w") is None or memo["p"] is not problem.p_value or not np.array_equal(memo["w"], w):
            xs, us = split(w)
            memo.clear()
            memo.update(w=w.copy(), p=problem.p_value, xs=xs, d=problem.derivatives(xs, us))
        return memo["xs"], memo["d"]

    # CasADi's jacobian of a callback takes the callback's output as an input, so every
    # gradient and Hessian evaluation also asks for J at its w, where fatrop has just evaluated
    # it (the accepted trial point): the last value is kept (3.7 ms of a 20 ms iteration on the arm)
    last_cost: dict = {}

    def cost(w, problem):
        if last_cost.get("p") is problem.p_value and np.array_equal(last_cost["w"], w):
            return last_cost["J"]
        xs, us = split(w)
        value = np.array(J(xs, us, problem.p_value)[0], dtype=float)  # a copy: the call reuses its buffer
        last_cost.clear()
        last_cost.update(w=w.copy(), p=problem.p_value, J=value)
        return value

    # fatrop calls no iteration callback and reports no per-iteration objective, but it asks
    # for the gradient once at every iterate it accepts (its iterate 0 first): the objective
    # there, from the stage costs the derivatives carry, is the solve's cost history
    history: list = []

    def grad(w, problem):
        xs, d = stage_derivatives(w, problem)
        if not history or not np.array_equal(history[-1][0], w):
            history.append((w.copy(), float(np.sum(d.l) + d.h)))
        g = np.zeros(nw)
        g[ix[:T]] = d.lx
        g[iu] = d.lu
        g[ix[T]] = d.hx
        return g

    def hess(w, problem):
        xs, d = stage_derivatives(w, problem)
        H = np.zeros((T + 1, nz, nz))
        H[:T, :nx, :nx], H[:T, nx:, nx:] = d.lxx, d.luu
        H[:T, nx:, :nx], H[:T, :nx, nx:] = d.lux, d.lux.transpose(0, 2, 1)
        H[T, :nx, :nx] = d.hxx.T  # (Derivatives transposes the terminal block; undone)
        # entry (i, j) of w sits in stage i // nz, at (i % nz, j % nz)
        return H[hr // nz, hr % nz, hc % nz]  # the nonzeros of sp_h, in its (column-major) order

    failure: dict = {}  # the first exception of any of the three (``_Numeric.eval_buffer``)
    h_cb = _Numeric("cost_hess", nw, npar, sp_h, hess, failure=failure)
    g_cb = _Numeric("cost_grad", nw, npar, ca.Sparsity.dense(nw, 1), grad, h_cb, sp_h, failure=failure)
    j_cb = _Numeric(
        "cost",
        nw,
        npar,
        ca.Sparsity.dense(1, 1),
        cost,
        lambda w: g_cb(w).T,
        ca.Sparsity.dense(1, nw),
        failure=failure,
    )
    # CasADi holds weak refs: the solver's entry keeps them (one set per built solver, so that
    # a second solver of the same problem, with other options, leaves the first one's alive)
    return j_cb, {
        "keep": (h_cb, g_cb, j_cb),
        "memo": memo,
        "last_cost": last_cost,
        "history": history,
        "failure": failure,
    }
