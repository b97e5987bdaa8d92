"""Online information control (controller ``info-mpc``): replan at the control rate from the current
state and belief, with a belief conditioned on every sample so far.

Notation (``docs/method.md``, "Online control"): control period dt, steps k = 0, 1, ...; state
x_k, input u_k, observation y_k; the receding horizon H (``[mpc] horizon``, default the scenario's
T). Every ``[mpc] replan_every`` = m steps the info-energy OCP of the scenario
(:class:`~infoctl.scenarios.base.PlanningProblem`, horizon H) is solved from x_k with the
planning belief, warm-started from the previous plan shifted by m steps (inputs, states and, for
iLQR, the augmented-Lagrangian multipliers of the state bounds; IPOPT gets the shifted primal
trajectory only), with at most ``[mpc] max_iter`` solver iterations (1: a real-time iteration).
Between replans the plan's inputs are applied with its feedback gains,
``u_k = u_bar_j + K_j (x_k - x_bar_j)`` (j steps into the plan), clipped by the plant.

- **The belief** takes every sample as it arrives (:class:`~infoctl.inference.online_belief.OnlineBelief`
  from the prior, window ``[mpc] window`` samples): ``y_0`` at ``x_0`` (the plant's first
  sample, as a batch touch has it), then ``y_k`` after every step.
- **Relinearisation**: every ``[mpc] relinearize_every`` steps (at k = m/2, 3m/2, ...: half a period
  out of phase with the planning-belief refresh, so that no step pays for both) the online belief re-matches the
  moments of its kept samples at its current posterior and conditions the prior on all of them
  again (:meth:`~infoctl.inference.online_belief.OnlineBelief.relinearize`); anchored at the wide
  prior for good, the joint Gaussian's linearisation error in theta would bound how certain the
  belief can become.
- **The planning belief** (the belief factors of the OCP, which cost tens of milliseconds to
  build) is refreshed from the online belief every ``[mpc] belief_refresh`` steps; between
  refreshes the plans use the last one. A refresh is spread over dy control steps, one output's
  epistemic factor per step (:meth:`~infoctl.inference.information.InformationModel.factor_parts`;
  at once when ``belief_refresh`` < dy): the belief of step k is planned with from step
  k + dy - 1 on, with rho(k dt), and no step pays for the whole refresh.
- **Background thread** (``[mpc] background_lag`` = L >= 1; 0: everything on the control
  thread, as above): one worker thread (:class:`Background`) computes, in order, the refresh
  started at step k (planned with from step k + L, not k + dy - 1), the relinearisation started at
  step s (on a copy of the online belief that takes every later sample, :class:`Shadow`; the
  online belief from sample s + L on) and the online belief's update with each sample, which runs
  beside the next replan (a replan does not read the online belief) and is waited for before that
  step's input is applied, so the stop is decided on the same sample. Where a job is not done
  when it is due, the control thread waits for it: the results are those of the same jobs on the
  control thread at the same steps, whatever the timing. On the arm (dy = 2) L = 1 is the control
  thread's schedule itself; a larger L gives the jobs L steps and changes the episode (later
  relinearisations, a staler planning belief; docs/method.md).
- **rho of elapsed time**: ``rho(t) = rho0 exp(-rho_decay (t / (T dt))^2)`` at the refresh time
  t = k dt. At t = n T dt (the start of batch touch n) it equals the batch loop's
  ``rho(n) = rho0 exp(-rho_decay n^2)``, so the online controller trades information against
  energy over contact time as the batch loop does over touches. A function of the information
  gathered would make the cost's weight depend on the noisy observations through a second path
  (the MI term already falls as the belief narrows); elapsed time is deterministic and gives the
  same schedule in every episode.
- **Stop**: when ``||Sigma||_F^2 < eps`` (``[belief] eps``) after a sample, or after
  ``[mpc] max_time_s`` seconds of motion (default: ``n_max`` touches, ``n_max T dt``). With
  ``[belief] stop = "decision"`` the eps test is replaced by the batch loop's decision rule
  (:class:`~infoctl.inference.database.RunningDecision`) on windows of T samples (T the
  scenario's planning horizon, a batch touch's length; samples 0..T-1, T..2T-1, ..., each
  scored once): after each window, stop when the last ``stop_stable`` windows gave the same
  object and the margin is ``>= stop_margin`` nats.
- **A failed replan** (an exception of the solver, status ``failed``, or a plan that is not
  finite) keeps the previous plan's remaining inputs and gains; its status is recorded and the
  episode goes on. Past the end of the previous plan its last input is held without feedback;
  before any plan succeeded, the scenario's ``u_init`` is applied.

- **Before motion** (the robot at rest at x0, as a controller plans before it starts a touch):
  the planning belief of the prior and the first plan, solved with the solver's own options
  (converged, not ``[mpc] max_iter``); it is applied from step 0. Its wall time is
  ``first_plan_s``, not a control step (it includes building the Functions when the process has
  not built them yet).
- **After motion**: the final belief is the online belief relinearised to its fixed point
  (``relinearize(FIXED_POINT_ITERATIONS, FIXED_POINT_TOL)``), timed as ``final_relinearize_s``.

``step_compute_s`` is the wall time of each control step's computation: the relinearisation
and the planning-belief refresh (when due), the replan (when due) and the belief update (with a
background thread: the waits for them), not the plant's simulation; ``step_cpu_s`` is the same step's CPU time of the control thread (what it
takes on a core of its own: wall time minus the waiting on a machine shared with other jobs).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from .config import ConfigError
from .inference.belief import BeliefUpdateError, GaussianBelief
from .inference.database import RunningDecision
from .inference.online_belief import FIXED_POINT_ITERATIONS, FIXED_POINT_TOL, OnlineBelief
from .ocp import Solution
from .scenarios.base import PlanningProblem, Scenario
from .solvers.ilqr import ILQRSolver, solve_ilqr
from .solvers.shooting import solve_ipopt

__all__ = ["MPCSettings", "OnlineRun", "mpc_settings", "rho_of_time", "shift_plan", "run_info_mpc"]


@dataclass(frozen=True)
class MPCSettings:
    """The ``[mpc]`` section resolved against the scenario (defaults filled in)."""

    horizon: int
    replan_every: int
    max_iter: int
    max_time_s: float
    belief_refresh: int
    relinearize_every: int
    window: int | None
    background_lag: int = 0


def mpc_settings(scenario: Scenario, n_max: int | None = None) -> MPCSettings:
    """The scenario's ``[mpc]`` settings; ConfigError ``<file>: mpc.<key>: ...`` when they do not fit."""
    m, T, dt = scenario.config["mpc"], scenario.horizon, scenario.dt
    H = int(m["horizon"] or T)
    n_max = int(scenario.config["belief"]["n_max"] if n_max is None else n_max)
    max_time = float(m["max_time_s"] if m["max_time_s"] is not None else n_max * T * dt)
    if m["replan_every"] > H:
        raise ConfigError(
            f"{scenario.path}: mpc.replan_every: must be <= the horizon {H} (mpc.horizon), got {m['replan_every']}"
        )
    if max_time < dt:
        raise ConfigError(
            f"{scenario.path}: mpc.max_time_s: must be >= planning.dt = {dt:g}, got {max_time:g}"
        )
    lag = int(m.get("background_lag") or 0)
    for key in ("belief_refresh", "relinearize_every"):
        # a job is put to use before the next one of its kind starts
        if lag > m[key]:
            raise ConfigError(
                f"{scenario.path}: mpc.background_lag: must be <= mpc.{key} = {m[key]}, got {lag}"
            )
    return MPCSettings(
        horizon=H,
        replan_every=int(m["replan_every"]),
        max_iter=int(m["max_iter"]),
        max_time_s=max_time,
        belief_refresh=int(m["belief_refresh"]),
        relinearize_every=int(m["relinearize_every"]),
        window=None if m["window"] is None else int(m["window"]),
        background_lag=lag,
    )


