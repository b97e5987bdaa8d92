"""Benchmarks of the planning machinery (issue 6): ``run_bench``, ``format_bench``, ``plot_bench``.

Measured in one run, every figure a median over repetitions, with ratios against baselines
measured in the same run:

1. MI value + gradient + Hessian per state: the fast whole-trajectory graph
   (:meth:`InformationModel.mi_expr` on a (dx, T) matrix, derivatives by the OCP's block-diagonal
   scheme) against the naive reference :mod:`infoctl.inference.reference` (the formulas as written, Lambda
   rebuilt per state), whose gradient and Hessian are central finite differences of the naive MI
   (2 dx^2 + 1 evaluations per state; the naive code has no derivatives of its own).
2. A whole iLQR plan and a whole IPOPT plan of Experiment 1 (median of the solves after the first,
   which builds the Functions and is reported as ``first_call_s``), fast path against the
   per-stage path (``Function.map`` of the per-state graph), with the real-time factor = plan
   time / (T dt) and the IPOPT / iLQR time ratio.
3. Scaling in T, T in {50, 100, 200, 400}, in two series: at the scenario's dt (a longer T plans
   a longer motion, a different problem) and at the scenario's T dt (a longer T is a finer grid
   of the same motion); iLQR plan time, iterations and J per T (full run: also IPOPT, and iLQR
   with ``regularization="state"`` at fixed dt), and the ratios to T = 100.
4. Scaling in N (a denser training grid of the arm, GP with the 675-point fit's fixed
   hyper-parameters), the sparse FITC GP (:mod:`infoctl.inference.sparse_gp`, M = 300) at N = 2028 (MI
   against the full GP along its plan) and N = 10092 (plan time against the N = 675 full plan;
   no full GP at that size), and the peak resident memory (``resource.getrusage``).
"""

from __future__ import annotations

import copy
import dataclasses
import resource
import statistics
import time
from pathlib import Path

import casadi as ca
import numpy as np

from .inference.information import information_model
from .solver_bench import format_solvers, run_solvers

__all__ = [
    "run_bench",
    "format_bench",
    "plot_bench",
    "info_energy_stage_cost_batch",
    "attach_trajectory_path",
]


def _median_time(fn, reps: int) -> float:
    ts = []
    for _ in range(max(1, reps)):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return float(statistics.median(ts))


def _peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


# ---------------------------------------------------------------------- the trajectory path
def info_energy_stage_cost_batch(scenario):
    """Whole-trajectory builder ``(X, U, p) -> (1, T)`` of the scenario's info-energy running
    cost (built once, by :class:`infoctl.scenarios.base.PlanningProblem`)."""
    return scenario.problem.cost_row


def attach_trajectory_path(scenario, check: bool = True) -> None:
    """Give the scenario's planning OCP the whole-trajectory cost (unless it already has one),
    checked against the per-stage cost on a rollout of the initial inputs."""
    ocp = scenario.problem.ocp
    if ocp.stage_cost_batch is not None:
        return
    ocp.set_stage_cost_batch(info_energy_stage_cost_batch(scenario))
    if check:
        o = scenario.plan_ocp(scenario.prior(), 0)
        us = scenario.u_init()
        xs = o.rollout(us)
        T = o.horizon
        ref = np.asarray(o.l.map("l_chk", "serial", T, [2], [])(xs[:T].T, us.T, o.p_dm)).reshape(-1)
        got = o.costs(xs, us)[:T]
        if not np.allclose(got, ref, rtol=1e-8, atol=1e-10):
            _detach(scenario)
            raise RuntimeError(
                f"trajectory cost differs from the per-stage cost by {np.abs(got - ref).max():g}"
            )


def _detach(scenario) -> None:
    scenario.problem.ocp.clear_stage_cost_batch()


def _with_horizon(scenario, T: int, gp=None, dt: float | None = None):
    cfg = copy.deepcopy(scenario.config)
    cfg["planning"]["horizon"] = int(T)
    if dt is not None:
        cfg["planning"]["dt"] = float(dt)
    return dataclasses.replace(scenario, config=cfg, _problem=None, gp=gp if gp is not None else scenario.gp)


