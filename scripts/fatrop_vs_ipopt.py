"""fatrop against IPOPT over a scenario's recognition episodes, plan by plan, in one run.

For each object and seed, an episode of the info controller is run with IPOPT (the scenario's
own settings: its beliefs and update indices n are the ones a recognition run plans for). Each of
its plans n = 0 .. n_end is then solved by both solvers in two ways:

- ``cold``: from the scenario's ``u_init`` (what the loop does with ``[solver] warm_start = false``,
  the shipped setting);
- ``warm``: each solver from its own previous warm plan and multipliers (what the loop does with
  ``warm_start = true``); plan 0 is the cold one.

Per plan: both costs, fatrop's relative to IPOPT's, iterations, statuses and the time ratio
fatrop / IPOPT (medians of ``--reps`` solves after a first one, alternating the solvers, one BLAS
thread). ``--perturb K`` adds K seeded perturbations of the first plan's guess
(``u_init + scale * N(0, 1)`` per step, clipped to the input bounds; seed ``--perturb-seed``).
Agreement is ``|J_fatrop - J_ipopt| <= tol |J_ipopt|`` (``--tol``, default 1e-6). Where they
differ, each solver is warm-started at the other's point (plan and multipliers): a point it
keeps (to ``tol``) is a local minimum of the common NLP for both solvers. The Hessian of the
Lagrangian each solver receives is compared at both first-plan optima.

    python scripts/fatrop_vs_ipopt.py models/arm.toml --seeds 0 1 --reps 5 --perturb 10 --json out.json
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

import infoctl
from infoctl.blas import limit_threads
from infoctl.recognition import solver_options
from infoctl.results import versions


def _timed(solve, ocp, reps: int, **kw) -> tuple[infoctl.Solution, float]:
    """The solution and the median wall time of ``reps`` solves (after a first, untimed one)."""
    sol = solve(ocp, **kw)
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        solve(ocp, **kw)
        times.append(time.perf_counter() - t0)
    return sol, float(np.median(times)) if times else float("nan")


def _compare(
    ocp, reps: int, tol: float, ip_kw: dict, fa_kw: dict
) -> tuple[dict, infoctl.Solution, infoctl.Solution]:
    ip, t_ip = _timed(infoctl.solve_ipopt, ocp, reps, **ip_kw)
    fa, t_fa = _timed(infoctl.solve_fatrop, ocp, reps, **fa_kw)
    rel = float((fa.cost - ip.cost) / abs(ip.cost))
    row = {
        "ipopt_cost": float(ip.cost),
        "fatrop_cost": float(fa.cost),
        "rel": rel,
        "same": bool(abs(rel) <= tol),
        "ipopt_iterations": ip.iterations,
        "fatrop_iterations": fa.iterations,
        "ipopt_status": ip.status,
        "fatrop_status": fa.status,
        "ipopt_s": t_ip,
        "fatrop_s": t_fa,
        "ratio": t_fa / t_ip if reps else float("nan"),
        # time per iteration: what the solvers' derivatives and linear algebra cost, whichever
        # local minimum each ends in
        "ratio_per_iteration": (t_fa / max(fa.iterations, 1)) / (t_ip / max(ip.iterations, 1))
        if reps
        else float("nan"),
    }
    if not row["same"]:
        # is each end point a local minimum of the common NLP, for the other solver as well?
        # each solver warm-started at the other's point (its plan and multipliers)
        for name, solve, at, kw in (
            ("ipopt_at_fatrop", infoctl.solve_ipopt, fa, ip_kw),
            ("fatrop_at_ipopt", infoctl.solve_fatrop, ip, fa_kw),
        ):
            opts = {k: v for k, v in kw.items() if k not in ("u_init", "x_init", "warm_start")}
            s = solve(ocp, u_init=at.u, x_init=at.x, warm_start=at, **opts)
            row[name] = float((s.cost - at.cost) / abs(at.cost))
            row[name + "_iterations"] = s.iterations
        row["both_confirmed"] = bool(
            abs(row["ipopt_at_fatrop"]) <= tol and abs(row["fatrop_at_ipopt"]) <= tol
        )
    return row, ip, fa


def _check_hessian(ocp, sols: dict) -> dict:
    """What each solver receives as the Hessian of the Lagrangian, at each solver's optimum with
    its multipliers: fatrop's (CasADi's, from the cost callbacks' stage blocks and the gaps) against
    IPOPT's (``hess_lag``), and IPOPT's against central differences of the Lagrangian's gradient
    (IPOPT's ``nlp_grad``) in 10 seeded random directions."""
    entries = list(ocp.cached("shooting", dict).values())
    e_fa = next(e for e in entries if e["fatrop_callbacks"])
    e_ip = next(e for e in entries if not e["fatrop_callbacks"])
    for cb in e_fa["fatrop_callbacks"]["keep"]:
        cb.problem = ocp
    h_fa, h_ip = (e["solver"].get_function("nlp_hess_l") for e in (e_fa, e_ip))
    grad = e_ip["solver"].get_function("nlp_grad")
    out = {}
    for name, sol in sols.items():
        w, lam_g = sol.info["w"], sol.info["lam_g"]
        args = {"x": w, "p": ocp.p_dm, "lam_f": 1.0, "lam_g": lam_g}
        hf = h_fa(**args)["hess_gamma_x_x"].full()
        hi = h_ip(**args)["hess_gamma_x_x"].full()
        hi = np.triu(hi) + np.triu(hi, 1).T  # IPOPT gets the upper triangle

        def gl(v, lam_g=lam_g):
            return grad(x=v, p=ocp.p_dm, lam_f=1.0, lam_g=lam_g)["grad_gamma_x"].full().ravel()

        rng, h, fd_err = np.random.default_rng(0), 1e-5, 0.0
        for _ in range(10):
            d = rng.standard_normal(w.size)
            d /= np.linalg.norm(d)
            fd = (gl(w + h * d) - gl(w - h * d)) / (2 * h)
            fd_err = max(fd_err, float(np.abs(fd - hi @ d).max() / max(1.0, np.abs(fd).max())))
        out[name] = {
            "max_abs_H": float(np.abs(hi).max()),
            "fatrop_minus_ipopt": float(np.abs(hf - hi).max()),
            "ipopt_vs_central_differences": fd_err,
        }
    return out


def _line(label: str, r: dict) -> str:
    return (
        f"{label:28s} J ipopt {r['ipopt_cost']:.9g} fatrop {r['fatrop_cost']:.9g} ({r['rel']:+.1e})"
        f" it {r['ipopt_iterations']:3d}/{r['fatrop_iterations']:3d}"
        f" {r['ipopt_status'][:4]}/{r['fatrop_status'][:4]} ratio {r['ratio']:.2f}"
        f" per it {r['ratio_per_iteration']:.2f}"
        + (
            ""
            if r["same"]
            else f" | warm at the other's point: ipopt {r['ipopt_at_fatrop']:+.0e}, fatrop {r['fatrop_at_ipopt']:+.0e}"
        )
    )


def _summary(rows: list[dict]) -> dict:
    if not rows:
        return {}
    return {
        "plans": len(rows),
        "same": int(sum(r["same"] for r in rows)),
        "fatrop_lower": int(sum(r["rel"] < 0 and not r["same"] for r in rows)),
        "fatrop_higher": int(sum(r["rel"] > 0 and not r["same"] for r in rows)),
        # different points, each kept by the other solver started there: two local minima
        "different_both_confirmed": int(sum(r.get("both_confirmed", False) for r in rows)),
        "median_ratio": float(np.median([r["ratio"] for r in rows])),
        "median_ratio_per_iteration": float(np.median([r["ratio_per_iteration"] for r in rows])),
        "median_ratio_same": float(np.median([r["ratio"] for r in rows if r["same"]]))
        if any(r["same"] for r in rows)
        else float("nan"),
        "iterations_ipopt": int(sum(r["ipopt_iterations"] for r in rows)),
        "iterations_fatrop": int(sum(r["fatrop_iterations"] for r in rows)),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scenario")
    ap.add_argument("--objects", nargs="*", help="database names (default: all)")
    ap.add_argument("--seeds", nargs="*", type=int, default=[0])
    ap.add_argument("--reps", type=int, default=5, help="timed solves per solver and plan (median)")
    ap.add_argument("--tol", type=float, default=1e-6)
    ap.add_argument("--perturb", type=int, default=0, help="perturbed guesses of the first plan")
    ap.add_argument("--perturb-scale", type=float, default=1.0, help="std of the input perturbation")
    ap.add_argument("--perturb-seed", type=int, default=0)
    ap.add_argument("--no-episodes", action="store_true", help="only the first plan (and --perturb)")
    ap.add_argument("--json")
    a = ap.parse_args(argv)
    for name, v, ok in (
        ("--reps", a.reps, a.reps >= 0),
        ("--tol", a.tol, a.tol > 0),
        ("--perturb", a.perturb, a.perturb >= 0),
        ("--perturb-scale", a.perturb_scale, a.perturb_scale > 0),
    ):
        if not ok:
            print(f"error: {name}: invalid value {v!r}", file=sys.stderr)
            return 2
    try:
        sc = infoctl.load_scenario(a.scenario)
    except (OSError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    objects = a.objects or list(sc.names)
    bad = [o for o in objects if o not in sc.names]
    if bad:
        print(
            f"error: --objects: unknown object {bad[0]!r} (expected one of {', '.join(sc.names)})",
            file=sys.stderr,
        )
        return 2
    limit_threads()  # one BLAS thread, as every CLI command runs
    ip_opts, fa_opts = solver_options(sc, "ipopt"), solver_options(sc, "fatrop")
    out: dict = {
        "scenario": a.scenario,
        "args": vars(a),
        "versions": versions(),
        "load_start": os.getloadavg(),
        "first": None,
        "perturbed": [],
        "episodes": [],
    }
    prior = sc.prior()
    ocp0 = sc.plan_ocp(prior, 0)
    u0 = sc.u_init()
    first, ip0, fa0 = _compare(ocp0, a.reps, a.tol, ip_opts | {"u_init": u0}, fa_opts | {"u_init": u0})
    out["first"] = first
    print(_line("first plan (u_init)", first), flush=True)
    out["hessian_check"] = _check_hessian(ocp0, {"ipopt optimum": ip0, "fatrop optimum": fa0})
    for k, v in out["hessian_check"].items():
        print(
            f"Hessian of the Lagrangian at the {k}: max |H| {v['max_abs_H']:.4g}, fatrop's - IPOPT's"
            f" {v['fatrop_minus_ipopt']:.1e}, IPOPT's against central differences {v['ipopt_vs_central_differences']:.1e}"
        )
    rng = np.random.default_rng(a.perturb_seed)
    for k in range(a.perturb):
        uk = np.clip(u0 + a.perturb_scale * rng.standard_normal(u0.shape), ocp0.u_min, ocp0.u_max)
        row, _, _ = _compare(ocp0, a.reps, a.tol, ip_opts | {"u_init": uk}, fa_opts | {"u_init": uk})
        out["perturbed"].append(row)
        print(_line(f"first plan, perturbed {k}", row), flush=True)
    if not a.no_episodes:
        for obj in objects:
            for seed in a.seeds:
                ep = infoctl.run_episode(sc, obj, "info", "ipopt", seed=seed)
                plans = {"object": obj, "seed": seed, "stop_reason": ep.stop_reason, "cold": [], "warm": []}
                prev_ip = prev_fa = None
                for n in range(len(ep.records)):
                    ocp = sc.plan_ocp(ep.beliefs[n], n)
                    cold, ip_c, fa_c = _compare(
                        ocp, a.reps, a.tol, ip_opts | {"u_init": u0}, fa_opts | {"u_init": u0}
                    )
                    cold["n"] = n
                    plans["cold"].append(cold)
                    print(_line(f"{obj} seed {seed} n={n} cold", cold), flush=True)
                    if n == 0:
                        prev_ip, prev_fa = ip_c, fa_c
                        continue
                    warm, prev_ip, prev_fa = _compare(
                        ocp,
                        a.reps,
                        a.tol,
                        ip_opts | {"u_init": prev_ip.u, "x_init": prev_ip.x, "warm_start": prev_ip},
                        fa_opts | {"u_init": prev_fa.u, "x_init": prev_fa.x, "warm_start": prev_fa},
                    )
                    warm["n"] = n
                    plans["warm"].append(warm)
                    print(_line(f"{obj} seed {seed} n={n} warm", warm), flush=True)
                out["episodes"].append(plans)
    out["load_end"] = os.getloadavg()
    out["summary"] = {
        "perturbed": _summary(out["perturbed"]),
        "cold": _summary([r for e in out["episodes"] for r in e["cold"]]),
        "warm": _summary([r for e in out["episodes"] for r in e["warm"]]),
    }
    for k, s in out["summary"].items():
        if s:
            print(f"{k}: {json.dumps(s)}")
    print(f"load average {out['load_start'][0]:.2f} at the start, {out['load_end'][0]:.2f} at the end")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(out, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
