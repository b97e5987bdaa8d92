"""Command line: ``infoctl <command> SCENARIO ...`` (``infoctl --help`` lists the commands).

Exit status: 0 success; 2 bad input (scenario file, arguments, existing output without
``--force``), with one line ``error: ...`` on stderr and no traceback; 3 a solver result that is
unusable (a plan that is not finite; an episode that made no belief update, whose JSON is still
written with its ``stop_reason``).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import warnings
from pathlib import Path

if "numpy" not in sys.modules:
    # The program's process (numpy is loaded below, first): it runs on one OpenBLAS thread
    # (main's limit_threads), and asked for before OpenBLAS loads, that thread pool is never
    # started (docs/method.md, cold start); more threads, where asked for, are still started.
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

__all__ = ["main", "run"]

EXAMPLES = """examples:
  infoctl mi-map models/arm.toml --out results/mi-map
  infoctl plan models/arm.toml --solver ilqr --json - --plot results/plan.png
  infoctl compare models/arm.toml --json results/compare.json --plot results/compare.png
  infoctl recognize models/arm.toml --object D=1 --seed 0 --json results/d1.json --plot results/d1
  infoctl evaluate models/arm.toml --trials 3 --workers 2 --json results/eval.json
  infoctl evaluate models/arm.toml --trials 10 --out results/eval --resume
  infoctl report results/eval
  infoctl figures models/arm.toml --out results/figures
  infoctl bench --quick
  infoctl identify logs.npz --out models/my_narx.npz