def rho_of_time(problem: PlanningProblem, t: float, touch_s: float) -> float:
    """rho(t) = rho0 exp(-rho_decay (t / touch_s)^2), touch_s = T dt (module docstring)."""
    return problem.rho0 * float(np.exp(-problem.rho_decay * (t / touch_s) ** 2))


def shift_plan(sol: Solution, s: int) -> Solution:
    """The plan ``s`` steps on: inputs, states, gains and the AL multipliers of the state bounds
    advanced by s, the last entry repeated at the end (the warm start of the next replan)."""

    def sh(a):
        a = np.asarray(a)
        return np.concatenate([a[s:], np.repeat(a[-1:], min(s, a.shape[0]), axis=0)])[: a.shape[0]]

    info = dict(sol.info)
    mult = info.get("al_multipliers")
    if mult is not None:
        info["al_multipliers"] = {k: sh(v) for k, v in mult.items()}
    return dataclasses.replace(sol, u=sh(sol.u), x=sh(sol.x), K=sh(sol.K), info=info)


@dataclass
class OnlineRun:
    """What one info-mpc episode did.

    Shapes (n control steps): xs (n+1, nx), us (n, nu), ys (n+1, dy); t (n+1,) simulated time of
    each sample; means (n+1, dtheta), covs (n+1, dtheta, dtheta) the online belief after each
    sample; step_compute_s (n,) wall time and step_cpu_s (n,) CPU time of this thread per
    control step (the CPU time does not count waiting for a core a loaded machine shares); replans: one dict per replan (step, status, iterations, cost,
    time_s, used).
    """

    xs: np.ndarray
    us: np.ndarray
    ys: np.ndarray
    t: np.ndarray
    means: np.ndarray
    covs: np.ndarray
    step_compute_s: np.ndarray
    step_cpu_s: np.ndarray
    replans: list[dict] = field(default_factory=list)
    first_plan: Solution | None = None
    first_plan_s: float = 0.0
    first_plan_status: str = ""
    final_mean: np.ndarray | None = None
    final_cov: np.ndarray | None = None
    final_relinearizations: int = 0
    final_relinearize_s: float = 0.0
    stop_reason: str = ""
    reanchors: int = 0
    settings: MPCSettings | None = None
    #: CPU time of the background thread (``[mpc] background_lag`` >= 1): the refreshes and
    #: relinearisations it computed, and the samples it gave the relinearised copies
    background_cpu_s: float = 0.0

    @property
    def interaction_time_s(self) -> float:
        """Simulated seconds of motion until the stop."""
        return float(self.us.shape[0] * (self.t[1] - self.t[0])) if self.us.shape[0] else 0.0

    @property
    def final(self) -> GaussianBelief:
        """The final belief: the online belief after the last sample, relinearised to its fixed
        point (``final_mean``, ``final_cov``) when that succeeded."""
        if self.final_mean is not None:
            return GaussianBelief(self.final_mean, self.final_cov)
        return GaussianBelief(self.means[-1], self.covs[-1])


