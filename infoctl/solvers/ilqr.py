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
the backward pass is :func:`infoctl.solvers.lqr.backward_pass`, the state bounds go through
:class:`infoctl.solvers.augmented_lagrangian.AugmentedLagrangian`, and the closed-loop rollout is
one CasADi ``mapaccum`` (:func:`_forward_function`).
"""

from __future__ import annotations

import dataclasses
import math
import time

import casadi as ca
import numpy as np

from infoctl.numpy_call import NumpyCall
from infoctl.ocp import MAPACCUM_MAX_P, OCP, Derivatives, Solution
from infoctl.solvers.augmented_lagrangian import AugmentedLagrangian, state_violation
from infoctl.solvers.lqr import backward_pass, check_regularization
from infoctl.solvers.options import options_from

__all__ = ["solve_ilqr", "ILQROptions", "ALIASES"]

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
    lambda_factor: float = 1.6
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
        alphas = tuple(float(a) for a in np.atleast_1d(np.asarray(self.alphas, dtype=float)))
        if not alphas or min(alphas) <= 0:
            raise ValueError(f"alphas: expected positive step sizes, got {self.alphas!r}")
        object.__setattr__(self, "alphas", alphas)

    @classmethod
    def from_options(cls, given: dict) -> ILQROptions:
        """The options of a ``**options`` dict (Tassa's names accepted); TypeError naming an
        unknown key."""
        return options_from(cls, given, "solve_ilqr", ALIASES)


def _forward_function(ocp: OCP) -> ca.Function:
    """One CasADi Function for the whole closed-loop forward pass, built once per problem.

    ``fw(x0 (nx,), U (nu, T), X (nx, T), k (nu, T), Kv (nu*nx, T), alpha, p_f, u_min, u_max)
    -> (X_new[1..T] (nx, T), U_new (nu, T))`` with ``Kv[:, t]`` the column-major ``K[t]`` and
    ``p_f = ocp.dynamics_p()``, the entries of p the dynamics read (for the info-energy OCP one
    or a few dynamics parameters out of ~1e5 belief factors, which are then never copied).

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
        P = ca.MX.sym("p", ocp.np)
        J = ocp.cost_function()(ca.horzcat(X0, xs), us, P)
        return ca.Function("ilqr_forward", [X0, U, X, k_, K_, A, Pf, Lo, Hi, P], [xs, us, J])

    return ocp.cached("ilqr_forward", lambda: NumpyCall(ocp.cached_function("ilqr_forward_fn", make)))


def _finite_derivatives(d: Derivatives) -> bool:
    arrays = (d.fx, d.fu, d.lx, d.lu, d.lxx, d.luu, d.lux, d.hx, d.hxx)
    return all(np.all(np.isfinite(a)) for a in arrays) and math.isfinite(d.h)


class _ILQR:
    """State of one solve: the current iterate, its derivatives, the regularisation and counters."""

    def __init__(self, ocp: OCP, opt: dict, us: np.ndarray) -> None:
        self.ocp, self.opt = ocp, opt
        self.T, self.nx, self.nu = ocp.horizon, ocp.nx, ocp.nu
        self.timings = {"derivatives": 0.0, "backward": 0.0, "forward": 0.0}
        self.counts = {
            "derivatives": 0,
            "backward": 0,
            "backward_failures": 0,
            "forward": 0,
            "nonfinite": 0,
            "rejected": 0,
        }
        self.fw = _forward_function(ocp)
        self.p_f = ocp.dynamics_p()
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
        self.d: Derivatives | None = None  # raw derivatives at the iterate (None: not evaluated)
        self.prev: tuple | None = None  # last iterate, for when derivatives at a new one are not finite
        self.k = np.zeros((self.T, self.nu))
        self.K = np.zeros((self.T, self.nu, self.nx))
        self.K_current = False  # K was computed at the current iterate
        self.history: list[float] = []
        self.message = ""

    # -------------------------------------------------------------- numerics, never raising
    def rollout(
        self, alpha: float, k: np.ndarray, K: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, float] | None:
        """(xs, us, J) of the closed-loop rollout of step alpha (one Function call: the rollout
        and its true cost J); None when it is not finite."""
        t0 = time.perf_counter()
        try:
            # numpy (T, n) C-order is CasADi's (n, T); K[t] column-major is K[t].T row-major
            X, U, J = self.fw(
                self.ocp.x0, self.us, self.xs[:-1], k, K.transpose(0, 2, 1), alpha, self.p_f,
                self.ocp.u_min, self.ocp.u_max, self.ocp.p_value,
            )  # fmt: skip
            xs = np.vstack([self.ocp.x0, X.reshape(self.T, self.nx)])
            # fmin/fmax return the non-NaN argument, so a NaN input could hide behind a bound.
            us = np.clip(U.reshape(self.T, self.nu), self.ocp.u_min, self.ocp.u_max)
            J = float(J[0])
        except RuntimeError:
            return None
        finally:
            self.timings["forward"] += time.perf_counter() - t0
        if not (np.all(np.isfinite(xs)) and np.all(np.isfinite(us)) and math.isfinite(J)):
            return None
        return xs, us, J

    def true_cost(self, xs: np.ndarray, us: np.ndarray) -> float:
        t0 = time.perf_counter()
        try:
            c = float(np.sum(self.ocp.costs(xs, us)))
        except RuntimeError:
            c = math.nan
        self.timings["forward"] += time.perf_counter() - t0
        return c if math.isfinite(c) else math.nan

    def derivatives(self, xs: np.ndarray, us: np.ndarray) -> Derivatives | None:
        t0 = time.perf_counter()
        self.counts["derivatives"] += 1
        try:
            d = self.ocp.derivatives(xs, us)
        except RuntimeError:
            d = None
        self.timings["derivatives"] += time.perf_counter() - t0
        return d if d is not None and _finite_derivatives(d) else None

    def augmented(self, d: Derivatives) -> Derivatives:
        return d if self.al is None else self.al.augment(d, self.xs)

    def backward(self, d: Derivatives, reg: float) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        t0 = time.perf_counter()
        self.counts["backward"] += 1
        res = backward_pass(
            d, self.us, self.ocp.u_min, self.ocp.u_max, reg, self.k,
            regularization=self.regularization,
        )  # fmt: skip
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
        zeros_K = np.zeros((self.T, self.nu, self.nx))
        self.xs[:] = 0.0
        out = self.rollout(0.0, np.zeros((self.T, self.nu)), zeros_K)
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
        self.xs, self.us, self.J = out
        self.history.append(self.J)
        return True

    def inner(self, tol_grad: float | None = None, tol_fun: float | None = None) -> str:
        """iLQR on J (+ the AL term) from the current iterate; returns a status.

        ``tol_grad``, ``tol_fun``: the stopping tolerances of this solve (default: the options')."""
        opt = self.opt
        tol_grad = float(opt["tol_grad"] if tol_grad is None else tol_grad)
        tol_fun = float(opt["tol_fun"] if tol_fun is None else tol_fun)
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
            da = self.augmented(self.d)
            while True:
                res = self.backward(da, self.lam)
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
            k, K, dV = res
            self.k, self.K, self.K_current = k, K, True
            gnorm = self.gnorm(k)
            if gnorm < tol_grad and self.lam >= opt["lambda_grad"]:
                # A large lambda also makes k small, so Tassa's test needs lambda < lambda_grad; at a
                # stationary point that would leave only failing line searches until "diverged",
                # so the step is checked once more without regularisation.
                res0 = self.backward(da, 0.0)
                if res0 is not None and self.gnorm(res0[0]) < tol_grad:
                    k, K, dV = res0
                    self.k, self.K = k, K
                    gnorm = self.gnorm(k)
                    self.lam = 0.0
            if gnorm < tol_grad and self.lam < opt["lambda_grad"]:
                self.decrease()
                self.message = f"gradient criterion {gnorm:.3g} < tol_grad"
                return "converged"
            J_old = self.J + self.J_al
            accepted = None
            for alpha in opt["alphas"]:
                self.counts["forward"] += 1
                out = self.rollout(alpha, k, K)
                J_new = math.nan if out is None else out[2]
                if not math.isfinite(J_new):
                    self.counts["nonfinite"] += 1
                    continue
                J_al_new = self.al.cost(out[0]) if self.al is not None else 0.0
                dcost = J_old - (J_new + J_al_new)
                expected = -alpha * (dV[0] + alpha * dV[1])
                z = dcost / expected if expected > 0 else float(np.sign(dcost))
                if z > opt["z_min"]:
                    accepted = (out, J_new, J_al_new, dcost)
                    break
            if accepted is None:
                if not self.increase():
                    self.message = "lambda > lambda_max: no step of the line search reduced the cost"
                    return "diverged"
                continue
            (xs, us, _), J_new, J_al_new, dcost = accepted
            # The regularisation before the decrease goes with the previous iterate, so that undoing
            # a step also undoes the decrease (otherwise lambda cycles instead of growing).
            self.prev = (self.xs, self.us, self.d, self.J, self.lam, self.dlam)
            self.decrease()
            self.xs, self.us, self.J, self.J_al = xs, us, J_new, J_al_new
            self.d, self.K_current = None, False
            self.history.append(J_new)
            if dcost < tol_fun:
                self.message = f"cost change {dcost:.3g} < tol_fun"
                return "converged"
        self.message = f"max_iter = {opt['max_iter']} iterations reached"
        return "max_iterations"

    def gnorm(self, k: np.ndarray) -> float:
        """Tassa's relative step size: mean over t of max_i abs(k[t, i]) / (abs(u[t, i]) + 1)."""
        return float(np.mean(np.max(np.abs(k) / (np.abs(self.us) + 1.0), axis=1)))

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
        da = d if plain else self.augmented(d)
        # Unregularised first: that is the local LQR policy of the plan (what IPOPT's gains use).
        base = max(self.lam, self.opt["lambda_min"])
        for reg in (0.0, *(base * 10.0**j for j in range(12))):
            res = self.backward(da, reg)
            if res is not None:
                self.K, self.K_current = res[1], True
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
    lambda_factor     1.6                     growth factor of the change of lambda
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

    - Each iteration: derivatives at the iterate (one :meth:`OCP.derivatives` call), then
      :func:`backward_pass` with ``Quu + lambda I`` (or the state term of ``regularization="state"``;
      raise lambda and redo until it succeeds), then a
      backtracking line search over ``alphas`` with one mapped rollout and one mapped cost per step.
      A rollout or cost with NaN/Inf is a rejected step; no accepted step raises lambda.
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
        ``timings`` (seconds in ``derivatives``, ``backward``, ``forward``), and ``info`` with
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
    opt = dataclasses.asdict(options if options is not None else ILQROptions.from_options(kw))
    warm = _warm_multipliers(ocp, warm_start)
    us = ocp.check_inputs(u_init, "u_init")
    if not np.all(np.isfinite(us)):
        raise ValueError("u_init: contains NaN or Inf")
    us = np.clip(us, ocp.u_min, ocp.u_max)
    s = _ILQR(ocp, opt, us)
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
