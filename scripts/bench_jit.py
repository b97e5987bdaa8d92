"""Does CasADi's JIT (C code generation, compiled by the system compiler) pay for the planner?

``python scripts/bench_jit.py [--scenario models/arm.toml] [--reps 10]``

Times, in one run, medians over ``--reps`` calls, on the scenario's initial rollout (T steps):

1. The whole-trajectory cost Hessian ``cost_hess`` (MI + energy + barriers, with gradient and
   Hessian of every stage): as shipped (CasADi's VM with the BLAS products of
   :mod:`infoctl.blas`), with CasADi's own ``mtimes`` in the VM, and that graph JIT-compiled
   (the BLAS callbacks cannot be code-generated, so the JIT graph has CasADi's dense loops).
2. The open-loop rollout (the dynamics on their few parameters): ``OCP.rollout`` as shipped
   (an SX ``mapaccum`` in the VM) and the same step unrolled over T and JIT-compiled.

Prints each time and its ratio to the shipped path, and the largest difference of the results.
"""

import argparse
import statistics
import time

import casadi as ca
import numpy as np

from infoctl import blas
from infoctl.bench import attach_trajectory_path
from infoctl.scenarios import base as scen

JIT = {"jit": True, "compiler": "shell", "jit_options": {"flags": ["-O2", "-march=native"], "verbose": False}}


def median_ms(fn, reps: int) -> float:
    fn()
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def jitted(fn: ca.Function, name: str) -> tuple[ca.Function, float]:
    t0 = time.perf_counter()
    args = fn.mx_in() if fn.is_a("MXFunction") else fn.sx_in()
    out = ca.Function(name, args, fn.call(args, True, False), JIT)
    return out, time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenario", default="models/arm.toml")
    ap.add_argument("--reps", type=int, default=10)
    a = ap.parse_args()

    shipped = scen.load(a.scenario)
    attach_trajectory_path(shipped)
    ocp = shipped.plan_ocp(shipped.prior(), 0)
    us = shipped.u_init()
    xs = ocp.rollout(us)
    T = ocp.horizon
    X, U, p = xs[:T].T, us.T, ocp.p_dm
    lh = ocp.derivative_functions()[1]

    native = scen.load(a.scenario)
    with blas.native():
        attach_trajectory_path(native, check=False)
        lh_native = native.plan_ocp(native.prior(), 0).derivative_functions()[1]
    lh_jit, build_s = jitted(lh_native, "cost_hess_jit")

    ref = lh(X, U, p)
    diff = max(float(ca.mmax(ca.fabs(r - j))) for r, j in zip(ref, lh_jit(X, U, p), strict=True))
    t_ship = median_ms(lambda: lh(X, U, p), a.reps)
    t_nat = median_ms(lambda: lh_native(X, U, p), a.reps)
    t_jit = median_ms(lambda: lh_jit(X, U, p), a.reps)
    print(f"{shipped.path}: N = {shipped.gp.N}, T = {T}")
    print("cost_hess over the trajectory (MI, gradient, Hessian of every stage)")
    print(f"  shipped (VM + BLAS callbacks)  {t_ship:9.2f} ms  1.00x")
    print(f"  VM, CasADi mtimes              {t_nat:9.2f} ms  {t_nat / t_ship:.2f}x")
    print(f"  JIT, CasADi mtimes             {t_jit:9.2f} ms  {t_jit / t_ship:.2f}x  (build {build_s:.1f} s)")
    print(f"  largest difference JIT vs shipped: {diff:.2g}")

    step = ocp.dynamics_step()
    x0 = ca.SX.sym("x0", ocp.nx)
    Us = ca.SX.sym("U", ocp.nu, T)
    pf = ca.SX.sym("p_f", len(ocp.dynamics_p_entries()))
    xc, cols = x0, []
    for t in range(T):
        xc = step(xc, Us[:, t], pf)
        cols.append(xc)
    roll = ca.Function("rollout_unrolled", [x0, Us, pf], [ca.horzcat(*cols)])
    roll_jit, build_r = jitted(roll, "rollout_jit")
    pfv = ocp.dynamics_p()
    rdiff = float(np.max(np.abs(np.asarray(roll_jit(ocp.x0, U, pfv)).T - xs[1:])))
    r_ship = median_ms(lambda: ocp.rollout(us), a.reps * 10)
    r_jit = median_ms(lambda: roll_jit(ocp.x0, U, pfv), a.reps * 10)
    print("open-loop rollout")
    print(f"  shipped (SX mapaccum, VM)      {r_ship:9.3f} ms  1.00x")
    print(f"  JIT, unrolled                  {r_jit:9.3f} ms  {r_jit / r_ship:.2f}x  (build {build_r:.1f} s)")
    print(f"  largest difference JIT vs shipped: {rdiff:.2g}")


if __name__ == "__main__":
    main()
