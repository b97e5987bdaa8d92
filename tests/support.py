"""Helpers shared by the test modules of the command line, the results, the recognition loop and the
GP cache: the reduced arm scenario (grid 7 x 7, horizon 30), running the CLI in a subprocess or
in-process, and the shipped scenario files as raw tables."""

from __future__ import annotations

import math
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np

from infoctl import cli
from infoctl.ocp import Solution

ROOT = Path(__file__).resolve().parents[1]
ARM = ROOT / "models" / "arm.toml"
MODELS = [p for p in (ROOT / "models" / "arm.toml", ROOT / "models" / "finger.toml") if p.exists()]
EXISTS = "exists (use --force to overwrite)"

SMALL = {
    # the paper's uniform grid, reduced (the shipped qdot spacing has its own tests:
    # tests/scenarios/arm/test_training_design.py)
    "grid = [9, 25]": "grid = [7, 7]",
    "qdot_power = 2.0": "qdot_power = 1.0",
    "horizon = 100": "horizon = 30",
    "dt = 0.01": "dt = 0.03",
    "n_max = 10": "n_max = 3",
    "restarts = 2": "restarts = 1",
    "max_iter = 100": "max_iter = 40",
}


def small_text(**extra: str) -> str:
    text = ARM.read_text()
    for a, b in {**SMALL, **extra}.items():
        assert a in text, a
        text = text.replace(a, b)
    return text


def subprocess_env(cache, home=None, **extra: str) -> dict:
    """The environment of a CLI subprocess: its own cache and home, this interpreter's PATH, no
    .pyc files written into the source tree (they would turn later timings of processes
    without them into timings with them) and no native library built in the background."""
    return {
        "INFOCTL_CACHE": str(cache),
        "PATH": str(Path(sys.executable).parent),
        "HOME": str(cache if home is None else home),
        "PYTHONDONTWRITEBYTECODE": "1",
        "INFOCTL_NATIVE": "0",  # no background native builds outliving the test
        **extra,
    }


def run(args, cache, cwd=None):
    env = subprocess_env(cache)
    return subprocess.run(
        [sys.executable, "-m", "infoctl.cli", *map(str, args)],
        capture_output=True,
        text=True,
        env=env,
        cwd=cwd,
    )


def main(args, capsys) -> tuple[int, str, str]:
    """:func:`infoctl.cli.main` in-process: (exit code, stdout, stderr)."""
    code = cli.main([str(a) for a in args])
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def listing(d: Path) -> list[str]:
    return sorted(p.name for p in d.iterdir())


def _raw(path: Path) -> dict:
    return tomllib.loads(path.read_text())


RAWS = [_raw(p) for p in MODELS]


def nan_plan(*args, **kwargs) -> Solution:
    """A stand-in for ``recognition.plan`` whose plan is not finite."""
    sc = args[0]
    T = sc.horizon
    return Solution(
        x=np.full((T + 1, 2), np.nan),
        u=np.full((T, 1), np.nan),
        K=np.zeros((T, 1, 2)),
        cost=math.nan,
        cost_history=[math.nan],
        iterations=0,
        status="failed",
        solver="ilqr",
        message="initial guess: rollout is not finite",
    )


def error_case_id(v):
    """pytest ids of an error table (name, fn, exc, message): the name alone."""
    return v if isinstance(v, str) and " " in v else ""


def full_gp_loglik(gp, xs, ys, th) -> float:
    """``sum_t sum_a log N(y_ta; m_a, v_a + sigma_a^2)`` under the full GP on ``gp``'s data and
    hyper-parameters, written out in numpy (the reference of the likelihood decision's tests)."""
    from scipy.stats import norm

    Z = np.hstack([gp.X, gp.Theta])
    zs = np.hstack([xs, np.tile(th, (xs.shape[0], 1))])
    total = 0.0
    for a in range(gp.dy):
        ell, sf, sn = gp.lengthscales[a], gp.signal_std[a], gp.noise_std[a]

        def k(A, B, ell=ell, sf=sf):
            return sf**2 * np.exp(-0.5 * (((A[:, None, :] - B[None, :, :]) / ell) ** 2).sum(-1))

        Kn = k(Z, Z) + sn**2 * np.eye(len(Z))
        ks = k(zs, Z)
        m = ks @ np.linalg.solve(Kn, gp.Y[:, a])
        v = sf**2 - np.einsum("ij,ji->i", ks, np.linalg.solve(Kn, ks.T))
        total += norm.logpdf(ys[:, a], m, np.sqrt(v + sn**2)).sum()
    return float(total)