def _dense_gp(scenario, grid: int, n_inducing: int = 0):
    """The scenario's GP on a denser training grid (``grid`` points per state axis, the kind's
    ``denser_training``), hyper-parameters of the scenario's own fit; ``n_inducing`` > 0: the
    sparse FITC GP with that many inducing inputs (no N x N matrix)."""
    from .inference.gp import GaussianProcess

    if scenario.spec.denser_training is None:
        raise ValueError(f"{scenario.path}: bench: the {scenario.kind} scenario has no denser training set")
    gp = scenario.gp
    X, Th, Y = scenario.spec.denser_training(scenario, grid)
    if n_inducing > 0:
        from .inference.sparse_gp import SparseGaussianProcess

        return SparseGaussianProcess.from_hyperparameters(
            X, Th, Y, gp.lengthscales, gp.signal_std, gp.noise_std, n_inducing, seed=0
        )
    return GaussianProcess(X, Th, Y, gp.lengthscales, gp.signal_std, gp.noise_std)


def _sparse_scaling(s, s2, T: int, reps: int, plan675_s: float, n_inducing: int = 300) -> list[dict]:
    """Sparse FITC rows of the scaling section: N = 2028 against the full GP s2 on the same data
    (MI along the full GP's iLQR plan), and N = 10092 (58 x 58 x 3), whose full GP is not built."""
    from .recognition import plan

    rows = []
    b = s.prior()
    for grid in (26, 58):
        sp = _dense_gp(s, grid, n_inducing)
        ss = _with_horizon(s, T, gp=sp)
        attach_trajectory_path(ss, check=False)
        row = {"N": sp.N, "T": T, "gp": f"FITC M={sp.M}", **_derivs_time(ss, reps)}
        row["ilqr_plan_s"] = time_plan(ss, "ilqr", 1)["plan_s"]
        row["plan_vs_full_675"] = row["ilqr_plan_s"] / plan675_s
        if grid == 26:
            xs = plan(s2, b, 0).x
            If = s2.problem.mutual_information(xs, s2.plan_ocp(b, 0).p_value)
            Is = ss.problem.mutual_information(xs, ss.plan_ocp(b, 0).p_value)
            big = If > 0.05 * If.max()
            row["mi_vs_full"] = {
                "rel_sum": float(abs(Is.sum() - If.sum()) / If.sum()),
                "max_rel_where_I_above_5pct_of_max": float((np.abs(Is - If)[big] / If[big]).max()),
            }
        rows.append(row)
    return rows


# ---------------------------------------------------------------------- MI per state
def _mi_derivative_fn(model, T: int) -> ca.Function:
    """(X (dx, T), p) -> (I (1, T), grad (dx, T), Hessian columns (dx, dx T)), fast path."""
    X, p = ca.MX.sym("X", model.dx, T), ca.MX.sym("p", model.n_params)
    I = model.mi_expr(X, p)
    g = ca.gradient(ca.sum2(I), X)
    cols = []
    for j in range(model.dx):
        seed = np.zeros((model.dx, T))
        seed[j] = 1.0
        cols.append(ca.jtimes(g, X, ca.DM(seed)))
    return ca.Function("mi_derivs", [X, p], [I, g, ca.horzcat(*cols)])


def naive_mi_derivatives(gp, x, mu, Sigma, h: float = 1e-4):
    """Naive MI, gradient and Hessian at x by central differences of the naive formulas."""
    from .inference.reference import mutual_information_naive

    x = np.asarray(x, float)
    dx = x.size
    f0 = mutual_information_naive(gp, x, mu, Sigma)
    g, H = np.zeros(dx), np.zeros((dx, dx))
    E = np.eye(dx) * h
    fp = [mutual_information_naive(gp, x + E[i], mu, Sigma) for i in range(dx)]
    fm = [mutual_information_naive(gp, x - E[i], mu, Sigma) for i in range(dx)]
    for i in range(dx):
        g[i] = (fp[i] - fm[i]) / (2 * h)
        H[i, i] = (fp[i] - 2 * f0 + fm[i]) / h**2
        for j in range(i + 1, dx):
            fpp = mutual_information_naive(gp, x + E[i] + E[j], mu, Sigma)
            fpm = mutual_information_naive(gp, x + E[i] - E[j], mu, Sigma)
            fmp = mutual_information_naive(gp, x - E[i] + E[j], mu, Sigma)
            fmm = mutual_information_naive(gp, x - E[i] - E[j], mu, Sigma)
            H[i, j] = H[j, i] = (fpp - fpm - fmp + fmm) / (4 * h * h)
    return f0, g, H


