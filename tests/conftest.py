"""Shared fixtures: small random GPs and beliefs for the tests of gp, information and belief, and
the reduced arm scenario for the tests of the command line, results and recognition.

Every draw comes from ``numpy.random.default_rng(seed)`` with an explicit seed. Shapes follow
:mod:`infoctl.inference.gp`: X (N, dx), Theta (N, dtheta), Y (N, dy), lengthscales (dy, dx + dtheta).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from support import small_text

from infoctl import cli, recognition
from infoctl.inference.gp import GaussianProcess
from infoctl.scenarios import base as scenario

# No native library built in the background by a detached child (function_cache.native_mode)
# that would outlive the tests; the tests of that path start and wait for their own.
os.environ.setdefault("INFOCTL_NATIVE", "0")


def smooth_targets(Z: np.ndarray, dy: int, rng: np.random.Generator) -> np.ndarray:
    """dy smooth functions of the rows of Z (N, dz): sums of a few random sinusoids."""
    dz = Z.shape[1]
    Y = np.zeros((Z.shape[0], dy))
    for a in range(dy):
        for _ in range(3):
            w = rng.normal(0.0, 1.2, dz)
            Y[:, a] += rng.uniform(0.3, 1.0) * np.sin(Z @ w + rng.uniform(0, 2 * np.pi))
    return Y


def random_gp(
    seed: int,
    dx: int = 2,
    dtheta: int = 2,
    dy: int = 3,
    n_x: int = 7,
    n_theta: int = 4,
    structured: bool = True,
    noise: tuple[float, float] = (0.05, 0.2),
) -> GaussianProcess:
    """A random GP with hand-set hyper-parameters (no fitting).

    ``structured``: the training set is the product of n_x distinct states and n_theta distinct
    objects (N = n_x n_theta, repeated x rows and thetas, like the experiments' grids); otherwise
    N = n_x n_theta points with all inputs distinct.
    """
    rng = np.random.default_rng(seed)
    N = n_x * n_theta
    if structured:
        Xu = rng.uniform(-1.5, 1.5, (n_x, dx))
        Tu = rng.uniform(-1.0, 1.0, (n_theta, dtheta))
        X = np.repeat(Xu, n_theta, axis=0)
        Theta = np.tile(Tu, (n_x, 1))
    else:
        X = rng.uniform(-1.5, 1.5, (N, dx))
        Theta = rng.uniform(-1.0, 1.0, (N, dtheta))
    Z = np.hstack([X, Theta])
    noise_std = rng.uniform(*noise, dy)
    Y = smooth_targets(Z, dy, rng) + noise_std * rng.standard_normal((N, dy))
    ell = np.hstack([rng.uniform(0.7, 1.5, (dy, dx)), rng.uniform(0.5, 1.0, (dy, dtheta))])
    signal_std = rng.uniform(0.6, 1.4, dy)
    return GaussianProcess(X, Theta, Y, ell, signal_std, noise_std)


def random_belief(seed: int, dtheta: int = 2, scale: float = 0.35) -> tuple[np.ndarray, np.ndarray]:
    """mu (dtheta,) near the training objects and a correlated SPD Sigma (dtheta, dtheta)."""
    rng = np.random.default_rng(seed)
    mu = rng.uniform(-0.5, 0.5, dtheta)
    A = rng.normal(0.0, 1.0, (dtheta, dtheta))
    Sigma = scale**2 * (A @ A.T / dtheta + 0.3 * np.eye(dtheta))
    return mu, Sigma


def small_gp(seed=0, dy=2, dtheta=1, G=12, L=3):
    """A GP with hand-set hyper-parameters on the G x L product of 2-d states and dtheta-d objects
    (N = G L), dy smooth outputs (the fast-path, OCP and bench tests)."""
    rng = np.random.default_rng(seed)
    Xu = rng.uniform(-1, 1, (G, 2))
    Tu = rng.uniform(-1, 1, (L, dtheta))
    X = np.repeat(Xu, L, 0)
    Th = np.tile(Tu, (G, 1))
    Y = np.column_stack([np.sin(X[:, 0] + Th[:, 0]) + (a + 1) * X[:, 1] * Th[:, -1] for a in range(dy)])
    ell = rng.uniform(0.6, 1.2, (dy, 2 + dtheta))
    return GaussianProcess(X, Th, Y, ell, rng.uniform(0.8, 1.2, dy), rng.uniform(0.05, 0.1, dy))


@pytest.fixture(scope="session")
def gp():
    """dx = 2, dtheta = 2, dy = 3, N = 28 on a 7 x 4 product grid."""
    return random_gp(11)


@pytest.fixture(scope="session")
def gp_scattered():
    """dx = 2, dtheta = 2, dy = 3, N = 24 with all inputs distinct."""
    return random_gp(12, n_x=6, n_theta=4, structured=False)


@pytest.fixture(scope="session")
def gp_1d():
    """dx = 1, dtheta = 1, dy = 2, N = 15."""
    return random_gp(13, dx=1, dtheta=1, dy=2, n_x=5, n_theta=3)


@pytest.fixture(scope="session")
def belief():
    return random_belief(21)


@pytest.fixture(scope="session")
def make_gp():
    """The factory :func:`random_gp` (for tests that draw many GPs)."""
    return random_gp


@pytest.fixture(scope="session")
def make_belief():
    """The factory :func:`random_belief`."""
    return random_belief


# ------------------------------------------------------------------------- the reduced arm scenario
@pytest.fixture(scope="session")
def env(tmp_path_factory):
    """(scenario path, GP cache dir, loaded Scenario) of the reduced arm: the GP is fitted here, once."""
    d = tmp_path_factory.mktemp("hard")
    path = d / "arm_small.toml"
    path.write_text(small_text())
    cache = d / "cache"
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("INFOCTL_CACHE", str(cache))
        sc = scenario.load(path)
    return path, cache, sc


@pytest.fixture
def arm_cli(env, monkeypatch):
    """The CLI in-process on :func:`env`: its cache, and its Scenario loaded once."""
    monkeypatch.setenv("INFOCTL_CACHE", str(env[1]))
    monkeypatch.setattr(
        cli,
        "_load",
        lambda p, refit=False: env[2] if Path(p) == env[0] and not refit else scenario.load(p, refit=refit),
    )


@pytest.fixture(scope="session")
def episode(env):
    """A real one-update episode of the info controller (reused where only the writing matters)."""
    return recognition.run_episode(env[2], "D=1", "info", "ilqr", None, 0, n_max=1)
