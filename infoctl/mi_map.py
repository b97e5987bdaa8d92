"""The MI map: I[theta, y | x] under the prior over a grid of the first two state coordinates
(the paper's Fig. 3 for the arm), for any scenario kind that gives the map's ranges
(``ScenarioKind.mi_map_ranges``)."""

from __future__ import annotations

from pathlib import Path

import casadi as ca
import numpy as np

from . import plots
from .config import ConfigError
from .inference.information import information_model
from .recognition import provenance
from .results import OutputExists, write_json, write_npz

__all__ = ["FILES", "compute_mi_map", "write_mi_map"]

#: The files :func:`write_mi_map` writes into its directory.
FILES = ("mi_map.png", "mi_map.pdf", "mi_map.npz", "mi_map.json")


def compute_mi_map(sc, grid: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(x0 (grid,), x1 (grid,), MI (grid, grid))``: the MI in nats under the prior, with every
    other state coordinate 0."""
    if sc.spec.mi_map_ranges is None:
        raise ConfigError(f"{sc.path}: mi-map: the {sc.kind} scenario has no MI map")
    r0, r1 = sc.spec.mi_map_ranges(sc)
    q = np.linspace(r0[0], r0[1], grid)
    qd = np.linspace(r1[0], r1[1], grid)
    b = sc.prior()
    model = information_model(sc.gp)
    p = ca.DM(model.pack(model.factors(b.mean, b.cov)))
    Qg, Vg = np.meshgrid(q, qd, indexing="ij")
    pts = np.zeros((Qg.size, model.dx))
    pts[:, 0], pts[:, 1] = Qg.ravel(), Vg.ravel()
    mi = np.array([float(model.mi_fn(x, p)) for x in pts]).reshape(Qg.shape)
    return q, qd, mi


def write_mi_map(sc, out, grid: int = 61, force: bool = False) -> dict:
    """Compute the map and write :data:`FILES` into ``out``; returns the summary (also in the
    JSON). Existing files are kept (OutputExists) unless ``force``."""
    out = Path(out)
    for f in FILES:
        if (out / f).exists() and not force:
            raise OutputExists(f"{out / f}: exists (use --force to overwrite)")
    q, qd, mi = compute_mi_map(sc, grid)
    Qg, Vg = np.meshgrid(q, qd, indexing="ij")
    write_npz({"q": q, "qdot": qd, "mi": mi}, out / "mi_map.npz")
    plots.mi_map(q, qd, mi, out / "mi_map.png", pdf=True, labels=sc.spec.state_labels)
    near0 = mi[np.abs(q) <= 0.25].mean()
    edge = mi[np.abs(q) >= np.pi / 2 - 0.25].mean()
    summary = {
        "mi_max": float(mi.max()),
        "mi_mean_abs_q_le_0.25": float(near0),
        "mi_mean_abs_q_ge_pi/2-0.25": float(edge),
        "argmax_q_qdot": [float(Qg.flat[mi.argmax()]), float(Vg.flat[mi.argmax()])],
        "files": [str(out / "mi_map.png"), str(out / "mi_map.npz")],
    }
    write_json(summary | provenance(sc), out / "mi_map.json")
    return summary
