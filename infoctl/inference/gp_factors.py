"""The full GP's factors ``L_a = chol(K_a + sigma_a^2 I)`` and ``beta_a`` cached across processes.

A cached GP file holds the data and hyper-parameters only (:meth:`GaussianProcess.save
<infoctl.inference.gp.GaussianProcess.save>`), so every process that loads it recomputed the
kernel matrices, their Cholesky factors and the weights. :func:`cached_factors` stores them under
``$INFOCTL_CACHE/gp-factors``, keyed by :func:`factors_key`: the GP's class, data and
hyper-parameters (:data:`infoctl.content.GP_KEYS`), the source of the modules that compute the
factors and the numpy version. An entry carries the SHA-256 of its bytes
(:func:`infoctl.function_cache.checked_bytes`); a missing, truncated or corrupt entry, one of
another length, or one with a non-finite entry or a non-positive diagonal of ``L``, is
recomputed and replaced, never trusted. ``INFOCTL_FUNCTION_CACHE=0`` turns it off, as for the
other caches.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ..content import gp_digest, source_digest
from ..function_cache import cache_enabled, cache_root, cached_array

__all__ = ["cached_factors", "factors_key", "factors_dir", "SOURCES"]

_MAGIC = b"infoctl-gp-factors 1\n"

#: The modules whose code computes the factors (their source is part of the key).
SOURCES = ("inference/gp.py", "inference/gp_factors.py", "linalg.py")


def factors_dir() -> Path:
    """``cache_root() / "gp-factors"``."""
    return cache_root() / "gp-factors"


def factors_key(gp) -> str:
    """SHA-256 (hex) of what the factors of ``gp`` are computed from: its class, data and
    hyper-parameters, the source of :data:`SOURCES` and the numpy version."""
    h = hashlib.sha256(f"infoctl gp factors 1\nnumpy {np.__version__}\n".encode())
    h.update(source_digest(SOURCES))
    gp_digest(h, gp)
    return h.hexdigest()


def cached_factors(gp, compute: Callable[[], tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """``compute()`` -> (L (dy, N, N), beta (dy, N)) of ``gp``, from the cache when an intact entry
    for :func:`factors_key` exists (finite, ``L``'s diagonal positive), else computed and stored
    (an unwritable cache directory only costs the computation)."""
    if not cache_enabled():
        return compute()
    dy, n = gp.dy, gp.N

    def flat():
        L, beta = compute()
        return np.concatenate([np.ravel(L), np.ravel(beta)])

    def positive_diagonal(a: np.ndarray) -> bool:
        return bool(np.all(np.diagonal(a[: dy * n * n].reshape(dy, n, n), axis1=1, axis2=2) > 0))

    path = factors_dir() / f"{factors_key(gp)}.f8"
    a = cached_array(path, _MAGIC, dy * n * (n + 1), flat, positive_diagonal)
    return a[: dy * n * n].reshape(dy, n, n), a[dy * n * n :].reshape(dy, n)
