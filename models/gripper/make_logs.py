"""Logged gripper trajectories for ``infoctl identify`` (what a lab would record on its robot):
K runs of T steps from x0 = (-0.25, 0) with piecewise-constant motor forces (a new level uniform in
[-2, 2] N with probability 0.05 per step), the objects in turn, on the true plant (gripper.step).

Usage: ``python models/gripper/make_logs.py --out logs.npz [--runs 12] [--steps 200] [--seed 1]``,
then ``infoctl identify logs.npz --out narx.npz``.
"""

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import gripper  # noqa: E402

OBJECTS = [(1.0, 0.1), (1.0, 0.4), (2.5, 0.25), (5.0, 0.1)]


def make_logs(runs: int, steps: int, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    xs = np.zeros((runs, steps + 1, 2))
    us = np.zeros((runs, steps, 1))
    for k in range(runs):
        theta = np.array(OBJECTS[k % len(OBJECTS)])
        x = np.array([-0.25, 0.0])
        xs[k, 0] = x
        level = rng.uniform(-2, 2)
        for t in range(steps):
            if rng.uniform() < 0.05:
                level = rng.uniform(-2, 2)
            us[k, t] = level
            x = gripper.step(x, us[k, t], theta, rng)
            xs[k, t + 1] = x
    return {"x": xs, "u": us, "dt": gripper.DT}


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--runs", type=int, default=12)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args()
    np.savez(a.out, **make_logs(a.runs, a.steps, a.seed))
