"""Active recognition: plan, execute on the plant, update the belief, repeat (the paper's Steps 1-6).

For n = 0, 1, ...: plan an action from x0 with the belief ``N(mu_n, Sigma_n)`` and rho(n)
(controller ``info``), or take a baseline controller (``pd-high``, ``pd-low``, ``open-loop``);
execute it on the plant (the simulator with sensor noise, not the planning model) as the
feedback policy ``pi(t, x) = u[t] + K[t] (x - x[t])``; update the belief with the trajectory
update of :mod:`infoctl.inference.belief`; stop when ``||Sigma||_F^2 < eps`` or after ``n_max`` updates
(with ``[belief] stop = "decision"``: when the likelihood decision is settled,
:class:`~infoctl.inference.database.RunningDecision`, instead of the eps test).
The result is the database object nearest to the final mean (with ``[belief] decide = "likelihood"``: the object whose GP explains the touches best, :mod:`infoctl.inference.database`). Every plan starts from the
scenario's ``u_init`` (the paper's); with ``[solver] warm_start = true`` the plans after the
first start from the previous update's plan and its multipliers instead.

A plan whose solver does not converge is still executed when its best iterate is finite (the
status is recorded); a plan that is not finite, or a belief update that fails, stops the episode
with ``stop_reason`` saying why.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from .gain_bound import bounded_policy
from .inference.belief import BeliefUpdateError, GaussianBelief, update
from .inference.database import RunningDecision, decide_by_likelihood
from .ocp import Solution
from .results import versions
from .scenarios.base import Scenario
from .solvers.ilqr import ILQROptions, solve_ilqr
from .solvers.options import FatropOptions, IpoptOptions

if TYPE_CHECKING:  # imported where info-mpc or the joint belief runs, not by a plan
    from .online import OnlineRun

__all__ = [
    "CONTROLLERS",
    "SOLVERS",
    "UpdateRecord",
    "Episode",
    "run_episode",
    "plan",
    "solver_options",
    "solver_settings",
    "provenance",
    "episode_json",
    "online_json",
    "PLANNED",
]

CONTROLLERS = ("info", "info-mpc", "pd-high", "pd-low", "open-loop")
SOLVERS = ("ilqr", "ipopt", "fatrop")
#: the controllers that plan with a solver and an energy weight r
PLANNED = ("info", "info-mpc")


@dataclass
class UpdateRecord:
    """One update n: belief before it, the plan, what was executed, and what it cost.

    Shapes: plan_u (T, nu), plan_x (T+1, nx), plan_K (T, nu, nx); xs (T+1, nx), us (T, nu),
    ys (T+1, dy); mi_plan, mi_executed (T+1,) under the belief before the update.
    """

    n: int
    mean: np.ndarray
    cov: np.ndarray
    plan_u: np.ndarray | None
    plan_x: np.ndarray | None
    plan_K: np.ndarray | None
    xs: np.ndarray
    us: np.ndarray
    ys: np.ndarray
    mi_plan: np.ndarray | None
    mi_executed: np.ndarray
    energy: float
    max_abs_gain: float
    status: str
    iterations: int
    planning_time_s: float
    cost: float | None


@dataclass
class Episode:
    """A whole recognition run; ``beliefs`` has n_updates + 1 entries (the prior first)."""

    object: str
    controller: str
    solver: str | None
    r: float | None
    seed: int
    records: list[UpdateRecord] = field(default_factory=list)
    beliefs: list[GaussianBelief] = field(default_factory=list)
    recognized: str = ""
    correct: bool = False
    stop_reason: str = ""
    #: simulated seconds of motion until the stop (batch: updates x T x dt)
    interaction_time_s: float = 0.0
    #: info-mpc only: the :class:`~infoctl.online.OnlineRun` (belief trace, step compute times)
    online: OnlineRun | None = None

    @property
    def updates(self) -> int:
        return len(self.records)

    @property
    def energy(self) -> float:
        return float(sum(r.energy for r in self.records))

    @property
    def max_abs_gain(self) -> float:
        return float(max((r.max_abs_gain for r in self.records), default=0.0))

    @property
    def planning_time_s(self) -> float:
        return float(sum(r.planning_time_s for r in self.records))

    def updates_to_recognition(self, scenario: Scenario) -> int | None:
        """First n after which the nearest object is the true one and stays so; None if never."""
        true = scenario.object_index(self.object)
        nearest = [scenario.nearest(b) for b in self.beliefs[1:]]
        for k in range(len(nearest)):
            if all(i == true for i in nearest[k:]):
                return k + 1
        return None


def plan(
    scenario: Scenario,
    belief: GaussianBelief,
    n: int,
    solver: str = "ilqr",
    r=None,
    warm_start: Solution | None = None,
    **options,
) -> Solution:
    """One exploratory action from x0 for a belief and update index n.

    ``warm_start``: a previous plan of the same solver and scenario (another belief or n) to start
    from, its inputs (and for IPOPT its states) with its multipliers; None: from ``u_init``."""
    if solver not in SOLVERS:
        raise ValueError(f"solver: expected one of {', '.join(SOLVERS)}, got {solver!r}")
    ocp = scenario.plan_ocp(belief, n, r)
    opts = solver_options(scenario, solver) | options
    u0 = scenario.u_init() if warm_start is None else warm_start.u
    if solver == "ilqr":
        return solve_ilqr(ocp, u0, warm_start=warm_start, **opts)
    from .solvers.shooting import solve_fatrop, solve_ipopt  # an iLQR plan does not compile it

    x0 = None if warm_start is None else warm_start.x
    solve = solve_fatrop if solver == "fatrop" else solve_ipopt
    return solve(ocp, u_init=u0, x_init=x0, warm_start=warm_start, **opts)


def solver_options(scenario: Scenario, solver: str) -> dict:
    """The options a plan of this scenario passes to ``solver`` (from the ``[solver]`` section)."""
    s = scenario.config["solver"]
    if solver == "ilqr":
        return {
            "max_iter": s["max_iter"],
            "tol_fun": s["ilqr_tol_fun"],
            "mu_al_init": s["ilqr_mu_al"],
            "al_tol_init": s["ilqr_al_tol_init"],
            "al_tol_factor": s["ilqr_al_tol_factor"],
            "regularization": s["ilqr_regularization"],
            "lambda_factor": s["ilqr_lambda_factor"],
        }
    return {"max_iter": s["max_iter"], "tol": s["ipopt_tol"]}


def solver_settings(scenario: Scenario) -> dict:
    """Every option of both solvers as a plan of this scenario uses them (defaults included): the
    provenance recorded with every result."""
    return {
        "ilqr": dataclasses.asdict(ILQROptions.from_options(solver_options(scenario, "ilqr"))),
        "ipopt": dataclasses.asdict(IpoptOptions.from_options(solver_options(scenario, "ipopt"))),
        "fatrop": dataclasses.asdict(FatropOptions.from_options(solver_options(scenario, "fatrop"))),
    }


def provenance(scenario: Scenario, seed: int | None = None, extra: dict | None = None) -> dict:
    """What every result file records: the scenario file and its resolved configuration, the
    package versions, the solver options and, where given, the seed."""
    out = {
        "scenario": str(scenario.path),
        "config": scenario.resolved(),
        "versions": versions(),
        "solver_options": solver_settings(scenario),
    }
    if seed is not None:
        out["seed"] = seed
    if extra:
        out |= extra
    return out


def _pd_policy(scenario: Scenario, which: str) -> tuple[Callable, float]:
    c = scenario.config["controllers"]
    kp, kd = (float(v) for v in c["pd_high" if which == "pd-high" else "pd_low"])
    target = np.asarray(c["target"], float)
    nq = target.size // 2
    qd_idx, vd_idx = np.arange(0, 2 * nq, 2), np.arange(1, 2 * nq, 2)

    def policy(t, x):
        return kp * (target[qd_idx] - x[qd_idx]) + kd * (target[vd_idx] - x[vd_idx])

    return policy, max(kp, kd)


def run_episode(
    scenario: Scenario,
    obj: str,
    controller: str = "info",
    solver: str = "ilqr",
    r: float | None = None,
    seed: int = 0,
    n_max: int | None = None,
    solver_options: dict | None = None,
    progress: Callable[[str], None] | None = None,
    max_gain: float | None = None,
) -> Episode:
    """Run one recognition episode on object ``obj`` (a name of the scenario's database).

    ``max_gain``: bound on the info controller's executed feedback gains (0: none; None: the
    scenario's ``[controllers] max_gain``, 0 where the kind has no such key), see
    :mod:`infoctl.gain_bound`; an UpdateRecord's ``max_abs_gain`` is the executed gain."""
    if controller not in CONTROLLERS:
        raise ValueError(f"controller: expected one of {', '.join(CONTROLLERS)}, got {controller!r}")
    if not scenario.supports(controller):
        raise ValueError(
            f"{scenario.path}: --controller: {controller} needs the [controllers] section "
            "(target, pd_high, pd_low), which this scenario does not have"
        )
    true_idx = scenario.object_index(obj)
    plant = scenario.plant(obj)
    rng = np.random.default_rng(seed)
    bcfg = scenario.config["belief"]
    n_max = int(bcfg["n_max"] if n_max is None else n_max)
    T = scenario.horizon
    x0 = np.asarray(scenario.config["planning"]["x0"], float)
    belief = scenario.prior()
    ep = Episode(
        object=obj,
        controller=controller,
        solver=solver if controller in PLANNED else None,
        r=(float(scenario.config["planning"]["r"] if r is None else r) if controller in PLANNED else None),
        seed=seed,
        beliefs=[belief],
    )
    if controller == "info-mpc":  # online control, infoctl.online
        return _online_episode(scenario, ep, plant, rng, true_idx, n_max, solver_options or {}, progress)
    prob = scenario.problem
    ctl_cfg = scenario.config.get("controllers") or {}
    max_gain = float(ctl_cfg.get("max_gain", 0.0) if max_gain is None else max_gain)
    warm = bool(scenario.config["solver"]["warm_start"])
    # history "all": one joint update from the prior on every touch so far (OnlineBelief)
    from .inference.online_belief import OnlineBelief  # episodes only: not on a plan's path

    joint = (
        OnlineBelief(scenario.gp, belief.mean, belief.cov, bcfg["form"]) if bcfg["history"] == "all" else None
    )
    # the likelihood decision touch by touch: the stopping rule stop = "decision" and the decision
    running = (
        RunningDecision(scenario.decision_gp, scenario.thetas, belief.mean, belief.cov)
        if bcfg["decide"] == "likelihood"
        else None
    )
    sol = None
    for n in range(n_max):
        prev, sol = sol, None
        t0 = time.perf_counter()
        if controller == "info":
            start = prev if warm else None  # prev: this episode's last plan (same solver), or None
            sol = plan(scenario, belief, n, solver, r, warm_start=start, **(solver_options or {}))
            if not (np.all(np.isfinite(sol.u)) and np.all(np.isfinite(sol.K)) and np.all(np.isfinite(sol.x))):
                ep.stop_reason = f"plan {n} is not finite (solver status {sol.status}: {sol.message})"
                break
            # [controllers] max_gain > 0 bounds the executed gains (infoctl.gain_bound)
            policy, gain = bounded_policy(sol.u, sol.x, sol.K, max_gain)
        elif controller == "open-loop":
            u0 = np.asarray(scenario.config["planning"]["u_init"], float)
            policy, gain = (lambda t, x, u0=u0: u0), 0.0
        else:
            policy, gain = _pd_policy(scenario, controller)
        t_plan = time.perf_counter() - t0
        xs, us, ys = plant.execute(policy, x0, T, rng)
        p = prob.parameters(belief, n, 0.0, scenario.dynamics_parameters(belief))
        mi_exec = prob.mutual_information(xs, p)
        mi_plan = prob.mutual_information(sol.x, p) if sol is not None else None
        try:
            if joint is not None:
                # the earlier touches' moments re-matched at the current belief, then this touch:
                # the prior conditioned on every touch so far (posterior linearisation). One
                # step, not its fixed point: iterated to the fixed point after every touch the
                # belief stopped after one touch and held the true D less often (docs/method.md)
                joint.relinearize()
                joint.observe_trajectory(xs, ys)
                new_belief = joint.belief
            else:
                mu_new, S_new = update(scenario.gp, xs, ys, belief.mean, belief.cov, form=bcfg["form"])
                new_belief = GaussianBelief(mu_new, S_new)
        except (BeliefUpdateError, ValueError, np.linalg.LinAlgError) as e:
            ep.stop_reason = f"belief update {n} failed: {e}"
            break
        ep.records.append(
            UpdateRecord(
                n=n,
                mean=belief.mean,
                cov=belief.cov,
                plan_u=None if sol is None else sol.u,
                plan_x=None if sol is None else sol.x,
                plan_K=None if sol is None else sol.K,
                xs=xs,
                us=us,
                ys=ys,
                mi_plan=mi_plan,
                mi_executed=mi_exec,
                energy=float(np.sum(us**2) * scenario.dt),
                max_abs_gain=gain,
                status="n/a" if sol is None else sol.status,
                iterations=0 if sol is None else sol.iterations,
                planning_time_s=t_plan,
                cost=None if sol is None else float(sol.cost),
            )
        )
        belief = new_belief
        ep.beliefs.append(belief)
        if progress:
            progress(
                f"update {n}: mean {np.array2string(belief.mean, precision=3)}, "
                f"std {np.array2string(belief.std, precision=3)}, plan {t_plan:.2f} s"
                + ("" if sol is None else f" ({sol.status}, {sol.iterations} it)")
            )
        if running is not None:
            running.add(xs, ys)
        if bcfg["stop"] == "decision":
            if running.settled(bcfg["stop_stable"], bcfg["stop_margin"]):
                ep.stop_reason = (
                    f"decision settled: {scenario.names[running.decision]} after {bcfg['stop_stable']} "
                    f"touches in a row, margin {running.margin:.4g} >= {bcfg['stop_margin']:g} nats"
                )
                break
        elif belief.frobenius2 < bcfg["eps"]:
            ep.stop_reason = f"||Sigma||_F^2 = {belief.frobenius2:.3g} < eps = {bcfg['eps']:g}"
            break
    else:
        ep.stop_reason = f"n_max = {n_max} updates"
    ep.interaction_time_s = ep.updates * T * scenario.dt
    if running is not None:  # the database test of infoctl.inference.database
        idx = running.decision
    else:
        idx = scenario.nearest(ep.beliefs[-1])
    ep.recognized = scenario.names[idx]
    ep.correct = idx == true_idx
    return ep


def _online_episode(scenario, ep, plant, rng, true_idx, n_max, extra_options, progress) -> Episode:
    """Run info-mpc (:func:`infoctl.online.run_info_mpc`) and record it as an Episode with one
    record (the whole motion; its plan is the first replan) and beliefs [prior, final]."""
    from .online import run_info_mpc

    run = run_info_mpc(
        scenario,
        plant,
        rng,
        ep.r,
        ep.solver,
        solver_options(scenario, ep.solver) | extra_options,
        n_max=n_max,
        progress=progress,
    )
    prior = ep.beliefs[0]
    p = scenario.problem.parameters(prior, 0, 0.0, scenario.dynamics_parameters(prior))
    # in pieces of T + 1 states, the length whose Function the batch loop has built already
    K, n = scenario.horizon + 1, run.xs.shape[0]
    xp = np.vstack([run.xs, np.repeat(run.xs[-1:], (-n) % K, axis=0)])
    mi = np.concatenate(
        [scenario.problem.mutual_information(xp[i : i + K], p) for i in range(0, len(xp), K)]
    )[:n]
    first = run.first_plan
    statuses = [rp["status"] for rp in run.replans]
    ep.records.append(
        UpdateRecord(
            n=0,
            mean=prior.mean,
            cov=prior.cov,
            plan_u=None if first is None else first.u,
            plan_x=None if first is None else first.x,
            plan_K=None if first is None else first.K,
            xs=run.xs,
            us=run.us,
            ys=run.ys,
            mi_plan=None,
            mi_executed=mi,
            energy=float(np.sum(run.us**2) * scenario.dt),
            max_abs_gain=max((rp["max_abs_gain"] for rp in run.replans if rp["used"]), default=0.0),
            status=max(set(statuses), key=statuses.count) if statuses else "n/a",
            iterations=int(sum(rp["iterations"] for rp in run.replans)),
            planning_time_s=run.first_plan_s + float(sum(rp["time_s"] for rp in run.replans)),
            cost=None if first is None else float(first.cost),
        )
    )
    ep.beliefs.append(run.final)
    ep.online = run
    ep.interaction_time_s = run.interaction_time_s
    ep.stop_reason = run.stop_reason
    if scenario.config["belief"]["decide"] == "likelihood":  # as the batch loop decides
        idx, _ = decide_by_likelihood(
            scenario.decision_gp, [(run.xs, run.ys)], scenario.thetas, prior.mean, prior.cov
        )
    else:
        idx = scenario.nearest(run.final)
    ep.recognized = scenario.names[idx]
    ep.correct = idx == true_idx
    return ep


def online_json(run: OnlineRun, sc: Scenario) -> dict:
    """The info-mpc part of an episode's JSON: settings, step compute times, replans, belief trace."""
    sct = run.step_compute_s
    statuses: dict = {}
    for rp in run.replans:
        statuses[rp["status"]] = statuses.get(rp["status"], 0) + 1
    nearest = [sc.nearest(GaussianBelief(m, c)) for m, c in zip(run.means, run.covs, strict=True)]
    return {
        "mpc": dataclasses.asdict(run.settings),
        "step_compute_s": {
            "median": float(np.median(sct)) if sct.size else None,
            "max": float(np.max(sct)) if sct.size else None,
            "mean": float(np.mean(sct)) if sct.size else None,
        },
        # CPU time of the control thread per step (wall time minus waiting for a shared core)
        "step_cpu_s": {
            "median": float(np.median(run.step_cpu_s)) if run.step_cpu_s.size else None,
            "max": float(np.max(run.step_cpu_s)) if run.step_cpu_s.size else None,
        },
        # CPU time of info-mpc's background thread ([mpc] background_lag >= 1; infoctl.online)
        "background_cpu_s": run.background_cpu_s,
        # the plan made before motion (not a control step; infoctl.online)
        "first_plan_s": run.first_plan_s,
        "first_plan_status": run.first_plan_status,
        # the final belief relinearised to its fixed point after motion (infoctl.online)
        "final_relinearizations": run.final_relinearizations,
        "final_relinearize_s": run.final_relinearize_s,
        "replans": {
            "count": len(run.replans),
            "statuses": statuses,
            "failed_steps": [rp["step"] for rp in run.replans if not rp["used"]],
            "iterations_total": int(sum(rp["iterations"] for rp in run.replans)),
        },
        "reanchors": run.reanchors,
        "belief_trace": {
            "t": run.t.tolist(),
            "mean": run.means.tolist(),
            "std": np.sqrt(np.diagonal(run.covs, axis1=1, axis2=2)).tolist(),
            "nearest": [sc.names[i] for i in nearest],
        },
    }


def episode_json(ep: Episode, sc: Scenario) -> dict:
    """The JSON record of an episode (one entry per belief: the prior, then after each update)."""
    recs = ep.records
    return {
        "object": ep.object,
        "controller": ep.controller,
        "solver": ep.solver,
        "r": ep.r,
        "seed": ep.seed,
        "recognized": ep.recognized,
        "correct": bool(ep.correct),
        "updates": ep.updates,
        "updates_to_recognition": ep.updates_to_recognition(sc),
        "stop_reason": ep.stop_reason,
        "belief": [
            {"mean": b.mean.tolist(), "std": b.std.tolist(), "cov": b.cov.tolist()} for b in ep.beliefs
        ],
        "energy": {"per_update": [r.energy for r in recs], "total": ep.energy},
        "max_abs_gain": ep.max_abs_gain,
        "interaction_time_s": ep.interaction_time_s,
        "planning_time_s": ep.planning_time_s,
        "plans": [
            {
                "n": r.n,
                "status": r.status,
                "iterations": r.iterations,
                "cost": r.cost,
                "planning_time_s": r.planning_time_s,
                "mi_plan_sum": None if r.mi_plan is None else float(np.sum(r.mi_plan)),
                "mi_executed_sum": float(np.sum(r.mi_executed)),
                "max_abs_gain": r.max_abs_gain,
            }
            for r in recs
        ],
    } | ({} if ep.online is None else online_json(ep.online, sc))
