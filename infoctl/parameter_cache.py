"""The OCP parameter vector of a belief (its factors, ``[p_info; rho(n); r; p_dyn]``) cached
across processes.

Every ``infoctl plan`` and every episode's first plan start from the scenario's prior, and its
belief factors (the QR of the stacked epistemic blocks and the triangular solves, after the
belief-independent bases of the GP) are most of what a process computes before its first solve.
:func:`prior_parameters` stores that vector under ``$INFOCTL_CACHE/parameters``, keyed by
:func:`parameters_key`: everything the vector is computed from (the GP's data and
hyper-parameters, the belief, n, r, p_dyn, the problem's settings), the source of the modules
that compute it and the numpy version. An entry carries the SHA-256 of its bytes, its dtype and
its shape; a missing, truncated or corrupt entry, or one of another length, is recomputed and
replaced, never trusted. Only the prior is stored (one file per problem and prior), not every
belief of an episode or of the online controller.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from .content import array_digest, gp_digest, source_digest
from .function_cache import cache_enabled, cache_root, cached_array

__all__ = ["parameters_key", "prior_parameters", "parameters_dir", "SOURCES"]

_MAGIC = b"infoctl-parameters 1\n"

#: The modules whose code computes the parameter vector (their source is part of the key).
SOURCES = (
    "problem.py",
    "linalg.py",
    "inference/information.py",
    "inference/gp.py",
    "inference/sparse_gp.py",
)


def parameters_dir() -> Path:
    """``cache_root() / "parameters"``."""
    return cache_root() / "parameters"


def parameters_key(problem, mu, Sigma, n: int, r: float, p_dyn) -> str:
    """SHA-256 (hex) of what :meth:`InfoEnergyProblem.parameters
    <infoctl.problem.InfoEnergyProblem.parameters>` computes the vector from: the GP's class,
    data and hyper-parameters (:data:`infoctl.content.GP_KEYS`), the information model's layout (low rank or
    dense, length of p), rho0, rho_decay, the belief (mu, Sigma), n, r, p_dyn, the source of
    :data:`SOURCES` and the numpy version."""
    h = hashlib.sha256(f"infoctl parameters 1\nnumpy {np.__version__}\n".encode())
    h.update(source_digest(SOURCES))
    gp_digest(h, problem.model.gp)
    m = problem.model
    array_digest(h, "layout", [float(m.lowrank), m.n_params, m.G, m.L, problem.rho0, problem.rho_decay])
    for label, v in (("mu", mu), ("Sigma", Sigma), ("n", n), ("r", r)):
        array_digest(h, label, np.asarray(v, dtype=float))
    array_digest(h, "p_dyn", np.zeros(0) if p_dyn is None else np.asarray(p_dyn, dtype=float))
    return h.hexdigest()


def prior_parameters(problem, mu, Sigma, n: int, r: float, p_dyn) -> np.ndarray:
    """``problem.parameters(mu, Sigma, n, r, p_dyn)``, from the cache when an intact entry for
    :func:`parameters_key` exists, else computed and stored (``INFOCTL_FUNCTION_CACHE=0``
    turns the cache off, as for the Functions; an unwritable cache directory only costs the
    computation)."""
    r = problem.r if r is None else r
    compute = lambda: problem.parameters(mu, Sigma, n, r, p_dyn)  # noqa: E731
    if not cache_enabled():
        return compute()
    path = parameters_dir() / f"{parameters_key(problem, mu, Sigma, n, r, p_dyn)}.f8"
    return cached_array(path, _MAGIC, problem.template.np, compute)