def horizon_scenario(scenario: Scenario, H: int) -> Scenario:
    """The scenario with planning horizon H (its planning problem built once and kept in extras)."""
    if H == scenario.horizon:
        return scenario
    cache = scenario.extras.setdefault("mpc_horizon_scenarios", {})
    if H not in cache:
        cfg = dict(scenario.config)
        cfg["planning"] = dict(cfg["planning"], horizon=H)
        cache[H] = dataclasses.replace(scenario, config=cfg, _problem=None)
    return cache[H]


def _planning_ocp(
    prob: PlanningProblem, sh: Scenario, belief: GaussianBelief, r: float, t: float, touch_s: float, npi: int
):
    """The receding-horizon OCP template with the planning belief ``belief`` and rho(t)."""
    p = prob.parameters(belief, 0, r, sh.dynamics_parameters(belief))
    p[npi] = rho_of_time(prob, t, touch_s)
    return prob.ocp.with_parameters(p)


class Background:
    """The background thread of info-mpc (``[mpc] background_lag`` >= 1): one worker thread,
    its jobs run in the order submitted; ``cpu_s`` is their CPU time. Their heavy parts (the QR
    factorisations of the epistemic factors, :func:`infoctl.linalg.qr`, and the BLAS products)
    release the GIL, so on a machine with a second core they run beside the control thread."""

    def __init__(self) -> None:
        self.pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="info-mpc")
        self.cpu_s = 0.0

    def submit(self, fn: Callable, *args) -> Future:
        return self.pool.submit(self._timed, fn, args)

    def _timed(self, fn: Callable, args: tuple):
        c = time.thread_time()
        try:
            return fn(*args)
        finally:
            self.cpu_s += time.thread_time() - c  # written by the worker only

    def close(self) -> None:
        self.pool.shutdown(wait=True)