def _bench_mi(scenario, T: int, reps: int, naive_reps: int, naive_states: int) -> dict:
    model = information_model(scenario.gp)
    b = scenario.prior()
    p = ca.DM(model.pack(model.factors(b.mean, b.cov)))
    ocp = scenario.plan_ocp(b, 0)
    xs = ocp.rollout(scenario.u_init())[:T]
    fast = _mi_derivative_fn(model, T)
    fast(xs.T, p)
    t_fast = _median_time(lambda: fast(xs.T, p), reps) / T
    one = _mi_derivative_fn(model, 1)
    one(xs[0], p)
    t_one = _median_time(lambda: [one(x, p) for x in xs[:10]], reps) / 10
    sel = xs[:: max(1, T // naive_states)][:naive_states]
    t_naive = _median_time(
        lambda: [naive_mi_derivatives(scenario.gp, x, b.mean, b.cov) for x in sel], naive_reps
    ) / len(sel)
    I, g, Hc = (np.asarray(a) for a in fast(xs.T, p))
    f0, gn, Hn = naive_mi_derivatives(scenario.gp, xs[T // 2], b.mean, b.cov)
    t = T // 2
    Hf = np.column_stack([Hc[:, j * T + t] for j in range(model.dx)])
    return {
        "N": scenario.gp.N,
        "T": T,
        "fast_per_state_s": t_fast,
        "fast_single_state_s": t_one,
        "naive_per_state_s": t_naive,
        "speedup": t_naive / t_fast,
        "speedup_single_state": t_naive / t_one,
        "naive_derivatives": "central finite differences of the naive MI (2 dx^2 + 1 evaluations)",
        "check": {
            "mi_abs_err": float(abs(I[0, t] - f0)),
            "grad_rel_err": float(np.abs(g[:, t] - gn).max() / max(1e-12, np.abs(g[:, t]).max())),
            "hess_rel_err": float(np.abs(Hf - Hn).max() / max(1e-12, np.abs(Hf).max())),
        },
    }


# ---------------------------------------------------------------------- plans
def time_plan(scenario, solver: str, reps: int, **overrides) -> dict:
    from .recognition import solver_options
    from .solvers.ilqr import solve_ilqr
    from .solvers.shooting import solve_fatrop, solve_ipopt

    # The scenario's own solver options (as `infoctl plan` and the recognition loop use them).
    ocp = scenario.plan_ocp(scenario.prior(), 0)
    u0 = scenario.u_init()
    opts = solver_options(scenario, solver) | overrides
    if solver == "ilqr":
        run = lambda: solve_ilqr(ocp, u0, **opts)  # noqa: E731
    elif solver == "fatrop":
        run = lambda: solve_fatrop(ocp, u0, **opts)  # noqa: E731
    else:
        run = lambda: solve_ipopt(ocp, u0, **opts)  # noqa: E731
    t0 = time.perf_counter()
    sol = run()  # first solve includes building (and caching) the Functions / the NLP
    first = time.perf_counter() - t0
    # plan_s: median over `reps` solves after the first (a plan of the recognition loop reuses
    # the built Functions); the first solve is first_call_s.
    # the timings split is that of the median solve itself, so its shares of plan_s add up
    solves = sorted((run() for _ in range(max(1, reps))), key=lambda s: s.wall_time_s)
    times = [s.wall_time_s for s in solves]
    sol = solves[(len(solves) - 1) // 2]
    t = float(sol.wall_time_s)
    return {
        "solver": solver,
        "T": ocp.horizon,
        "plan_s": t,
        "plan_min_s": float(min(times)),  # the least disturbed solve, on a shared machine
        "first_call_s": first,
        "rtf": t / (ocp.horizon * scenario.dt),
        "iterations": sol.iterations,
        "status": sol.status,
        "cost": float(sol.cost),
        "timings": {k: float(v) for k, v in sol.timings.items()},
    }


def _derivs_time(scenario, reps: int) -> dict:
    ocp = scenario.plan_ocp(scenario.prior(), 0)
    us = scenario.u_init()
    xs = ocp.rollout(us)
    ocp.derivatives(xs, us)
    ocp.costs(xs, us)
    return {
        "derivatives_s": _median_time(lambda: ocp.derivatives(xs, us), reps),
        "costs_s": _median_time(lambda: ocp.costs(xs, us), reps),
    }


def _update_time(scenario, reps: int, obj: str | None = None) -> dict:
    """One recognition update from the prior (issue 6, item 3): the plan (iLQR, the scenario's
    options), its execution on the plant with sensor noise, and the belief update, each timed
    (medians over ``reps`` after one warm-up update that builds the Functions)."""
    from .inference.belief import update
    from .recognition import plan

    obj = scenario.names[0] if obj is None else obj
    plant = scenario.plant(obj)
    belief = scenario.prior()
    x0 = np.asarray(scenario.config["planning"]["x0"], float)
    form = scenario.config["belief"]["form"]
    phases: dict[str, list[float]] = {"plan_s": [], "execute_s": [], "belief_update_s": []}
    for k in range(max(1, reps) + 1):
        rng = np.random.default_rng(k)
        t0 = time.perf_counter()
        sol = plan(scenario, belief, 0, "ilqr")
        t1 = time.perf_counter()
        xs, _, ys = plant.execute(sol.policy, x0, scenario.horizon, rng)
        t2 = time.perf_counter()
        update(scenario.gp, xs, ys, belief.mean, belief.cov, form=form)
        t3 = time.perf_counter()
        if k == 0:
            continue  # warm-up: builds and caches the Functions
        for key, v in zip(phases, (t1 - t0, t2 - t1, t3 - t2), strict=True):
            phases[key].append(v)
    out = {key: float(statistics.median(v)) for key, v in phases.items()}
    out["total_s"] = sum(out.values())
    out["rtf"] = out["total_s"] / (scenario.horizon * scenario.dt)
    out["object"] = obj
    out["plan_status"] = sol.status
    out["plan_iterations"] = sol.iterations
    return out


def _finger_bench(path, reps: int, n_inducing: int = 150) -> dict:
    """Items (3)-(4) of issue 6 on the finger scenario: derivatives, one iLQR plan and one
    recognition update (N = 400, dy = 3, dx = 4, nu = 2); and the same plan with the FITC GP of
    ``n_inducing`` inducing inputs and the full GP's hyper-parameters (``[gp] sparse_inducing``),
    with the MI of both GPs along the FITC plan."""
    from .inference.sparse_gp import SparseGaussianProcess
    from .recognition import plan
    from .scenarios.base import load

    f = load(path)  # its planning OCP has the whole-trajectory cost already
    out = {"scenario": str(f.path), "N": f.gp.N, "T": f.horizon, "dt": f.dt}
    out.update(_derivs_time(f, reps))
    out["ilqr"] = time_plan(f, "ilqr", reps)
    out["update"] = _update_time(f, reps)
    g = f.gp
    sp = SparseGaussianProcess.from_hyperparameters(
        g.X, g.Theta, g.Y, g.lengthscales, g.signal_std, g.noise_std, n_inducing, seed=0
    )
    fs = dataclasses.replace(f, _problem=None, gp=sp)
    sparse = {"gp": f"FITC M={sp.M}", **_derivs_time(fs, reps), "ilqr": time_plan(fs, "ilqr", reps)}
    b = fs.prior()
    xs = plan(fs, b, 0).x
    If = f.problem.mutual_information(xs, f.plan_ocp(b, 0).p_value)
    Is = fs.problem.mutual_information(xs, fs.plan_ocp(b, 0).p_value)
    sparse["mi_vs_full_rel_sum"] = float(abs(Is.sum() - If.sum()) / If.sum())
    sparse["plan_vs_full"] = sparse["ilqr"]["plan_s"] / out["ilqr"]["plan_s"]
    out["sparse"] = sparse
    return out


def run_bench(
    quick: bool = False, scenario_path: str = "models/arm.toml", scenario=None, finger_path=None
) -> dict:
    """Run the benchmark; ``quick`` keeps it under a minute (fewer repetitions and sizes, no
    per-stage baseline plans, no finger). Returns a JSON-ready dict (see :func:`format_bench`).

    The full run also benchmarks the finger scenario (``finger_path``; default ``finger.toml``
    next to the scenario when it exists; ``False``: skip it)."""
    from .scenarios.base import load

    s = scenario if scenario is not None else load(scenario_path)
    reps = 3 if quick else 5
    out: dict = {"quick": bool(quick), "scenario": str(s.path), "N": s.gp.N, "T": s.horizon, "dt": s.dt}
    t_all = time.perf_counter()
    T = s.horizon
    out["mi"] = _bench_mi(s, T, reps, 1, 1 if quick else 5)
    out["peak_mb_after_mi"] = _peak_mb()

    # derivatives and costs over the trajectory: per-stage path vs trajectory path
    _detach(s)
    base = _derivs_time(s, 1 if quick else 3)
    attach_trajectory_path(s)
    fast = _derivs_time(s, reps)
    out["trajectory"] = {
        "per_stage": base,
        "fast": fast,
        "speedup_derivatives": base["derivatives_s"] / fast["derivatives_s"],
        "speedup_costs": base["costs_s"] / fast["costs_s"],
    }

    plans = {}
    for solver in ("ilqr", "ipopt", "fatrop"):
        plans[solver] = {"fast": time_plan(s, solver, 3 if quick else 5)}
    plans["ipopt_vs_ilqr"] = plans["ipopt"]["fast"]["plan_s"] / plans["ilqr"]["fast"]["plan_s"]
    plans["fatrop_vs_ipopt"] = plans["fatrop"]["fast"]["plan_s"] / plans["ipopt"]["fast"]["plan_s"]
    if not quick:
        _detach(s)
        for solver in ("ilqr",):
            plans[solver]["per_stage"] = time_plan(s, solver, 1)
            plans[solver]["speedup"] = plans[solver]["per_stage"]["plan_s"] / plans[solver]["fast"]["plan_s"]
        attach_trajectory_path(s)
    out["plans"] = plans
    out["update"] = _update_time(s, 1 if quick else 3)
    out["peak_mb_after_plans"] = _peak_mb()

    # scaling in T, two series: at the scenario's dt (a longer T is a longer motion, T dt) and at
    # the scenario's motion duration (a longer T is a finer time grid, dt = T0 dt0 / T).
    scal = []
    Ts = (50, 100) if quick else (50, 100, 200, 400)
    duration = T * s.dt
    rows_by_key: dict = {}
    plan_reps = 1 if quick else 5  # timed solves per plan (median), after the building one
    for series in ("fixed dt", "fixed duration"):
        for Tn in Ts:
            dt_n = s.dt if series == "fixed dt" else duration / Tn
            key = (Tn, round(dt_n, 12))
            if key not in rows_by_key:
                sT = _with_horizon(s, Tn, dt=dt_n)
                attach_trajectory_path(sT, check=False)
                row = {"N": s.gp.N, "T": Tn, "dt": dt_n, **_derivs_time(sT, reps)}
                runs = [("ilqr", "ilqr", {})]
                if not quick:
                    runs += [("ilqr_state", "ilqr", {"regularization": "state"}), ("ipopt", "ipopt", {})]
                for prefix, solver, overrides in runs:
                    pl = time_plan(sT, solver, plan_reps, **overrides)
                    row.update({f"{prefix}_{k}": pl[k] for k in ("iterations", "status", "cost")})
                    row[f"{prefix}_plan_s"] = pl["plan_s"]
                rows_by_key[key] = row
            scal.append({**rows_by_key[key], "series": series})
    for series, field, name in (
        ("fixed dt", "ilqr_plan_s", "plan_time_vs_T100"),
        ("fixed dt", "ilqr_state_plan_s", "plan_time_vs_T100_state_regularization"),
        ("fixed duration", "ilqr_plan_s", "plan_time_vs_T100_fixed_duration"),
    ):
        by_T = {r["T"]: r[field] for r in scal if r.get("series") == series and field in r}
        if 100 in by_T:
            out[name] = {str(Tn): by_T[Tn] / by_T[100] for Tn in by_T}
    if not quick:
        gp2 = _dense_gp(s, 26)  # 26 x 26 x 3 = 2028 training points
        s2 = _with_horizon(s, T, gp=gp2)
        attach_trajectory_path(s2, check=False)
        row = {"N": gp2.N, "T": T, **_derivs_time(s2, reps)}
        row["ilqr_plan_s"] = time_plan(s2, "ilqr", 1)["plan_s"]
        row["mi"] = _bench_mi(s2, T, reps, 1, 1)
        scal.append(row)
        scal += _sparse_scaling(s, s2, T, reps, plans["ilqr"]["fast"]["plan_s"])
    out["scaling"] = scal
    finger = Path(s.path).parent / "finger.toml"
    if not quick and finger_path is not False and (finger_path or finger.exists()):
        out["finger"] = _finger_bench(finger_path or finger, 3)
    out["solvers"] = run_solvers(quick)
    out["peak_mb"] = _peak_mb()
    out["total_s"] = time.perf_counter() - t_all
    return out


def format_bench(result: dict) -> str:
    """The benchmark result as a plain-text table."""
    mi = result["mi"]
    lines = [
        f"infoctl bench ({'quick' if result['quick'] else 'full'}): {result['scenario']}, "
        f"N = {result['N']}, T = {result['T']}, dt = {result['dt']}",
        "",
        f"{'MI + gradient + Hessian per state':<44}{'time':>12}{'vs naive':>12}",
        f"{'  naive (reference, central FD)':<44}{mi['naive_per_state_s'] * 1e3:>10.2f}ms{1.0:>11.0f}x",
        f"{'  fast, one state per call':<44}{mi['fast_single_state_s'] * 1e3:>10.3f}ms"
        f"{mi['speedup_single_state']:>11.0f}x",
        f"{'  fast, all T states per call':<44}{mi['fast_per_state_s'] * 1e3:>10.3f}ms{mi['speedup']:>11.0f}x",
        "",
    ]
    tr = result["trajectory"]
    lines += [
        f"{'one trajectory (T = ' + str(result['T']) + ')':<44}{'per-stage':>12}{'fast':>12}{'ratio':>8}",
        f"{'  ocp.derivatives':<44}{tr['per_stage']['derivatives_s'] * 1e3:>10.1f}ms"
        f"{tr['fast']['derivatives_s'] * 1e3:>10.1f}ms{tr['speedup_derivatives']:>7.1f}x",
        f"{'  ocp.costs':<44}{tr['per_stage']['costs_s'] * 1e3:>10.1f}ms"
        f"{tr['fast']['costs_s'] * 1e3:>10.1f}ms{tr['speedup_costs']:>7.1f}x",
        "",
        f"{'plan':<20}{'time':>10}{'RTF':>8}{'iters':>7}{'status':>16}{'per-stage':>12}{'ratio':>8}"
        f"{'fastest':>10}",
    ]
    for solver, d in result["plans"].items():
        if not isinstance(d, dict):
            continue
        f = d["fast"]
        ps = d.get("per_stage")
        lines.append(
            f"{solver:<20}{f['plan_s']:>9.2f}s{f['rtf']:>8.2f}{f['iterations']:>7}{f['status']:>16}"
            + (f"{ps['plan_s']:>11.1f}s{d['speedup']:>7.1f}x" if ps else f"{'-':>12}{'-':>8}")
            + (f"{f['plan_min_s']:>9.2f}s" if "plan_min_s" in f else "")
        )
    if "ipopt_vs_ilqr" in result["plans"]:
        lines.append(f"IPOPT plan time / iLQR plan time: {result['plans']['ipopt_vs_ilqr']:.2f}")
    if "fatrop_vs_ipopt" in result["plans"]:
        fa, ip = result["plans"]["fatrop"]["fast"], result["plans"]["ipopt"]["fast"]
        lines.append(
            f"fatrop plan time / IPOPT plan time: {result['plans']['fatrop_vs_ipopt']:.2f}; cost "
            f"{(fa['cost'] - ip['cost']) / abs(ip['cost']):.2e} relative to IPOPT's ({fa['status']})"
        )

    def update_line(name, u):
        return (
            f"{name:<20}{u['plan_s']:>9.2f}s{u['execute_s']:>10.3f}s{u['belief_update_s']:>10.3f}s"
            f"{u['total_s']:>9.2f}s{u['rtf']:>7.2f}  ({u['object']}, plan {u['plan_status']}, "
            f"{u['plan_iterations']} it)"
        )

    if "update" in result:
        lines += [
            "",
            f"{'recognition update':<20}{'plan':>10}{'execute':>11}{'belief':>11}{'total':>10}{'RTF':>7}",
            update_line("arm", result["update"]),
        ]
        if "finger" in result:
            lines.append(update_line("finger", result["finger"]["update"]))
    if "finger" in result:
        fr = result["finger"]

        def plan_text(il: dict) -> str:
            return (
                f"iLQR plan {il['plan_s']:.2f} s (RTF {il['rtf']:.2f}, {il['iterations']} iterations, "
                f"{il['status']}"
            )

        lines.append(
            f"finger (N = {fr['N']}, T = {fr['T']}): derivatives {fr['derivatives_s'] * 1e3:.1f} ms, "
            f"costs {fr['costs_s'] * 1e3:.1f} ms, {plan_text(fr['ilqr'])})"
        )
        if "sparse" in fr:
            sp = fr["sparse"]
            lines.append(
                f"finger, {sp['gp']}: derivatives {sp['derivatives_s'] * 1e3:.1f} ms, {plan_text(sp['ilqr'])}; "
                f"{sp['plan_vs_full']:.2f}x the full plan), MI vs full along its plan: "
                f"{100 * sp['mi_vs_full_rel_sum']:.1f} % (sum)"
            )
    t_rows = [r for r in result["scaling"] if "series" in r]
    if t_rows:
        lines += [
            "",
            f"{'scaling in T':<16}{'T':>5}{'dt':>8}{'derivs':>10}{'costs':>10}{'iLQR plan':>11}{'it':>5}"
            f"{'J':>10}{'IPOPT plan':>12}{'it':>5}{'J':>10}",
        ]
        for r in t_rows:
            ip = (
                f"{r['ipopt_plan_s']:>11.2f}s{r['ipopt_iterations']:>5}{r['ipopt_cost']:>10.3f}"
                if "ipopt_plan_s" in r
                else f"{'-':>12}{'-':>5}{'-':>10}"
            )
            if "ilqr_state_plan_s" in r and r["series"] == "fixed dt":
                ip += (
                    f"  iLQR, state regularisation: {r['ilqr_state_plan_s']:.2f} s, "
                    f"{r['ilqr_state_iterations']} it, J {r['ilqr_state_cost']:.3f}"
                    + ("" if r["ilqr_state_status"] == "converged" else f" ({r['ilqr_state_status']})")
                )
            lines.append(
                f"{r['series']:<16}{r['T']:>5}{r['dt']:>8.4f}{r['derivatives_s'] * 1e3:>8.1f}ms"
                f"{r['costs_s'] * 1e3:>8.1f}ms{r['ilqr_plan_s']:>10.2f}s{r['ilqr_iterations']:>5}"
                f"{r['ilqr_cost']:>10.3f}{ip}"
                + ("" if r["ilqr_status"] == "converged" else f"  (iLQR {r['ilqr_status']})")
            )
    for key, what in (
        ("plan_time_vs_T100", "at fixed dt (T dt grows)"),
        ("plan_time_vs_T100_state_regularization", "at fixed dt, state regularisation"),
        ("plan_time_vs_T100_fixed_duration", "at fixed T dt (dt shrinks)"),
    ):
        if key in result:
            ratios = ", ".join(f"T = {k}: {v:.2f}" for k, v in result[key].items())
            lines.append(f"iLQR plan time relative to T = 100, {what}: {ratios}")
    n_rows = [r for r in result["scaling"] if "series" not in r]
    if n_rows:
        lines += ["", f"{'scaling in N':<12}{'N':>6}{'T':>6}{'derivs':>11}{'costs':>11}{'iLQR plan':>11}  GP"]
    for r in n_rows:
        plan = f"{r['ilqr_plan_s']:>10.2f}s" if "ilqr_plan_s" in r else f"{'-':>11}"
        note = r.get("gp", "full")
        if "plan_vs_full_675" in r:
            note += f", plan {r['plan_vs_full_675']:.2f}x the N = {result['N']} full plan"
        if "mi_vs_full" in r:
            note += f", MI vs full: {100 * r['mi_vs_full']['rel_sum']:.3f} % (sum)"
        lines.append(
            f"{'':<12}{r['N']:>6}{r['T']:>6}{r['derivatives_s'] * 1e3:>9.1f}ms{r['costs_s'] * 1e3:>9.1f}ms{plan}"
            f"  {note}"
        )
    if "solvers" in result:
        split = {"arm": result["plans"]["ilqr"]["fast"]}
        if "finger" in result:
            split["finger"] = result["finger"]["ilqr"]
        lines += format_solvers(result["solvers"], split)
    lines += ["", f"peak memory (max RSS): {result['peak_mb']:.0f} MB; bench time {result['total_s']:.1f} s"]
    return "\n".join(lines)


def plot_bench(result: dict, path) -> None:
    """Scaling plot (derivative and plan times against T and N) and the per-state bar chart."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(1, 2, figsize=(10, 4))
    mi = result["mi"]
    names = ["naive", "fast (1 state)", "fast (all T)"]
    vals = [mi["naive_per_state_s"], mi["fast_single_state_s"], mi["fast_per_state_s"]]
    axs[0].bar(names, np.array(vals) * 1e3)
    axs[0].set_yscale("log")
    axs[0].set_ylabel("MI + grad + Hessian per state (ms)")
    N0 = result["N"]
    for series, mark in (("fixed dt", "-"), ("fixed duration", "--")):
        rows = [r for r in result["scaling"] if r.get("series") == series]
        if not rows:
            continue
        Ts = [r["T"] for r in rows]
        axs[1].plot(Ts, [r["derivatives_s"] for r in rows], "o" + mark, label=f"derivatives ({series})")
        axs[1].plot(Ts, [r["ilqr_plan_s"] for r in rows], "^" + mark, label=f"iLQR plan ({series})")
        if all("ipopt_plan_s" in r for r in rows):
            axs[1].plot(Ts, [r["ipopt_plan_s"] for r in rows], "v" + mark, label=f"IPOPT plan ({series})")
        if series == "fixed dt" and all("ilqr_state_plan_s" in r for r in rows):
            axs[1].plot(
                Ts, [r["ilqr_state_plan_s"] for r in rows], "^:", label="iLQR plan, state reg. (fixed dt)"
            )
        ref = {r["T"]: r["ilqr_plan_s"] for r in rows}
        if series == "fixed dt" and 100 in ref:
            axs[1].plot(Ts, [ref[100] * t / 100 for t in Ts], "k:", lw=0.8, label="linear in T from T = 100")
    for r in result["scaling"]:
        if r["N"] != N0:
            sparse = "gp" in r and r["gp"] != "full"
            axs[1].plot(
                [r["T"]],
                [r["derivatives_s"]],
                "r+" if sparse else "kx",
                label=f"derivatives, N={r['N']}" + (f" ({r['gp']})" if sparse else ""),
            )
    axs[1].set_xlabel("T")
    axs[1].set_ylabel("s")
    axs[1].set_xscale("log")
    axs[1].set_yscale("log")
    axs[1].legend(fontsize=7)
    fig.tight_layout()
    from .plots import save

    save(fig, path)
