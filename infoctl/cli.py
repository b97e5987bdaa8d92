"""Command line: ``infoctl <command> SCENARIO ...`` (``infoctl --help`` lists the commands).

Exit status: 0 success; 2 bad input (scenario file, arguments, existing output without
``--force``), with one line ``error: ...`` on stderr and no traceback; 3 a solver result that is
unusable (a plan that is not finite; an episode that made no belief update, whose JSON is still
written with its ``stop_reason``).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

__all__ = ["main"]

EXAMPLES = """examples:
  infoctl mi-map models/arm.toml --out results/mi-map
  infoctl plan models/arm.toml --solver ilqr --json - --plot results/plan.png
  infoctl compare models/arm.toml --json results/compare.json --plot results/compare.png
  infoctl recognize models/arm.toml --object D=1 --seed 0 --json results/d1.json --plot results/d1
  infoctl evaluate models/arm.toml --trials 3 --workers 2 --json results/eval.json
  infoctl figures models/arm.toml --out results/figures
  infoctl bench --quick
"""


#: The names ``--solver`` and ``--controller`` take: those of :mod:`infoctl.recognition`
#: (``SOLVERS``, ``CONTROLLERS``; a test checks that they agree), spelled out here so that the
#: parser does not import the solvers.
SOLVER_NAMES = ("ilqr", "ipopt")
CONTROLLER_NAMES = ("info", "info-mpc", "pd-high", "pd-low", "open-loop")


class UsageError(ValueError):
    pass


def _load(path, refit=False):
    from .scenarios.base import load

    return load(path, refit=refit)


def _provenance(sc, seed=None, extra=None) -> dict:
    from .recognition import provenance

    return provenance(sc, seed, extra)


def _timing_free(a, obj):
    """With ``--no-timings``: the result without its wall-clock fields (``timings``, ``*time_s``,
    ``*time_s_mean``), the only ones that differ between two runs of the same scenario and seed."""
    if not getattr(a, "no_timings", False):
        return obj
    if isinstance(obj, dict):
        return {
            k: _timing_free(a, v)
            for k, v in obj.items()
            if not (k == "timings" or k.endswith("time_s") or k.endswith("time_s_mean"))
        }
    if isinstance(obj, list):
        return [_timing_free(a, v) for v in obj]
    return obj


def _say(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


# ---------------------------------------------------------------------- commands
def cmd_train(a) -> int:
    from .results import check_writable

    check_writable(a.out, a.force)
    sc = _load(a.scenario, refit=a.refit)
    gp = sc.gp
    if a.out:
        gp.save(a.out)
    _say(f"GP: N = {gp.N}, dx = {gp.dx}, dtheta = {gp.dtheta}, dy = {gp.dy}")
    for k in range(gp.dy):
        _say(
            f"  output {k}: lengthscales {np.array2string(gp.lengthscales[k], precision=3)}, "
            f"signal_std {gp.signal_std[k]:.4g}, noise_std {gp.noise_std[k]:.4g}, "
            f"log marginal likelihood {gp.log_marginal_likelihood()[k]:.2f}"
        )
    return 0


def cmd_mi_map(a) -> int:
    from .mi_map import FILES, write_mi_map

    out = Path(a.out)
    for f in FILES:
        if (out / f).exists() and not a.force:
            raise UsageError(f"{out / f}: exists (use --force to overwrite)")
    sc = _load(a.scenario)
    s = write_mi_map(sc, out, a.grid, force=a.force)
    near0, edge = s["mi_mean_abs_q_le_0.25"], s["mi_mean_abs_q_ge_pi/2-0.25"]
    _say(
        f"MI map ({a.grid} x {a.grid}) under the prior: max {s['mi_max']:.3f} nats at q = {s['argmax_q_qdot'][0]:.2f}, "
        f"qdot = {s['argmax_q_qdot'][1]:.2f}; mean {near0:.3f} for |q| <= 0.25, {edge:.3f} for |q| >= pi/2 - 0.25"
    )
    return 0


def _plan_json(sc, sol, ocp, prob) -> dict:
    mi = prob.mutual_information(sol.x, ocp.p_value)
    return {
        "solver": sol.solver,
        "status": sol.status,
        "message": sol.message,
        "cost": float(sol.cost),
        "iterations": int(sol.iterations),
        "wall_time_s": float(sol.wall_time_s),
        "timings": sol.timings,
        "u": sol.u.tolist(),
        "x": sol.x.tolist(),
        "K": sol.K.tolist(),
        "mi": mi.tolist(),
        "mi_sum": float(mi.sum()),
        "energy": float(np.sum(sol.u**2) * sc.dt),
        "max_abs_gain": float(np.abs(sol.K).max()),
        "constraint_violation": float(ocp.violation(sol.x, sol.u)),
        "cost_history": list(map(float, sol.cost_history)),
    }


def _solve(sc, solver, r=None, **opts):
    from .recognition import plan

    ocp = sc.plan_ocp(sc.prior(), 0, r)
    sol = plan(sc, sc.prior(), 0, solver, r, **opts)
    return ocp, sol


def cmd_plan(a) -> int:
    from . import plots
    from .results import check_writable, write_json

    check_writable(a.json, a.force)
    check_writable(a.plot, a.force)
    sc = _load(a.scenario)
    ocp, sol = _solve(sc, a.solver, a.r)
    r = float(sc.config["planning"]["r"] if a.r is None else a.r)
    out = _plan_json(sc, sol, ocp, sc.problem) | _provenance(sc, extra={"r": r})
    _say(
        f"{sol.solver}: {sol.status} ({sol.message}); J = {sol.cost:.6g}, {sol.iterations} iterations, "
        f"{sol.wall_time_s:.2f} s; energy {out['energy']:.4g}; MI sum {out['mi_sum']:.4g}; max |K| {out['max_abs_gain']:.3g}"
    )
    if a.json:
        write_json(_timing_free(a, out), a.json)
    if a.plot:
        plots.plan_plot(sol, np.array(out["mi"]), sc.dt, a.plot)
    return 0 if np.all(np.isfinite(sol.u)) else 3


def cmd_compare(a) -> int:
    from . import plots
    from .results import check_writable, write_json

    check_writable(a.json, a.force)
    check_writable(a.plot, a.force)
    sc = _load(a.scenario)
    rows = {}
    sols = {}
    for solver in ("ilqr", "ipopt"):
        ocp, sol = _solve(sc, solver, a.r)
        rows[solver] = _plan_json(sc, sol, ocp, sc.problem)
        sols[solver] = sol
    ci, cp = rows["ilqr"]["cost"], rows["ipopt"]["cost"]
    rel = abs(ci - cp) / max(abs(ci), abs(cp), 1e-12)
    du = float(np.abs(sols["ilqr"].u - sols["ipopt"].u).max())
    cols = [
        "status",
        "cost",
        "mi_sum",
        "energy",
        "iterations",
        "wall_time_s",
        "constraint_violation",
        "max_abs_gain",
    ]
    lines = [f"{'':<22}{'ilqr':>16}{'ipopt':>16}"]
    for c in cols:
        vi, vp = rows["ilqr"][c], rows["ipopt"][c]
        fmt = (lambda v: f"{v:>16}") if isinstance(vi, str) else (lambda v: f"{v:>16.6g}")
        lines.append(f"{c:<22}{fmt(vi)}{fmt(vp)}")
    lines.append(f"{'relative cost diff':<22}{rel:>16.3g}")
    lines.append(f"{'max |u_ilqr - u_ipopt|':<22}{du:>16.3g}")
    print("\n".join(lines), file=sys.stderr if a.json == "-" else sys.stdout)
    out = {
        "ilqr": rows["ilqr"],
        "ipopt": rows["ipopt"],
        "relative_cost_difference": rel,
        "max_abs_u_difference": du,
    }
    if a.json:
        write_json(_timing_free(a, out | _provenance(sc)), a.json)
    if a.plot:
        plots.compare_plot(sols, sc.dt, a.plot, sc.spec.state_labels)
    return 0 if all(np.all(np.isfinite(s.u)) for s in sols.values()) else 3


def _episode_arrays(ep) -> dict:
    out = {}
    for r in ep.records:
        out[f"n{r.n}_xs"], out[f"n{r.n}_us"], out[f"n{r.n}_ys"] = r.xs, r.us, r.ys
        if r.plan_u is not None:
            out[f"n{r.n}_plan_u"], out[f"n{r.n}_plan_x"], out[f"n{r.n}_plan_K"] = r.plan_u, r.plan_x, r.plan_K
    out["belief_mean"] = np.array([b.mean for b in ep.beliefs])
    out["belief_cov"] = np.array([b.cov for b in ep.beliefs])
    if ep.online is not None:  # info-mpc: the belief after every sample and the step times
        run = ep.online
        out |= {"trace_t": run.t, "trace_mean": run.means, "trace_cov": run.covs}
        out["step_compute_s"] = run.step_compute_s
    return out


def cmd_recognize(a) -> int:
    from . import plots
    from .recognition import episode_json, run_episode
    from .results import check_writable, write_json, write_npz

    check_writable(a.json, a.force)
    npz = None if a.json in (None, "-") else Path(a.json).with_suffix(".npz")
    check_writable(npz, a.force)
    fig = None if not a.plot else Path(a.plot) / f"episode_{a.controller}_{_safe(a.object)}.png"
    check_writable(fig, a.force)
    sc = _load(a.scenario)
    name = a.object
    sc.object_index(name)
    ep = run_episode(
        sc, name, a.controller, a.solver, a.r, a.seed, n_max=a.n_max, progress=None if a.quiet else _say
    )
    out = episode_json(ep, sc) | _provenance(sc, a.seed)
    _say(
        f"{ep.controller} on {ep.object}: recognised {ep.recognized} ({'correct' if ep.correct else 'wrong'}) "
        f"after {ep.updates} updates ({ep.stop_reason}); energy {ep.energy:.4g}; max |K| {ep.max_abs_gain:.3g}; "
        f"planning {ep.planning_time_s:.1f} s"
    )
    if npz is not None:  # the arrays first, the JSON last: no JSON without its .npz
        write_npz(_episode_arrays(ep), npz)
    if a.json:
        try:
            write_json(_timing_free(a, out), a.json)
        except BaseException:
            if npz is not None:
                npz.unlink(missing_ok=True)
            raise
    if a.plot:
        plots.episode_plot(ep, sc, fig)
    if ep.updates == 0:
        _say(f"error: no belief update was made: {ep.stop_reason}")
        return 3
    return 0


def _safe(s: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in s)


_WORKER_SC = {}


def _eval_one(job):
    from .recognition import episode_json, run_episode

    path, obj, controller, solver, r, seed, n_max = job
    sc = _WORKER_SC.get(path)
    if sc is None:
        sc = _WORKER_SC[path] = _load(path)
    ep = run_episode(sc, obj, controller, solver, r, seed, n_max=n_max)
    return episode_json(ep, sc)


def evaluate_rows(results: list[dict]) -> list[dict]:
    """Aggregate episode JSONs per (object, controller label)."""
    groups: dict = {}
    for e in results:
        label = e["controller"] if e["r"] is None else f"{e['controller']} r={e['r']:g}"
        groups.setdefault((e["object"], label), []).append(e)
    rows = []
    for (obj, label), es in groups.items():
        utr = [e["updates_to_recognition"] for e in es if e["updates_to_recognition"] is not None]
        rows.append(
            {
                "object": obj,
                "controller": label,
                "trials": len(es),
                "recognition_rate": float(np.mean([e["correct"] for e in es])),
                "updates_mean": float(np.mean(utr)) if utr else None,
                "final_std_mean": float(np.mean([np.mean(e["belief"][-1]["std"]) for e in es])),
                "energy_mean": float(np.mean([e["energy"]["total"] for e in es])),
                "energy_first_update_mean": float(np.mean([e["energy"]["per_update"][0] for e in es])),
                "max_abs_gain": float(np.max([e["max_abs_gain"] for e in es])),
                "planning_time_s_mean": float(np.mean([e["planning_time_s"] for e in es])),
                "interaction_time_s_mean": float(np.mean([e["interaction_time_s"] for e in es])),
            }
        )
    return rows


def format_rows(rows: list[dict]) -> str:
    head = f"{'object':<10}{'controller':<16}{'n':>3}{'rate':>6}{'upd':>6}{'std':>9}{'energy':>10}{'E(n=0)':>9}{'max|K|':>9}{'plan s':>8}"
    lines = [head]
    for r in rows:
        upd = "-" if r["updates_mean"] is None else f"{r['updates_mean']:.1f}"
        lines.append(
            f"{r['object']:<10}{r['controller']:<16}{r['trials']:>3}{r['recognition_rate']:>6.2f}{upd:>6}"
            f"{r['final_std_mean']:>9.3g}{r['energy_mean']:>10.3g}{r['energy_first_update_mean']:>9.3g}"
            f"{r['max_abs_gain']:>9.3g}{r['planning_time_s_mean']:>8.1f}"
        )
    return "\n".join(lines)


def cmd_evaluate(a) -> int:
    from concurrent.futures import ProcessPoolExecutor

    from . import plots
    from .results import check_writable, write_json

    check_writable(a.json, a.force)
    check_writable(a.plot, a.force)
    sc = _load(a.scenario)
    objects = a.objects or sc.names
    for o in objects:
        sc.object_index(o)
    controllers = a.controllers or list(CONTROLLER_NAMES)
    jobs = []
    for obj in objects:
        for ctl in controllers:
            rs = (a.r or list(sc.config["planning"]["r_values"])) if ctl in ("info", "info-mpc") else [None]
            for r in rs:
                for k in range(a.trials):
                    jobs.append((str(sc.path), obj, ctl, a.solver, r, a.seed + k, a.n_max))
    t0 = time.perf_counter()
    results = []
    _say(f"evaluate: {len(jobs)} episodes on {a.workers} worker(s)")
    if a.workers <= 1:
        for i, j in enumerate(jobs):
            results.append(_eval_one(j))
            _say(
                f"  [{i + 1}/{len(jobs)}] {j[1]} {j[2]} seed {j[5]}: {results[-1]['recognized']} ({time.perf_counter() - t0:.0f} s)"
            )
    else:
        import multiprocessing as mp

        from .blas import limit_threads

        ctx = mp.get_context("spawn")
        with ProcessPoolExecutor(a.workers, mp_context=ctx, initializer=limit_threads) as ex:
            for i, res in enumerate(ex.map(_eval_one, jobs)):
                results.append(res)
                j = jobs[i]
                _say(
                    f"  [{i + 1}/{len(jobs)}] {j[1]} {j[2]} seed {j[5]}: {res['recognized']} ({time.perf_counter() - t0:.0f} s)"
                )
    rows = evaluate_rows(results)
    table = format_rows(rows)
    print(table, file=sys.stderr if a.json == "-" else sys.stdout)
    out = {"rows": rows, "episodes": results, "trials": a.trials, "seed": a.seed} | _provenance(sc, a.seed)
    if a.json:
        write_json(_timing_free(a, out), a.json)
    if a.plot:
        plots.evaluate_plot(rows, a.plot)
    return 0


def cmd_figures(a) -> int:
    sc = _load(a.scenario)
    if sc.spec.figures is None:
        raise UsageError(f"{sc.path}: figures: the {sc.kind} scenario has no figures of its own")
    if a.object is not None:
        sc.object_index(a.object)
    files = sc.spec.figures(sc, Path(a.out), a.seed, a.solver, a.n_max, progress=_say, obj=a.object)
    _say("wrote " + ", ".join(files))
    return 0


def cmd_bench(a) -> int:
    from .results import check_writable, write_json

    check_writable(a.json, a.force)
    check_writable(a.plot, a.force)
    try:
        from .bench import format_bench, plot_bench, run_bench
    except ImportError as e:
        raise UsageError(f"bench is not available in this build ({e})") from None
    res = run_bench(quick=a.quick, scenario_path=a.scenario)
    print(format_bench(res), file=sys.stderr if a.json == "-" else sys.stdout)
    if a.json:
        write_json(res, a.json)
    if a.plot:
        plot_bench(res, a.plot)
    return 0


# ---------------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="infoctl",
        description="Information maximisation control: plan informative, compliant exploratory actions.",
        epilog=EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = p.add_subparsers(dest="command", required=True)

    def add(name, fn, help_, example):
        sp = sub.add_parser(
            name,
            help=help_,
            description=help_,
            epilog=f"example:\n  {example}",
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        sp.set_defaults(fn=fn)
        return sp

    def force(sp):
        sp.add_argument("--force", action="store_true", help="overwrite existing output files")
        if sp.prog.split()[-1] in ("plan", "compare", "recognize", "evaluate"):
            sp.add_argument(
                "--no-timings",
                action="store_true",
                help="leave the wall-clock fields out of the JSON (then equal seeds give identical files)",
            )

    sp = add(
        "train",
        cmd_train,
        "generate the training data, fit the GP (cached) and report it",
        "infoctl train models/arm.toml --out results/arm_gp.npz",
    )
    sp.add_argument("scenario")
    sp.add_argument("--out", help="also save the GP to this .npz")
    sp.add_argument("--refit", action="store_true", help="ignore the cache and refit")
    force(sp)

    sp = add(
        "mi-map",
        cmd_mi_map,
        "Fig. 3: mutual information over (q, qdot) under the prior",
        "infoctl mi-map models/arm.toml --out results/mi-map",
    )
    sp.add_argument("scenario")
    sp.add_argument("--out", required=True, help="output directory (mi_map.png, .pdf, .npz, .json)")
    sp.add_argument("--grid", type=int, default=61, help="grid points per axis (default 61)")
    force(sp)

    for name, fn, h, ex in [
        (
            "plan",
            cmd_plan,
            "plan one exploratory action from the prior belief",
            "infoctl plan models/arm.toml --solver ipopt --json - --plot results/plan.png",
        ),
        (
            "compare",
            cmd_compare,
            "plan with iLQR and IPOPT on the same problem and compare",
            "infoctl compare models/arm.toml --json results/compare.json --plot results/compare.png",
        ),
    ]:
        sp = add(name, fn, h, ex)
        sp.add_argument("scenario")
        if name == "plan":
            sp.add_argument("--solver", choices=SOLVER_NAMES, default="ilqr")
        sp.add_argument("--r", type=float, help="energy weight (default: the scenario's planning.r)")
        sp.add_argument("--json", help="write the result as JSON to FILE, or - for stdout")
        sp.add_argument("--plot", help="write a figure (PNG) to FILE")
        force(sp)

    sp = add(
        "recognize",
        cmd_recognize,
        "one active-recognition episode on one object",
        "infoctl recognize models/arm.toml --object D=1 --controller info --seed 0 --json -",
    )
    sp.add_argument("scenario")
    sp.add_argument("--object", required=True, help="object name from the scenario's database")
    sp.add_argument("--controller", choices=CONTROLLER_NAMES, default="info")
    sp.add_argument("--solver", choices=SOLVER_NAMES, default="ilqr")
    sp.add_argument("--r", type=float, help="energy weight (default: the scenario's planning.r)")
    sp.add_argument("--seed", type=int, default=0, help="seed of the sensor noise (default 0)")
    sp.add_argument("--n-max", type=int, help="override belief.n_max")
    sp.add_argument(
        "--json", help="write the episode as JSON (and arrays as .npz beside it), or - for stdout"
    )
    sp.add_argument("--plot", help="directory for the episode figure")
    sp.add_argument("--quiet", action="store_true", help="no progress lines")
    force(sp)

    sp = add(
        "evaluate",
        cmd_evaluate,
        "every object x controller x seed; table, JSON, figure",
        "infoctl evaluate models/arm.toml --trials 3 --workers 2 --json results/eval.json --plot results/eval.png",
    )
    sp.add_argument("scenario")
    sp.add_argument("--trials", type=int, default=3, help="seeds per (object, controller) (default 3)")
    sp.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
    sp.add_argument("--seed", type=int, default=0, help="first seed (default 0)")
    sp.add_argument("--solver", choices=SOLVER_NAMES, default="ilqr")
    sp.add_argument("--objects", nargs="+", help="subset of objects (default all)")
    sp.add_argument("--controllers", nargs="+", choices=CONTROLLER_NAMES)
    sp.add_argument(
        "--r", type=float, nargs="+", help="r values of the info controller (default planning.r_values)"
    )
    sp.add_argument("--n-max", type=int, help="override belief.n_max")
    sp.add_argument("--json", help="write the results as JSON to FILE, or - for stdout")
    sp.add_argument("--plot", help="write the summary figure (PNG) to FILE")
    force(sp)

    sp = add(
        "figures",
        cmd_figures,
        "regenerate the paper's figures for a scenario",
        "infoctl figures models/arm.toml --out results/figures",
    )
    sp.add_argument("scenario")
    sp.add_argument("--out", required=True, help="output directory")
    sp.add_argument("--object", help="object of the episodes (default: the first)")
    sp.add_argument("--solver", choices=SOLVER_NAMES, default="ilqr")
    sp.add_argument("--seed", type=int, default=0)
    sp.add_argument("--n-max", type=int, help="override belief.n_max")

    sp = add(
        "bench",
        cmd_bench,
        "benchmark the fast paths against the naive baseline in one run",
        "infoctl bench --quick --json results/bench.json --plot results/bench.png",
    )
    sp.add_argument("--quick", action="store_true", help="a run of under a minute")
    sp.add_argument(
        "--scenario", default="models/arm.toml", help="arm scenario file (default models/arm.toml)"
    )
    sp.add_argument("--json", help="write the results as JSON to FILE, or - for stdout")
    sp.add_argument("--plot", help="write the scaling figure (PNG) to FILE")
    force(sp)
    return p


def _check_args(a) -> None:
    for k in ("trials", "workers", "n_max", "grid"):
        v = getattr(a, k, None)
        if v is not None and v < 1:
            raise UsageError(f"--{k.replace('_', '-')}: must be >= 1, got {v}")
    if getattr(a, "seed", None) is not None and a.seed < 0:
        raise UsageError(f"--seed: must be >= 0, got {a.seed}")
    r = getattr(a, "r", None)
    for v in r if isinstance(r, list) else [] if r is None else [r]:
        if not np.isfinite(v) or v < 0:
            raise UsageError(f"--r: must be a finite number >= 0, got {v}")


def main(argv=None) -> int:
    from .blas import limit_threads
    from .config import ConfigError

    parser = build_parser()
    a = parser.parse_args(argv)
    limit_threads()  # one BLAS thread per process (infoctl.blas.limit_threads says why)
    try:
        _check_args(a)
        return a.fn(a)
    except (ConfigError, UsageError, ValueError, TypeError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
