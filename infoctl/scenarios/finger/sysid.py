"""The finger's system identification: the excitation it is recorded with, and its NARX model
(:mod:`infoctl.narx`, shared with ``infoctl identify``) on the joints FFJ3, FFJ4 at ``dt = 0.01``.

Notation: ``x = [q3, qdot3, q4, qdot4]`` (4,), ``u = [u3, u4]`` (2,), ``u_j = q_j^desired - q_j``.

Excitation (:func:`record_excitation`): each joint's desired angle is set to its upper and lower
joint limits alternately, with random switching times (dwell uniform in ``dwell`` seconds), both
with the object removed (free motion) and in contact with each object. The input applied is then
``u = q_desired - q`` (clipped to the plant's bounds).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ...narx import NARX_GRID, NarxModel, evaluate_fit, fit_narx, select_narx, split_record
from .plant import DT, Q_MAX, Q_MIN, FingerPlant

__all__ = [
    "JOINTS",
    "NARX_KEYS",
    "finger_narx",
    "fit_finger_narx",
    "select_finger_narx",
    "record_excitation",
    "evaluate_fit",
    "split_record",
]

#: The finger's joints, in the order of the state pairs; the artefact's ``narx_<joint>_*`` keys.
JOINTS = ("FFJ3", "FFJ4")
#: The artefact's NARX arrays.
NARX_KEYS = tuple(f"narx_{j}_{k}" for j in JOINTS for k in ("lin", "V", "cb", "w", "zmean", "zscale"))


def finger_narx(arrays) -> NarxModel:
    """The finger's NARX model from the artefact's arrays."""
    return NarxModel.from_arrays(arrays, JOINTS, DT)


def fit_finger_narx(records: Sequence[dict], **options) -> NarxModel:
    """:func:`infoctl.narx.fit_narx` on finger records."""
    return fit_narx(records, DT, JOINTS, **options)


def select_finger_narx(
    records: Sequence[dict], grid=NARX_GRID, seed: int = 0, frac: float = 0.8
) -> tuple[NarxModel, dict]:
    """:func:`infoctl.narx.select_narx` on finger records (100-step free-runs)."""
    return select_narx(records, DT, JOINTS, grid=grid, seed=seed, frac=frac)


def record_excitation(
    obj: str | None,
    duration: float,
    rng: np.random.Generator,
    dwell: tuple[float, float] = (0.3, 2.0),
    x0: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """Record ``duration`` seconds of limit-to-limit excitation on the finger touching ``obj``.

    Returns ``{"xs": (n+1, 4), "us": (n, 2), "qdes": (n, 2)}`` with ``n = round(duration / dt)``.
    """
    if duration <= 0 or dwell[0] <= 0 or dwell[1] < dwell[0]:
        raise ValueError(f"need duration > 0 and 0 < dwell[0] <= dwell[1], got {duration}, {dwell}")
    plant = FingerPlant(obj)
    n = int(round(duration / DT))
    lo, hi = Q_MIN, Q_MAX
    qdes = np.empty((n, 2))
    for j in range(2):
        t, level = 0, int(rng.integers(2))
        while t < n:
            k = max(1, int(round(rng.uniform(*dwell) / DT)))
            qdes[t : t + k, j] = hi[j] if level else lo[j]
            t, level = t + k, 1 - level
    xs = np.empty((n + 1, 4))
    us = np.empty((n, 2))
    xs[0] = plant.reset(x0)
    for t in range(n):
        us[t] = plant.clip(qdes[t] - xs[t, [0, 2]])
        xs[t + 1], _ = plant.step(us[t], sense=False)
    return {"xs": xs, "us": us, "qdes": qdes}