"""


#: The names ``--solver`` and ``--controller`` take: those of :mod:`infoctl.recognition`
#: (``SOLVERS``, ``CONTROLLERS``; a test checks that they agree), spelled out here so that the
#: parser does not import the solvers.
SOLVER_NAMES = ("ilqr", "ipopt", "fatrop")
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
    ``*time_s_mean``, info-mpc's ``step_compute_s``, ``step_cpu_s``, ``first_plan_s``,
    ``final_relinearize_s``, ``background_cpu_s``; not ``interaction_time_s*``, simulated time), the only ones that differ
    between two runs of the same scenario and seed."""
    if not getattr(a, "no_timings", False):
        return obj
    if isinstance(obj, dict):
        return {
            k: _timing_free(a, v)
            for k, v in obj.items()
            if not (
                k
                in (
                    "timings",
                    "step_compute_s",
                    "step_cpu_s",
                    "first_plan_s",
                    "final_relinearize_s",
                    "background_cpu_s",
                )
                or k.endswith("time_s")
                or k.endswith("time_s_mean")
            )
            or k.startswith("interaction_time_s")  # simulated seconds, not wall clock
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
        from . import plots  # matplotlib: only when a plot is asked for

        plots.plan_plot(sol, np.array(out["mi"]), sc.dt, a.plot)
    return 0 if np.all(np.isfinite(sol.u)) else 3


def cmd_compare(a) -> int:
    from .results import check_writable, write_json

    check_writable(a.json, a.force)
    check_writable(a.plot, a.force)
    sc = _load(a.scenario)
    rows = {}
    sols = {}
    names = SOLVER_NAMES
    for solver in names:
        ocp, sol = _solve(sc, solver, a.r)
        rows[solver] = _plan_json(sc, sol, ocp, sc.problem)
        sols[solver] = sol
    # each solver against iLQR: relative cost difference and max |u - u_ilqr|
    rel = {}
    du = {}
    ci = rows["ilqr"]["cost"]
    for solver in names[1:]:
        cp = rows[solver]["cost"]
        rel[solver] = abs(ci - cp) / max(abs(ci), abs(cp), 1e-12)
        du[solver] = float(np.abs(sols["ilqr"].u - sols[solver].u).max())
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
    lines = [f"{'':<22}" + "".join(f"{n:>16}" for n in names)]
    for c in cols:
        vals = [rows[n][c] for n in names]
        fmt = (lambda v: f"{v:>16}") if isinstance(vals[0], str) else (lambda v: f"{v:>16.6g}")
        lines.append(f"{c:<22}" + "".join(fmt(v) for v in vals))
    for solver in names[1:]:
        lines.append(f"{'rel. cost diff ' + solver:<22}{rel[solver]:>16.3g}")
        lines.append(f"{'max |u_ilqr - u_' + solver + '|':<22}{du[solver]:>16.3g}")
    print("\n".join(lines), file=sys.stderr if a.json == "-" else sys.stdout)
    out = {n: rows[n] for n in names}
    # ipopt's pair keeps its original keys; the others are per solver
    out["relative_cost_difference"] = rel["ipopt"]
    out["max_abs_u_difference"] = du["ipopt"]
    out["relative_cost_difference_to_ilqr"] = rel
    out["max_abs_u_difference_to_ilqr"] = du
    if a.json:
        write_json(_timing_free(a, out | _provenance(sc)), a.json)
    if a.plot:
        from . import plots  # matplotlib: only when a plot is asked for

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
        out["step_cpu_s"] = run.step_cpu_s
    return out


def cmd_recognize(a) -> int:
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
        f"after {ep.updates} updates, {ep.interaction_time_s:.2f} s of motion ({ep.stop_reason}); energy {ep.energy:.4g}; max |K| {ep.max_abs_gain:.3g}; "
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
        from . import plots  # matplotlib: only when a plot is asked for

        plots.episode_plot(ep, sc, fig)
    if ep.updates == 0:
        _say(f"error: no belief update was made: {ep.stop_reason}")
        return 3
    return 0


def _safe(s: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in s)


def _summary_files(a) -> dict:
    """The summary outputs asked for: --json, --csv, --plot and the confusion matrices beside it."""
    conf = None if not a.plot else str(Path(a.plot).with_name(Path(a.plot).stem + "_confusion.png"))
    return {"json": a.json, "csv": a.csv, "plot": a.plot, "confusion": conf}


def _print_summary(a, s: dict) -> None:
    from .evaluation.report import format_comparisons, format_rows

    out = sys.stderr if a.json == "-" else sys.stdout
    print(format_rows(s["rows"]), file=out)
    if s["comparisons"]:
        print(
            "\npaired on the same seeds (McNemar exact on recognised; t-test and sign-flip on energy):",
            file=out,
        )
        print(format_comparisons(s["comparisons"]), file=out)


def cmd_evaluate(a) -> int:
    from .evaluation.run import check_store
    from .results import check_writable

    if a.resume and not a.out:
        raise UsageError("--resume: needs --out DIR, the store to resume")
    for f in _summary_files(a).values():
        check_writable(f, a.force)
    store = check_store(a.out, a.resume) if a.out else None
    client = None
    if a.scheduler:
        from .evaluation.runners import connect

        client = connect(a.scheduler, a.scheduler_timeout)
    try:
        return _evaluate(a, store, client)
    finally:
        if client is not None:
            client.close()


def _evaluate(a, store, client) -> int:
    from .evaluation.episodes import make_jobs
    from .evaluation.run import STORE_FILES, run_episodes, store_header, write_outputs
    from .evaluation.store import EpisodeStore

    sc = _load(a.scenario)
    objects = a.objects or sc.names
    for o in objects:
        sc.object_index(o)
    controllers = a.controllers or [c for c in CONTROLLER_NAMES if sc.supports(c)]
    r_values = a.r or list(sc.config["planning"]["r_values"])
    seeds = range(a.seed, a.seed + a.trials)
    jobs = make_jobs(sc, objects, controllers, r_values, seeds, a.solver, a.n_max)
    # Jobs name the file by its absolute path, where every worker (local or Dask) loads it.
    jobs = [dataclasses.replace(j, scenario=str(Path(j.scenario).resolve())) for j in jobs]
    header = store_header(sc, a.n_max)
    if store is not None:
        store.check_scenario(header["scenario_hash"], str(sc.path))
    if a.out and store is None:
        store = EpisodeStore.create(a.out, header)
    if store is not None:
        store.remove_temporaries()
    where = f"the cluster at {a.scheduler}" if client else f"{a.workers} worker(s)"
    held = len(store.keys() & {j.key for j in jobs}) if store else 0
    _say(f"evaluate: {len(jobs)} episodes ({held} already in the store) on {where}")
    new, lost = run_episodes(jobs, store, a.workers, client)
    records = store.records() if store is not None else new
    files = _summary_files(a)
    timings = not a.no_timings
    s = write_outputs(header, records, files, timings, lambda o: _timing_free(a, o))
    if store is not None:
        write_outputs(
            header,
            records,
            {k: store.root / v for k, v in STORE_FILES.items()},
            timings,
            lambda o: _timing_free(a, o),
        )
    _print_summary(a, s)
    failed = s["store"]["failed"]
    if lost:
        for j, why in lost:
            _say(f"error: {j.describe()}: it could not run ({why}); --resume runs it again")
    if failed:
        _say(f"{failed} episode(s) failed; their errors are in the records")
    return 3 if (lost or failed) else 0


def cmd_report(a) -> int:
    from .evaluation.run import STORE_FILES, write_outputs
    from .evaluation.store import EpisodeStore
    from .results import check_writable

    for f in _summary_files(a).values():
        check_writable(f, a.force)
    store = EpisodeStore.open(a.store)
    records = store.records()
    timings = not a.no_timings
    strip = lambda o: _timing_free(a, o)
    s = write_outputs(
        store.header, records, {k: store.root / v for k, v in STORE_FILES.items()}, timings, strip
    )
    files = _summary_files(a)
    write_outputs(store.header, records, files, timings, strip)
    _print_summary(a, s)
    _say(
        f"report: {len(records)} episodes; wrote "
        + ", ".join(str(store.root / v) for v in STORE_FILES.values())
    )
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


def cmd_identify(a) -> int:
    from .narx import identify, read_logs
    from .results import check_writable, write_json

    check_writable(a.out, a.force)
    check_writable(a.json, a.force)
    x, u, dt_file = read_logs(a.logs)
    if a.dt is not None and (not np.isfinite(a.dt) or a.dt <= 0):
        raise UsageError(f"--dt: must be > 0, got {a.dt}")
    if a.dt is not None and dt_file is not None and not np.isclose(a.dt, dt_file, rtol=1e-9, atol=0):
        raise UsageError(f"--dt: {a.dt:g} differs from the logs' dt = {dt_file:g}")
    dt = a.dt if a.dt is not None else dt_file
    if dt is None:
        raise UsageError(f"{a.logs}: dt: not in the file; give --dt")
    model, report = identify(x, u, dt, seed=a.seed, holdout=a.holdout)
    model.save(a.out, report)
    ev = report["held_out"]
    _say(
        f"NARX: {model.nu} joint(s), dt = {dt:g}, {report['trajectories']['fit']} trajectories fitted, "
        f"{report['trajectories']['held_out']} held out; (units, ridge) = {tuple(report['selection']['choice'])}"
    )
    for n in model.names:
        one = ev[f"{n}_onestep_q_fit"], ev[f"{n}_onestep_qd_fit"]
        free = ev.get(f"{n}_freerun_q_fit", float("nan")), ev.get(f"{n}_freerun_qd_fit", float("nan"))
        _say(
            f"  {n}: held-out fit (100 (1 - NRMSE)) one-step q {one[0]:.1f} %, qdot {one[1]:.1f} %; "
            f"{report['freerun_horizon']}-step free-run q {free[0]:.1f} %, qdot {free[1]:.1f} %"
        )
    _say(f'wrote {a.out} (use it as [custom] dynamics = "narx:{a.out}")')
    if a.json:
        write_json(report, a.json)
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
        if sp.prog.split()[-1] in ("plan", "compare", "recognize", "evaluate", "report"):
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
    sp.add_argument("--json", help="write the summary as JSON to FILE, or - for stdout")
    sp.add_argument(
        "--plot",
        help="write the summary figure (PNG) to FILE and the confusion matrices to FILE_confusion.png",
    )
    sp.add_argument(
        "--csv", help="write the per-episode table as CSV to FILE (and as .parquet beside it with pyarrow)"
    )
    sp.add_argument(
        "--out",
        metavar="DIR",
        help="episode store: every finished episode is written to DIR at once (atomically), with the summary",
    )
    sp.add_argument("--resume", action="store_true", help="run only the episodes the store --out DIR lacks")
    sp.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help='run the episodes on the Dask cluster at ADDRESS (tcp://host:8786; pip install -e ".[cluster]")',
    )
    sp.add_argument(
        "--scheduler-timeout", type=float, default=10.0, help="seconds to wait for the scheduler (default 10)"
    )
    force(sp)

    sp = add(
        "report",
        cmd_report,
        "rebuild an evaluation's summary, CSV and figures from its episode store",
        "infoctl report results/eval --no-timings",
    )
    sp.add_argument("store", metavar="DIR", help="the store of infoctl evaluate --out DIR")
    sp.add_argument("--json", help="also write the summary as JSON to FILE, or - for stdout")
    sp.add_argument("--plot", help="also write the summary figure (PNG) to FILE")
    sp.add_argument("--csv", help="also write the per-episode table to FILE")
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
        "identify",
        cmd_identify,
        'identify a NARX model of logged trajectories (for [custom] dynamics = "narx:MODEL.npz")',
        "infoctl identify logs.npz --out models/my_narx.npz --json -",
    )
    sp.add_argument("logs", help="an .npz with x (K, T+1, nx) and u (K, T, nu), the state as (q, qdot) pairs")
    sp.add_argument("--out", required=True, help="the model file to write (.npz)")
    sp.add_argument("--dt", type=float, help="sampling period (default: the logs' dt)")
    sp.add_argument(
        "--holdout", type=float, default=0.2, help="fraction of the trajectories held out (default 0.2)"
    )
    sp.add_argument("--seed", type=int, default=0, help="seed of the network's initial weights (default 0)")
    sp.add_argument("--json", help="write the fit report as JSON to FILE, or - for stdout")
    force(sp)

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
    if getattr(a, "scheduler_timeout", None) is not None and not a.scheduler_timeout > 0:
        raise UsageError(f"--scheduler-timeout: must be > 0, got {a.scheduler_timeout}")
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


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """A warning as one ``warning: ...`` line on stderr (no source line)."""
    print(f"warning: {message}", file=sys.stderr, flush=True)


