"""Control-limited iLQR (Tassa, Mansard and Todorov 2014) on an :class:`~infoctl.ocp.OCP`.

Notation (as in :mod:`infoctl.ocp`; shapes given everywhere):

- ``T`` horizon, ``nx`` states, ``nu`` inputs; ``xs`` (T+1, nx), ``us`` (T, nu).
- ``k`` (T, nu) feedforward steps and ``K`` (T, nu, nx) feedback gains of the local policy
  ``u_new[t] = clip(u[t] + alpha k[t] + K[t] (x_new[t] - x[t]), u_min, u_max)``.
- ``Q``-function expansion at stage t: ``Qx`` (nx,), ``Qu`` (nu,), ``Qxx`` (nx, nx),
  ``Quu`` (nu, nu), ``Qux`` (nu, nx); value function ``Vx`` (nx,), ``Vxx`` (nx, nx).
- ``dV`` (2,): the expected cost reduction of a step alpha is ``-(alpha dV[0] + alpha^2 dV[1])``.
- ``lam`` is the Levenberg-Marquardt regularisation, added to ``Quu`` (``regularization="control"``)
  or as a proximal term ``lam/2 |x_t - x_t^old|^2`` on the states (``"state"``); ``lam_al`` and
  ``mu_al`` are the multipliers and penalty of the augmented Lagrangian that handles the state bounds.

iLQR uses first-order dynamics (``fx``, ``fu``; no second derivatives of ``f``) and the exact cost
gradients and Hessians of :meth:`OCP.derivatives`, evaluated once per iteration by CasADi ``map``;
the backward pass is :func:`infoctl.solvers.lqr.backward_function`, the state bounds go through
:class:`infoctl.solvers.augmented_lagrangian.AugmentedLagrangian`, and the closed-loop rollout is
one CasADi ``mapaccum`` (:func:`infoctl.solvers.ilqr_iteration.rollout_function`). An iteration
is two calls of compiled Functions in the common case (:mod:`infoctl.solvers.ilqr_iteration`).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time

import numpy as np

from infoctl.ocp import OCP, Derivatives, Solution
from infoctl.solvers.augmented_lagrangian import AugmentedLagrangian, state_violation
from infoctl.solvers.ilqr_iteration import IterationCalls
from infoctl.solvers.lqr import backward_pass, check_regularization
from infoctl.solvers.options import options_from

__all__ = ["solve_ilqr", "ILQRSolver", "ILQROptions", "ALIASES", "CALLS", "FusedCalls", "ReferenceCalls"]

# ---------------------------------------------------------------------------------------- options
#: Tassa's MATLAB option names, accepted as aliases.
ALIASES = {
    "maxIter": "max_iter",
    "tolFun": "tol_fun",
    "tolGrad": "tol_grad",
    "lambda": "lambda_init",
    "dlambda": "dlambda_init",
    "lambdaFactor": "lambda_factor",
    "lambdaMin": "lambda_min",
    "lambdaMax": "lambda_max",
    "zMin": "z_min",
    "Alpha": "alphas",
}


@dataclasses.dataclass(frozen=True)
class ILQROptions:
    """Every option of :func:`solve_ilqr` (the table there says what each does).

    ``dataclasses.asdict(ILQROptions.from_options(given))`` is the provenance of a solve: the
    options given, with the defaults of the rest. Invalid values raise ValueError on creation.
    """

    max_iter: int = 500
    tol_fun: float = 1e-7
    tol_grad: float = 1e-4
    lambda_init: float = 1.0
    dlambda_init: float = 1.0
    lambda_factor: float = 10.0
    lambda_min: float = 1e-6
    lambda_max: float = 1e10
    lambda_grad: float = 1e-5
    z_min: float = 0.0
    alphas: tuple[float, ...] = tuple(float(a) for a in 10.0 ** np.linspace(0.0, -3.0, 11))
    state_tol: float = 1e-4
    mu_al_init: float = 1.0
    mu_al_factor: float = 10.0
    mu_al_max: float = 1e10
    al_decrease: float = 0.25
    al_max_outer: int = 20
    al_tol_init: float = 300.0
    al_tol_factor: float = 0.1
    final_gains: bool = True
    gains: str = "plain"
    regularization: str = "control"
    state_fallback: bool = True

    def __post_init__(self) -> None:
        if int(self.max_iter) < 1:
            raise ValueError(f"max_iter: expected an integer >= 1, got {self.max_iter!r}")
        object.__setattr__(self, "max_iter", int(self.max_iter))
        if self.gains not in ("plain", "augmented"):
            raise ValueError(f"gains: expected 'plain' or 'augmented', got {self.gains!r}")
        check_regularization(self.regularization)
        if not float(self.lambda_factor) > 1.0:
            raise ValueError(f"lambda_factor: expected a number > 1, got {self.lambda_factor!r}")
        for name in ("lambda_init", "lambda_min", "tol_fun", "tol_grad"):
            if not float(getattr(self, name)) >= 0.0:
                raise ValueError(f"{name}: expected a number >= 0, got {getattr(self, name)!r}")
        if not float(self.lambda_max) > float(self.lambda_min):
            raise ValueError(f"lambda_max: expected a number > lambda_min, got {self.lambda_max!r}")
        alphas = tuple(float(a) for a in np.atleast_1d(np.asarray(self.alphas, dtype=float)))
        if not alphas or min(alphas) <= 0:
            raise ValueError(f"alphas: expected positive step sizes, got {self.alphas!r}")
        object.__setattr__(self, "alphas", alphas)

    @classmethod
    def from_options(cls, given: dict) -> ILQROptions:
        """The options of a ``**options`` dict (Tassa's names accepted); TypeError naming an
        unknown key."""
        return options_from(cls, given, "solve_ilqr", ALIASES)


def _finite_derivatives(d: Derivatives) -> bool:
    arrays = (d.fx, d.fu, d.lx, d.lu, d.lxx, d.luu, d.lux, d.hx, d.hxx)
    return all(np.all(np.isfinite(a)) for a in arrays) and math.isfinite(d.h)


class ReferenceCalls:
    """:class:`~infoctl.solvers.ilqr_iteration.IterationCalls`'s interface computed the plain way,
    the reference its iterates are tested against: the rollout stepped in Python with ``ocp.f``,
    the cost by :meth:`OCP.cost`, the derivatives by :meth:`OCP.derivatives`, the AL terms by
    :meth:`AugmentedLagrangian.augment` and the backward pass by the Python recursion
    (``backward_pass(compiled=False)``). Slow; for tests."""

    def __init__(self, ocp: OCP) -> None:
        self.ocp = ocp

    def bind(self, ocp: OCP) -> bool:
        """Use these calls for ``ocp`` (always possible: nothing is kept per problem)."""
        self.ocp = ocp
        return True

    def forward(self, xs, us, alpha, k, Kv):
        o = self.ocp
        xn, un = np.empty_like(xs), np.empty_like(us)
        xn[0] = o.x0
        try:
            with np.errstate(all="ignore"):
                for t in range(o.horizon):
                    u = us[t] + alpha * k[t] + Kv[t].T @ (xn[t] - xs[t])
                    un[t] = np.clip(u, o.u_min, o.u_max)
                    xn[t + 1] = np.asarray(o.f(xn[t], un[t], o.p_dm)).reshape(-1)
                J = o.cost(xn, un)
        except RuntimeError:
            return None
        if not (np.all(np.isfinite(xn)) and np.all(np.isfinite(un)) and math.isfinite(J)):
            return None
        return xn, un, J

    def trial(self, xs, us, alpha, k, Kv):
        out = self.forward(xs, us, alpha, k, Kv)
        return None if out is None else (*out, None)

    def data(self, xs, us):
        try:
            with np.errstate(all="ignore"):
                d = self.ocp.derivatives(xs, us)
        except RuntimeError:
            return None
        return d if _finite_derivatives(d) else None

    def backward(self, d, xs, us, reg, k_warm, al, regularization):
        if al is not None:
            d = al.augment(d, xs)
        o = self.ocp
        with np.errstate(all="ignore"):
            res = backward_pass(
                d, us, o.u_min, o.u_max, reg, k_warm, compiled=False, regularization=regularization
            )
        if res is None:
            return None
        k, K, dV = res
        gnorm = float(np.mean(np.max(np.abs(k) / (np.abs(us) + 1.0), axis=1)))
        return k, K.transpose(0, 2, 1), dV, gnorm


class FusedCalls:
    """The iLQR's calls by :class:`~infoctl.solvers.ilqr_iteration.IterationCalls`, with the AL
    terms and the state regularisation as the additive terms of its backward pass."""

    def __init__(self, ocp: OCP) -> None:
        self.calls = IterationCalls(ocp)
        self.forward, self.trial, self.data = self.calls.forward, self.calls.trial, self.calls.data
        self.T, self.nx = ocp.horizon, ocp.nx

    def bind(self, ocp: OCP) -> bool:
        """Use these calls for ``ocp``, a :meth:`OCP.with_x0` / :meth:`OCP.with_parameters` copy
        of their problem (:meth:`IterationCalls.bind`); False when it is not one."""
        return self.calls.bind(ocp)

    def backward(self, d, xs, us, reg, k_warm, al, regularization):
        gx = Hd = None
        if al is not None:
            grad, curv = al.terms(xs)
            gx, Hd = np.zeros((self.T + 1, self.nx)), np.zeros((self.T + 1, self.nx))
            gx[1:], Hd[1:] = grad, curv
        if regularization == "state" and reg > 0:
            # the proximal term lam/2 |x_t - x_t^old|^2 on x_1..x_T (x_0 is given)
            Hd = np.zeros((self.T + 1, self.nx)) if Hd is None else Hd
            Hd[1:] += reg
            reg = 0.0
        return self.calls.backward(d, us, reg, k_warm, gx, Hd)


#: The evaluations :func:`solve_ilqr` runs on (the tests swap in :class:`ReferenceCalls`).
CALLS = FusedCalls


class _ILQR:
    """State of one solve: the current iterate, its derivatives, the regularisation and counters."""

    def __init__(self, ocp: OCP, opt: dict, us: np.ndarray, calls) -> None:
        self.ocp, self.opt = ocp, opt
        self.T, self.nx, self.nu = ocp.horizon, ocp.nx, ocp.nu
        self.timings = {"derivatives": 0.0, "trial": 0.0, "backward": 0.0, "forward": 0.0}
        self.counts = {
            "derivatives": 0,
            "trial": 0,
            "backward": 0,
            "backward_failures": 0,
            "forward": 0,
            "nonfinite": 0,
            "rejected": 0,
        }
        self.calls = calls
        self.lam = float(opt["lambda_init"])
        self.dlam = float(opt["dlambda_init"])
        self.regularization = str(opt["regularization"])
        self.switched_at: int | None = None  # iteration of the switch to the state regularisation
        self.iterations = 0
        self.al: AugmentedLagrangian | None = None
        self.us = us
        self.xs = np.empty((self.T + 1, self.nx))
        self.J = math.nan  # true cost of the iterate
        self.J_al = 0.0  # augmented-Lagrangian term of the iterate
        self.d = None  # raw derivatives at the iterate (None: not evaluated)
        self.prev: tuple | None = None  # last iterate, for when derivatives at a new one are not finite
        self.k = np.zeros((self.T, self.nu))
        self.Kv = np.zeros((self.T, self.nx, self.nu))  # K[t].T, the Functions' layout
        self.K_current = False  # K was computed at the current iterate
        self.full_steps = 2  # consecutive line searches that took their first step (2: as if)
        self.history: list[float] = []
        self.message = ""

    @property
    def K(self) -> np.ndarray:
        """(T, nu, nx) gains."""
        return np.ascontiguousarray(self.Kv.transpose(0, 2, 1))

    # -------------------------------------------------------------- numerics, never raising
    def rollout(self, alpha: float, k: np.ndarray, Kv: np.ndarray, with_data: bool = False):
        """(xs, us, J) of the closed-loop rollout of step alpha, and with ``with_data`` the
        derivatives at it (one call: :meth:`IterationCalls.trial`); None when not finite."""
        t0 = time.perf_counter()
        phase = "trial" if with_data else "forward"
        self.counts[phase] += 1
        if with_data:
            out = self.calls.trial(self.xs, self.us, alpha, k, Kv)
        else:
            out = self.calls.forward(self.xs, self.us, alpha, k, Kv)
        self.timings[phase] += time.perf_counter() - t0
        return out

    def true_cost(self, xs: np.ndarray, us: np.ndarray) -> float:
        t0 = time.perf_counter()
        try:
            c = float(np.sum(self.ocp.costs(xs, us)))
        except RuntimeError:
            c = math.nan
        self.timings["forward"] += time.perf_counter() - t0
        return c if math.isfinite(c) else math.nan

    def derivatives(self, xs: np.ndarray, us: np.ndarray):
        t0 = time.perf_counter()
        self.counts["derivatives"] += 1
        d = self.calls.data(xs, us)
        self.timings["derivatives"] += time.perf_counter() - t0
        return d

    def backward(self, d, reg: float, al: AugmentedLagrangian | None = None):
        """(k, Kv, dV) of the backward pass at the iterate with the AL terms of ``al``."""
        t0 = time.perf_counter()
        self.counts["backward"] += 1
        res = self.calls.backward(d, self.xs, self.us, reg, self.k, al, self.regularization)
        self.timings["backward"] += time.perf_counter() - t0
        if res is None:
            self.counts["backward_failures"] += 1
        return res

    # -------------------------------------------------------------- regularisation schedule
    def increase(self) -> bool:
        """Raise lambda; False when it passes lambda_max."""
        f = self.opt["lambda_factor"]
        self.dlam = max(self.dlam * f, f)
        self.lam = max(self.lam * self.dlam, self.opt["lambda_min"])
        return self.lam <= self.opt["lambda_max"]

    def decrease(self) -> None:
        f = self.opt["lambda_factor"]
        self.dlam = min(self.dlam / f, 1.0 / f)
        # Below lambda_min the regularisation is switched off, as in Tassa's code.
        self.lam = self.lam * self.dlam if self.lam > self.opt["lambda_min"] else 0.0

    # -------------------------------------------------------------- the algorithm
    def start(self) -> bool:
        """Roll out and cost the initial guess; False (with a message) when it is not finite."""
        self.xs[:] = 0.0
        out = self.rollout(0.0, np.zeros((self.T, self.nu)), np.zeros((self.T, self.nx, self.nu)), True)
        if out is None:
            # Still return the states of the initial guess (with their NaN) as the best iterate.
            try:
                with np.errstate(all="ignore"):
                    self.xs = self.ocp.rollout(self.us)
            except RuntimeError:
                self.xs[:] = np.nan
            what = "cost of u_init's rollout" if np.all(np.isfinite(self.xs)) else "rollout of u_init"
            self.message = f"the {what} is not finite (NaN or Inf)"
            return False
        self.xs, self.us, self.J, self.d = out
        self.history.append(self.J)
        return True

    def inner(self, tol_grad: float | None = None, tol_fun: float | None = None) -> str:
        """iLQR on J (+ the AL term) from the current iterate; returns a status.

        ``tol_grad``, ``tol_fun``: the stopping tolerances of this solve (default: the options')."""
        opt = self.opt
        tol_grad = float(opt["tol_grad"] if tol_grad is None else tol_grad)
        tol_fun = float(opt["tol_fun"] if tol_fun is None else tol_fun)
        alphas = opt["alphas"]
        while self.iterations < opt["max_iter"]:
            self.iterations += 1
            if self.d is None:
                d = self.derivatives(self.xs, self.us)
                if d is None:
                    if self.prev is None:
                        self.message = "the derivatives at u_init's rollout are not finite (NaN or Inf)"
                        return "failed"
                    # The accepted step landed where the model has no derivatives: undo it.
                    self.xs, self.us, self.d, self.J, self.lam, self.dlam = self.prev
                    self.J_al = self.al.cost(self.xs) if self.al is not None else 0.0
                    self.prev = None
                    self.history.pop()
                    self.counts["rejected"] += 1
                    if not self.increase():
                        self.message = "lambda > lambda_max after non-finite derivatives"
                        return "diverged"
                    continue
                self.d = d
            while True:
                res = self.backward(self.d, self.lam, self.al)
                if res is not None:
                    break
                if not self.increase():
                    if self.regularization == "control" and opt["state_fallback"]:
                        # lambda on Quu cannot bound the growth of Vxx through locally unstable
                        # dynamics and a concave cost; the proximal term on the states can.
                        self.regularization, self.switched_at = "state", self.iterations
                        self.lam, self.dlam = float(opt["lambda_init"]), float(opt["dlambda_init"])
                        continue
                    self.message = "lambda > lambda_max in the backward pass (Quu not positive definite)"
                    return "diverged"
            k, Kv, dV, gnorm = res
            self.k, self.Kv, self.K_current = k, Kv, True
            if gnorm < tol_grad and self.lam >= opt["lambda_grad"]:
                # A large lambda also makes k small, so Tassa's test needs lambda < lambda_grad; at a
                # stationary point that would leave only failing line searches until "diverged",
                # so the step is checked once more without regularisation.
                res0 = self.backward(self.d, 0.0, self.al)
                if res0 is not None and res0[3] < tol_grad:
                    k, Kv, dV, gnorm = res0
                    self.k, self.Kv = k, Kv
                    self.lam = 0.0
            # Gains from a regularised pass are not the plan's LQR policy: final_gains redoes them.
            self.K_current = self.lam == 0.0
            if gnorm < tol_grad and self.lam < opt["lambda_grad"]:
                self.decrease()
                self.message = f"gradient criterion {gnorm:.3g} < tol_grad"
                return "converged"
            J_old = self.J + self.J_al
            accepted = None
            # The first step with the derivatives at its end when the last two line searches took
            # their first steps (the derivatives are then usually the next iteration's; a rejected
            # step wastes them); the other steps with their cost only.
            # On the last iteration the derivatives at its end are only needed for the final gains
            # (a real-time iteration, max_iter = 1 with final_gains off, skips them: the rollout
            # and its cost cost about a third of the rollout with the derivatives on the arm).
            trial = self.full_steps >= 2 and (self.iterations < opt["max_iter"] or opt["final_gains"])
            for i, alpha in enumerate(alphas):
                out = self.rollout(alpha, k, Kv, with_data=trial and i == 0)
                if out is None:
                    self.counts["nonfinite"] += 1
                    continue
                J_new = out[2]
                J_al_new = self.al.cost(out[0]) if self.al is not None else 0.0
                dcost = J_old - (J_new + J_al_new)
                expected = -alpha * (dV[0] + alpha * dV[1])
                z = dcost / expected if expected > 0 else float(np.sign(dcost))
                if z > opt["z_min"]:
                    accepted = (out, J_new, J_al_new, dcost)
                    break
            self.full_steps = self.full_steps + 1 if accepted is not None and i == 0 else 0
            if accepted is None:
                if not self.increase():
                    self.message = "lambda > lambda_max: no step of the line search reduced the cost"
                    return "diverged"
                continue
            out, J_new, J_al_new, dcost = accepted
            # The regularisation before the decrease goes with the previous iterate, so that undoing
            # a step also undoes the decrease (otherwise lambda cycles instead of growing).
            self.prev = (self.xs, self.us, self.d, self.J, self.lam, self.dlam)
            self.decrease()
            self.xs, self.us, self.J, self.J_al = out[0], out[1], J_new, J_al_new
            self.d = out[3] if len(out) > 3 else None
            self.K_current = False
            self.history.append(J_new)
            if dcost < tol_fun:
                self.message = f"cost change {dcost:.3g} < tol_fun"
                return "converged"
        self.message = f"max_iter = {opt['max_iter']} iterations reached"
        return "max_iterations"

    def final_gains(self) -> None:
        """Gains at the returned iterate when the last backward pass was at the previous one."""
        plain = self.opt["gains"] == "plain" and self.al is not None
        if (self.K_current and not plain) or not self.opt["final_gains"]:
            return
        d = self.d if self.d is not None else self.derivatives(self.xs, self.us)
        if d is None:
            return
        self.d = d
        # "plain": the LQR policy of the OCP's own cost about the plan, without the AL penalty's
        # curvature (which only enforces the state box during the solve and would otherwise make
        # the gains stiff next to a bound); the same definition as IPOPT's gains.
        al = None if plain else self.al
        # Unregularised first: that is the local LQR policy of the plan (what IPOPT's gains use).
        base = max(self.lam, self.opt["lambda_min"])
        for reg in (0.0, *(base * 10.0**j for j in range(12))):
            res = self.backward(d, reg, al)
            if res is not None:
                self.Kv, self.K_current = res[1], True
                return


def solve_ilqr(
    ocp: OCP,
    u_init: np.ndarray,
    *,
    warm_start: Solution | None = None,
    options: ILQROptions | None = None,
    **kw,
) -> Solution:
    """Control-limited iLQR, with an augmented-Lagrangian outer loop for finite state bounds.

    Args:
        ocp: the problem (horizon T, nx states, nu inputs).
        u_init: (T, nu) initial inputs (also (T,) when nu = 1, or (nu,) repeated over t); clipped to
            ``[u_min, u_max]`` before the first rollout.
        warm_start: a previous iLQR :class:`Solution` of a problem with the same T and nx whose AL
            multipliers ``info["al_multipliers"]`` and penalty ``info["mu_al"]`` start this solve
            (instead of zero multipliers and ``mu_al_init``); give its plan as ``u_init`` as well.
            Without state bounds there is nothing to warm-start and it is ignored. With zero
            multipliers the first AL iteration would leave the optimum for the penalty problem's.
        options: an :class:`ILQROptions`; or, instead, its fields as keywords (``**kw``),
            see the table; Tassa's MATLAB names (``maxIter``, ``tolFun``, ``tolGrad``, ``lambda``,
            ``dlambda``, ``lambdaFactor``, ``lambdaMin``, ``lambdaMax``, ``zMin``, ``Alpha``) are accepted.

    ================  ======================  ==========================================================
    option            default                 meaning
    ================  ======================  ==========================================================
    max_iter          500                     iLQR iterations in total (over all AL outer iterations)
    tol_fun           1e-7                    stop when an accepted step reduces the cost by less
    tol_grad          1e-4                    stop when mean_t max_i abs(k_i) / (abs(u_i) + 1) < tol_grad
    lambda_grad       1e-5                    ... and lambda < lambda_grad
    lambda_init       1.0                     initial regularisation lambda (added to Quu)
    dlambda_init      1.0                     initial multiplicative change of lambda
    lambda_factor     10.0                    growth factor of the change of lambda (crocoddyl's 10;
                                              Tassa's MATLAB code has 1.6)
    lambda_min        1e-6                    below it lambda is set to 0 on success
    lambda_max        1e10                    above it the solve stops, status ``"diverged"``
    z_min             0.0                     accept a step when actual / expected reduction > z_min
    alphas            10**linspace(0,-3,11)   line-search steps on the feedforward k
    state_tol         1e-4                    allowed violation of the state bounds (AL stop)
    mu_al_init        1.0                     initial AL penalty mu
    mu_al_factor      10.0                    mu growth when the violation did not drop enough
    mu_al_max         1e10                    mu is not raised beyond this
    al_decrease       0.25                    "enough": violation <= al_decrease * previous violation
    al_max_outer      20                      AL outer iterations; then status ``"infeasible"``
    al_tol_init       300.0                   inner tolerances of the first AL outer iteration:
                                              tol_grad and tol_fun times al_tol_init (>= 1)
    al_tol_factor     0.1                     ... multiplied by this after each outer iteration
                                              (loose early, tight at the end; the solve only
                                              stops on an inner solve at tol_grad, tol_fun;
                                              1.0, 1.0: every inner solve at tol_grad, tol_fun)
    gains             "plain"                 final K from the OCP's cost ("plain", the policy IPOPT's
                                              gains also give) or with the AL terms ("augmented")
    final_gains       True                    when the last accepted step ended the solve, evaluate
                                              the derivatives once more and recompute K at the plan
    regularization    "control"               where lambda goes: "control" (Quu + lambda I, Tassa's
                                              regType 1) or "state" (lambda/2 |dx_t|^2 on x_1..x_T,
                                              a proximal term on the state trajectory, fewer
                                              iterations on long horizons)
    state_fallback    True                    with "control": when the backward pass fails at
                                              lambda_max, go on with "state" from the current
                                              iterate (``info["regularization_switched_at"]``)
                                              instead of stopping "diverged"
    ================  ======================  ==========================================================

    Algorithm (Tassa et al. 2014, with the choices where it is silent):

    - Each iteration: the backward pass (:func:`infoctl.solvers.lqr.backward_function`, one
      compiled call) with ``Quu + lambda I`` (or the state term of ``regularization="state"``;
      raise lambda and redo until it succeeds) at the derivatives of the iterate, then a
      backtracking line search over ``alphas``: the first step is one call that rolls out and
      evaluates the derivatives (and the cost) at its end, which are the next iteration's when
      it is accepted; each further step is one call of the rollout and its cost
      (:mod:`infoctl.solvers.ilqr_iteration`). On the last iteration (``max_iter``) without
      ``final_gains`` every step is the rollout and its cost only (nothing would use the
      derivatives: a real-time iteration evaluates them once, at the start). The derivatives
      are evaluated on their own only where no accepted trial step brought them. A rollout or cost with NaN/Inf is a rejected
      step; no accepted step raises lambda.
    - A step whose new iterate has non-finite derivatives is undone (with its lambda decrease) and
      lambda raised, so the returned plan always has finite derivatives (and gains).
    - The gradient test needs lambda < lambda_grad because a large lambda shrinks k too; when it holds
      with a larger lambda, the step is recomputed unregularised (no derivative call) and the test
      repeated on it, so that a stationary initial guess converges instead of "diverging".
    - The returned ``K`` is computed at the returned plan, unregularised when ``Quu`` allows it
      (``final_gains``); this may cost one more derivative call than iterations.
    - State bounds (finite ``x_min``/``x_max``): the inner iLQR minimises J plus the PHR term of
      :class:`AugmentedLagrangian` (its gradient and Hessian added to ``lx, lxx, hx, hxx``); after each
      converged inner solve, stop if the violation is <= ``state_tol``, else update the multipliers
      ``lam <- max(0, lam + mu g)`` and multiply ``mu`` by ``mu_al_factor`` unless the violation fell
      below ``al_decrease`` times the previous one. The next inner solve starts from the plan and
      lambda of the last one. The inner tolerances start at ``al_tol_init`` times ``tol_grad``,
      ``tol_fun`` and shrink by ``al_tol_factor`` per outer iteration; a loose inner solve that
      meets the state bounds is continued at the tight tolerances (same multipliers) before the
      solve stops, so the stopping test is the same as without the schedule. ``cost_history`` holds the true J, which may rise between outer
      iterations as the plan is pushed into the box.

    Returns:
        :class:`~infoctl.ocp.Solution` with ``x`` (T+1, nx), ``u`` (T, nu), ``K`` (T, nu, nx) (policy
        ``u[t] + K[t] (x - x[t])``; rows of inputs clamped at a bound are 0), ``cost`` the true J (no AL
        term), ``cost_history`` J of the initial guess and of every accepted step, ``status`` one of
        ``converged``, ``max_iterations``, ``diverged``, ``infeasible`` (state bounds still violated by
        more than ``state_tol`` after ``al_max_outer`` AL iterations) or ``failed`` (the initial guess
        gives a non-finite rollout, cost or derivatives; the initial guess is returned), a ``message``,
        ``timings`` (seconds in ``derivatives``, ``trial`` (first line-search steps: rollout
        and derivatives in one call), ``backward``, ``forward`` (the other steps)), and ``info`` with
        ``lambda``, ``outer_iterations``, ``mu_al``, ``al_history`` (violation after each outer
        iteration), ``al_multipliers`` (``{"lower", "upper"}``, (T, nx) each, the multipliers of
        x_min <= x_t and x_t <= x_max for t = 1..T, 0 where a bound is infinite),
        ``regularization`` (the one in use at the end) and ``regularization_switched_at``
        (``state_fallback``'s iteration, or None) and call counts.

    Raises:
        ValueError: ``u_init`` of the wrong shape or not finite; an invalid option value; a
            ``warm_start`` that is not an iLQR solution of this problem's shape.
        TypeError: an unknown option.
    """
    t_start = time.perf_counter()
    if options is None:
        options = _DEFAULT_OPTIONS if not kw else ILQROptions.from_options(kw)
    return _solve(ocp, u_init, warm_start, _option_dict(options), CALLS(ocp), t_start)


class ILQRSolver:
    """Repeated iLQR solves with one set of options, e.g. the warm-started receding-horizon
    replans of :func:`infoctl.online.run_info_mpc`: ``ILQRSolver(**options).solve(ocp, u_init,
    warm_start=...)`` returns what ``solve_ilqr(ocp, u_init, warm_start=..., **options)`` does
    (the same iterates), without its per-call set-up: the options are validated and converted
    once, and the iteration's calls (:class:`FusedCalls`, their Function bindings and work
    buffers) are kept across problems that are :meth:`~infoctl.ocp.OCP.with_x0` /
    :meth:`~infoctl.ocp.OCP.with_parameters` copies of one OCP (other x0 and p; another OCP
    gets calls of its own).

    Raises (on creation): ValueError for an invalid option value, TypeError for an unknown one.
    """

    def __init__(self, options: ILQROptions | None = None, **kw) -> None:
        if options is None:
            options = _DEFAULT_OPTIONS if not kw else ILQROptions.from_options(kw)
        elif kw:
            raise TypeError("ILQRSolver: give options or keywords, not both")
        self.options = options
        self.opt = _option_dict(options)
        self.calls = None

    def solve(self, ocp: OCP, u_init: np.ndarray, *, warm_start: Solution | None = None) -> Solution:
        """:func:`solve_ilqr` with this solver's options (same arguments, result and errors)."""
        t_start = time.perf_counter()
        if self.calls is None or not self.calls.bind(ocp):
            self.calls = CALLS(ocp)
        return _solve(ocp, u_init, warm_start, self.opt, self.calls, t_start)


def _solve(ocp: OCP, u_init, warm_start, opt: dict, calls, t_start: float) -> Solution:
    """:func:`solve_ilqr` with the option dict and the iteration's calls given."""
    warm = _warm_multipliers(ocp, warm_start)
    us = ocp.check_inputs(u_init, "u_init")
    if not np.all(np.isfinite(us)):
        raise ValueError("u_init: contains NaN or Inf")
    us = np.clip(us, ocp.u_min, ocp.u_max)
    s = _ILQR(ocp, opt, us, calls)
    info: dict = {"outer_iterations": 0}
    if not s.start():
        status = "failed"
    elif not (np.any(np.isfinite(ocp.x_min)) or np.any(np.isfinite(ocp.x_max))):
        status = s.inner()
    else:
        status = _outer_loop(s, info, warm)
        info["al_multipliers"] = s.al.estimate(s.xs)
    if status != "failed":
        s.final_gains()
    with np.errstate(invalid="ignore"):
        violation = ocp.violation(s.xs, s.us)
    cost = s.J if status != "failed" else s.true_cost(s.xs, s.us)
    info["lambda"] = s.lam
    info["regularization"] = s.regularization
    info["regularization_switched_at"] = s.switched_at
    if s.switched_at is not None:
        s.message = f"{s.message} (state regularisation from iteration {s.switched_at})"
    info.update({f"n_{name}": n for name, n in s.counts.items()})
    return Solution(
        x=s.xs,
        u=s.us,
        K=s.K,
        cost=float(cost),
        cost_history=list(s.history),
        iterations=s.iterations,
        status=status,
        solver="ilqr",
        message=s.message,
        wall_time_s=time.perf_counter() - t_start,
        timings=dict(s.timings),
        constraint_violation=violation,
        info=info,
    )


_DEFAULT_OPTIONS = ILQROptions()


@functools.lru_cache(maxsize=32)
def _option_dict(options: ILQROptions) -> dict:
    """``dataclasses.asdict(options)`` (options are frozen: one dict per distinct set, read only;
    ``asdict`` costs as much as an iteration of a small problem)."""
    return dataclasses.asdict(options)


def _warm_multipliers(ocp: OCP, warm_start: Solution | None) -> tuple | None:
    """(lower, upper, mu) of a previous iLQR solution for this problem's AL; None if none apply."""
    if warm_start is None:
        return None
    if not isinstance(warm_start, Solution) or warm_start.solver != "ilqr":
        got = getattr(warm_start, "solver", type(warm_start).__name__)
        raise ValueError(f"warm_start: expected an iLQR Solution, got {got!r}")
    mult = warm_start.info.get("al_multipliers")
    if mult is None:
        return None  # solved without state bounds: nothing to carry over
    shape = (ocp.horizon, ocp.nx)
    lower, upper = (np.asarray(mult[k], dtype=float) for k in ("lower", "upper"))
    if lower.shape != shape or upper.shape != shape:
        raise ValueError(
            f"warm_start: expected AL multipliers of shape {shape} (T, nx) for this problem, "
            f"got {lower.shape} and {upper.shape}"
        )
    mu = float(warm_start.info.get("mu_al", math.nan))
    if not (np.all(np.isfinite(lower)) and np.all(np.isfinite(upper)) and np.isfinite(mu) and mu > 0):
        raise ValueError("warm_start: its AL multipliers or penalty mu_al are not finite and positive")
    return lower, upper, mu


def _outer_loop(s: _ILQR, info: dict, warm: tuple | None = None) -> str:
    """PHR augmented Lagrangian around the inner iLQR; the state box is the only constraint."""
    opt = s.opt
    s.al = AugmentedLagrangian(s.ocp, opt["mu_al_init"] if warm is None else warm[2])
    if warm is not None:
        s.al.lam_lo = np.where(s.al.lo, np.maximum(warm[0], 0.0), 0.0)
        s.al.lam_up = np.where(s.al.up, np.maximum(warm[1], 0.0), 0.0)
    s.J_al = s.al.cost(s.xs)
    history: list[float] = []
    info.update(al_history=history)
    prev_violation = math.inf
    status = "infeasible"
    # Inner tolerances: tol_grad and tol_fun times ``scale``, which starts at al_tol_init and is
    # multiplied by al_tol_factor after each outer iteration until it reaches 1.
    scale = max(1.0, float(opt["al_tol_init"]))
    for outer in range(1, int(opt["al_max_outer"]) + 1):
        info["outer_iterations"] = outer
        status = s.inner(opt["tol_grad"] * scale, opt["tol_fun"] * scale)
        violation = state_violation(s.ocp, s.xs)
        history.append(violation)
        info["mu_al"] = s.al.mu
        if status != "converged":
            s.message = f"AL outer iteration {outer}: {s.message}"
            return status
        if violation <= opt["state_tol"] and scale == 1.0:
            s.message = f"{s.message}; state bounds met to {violation:.2g} after {outer} AL iteration(s)"
            return "converged"
        scale = max(1.0, scale * float(opt["al_tol_factor"]))
        if violation <= opt["state_tol"]:
            # Feasible at a loose tolerance: finish the inner solve at the tight one, with the
            # same multipliers (the stop is then the same test as without the schedule).
            scale = 1.0
            continue
        s.al.update(s.xs)
        if violation > opt["al_decrease"] * prev_violation:
            s.al.mu = min(s.al.mu * opt["mu_al_factor"], opt["mu_al_max"])
        prev_violation = violation
        # The AL term changed: the iterate's cost and the steps computed for the old one are stale.
        s.J_al = s.al.cost(s.xs)
        s.K_current = False
    s.message = f"state bounds violated by {violation:.3g} > state_tol after {outer} AL iterations"
    return "infeasible"
