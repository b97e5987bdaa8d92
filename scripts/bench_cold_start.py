"""`infoctl plan SCENARIO` as a process (cache warm) against the same plan warm in one process, and
fatrop against IPOPT on the same plan, each a median, in one run.

    python scripts/bench_cold_start.py [models/arm.toml] [--runs 3] [--reps 5] [--no-fatrop] [--bytecode] [--split]

The process runs are timed after one warm-up run (which fills the GP and Function caches, and
builds the native library of the large entry in the process where the environment leaves it
to a background child, ``INFOCTL_NATIVE=1``: the timed runs see the steady state, not a race
with that child's compiler);
the warm plans are the plan n = 0 repeated in this process after its first solve. The processes
inherit the environment (this project's sets ``PYTHONDONTWRITEBYTECODE=1``: infoctl's modules are
compiled in every run, the installed packages' ``.pyc`` files are read; the script says when
infoctl's source tree holds ``__pycache__`` files, which such runs would read); ``--bytecode``
times them a second time with ``.pyc`` files for every module (``PYTHONDONTWRITEBYTECODE``
unset, written by that warm-up run into a temporary ``PYTHONPYCACHEPREFIX``). The floor is a
process that imports numpy and casadi only, plus the warm plan: no plan process can be faster.
``--split`` also prints where one process's time goes (wall and CPU per phase, in the order of
``infoctl plan``: the interpreter's start-up, imports, scenario and GP, problem, parameters, the
cached Functions, the first plan, the MI along it with the provenance and the JSON, the
interpreter's exit), median of ``--runs`` processes.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def child_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def warm_up_env(env: dict) -> dict:
    """``env`` for the warm-up run: a native build ``INFOCTL_NATIVE=1`` would leave to a
    background child is made in the process (``sync``), so that it is done before the timing."""
    return dict(env, INFOCTL_NATIVE="sync") if env.get("INFOCTL_NATIVE") == "1" else env


def bytecode_env(env: dict, tmp: str) -> dict:
    """``env`` with ``.pyc`` files read and written, in ``tmp`` (``PYTHONPYCACHEPREFIX``)."""
    env = dict(env, PYTHONPYCACHEPREFIX=os.path.join(tmp, "pycache"))
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    return env


def process_walls(scenario: str, runs: int, bytecode: bool = False) -> tuple[list[float], list[float]]:
    """(wall times, CPU times) of the processes."""
    with tempfile.TemporaryDirectory() as tmp:
        env = bytecode_env(dict(os.environ), tmp) if bytecode else dict(os.environ)
        cmd = [
            sys.executable,
            "-m",
            "infoctl.cli",
            "plan",
            os.path.abspath(scenario),
            "--json",
            os.path.join(tmp, "p.json"),
            "--force",
        ]
        # cwd: a directory without an infoctl package (``-m`` puts the cwd before PYTHONPATH)
        subprocess.run(cmd, check=True, capture_output=True, env=warm_up_env(env), cwd=tmp)  # caches filled
        walls, cpus = [], []
        for _ in range(runs):
            t, c = time.perf_counter(), child_cpu()
            subprocess.run(cmd, check=True, capture_output=True, env=env, cwd=tmp)
            walls.append(time.perf_counter() - t)
            cpus.append(child_cpu() - c)
    return walls, cpus


def floor_runs(runs: int) -> tuple[list[float], list[float]]:
    """(wall, CPU) of ``python -c "import numpy, casadi"``: what any process of the plan pays
    before infoctl's own code (the floor of the ratio, with the warm plan added), with one
    OpenBLAS thread asked for before numpy loads, as the program asks (``infoctl.cli``)."""
    walls, cpus = [], []
    env = dict(os.environ)
    env.setdefault("OPENBLAS_NUM_THREADS", "1")
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(runs):
            t, c = time.perf_counter(), child_cpu()
            subprocess.run([sys.executable, "-c", "import numpy, casadi"], check=True, cwd=tmp, env=env)
            walls.append(time.perf_counter() - t)
            cpus.append(child_cpu() - c)
    return walls, cpus


#: One process's phases (run as ``python -c SPLIT SCENARIO T_START``, ``T_START`` the parent's
#: ``time.time()`` before it starts the process; prints ``phase wall cpu`` lines, both since
#: the process started: the interpreter's start-up is the first phase).
SPLIT = """
import sys, time
out = [("python start-up", time.time() - float(sys.argv[2]), time.process_time())]
t0 = time.time() - out[0][1]
def mark(name):
    out.append((name, time.time() - t0, time.process_time()))