def main(argv=None) -> int:
    from .blas import limit_threads
    from .config import ConfigError

    parser = build_parser()
    a = parser.parse_args(argv)
    limit_threads()  # one BLAS thread per process (infoctl.blas.limit_threads says why)
    try:
        with warnings.catch_warnings():
            warnings.showwarning = _show_warning
            _check_args(a)
            return a.fn(a)
    except OSError as e:  # "path: reason", not Python's "[Errno 20] ...: 'path'"
        print(
            f"error: {e.filename}: {e.strerror}" if e.filename and e.strerror else f"error: {e}",
            file=sys.stderr,
        )
        return 2
    except (ConfigError, UsageError, ValueError, TypeError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130


def run() -> None:
    """The ``infoctl`` program: :func:`main` on ``sys.argv``, then the process's exit. When only
    the main thread is left, the exit handlers (``atexit``, e.g. the background builds of
    :mod:`infoctl.function_cache`) run and the streams are flushed, and the process ends without
    the interpreter's teardown, which frees every module and CasADi object one by one for
    nothing (``docs/method.md``, cold start); otherwise it exits as usual."""
    import atexit
    import threading

    rc = main()
    run_exitfuncs = getattr(atexit, "_run_exitfuncs", None)  # what the interpreter's exit calls
    if threading.active_count() == 1 and run_exitfuncs is not None:
        run_exitfuncs()
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        except (OSError, ValueError):
            sys.exit(rc)  # (a closed pipe: reported as the interpreter would)
        os._exit(rc)
    sys.exit(rc)


if __name__ == "__main__":
    run()