def observe_both(online: OnlineBelief, shadow: Shadow | None, x, y) -> None:
    """``online.observe(x, y)`` and, when that succeeded, the same sample for the relinearised
    copy in progress (one background job, so that both see the samples in order)."""
    online.observe(x, y)
    if shadow is not None:
        shadow.belief.observe(x, y)


class Shadow:
    """A relinearisation on the background thread: a copy of the online belief, relinearised
    there, that takes every sample the control thread observes until it is put to use with
    sample ``due``; it is then the online belief the control thread would have had with the
    relinearisation at step ``start`` on its own thread (the same computations, in order)."""

    def __init__(self, background: Background, online: OnlineBelief, start: int, due: int) -> None:
        self.background, self.start, self.due = background, start, due
        self.belief = online.copy()
        self.jobs = [background.submit(self.belief.relinearize)]

    def result(self) -> OnlineBelief:
        """The relinearised belief once every sample given to it is in (waits for them);
        raises what the first job that failed raised."""
        for job in self.jobs:
            job.result()
        return self.belief


def _finite(sol: Solution) -> bool:
    return bool(np.all(np.isfinite(sol.u)) and np.all(np.isfinite(sol.K)) and np.all(np.isfinite(sol.x)))


def run_info_mpc(
    scenario: Scenario,
    plant,
    rng: np.random.Generator,
    r: float,
    solver: str,
    options: dict,
    n_max: int | None = None,
    progress: Callable[[str], None] | None = None,
) -> OnlineRun:
    """One info-mpc episode on ``plant`` (the module docstring has the algorithm).

    Args: scenario; plant with the stepwise ``start``/``advance``; rng (sensor noise); r energy
    weight; solver ``"ilqr"`` or ``"ipopt"``; options the solver's (``max_iter`` is replaced by
    ``[mpc] max_iter``); n_max sets the default ``max_time_s``.
    """
    st = mpc_settings(scenario, n_max)
    sh = horizon_scenario(scenario, st.horizon)
    prob = sh.problem
    bcfg = scenario.config["belief"]
    dt, touch_s = scenario.dt, scenario.horizon * scenario.dt
    npi = prob.model.n_params
    # final_gains off: the gains of the iteration's own backward pass (a real-time iteration
    # takes one derivative evaluation, not two)
    opts = dict(options) | (
        {"max_iter": st.max_iter, "final_gains": False} if solver == "ilqr" else {"max_iter": st.max_iter}
    )
    n_steps = max(1, int(round(st.max_time_s / dt)))
    prior = scenario.prior()
    online = OnlineBelief(scenario.gp, prior.mean, prior.cov, bcfg["form"], max_samples=st.window)
    x0 = np.asarray(scenario.config["planning"]["x0"], float)
    u_hold = np.asarray(scenario.config["planning"]["u_init"], float)
    x, y = plant.start(x0, rng)
    xs, us, ys, ts = [x], [], [y], [0.0]
    means, covs, compute, cpu = [], [], [], []
    replans: list[dict] = []
    stop = ""
    # stop = "decision": the likelihood decision on windows of one batch touch's length
    running = (
        RunningDecision(scenario.decision_gp, scenario.thetas, prior.mean, prior.cov)
        if bcfg["stop"] == "decision"
        else None
    )
    window = scenario.horizon
    try:
        online.observe(x, y)
    except (BeliefUpdateError, ValueError) as e:
        stop = f"belief update at t = 0 failed: {e}"
    means.append(online.mean)
    covs.append(online.cov)
    plan: Solution | None = None  # the plan being applied
    j = 0  # steps into it
    first_plan = None
    # Before motion (the arm at rest at x0): the planning belief of the prior and the first plan,
    # solved with the solver's own options (not max_iter), as a controller plans before it
    # starts a touch. Timed apart (first_plan_s), not a control step.
    tf = time.perf_counter()
    ocp_base = _planning_ocp(prob, sh, online.belief, r, 0.0, touch_s, npi)
    first_status, first_message = "", ""
    if not stop:
        try:
            if solver == "ilqr":
                sol = solve_ilqr(ocp_base.with_x0(x), sh.u_init(), **options)
            else:
                sol = solve_ipopt(ocp_base.with_x0(x), u_init=sh.u_init(), **options)
            first_status, first_message = sol.status, sol.message
            if sol.status != "failed" and _finite(sol):
                plan = first_plan = sol
        except (ValueError, np.linalg.LinAlgError, RuntimeError) as e:
            first_status, first_message = "error", str(e)
    first_plan_s = time.perf_counter() - tf
    refresh = None  # (factor pieces, belief, t) of a planning-belief refresh in progress
    rti: ILQRSolver | None = None  # the replans' iLQR, kept across them
    lag = st.background_lag
    background = Background() if lag else None
    pending: tuple[Future, int] | None = None  # background refresh: (its OCP, the step it is used)
    shadow: Shadow | None = None  # background relinearisation in progress
    # background: the online belief's update with the last sample runs beside the next replan
    # (it does not need that sample); it is waited for before the input of the step is applied
    update: Future | None = None

    def settle(k: int) -> str:
        """Wait for the background update with sample k (and put a relinearisation due with
        it to use) and record it as the control thread would have right after it; returns the
        reason to stop ("" to go on)."""
        nonlocal update, shadow, online
        job, update = update, None
        why = ""
        try:
            job.result()
        except (BeliefUpdateError, ValueError, np.linalg.LinAlgError) as e:
            why = f"belief update at step {k} failed: {e}"
        if not why and shadow is not None and k == shadow.due:
            try:
                online = shadow.result()
            except (BeliefUpdateError, ValueError, np.linalg.LinAlgError) as e:
                why = f"relinearisation at step {shadow.start} failed: {e}"
            shadow = None
        certain = record(k)  # recorded also when the update failed (the belief is then unchanged)
        return why or certain

    def record(k: int) -> str:
        """Append the online belief after sample k; the stop reason when it is certain."""
        means.append(online.mean)
        covs.append(online.cov)
        f2 = float(np.sum(online.cov**2))
        if progress and k % max(1, int(round(0.1 / dt))) == 0:
            progress(
                f"t = {k * dt:.2f} s: mean {np.array2string(online.mean, precision=3)}, "
                f"||Sigma||_F^2 {f2:.3g}, step {1e3 * compute[-1]:.1f} ms ({replans[-1]['status'] if replans else 'first plan'})"
            )
        if running is not None:
            if (k + 1) % window:
                return ""
            running.add(np.array(xs[k + 1 - window : k + 1]), np.array(ys[k + 1 - window : k + 1]))
            if not running.settled(bcfg["stop_stable"], bcfg["stop_margin"]):
                return ""
            return (
                f"decision settled: {scenario.names[running.decision]} after {bcfg['stop_stable']} "
                f"windows of {window} samples in a row, margin {running.margin:.4g} >= "
                f"{bcfg['stop_margin']:g} nats at t = {k * dt:.2f} s"
            )
        return (
            f"||Sigma||_F^2 = {f2:.3g} < eps = {bcfg['eps']:g} at t = {k * dt:.2f} s"
            if f2 < bcfg["eps"]
            else ""
        )

    k = 0
    try:
        while not stop and k < n_steps:
            t0, c0 = time.perf_counter(), time.thread_time()
            if background is not None and update is not None:
                due = k % st.relinearize_every == st.relinearize_every // 2 or k % st.belief_refresh == 0
                if due:  # what starts here reads the belief with sample k
                    stop = settle(k)
                    if stop:
                        compute[-1] += time.perf_counter() - t0
                        cpu[-1] += time.thread_time() - c0
                        break
            if background is None:
                # half a period out of phase with the planning-belief refresh (both every 10
                # steps by default), so that no control step pays for both
                if k and k % st.relinearize_every == st.relinearize_every // 2:
                    try:
                        online.relinearize()
                    except (BeliefUpdateError, ValueError, np.linalg.LinAlgError) as e:
                        stop = f"relinearisation at step {k} failed: {e}"
                        break
                if k and k % st.belief_refresh == 0:
                    b = online.belief
                    refresh = (prob.model.factor_parts(b.mean, b.cov), b, k * dt)
                    if st.belief_refresh < prob.model.dy:  # more often than it has pieces: at once
                        for _ in refresh[0]:
                            pass
                if refresh is not None:  # one output's factors per step; the OCP when all are done
                    done = next(refresh[0], None) if st.belief_refresh >= prob.model.dy else True
                    if done is not None:
                        ocp_base = _planning_ocp(prob, sh, refresh[1], r, refresh[2], touch_s, npi)
                        refresh = None
            else:
                # a refresh started lag steps ago (the control thread waits for it here if it
                # is not done), then what starts at this step; a relinearisation started at
                # step s is put to use with sample s + lag (settle)
                if pending is not None and k == pending[1]:
                    ocp_base = pending[0].result()
                    pending = None
                if k and k % st.relinearize_every == st.relinearize_every // 2:
                    shadow = Shadow(background, online, k, k + lag)
                if k and k % st.belief_refresh == 0:
                    b = online.belief
                    job = background.submit(_planning_ocp, prob, sh, b, r, k * dt, touch_s, npi)
                    pending = (job, k + lag)
            if k % st.replan_every == 0 and not (k == 0 and plan is not None):
                ocp = ocp_base.with_x0(x)
                warm = None if plan is None else shift_plan(plan, j)
                u0 = sh.u_init() if warm is None else warm.u
                tp = time.perf_counter()
                status, sol, message = "", None, ""
                try:
                    if solver == "ilqr":
                        if rti is None:  # the replans' options are validated and converted once
                            rti = ILQRSolver(**opts)
                        sol = rti.solve(ocp, u0, warm_start=warm)
                    else:
                        sol = solve_ipopt(ocp, u_init=u0, x_init=None if warm is None else warm.x, **opts)
                    status, message = sol.status, sol.message
                except (ValueError, np.linalg.LinAlgError, RuntimeError) as e:
                    status, message = "error", str(e)
                used = sol is not None and status != "failed" and _finite(sol)
                replans.append(
                    {
                        "step": k,
                        "status": status if used or status == "error" else f"{status} (not used)",
                        "iterations": 0 if sol is None else int(sol.iterations),
                        "cost": None if sol is None or not np.isfinite(sol.cost) else float(sol.cost),
                        "time_s": time.perf_counter() - tp,
                        "used": bool(used),
                        "max_abs_gain": float(np.abs(sol.K).max()) if used else None,
                        "message": message,
                    }
                )
                if used:
                    plan, j = sol, 0
            if update is not None:
                stop = settle(k)
                if stop:  # the replan of this step is not used: the episode ended with sample k
                    if replans and replans[-1]["step"] == k:
                        replans.pop()
                    compute[-1] += time.perf_counter() - t0
                    cpu[-1] += time.thread_time() - c0
                    break
            if plan is None:
                u = u_hold
            elif j < plan.u.shape[0]:
                u = plan.policy(j, x)
            else:
                u = plan.u[-1]
            t_ctl, c_ctl = time.perf_counter() - t0, time.thread_time() - c0
            x, u_applied, y = plant.advance(u, rng)
            t1, c1 = time.perf_counter(), time.thread_time()
            if background is not None:
                # the online belief and the relinearised copy take it in one job, in order
                update = background.submit(observe_both, online, shadow, x, y)
                if shadow is not None:
                    shadow.jobs.append(update)
            else:
                try:
                    online.observe(x, y)
                except (BeliefUpdateError, ValueError, np.linalg.LinAlgError) as e:
                    stop = f"belief update at step {k + 1} failed: {e}"
            compute.append(t_ctl + time.perf_counter() - t1)
            cpu.append(c_ctl + time.thread_time() - c1)
            xs.append(x)
            us.append(u_applied)
            ys.append(y)
            ts.append((k + 1) * dt)
            j += 1
            k += 1
            if background is None:
                certain = record(k)
                stop = stop or certain
        if update is not None:  # the last sample's update: its wait is the last step's
            t0, c0 = time.perf_counter(), time.thread_time()
            last = settle(k)
            stop = stop or last
            compute[-1] += time.perf_counter() - t0
            cpu[-1] += time.thread_time() - c0
        if shadow is not None and not stop.startswith("belief update"):
            # stopped before a background relinearisation was put to use: the final belief
            # starts from it, as it would have from the relinearisation on the control thread
            try:
                online = shadow.result()
            except (BeliefUpdateError, ValueError, np.linalg.LinAlgError) as e:
                stop = f"{stop}; relinearisation at step {shadow.start} failed: {e}"
            shadow = None
    finally:
        if background is not None:
            background.close()
    if not stop:
        stop = f"max_time_s = {st.max_time_s:g} s of motion"
    # After motion: the final belief at the fixed point of the relinearisation (the stop may
    # come right after one relinearisation from a far wider anchor); not a control step.
    tf = time.perf_counter()
    final_mean, final_cov = online.mean, online.cov
    final_iterations = 0
    try:
        final_iterations = online.relinearize(FIXED_POINT_ITERATIONS, FIXED_POINT_TOL)
        final_mean, final_cov = online.mean, online.cov
    except (BeliefUpdateError, ValueError, np.linalg.LinAlgError) as e:
        stop = f"{stop}; final relinearisation failed ({e}): the last online belief kept"
    final_s = time.perf_counter() - tf
    nu = prob.ocp.nu
    return OnlineRun(
        xs=np.array(xs),
        us=np.array(us).reshape(-1, nu),
        ys=np.array(ys),
        t=np.array(ts),
        means=np.array(means),
        covs=np.array(covs),
        step_compute_s=np.array(compute),
        step_cpu_s=np.array(cpu),
        replans=replans,
        first_plan=first_plan,
        first_plan_s=first_plan_s,
        final_mean=final_mean,
        final_cov=final_cov,
        final_relinearizations=final_iterations,
        final_relinearize_s=final_s,
        first_plan_status=first_status if not first_message else f"{first_status}: {first_message}",
        stop_reason=stop,
        reanchors=online.reanchors,
        settings=st,
        background_cpu_s=0.0 if background is None else background.cpu_s,
    )
