"""The ``solvers`` section of ``infoctl bench``: iLQR, IPOPT and fatrop against crocoddyl.

Problems (:mod:`infoctl.standard_problems`): crocoddyl's unicycle free and with ``u in [-1, 1]``
and the README's pendulum. Solvers: iLQR (with its defaults, whose regularisation factor is
crocoddyl's 10, and with Tassa's factor 1.6 as ``ilqr lf=1.6``), IPOPT, fatrop. Each solver starts from u = 0; the first solve builds (and caches)
its Functions and is not timed; the time is the median of ``reps`` solves after it, measured in
this one run. crocoddyl (``pip install -e ".[bench]"``) solves the unicycle with its C++
``ActionModelUnicycle`` (``SolverDDP`` free, ``SolverBoxFDDP`` boxed, at most 200 iterations)
and the pendulum with a Python ``ActionModelAbstract`` of the same Euler step (its C++ solver
calling back into Python, so that row measures the callbacks as much as the solver); without
crocoddyl those rows are skipped with "crocoddyl not installed".
"""

from __future__ import annotations

import statistics
import time

import numpy as np

__all__ = ["run_solvers", "format_solvers", "CROCODDYL_MAX_ITER", "TASSA_LAMBDA_FACTOR"]

#: crocoddyl's iteration cap (the issue's BoxFDDP comparison is at 200).
CROCODDYL_MAX_ITER = 200
#: The iLQR's lambda_factor of the extra "ilqr lf=1.6" rows (Tassa's regularisation factor).
TASSA_LAMBDA_FACTOR = 1.6


def _median(run, reps: int):
    run()  # builds the Functions / the NLP, or warms crocoddyl's data
    times, out = [], None
    for _ in range(max(1, reps)):
        t0 = time.perf_counter()
        out = run()
        times.append(time.perf_counter() - t0)
    return float(statistics.median(times)), out


def _crocoddyl_problem(name: str):
    import crocoddyl

    from .standard_problems import UNICYCLE_DT, UNICYCLE_WEIGHTS, UNICYCLE_X0

    if name.startswith("unicycle"):
        m = crocoddyl.ActionModelUnicycle()
        m.costWeights = np.array(UNICYCLE_WEIGHTS)
        m.dt = UNICYCLE_DT
        if name == "unicycle_boxed":
            m.u_lb, m.u_ub = -np.ones(2), np.ones(2)
        return crocoddyl.ShootingProblem(np.array(UNICYCLE_X0), [m] * 100, m), name == "unicycle_boxed"

    def put(arr, value):  # crocoddyl's data arrays keep their own shapes (Fu may be 1-D)
        arr[:] = np.asarray(value, dtype=float).reshape(arr.shape)

    class Pendulum(crocoddyl.ActionModelAbstract):
        """The README pendulum (Euler, dt = 0.05) with its costs, derivatives by hand."""

        def __init__(self, terminal: bool = False):
            crocoddyl.ActionModelAbstract.__init__(self, crocoddyl.StateVector(2), 1, 0)
            self.terminal = terminal
            self.u_lb, self.u_ub = np.array([-4.0]), np.array([4.0])

        def calc(self, data, x, u=None):
            e = x[0] - np.pi
            if self.terminal or u is None:
                data.cost = 100 * (e**2 + x[1] ** 2)
                data.xnext[:] = x
                return
            data.xnext[:] = [x[0] + 0.05 * x[1], x[1] + 0.05 * (-9.81 * np.sin(x[0]) - 0.1 * x[1] + u[0])]
            data.cost = 0.01 * u[0] ** 2 + 0.1 * e**2

        def calcDiff(self, data, x, u=None):
            e = x[0] - np.pi
            if self.terminal or u is None:
                put(data.Lx, [200 * e, 200 * x[1]])
                put(data.Lxx, np.diag([200.0, 200.0]))
                return
            put(data.Fx, [[1.0, 0.05], [-0.05 * 9.81 * np.cos(x[0]), 1 - 0.005]])
            put(data.Fu, [[0.0], [0.05]])
            put(data.Lx, [0.2 * e, 0.0])
            put(data.Lu, [0.02 * u[0]])
            put(data.Lxx, np.diag([0.2, 0.0]))
            put(data.Luu, [[0.02]])

    run, term = Pendulum(), Pendulum(True)
    return crocoddyl.ShootingProblem(np.zeros(2), [run] * 80, term), True


def _crocoddyl_row(name: str, reps: int) -> dict:
    import crocoddyl

    problem, boxed = _crocoddyl_problem(name)
    # one thread, as every other row: OpenMP threads spin on a shared 2-core machine
    if hasattr(problem, "nthreads"):
        problem.nthreads = 1
    cls = crocoddyl.SolverBoxFDDP if boxed else crocoddyl.SolverDDP
    holder = {}

    def run():
        s = cls(problem)
        s.solve([], [], CROCODDYL_MAX_ITER)
        holder["s"] = s
        return s

    t, s = _median(run, reps)
    return {
        "solver": f"crocoddyl {cls.__name__}",
        "time_s": t,
        "iterations": int(s.iter),
        "cost": float(s.cost),
        "status": "max_iterations" if s.iter >= CROCODDYL_MAX_ITER else "converged",
    }