import infoctl.cli, casadi  # as the program starts: cli first (numpy's OpenBLAS threads)
mark("numpy + casadi")
from infoctl.blas import limit_threads
from infoctl.recognition import plan, provenance
from infoctl.results import write_json
from infoctl.scenarios.base import load
from infoctl.solvers.ilqr_iteration import IterationCalls
limit_threads()
mark("infoctl imports (the plan path)")
sc = load(sys.argv[1])
mark("scenario and GP")
prob = sc.problem
mark("problem")
ocp = sc.plan_ocp(sc.prior(), 0)
mark("parameters")
ocp.derivative_functions()
IterationCalls(ocp)
mark("cached Functions and the iteration's calls")
sol = plan(sc, sc.prior(), 0, "ilqr")
mark("first plan")
mi = prob.mutual_information(sol.x, ocp.p_value)
res = {"u": sol.u, "x": sol.x, "K": sol.K, "mi": mi, "cost_history": sol.cost_history}
write_json(res | provenance(sc, None, None), sys.argv[3])
mark("MI along the plan, provenance, JSON")
for name, w, c in out:
    print(f"{name}\t{w}\t{c}")
sys.stdout.flush()
import os
os._exit(0)  # as the program ends (infoctl.cli.run: no other thread, no exit handler here)
"""


def split_runs(scenario: str, runs: int, env: dict | None = None) -> list[tuple[str, float, float]]:
    """(phase, median wall, median CPU) of :data:`SPLIT` over ``runs`` processes (after a warm-up),
    the last phase the interpreter's exit (the process's end, wall and CPU, after the last mark)."""
    rows: dict[str, list[tuple[float, float]]] = {}
    with tempfile.TemporaryDirectory() as tmp:

        def cmd(t_start: float) -> list[str]:
            return [sys.executable, "-c", SPLIT, os.path.abspath(scenario), repr(t_start), f"{tmp}/p.json"]

        warm = warm_up_env(env or dict(os.environ))
        subprocess.run(cmd(time.time()), check=True, capture_output=True, cwd=tmp, env=warm)
        for _ in range(runs):
            c0, t_start = child_cpu(), time.time()
            out = subprocess.run(cmd(t_start), check=True, capture_output=True, text=True, cwd=tmp, env=env)
            end, cpu = time.time() - t_start, child_cpu() - c0
            prev_w = prev_c = 0.0
            for line in out.stdout.strip().splitlines():
                name, w, c = line.split("\t")
                rows.setdefault(name, []).append((float(w) - prev_w, float(c) - prev_c))
                prev_w, prev_c = float(w), float(c)
            rows.setdefault("exit", []).append((end - prev_w, cpu - prev_c))
    med = statistics.median
    return [(n, med(v[0] for v in r), med(v[1] for v in r)) for n, r in rows.items()]


def warm_plans(scenario: str, solvers, reps: int) -> dict:
    from infoctl.blas import limit_threads
    from infoctl.recognition import plan
    from infoctl.scenarios.base import load

    limit_threads()
    sc = load(scenario)
    out = {}
    for s in solvers:
        t = time.perf_counter()
        sol = plan(sc, sc.prior(), 0, s)
        out[s] = {
            "first_s": time.perf_counter() - t,
            "cost": sol.cost,
            "iterations": sol.iterations,
            "status": sol.status,
            "wall": [],
            "cpu": [],
        }
    for _ in range(reps):  # interleaved, so that load changes hit every solver alike
        for s in solvers:
            c = time.process_time()
            sol = plan(sc, sc.prior(), 0, s)
            out[s]["cpu"].append(time.process_time() - c)
            out[s]["wall"].append(sol.wall_time_s)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario", nargs="?", default="models/arm.toml")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--no-fatrop", action="store_true")
    ap.add_argument("--bytecode", action="store_true", help="also time the processes with .pyc files")
    ap.add_argument("--split", action="store_true", help="also print one process's phases")
    a = ap.parse_args(argv)
    print(f"load average before: {os.getloadavg()}")
    print(f"PYTHONDONTWRITEBYTECODE={os.environ.get('PYTHONDONTWRITEBYTECODE', '')!r}")
    print(f"INFOCTL_NATIVE={os.environ.get('INFOCTL_NATIVE', '')!r}")
    import infoctl

    stray = list(Path(infoctl.__file__).parent.rglob("__pycache__/*.pyc"))
    if stray:
        print(f"note: {len(stray)} .pyc files under {Path(infoctl.__file__).parent} (read by every run)")
    walls, cpus = process_walls(a.scenario, a.runs)
    floor_w, floor_c = floor_runs(a.runs)
    walls_pyc, cpus_pyc = process_walls(a.scenario, a.runs, bytecode=True) if a.bytecode else (None, None)
    solvers = ("ilqr",) if a.no_fatrop else ("ilqr", "ipopt", "fatrop")
    res = warm_plans(a.scenario, solvers, a.reps)
    med = statistics.median
    for s, r in res.items():
        print(
            f"{s}: first {r['first_s']:.3f} s, warm median {med(r['wall']):.3f} s (CPU {med(r['cpu']):.3f} s), "
            f"{r['iterations']} it, {r['status']}, cost {r['cost']!r}"
        )
    ilqr = res["ilqr"]
    for label, w, c in (("", walls, cpus), (" with .pyc", walls_pyc, cpus_pyc)):
        if w is None:
            continue
        print(f"process{label}: {', '.join(f'{x:.3f}' for x in w)} s, median {med(w):.3f} s")
        print(f"process{label} CPU: {', '.join(f'{x:.3f}' for x in c)} s, median {med(c):.3f} s")
        print(
            f"process{label} / warm iLQR plan: {med(w) / med(ilqr['wall']):.2f} (wall), "
            f"{med(c) / med(ilqr['cpu']):.2f} (CPU)"
        )
    fw, fc = med(floor_w) + med(ilqr["wall"]), med(floor_c) + med(ilqr["cpu"])
    print(
        f"floor (python + numpy + casadi: {med(floor_w):.3f} s, CPU {med(floor_c):.3f} s; plus the warm plan): "
        f"{fw / med(ilqr['wall']):.2f} (wall), {fc / med(ilqr['cpu']):.2f} (CPU) x the warm plan"
    )
    if a.split:
        with tempfile.TemporaryDirectory() as pyc:
            for label, env in (("", None), (" with .pyc", bytecode_env(dict(os.environ), pyc))):
                if label and not a.bytecode:
                    continue
                rows = split_runs(a.scenario, a.runs, env)
                print(f"one process's phases{label} (median of {a.runs}; wall, CPU):")
                for name, w, c in rows:
                    print(f"  {name:<45} {w:.3f} s  {c:.3f} s")
                print(f"  {'(sum)':<45} {sum(r[1] for r in rows):.3f} s  {sum(r[2] for r in rows):.3f} s")
    if not a.no_fatrop:
        ip, fa = res["ipopt"], res["fatrop"]
        print(
            f"fatrop / IPOPT: warm {med(fa['wall']) / med(ip['wall']):.2f} (CPU {med(fa['cpu']) / med(ip['cpu']):.2f}), "
            f"first {fa['first_s'] / ip['first_s']:.2f}; cost {(fa['cost'] - ip['cost']) / abs(ip['cost']):.1e} relative"
        )
    print(f"load average after: {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
