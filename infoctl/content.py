"""Digests of what cached results are computed from: arrays, a GP's defining data, source files.

The caches (:mod:`infoctl.function_cache`, :mod:`infoctl.parameter_cache`) key their entries by
these, so an entry is found again for the same inputs and code, and never for other ones.
"""

from __future__ import annotations

import hashlib
from functools import lru_cache
from pathlib import Path

import numpy as np

__all__ = ["array_digest", "gp_digest", "source_digest", "GP_KEYS", "PACKAGE"]

#: The package directory (source paths are given relative to it).
PACKAGE = Path(__file__).parent

#: GP attributes that define it (the data and hyper-parameters of the full GP; the inducing
#: inputs and jitter of FITC); the rest (Cholesky factors, weights) is computed from them.
GP_KEYS = ("X", "Theta", "Y", "lengthscales", "signal_std", "noise_std", "Xu", "Thetau", "jitter")


def array_digest(h, label: str, value) -> None:
    """Feed ``label``, dtype, shape and bytes of ``value`` (anything numpy converts) into the
    hash ``h``, each part length-prefixed (no two inputs give the same stream)."""
    a = np.ascontiguousarray(np.asarray(value))
    head = f"{label} {a.dtype.str} {a.shape}\n".encode()
    h.update(len(head).to_bytes(8, "little") + head)
    b = a.tobytes()
    h.update(len(b).to_bytes(8, "little") + b)


def gp_digest(h, gp) -> None:
    """Feed a GP's class and its defining arrays (:data:`GP_KEYS`, those it has) into ``h``."""
    h.update(f"{type(gp).__module__}.{type(gp).__qualname__}\n".encode())
    for k in GP_KEYS:
        if hasattr(gp, k):
            array_digest(h, k, getattr(gp, k))


def source_digest(paths) -> bytes:
    """SHA-256 of the files ``paths`` (relative to the package, or absolute), in order; a
    missing file counts as its name. Read once per process and path list."""
    return _source_digest(tuple(str(p) for p in paths))


@lru_cache(maxsize=64)
def _source_digest(paths: tuple[str, ...]) -> bytes:
    h = hashlib.sha256()
    for rel in paths:
        try:
            h.update(hashlib.sha256((PACKAGE / rel).read_bytes()).digest())
        except OSError:
            h.update(b"missing " + rel.encode())
    return h.digest()