def run_solvers(quick: bool = False) -> dict:
    """Every solver on every problem of the module docstring; returns a JSON-ready dict."""
    from .solvers.ilqr import solve_ilqr
    from .solvers.shooting import solve_fatrop, solve_ipopt
    from .standard_problems import pendulum, unicycle

    reps = 3 if quick else 10
    try:
        import crocoddyl  # noqa: F401

        have_croco = True
    except ImportError:
        have_croco = False
    out: dict = {"crocoddyl": have_croco, "reps": reps, "problems": {}}
    # compiled to C (OCP's compile): the problems are small SX models solved many times; the
    # quick run skips the compiler (seconds per Function on a fresh cache)
    c = not quick
    problems = {
        "unicycle": unicycle(False, compile=c),
        "unicycle_boxed": unicycle(True, compile=c),
        "pendulum": pendulum(compile=c),
    }
    out["compiled"] = c
    for name, ocp in problems.items():
        u0 = np.zeros((ocp.horizon, ocp.nu))
        rows = []
        for label, solve in (
            ("ilqr", lambda o=ocp, u=u0: solve_ilqr(o, u)),
            # Tassa's regularisation factor: on the boxed unicycle it ends in the other local
            # minimum (docs/method.md, issue 14)
            (
                f"ilqr lf={TASSA_LAMBDA_FACTOR:g}",
                lambda o=ocp, u=u0: solve_ilqr(o, u, lambda_factor=TASSA_LAMBDA_FACTOR),
            ),
            ("ipopt", lambda o=ocp, u=u0: solve_ipopt(o, u)),
            ("fatrop", lambda o=ocp, u=u0: solve_fatrop(o, u_init=u)),
        ):
            t, sol = _median(solve, reps)
            rows.append(
                {
                    "solver": label,
                    "time_s": t,
                    "iterations": sol.iterations,
                    "cost": float(sol.cost),
                    "status": sol.status,
                    "timings": {k: float(v) for k, v in sol.timings.items()},
                }
            )
        if have_croco:
            rows.append(_crocoddyl_row(name, reps))
        croco = rows[-1] if have_croco else None
        ip = next(r for r in rows if r["solver"] == "ipopt")
        for r in rows:
            r["vs_crocoddyl"] = r["time_s"] / croco["time_s"] if croco else None
            r["rel_cost_vs_ipopt"] = (r["cost"] - ip["cost"]) / abs(ip["cost"])
        out["problems"][name] = rows
    return out


def format_solvers(result: dict, plans: dict | None = None) -> list[str]:
    """Text lines of the section; ``plans``: {"arm": plan row with ``timings`` and ``plan_s``, ...}
    of iLQR plans to split into derivatives, backward and forward pass (shares of the plan time)."""
    lines = ["", f"{'solvers (median of ' + str(result['reps']) + ')':<28}{'time':>11}{'iters':>7}"
             f"{'cost':>16}{'vs IPOPT':>11}{'vs croco':>10}  status"]  # fmt: skip
    if not result["crocoddyl"]:
        lines.append('crocoddyl not installed (pip install -e ".[bench]"): its rows are skipped')
    for name, rows in result["problems"].items():
        for r in rows:
            vs = f"{r['vs_crocoddyl']:>9.2f}x" if r["vs_crocoddyl"] is not None else f"{'-':>10}"
            lines.append(
                f"{name + ' ' + r['solver']:<28}{r['time_s'] * 1e3:>9.2f}ms{r['iterations']:>7}"
                f"{r['cost']:>16.9g}{r['rel_cost_vs_ipopt']:>11.2e}{vs}  {r['status']}"
            )
    for label, pl in (plans or {}).items():
        timings, total = pl.get("timings", {}), pl.get("plan_s", 0.0)
        if total <= 0:
            continue
        # "trial": the first line-search step's rollout and the derivatives at its end, one call
        # (infoctl.solvers.ilqr_iteration); its rollout alone is given as "trial_rollouts_s"
        # when measured (scripts/bench_solvers.py)
        keys = ("derivatives", "trial", "backward", "forward")
        parts = ", ".join(f"{k} {100 * timings.get(k, 0.0) / total:.1f} %" for k in keys)
        bf = 100 * (timings.get("backward", 0.0) + timings.get("forward", 0.0)) / total
        line = f"{label} iLQR plan ({total:.3f} s): {parts}; backward + forward {bf:.1f} %"
        if "trial_rollouts_s" in pl:
            bfr = bf + 100 * pl["trial_rollouts_s"] / total
            line += f" ({bfr:.1f} % with the trial calls' rollouts)"
        lines.append(line)
    return lines
