"""The figures every scenario kind can have (``infoctl figures`` of a kind without figures of its
own, e.g. ``kind = "custom"``): the plan from the prior with the MI along it, and one episode's
inputs, states and belief over the updates."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from . import plots
from .recognition import episode_json, plan, provenance, run_episode
from .results import write_json

__all__ = ["generic_figures"]


def generic_figures(
    sc,
    out: Path,
    seed: int = 0,
    solver: str = "ilqr",
    n_max: int | None = None,
    progress: Callable[[str], None] | None = None,
    obj: str | None = None,
) -> list[str]:
    """In ``out``: ``plan.png`` (inputs, states and I[theta, y | x_t] of the plan from the prior,
    n = 0) and ``episode.png`` (an info-controller episode on ``obj``, default the first object:
    executed inputs and states per update, the belief over the updates), with ``figures.json``
    (both results and the provenance). Returns the written paths."""
    say = progress or (lambda m: None)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    b = sc.prior()
    say(f"figures: plan from the prior ({solver})")
    sol = plan(sc, b, 0, solver)
    ocp = sc.plan_ocp(b, 0)
    mi = sc.problem.mutual_information(sol.x, ocp.p_value)
    files = [
        str(p) for p in plots.plan_plot(sol, mi, sc.dt, out / "plan.png", sc.spec.state_labels, pdf=True)
    ]
    obj = obj or sc.names[0]
    say(f"figures: info episode on {obj}")
    ep = run_episode(sc, obj, "info", solver, None, seed, n_max=n_max)
    files += [str(p) for p in plots.episode_plot(ep, sc, out / "episode.png", pdf=True)]
    res = {
        "plan": {
            "solver": sol.solver,
            "status": sol.status,
            "cost": float(sol.cost),
            "u": sol.u.tolist(),
            "x": sol.x.tolist(),
            "mi": mi.tolist(),
            "mi_sum": float(np.sum(mi)),
        },
        "episode": episode_json(ep, sc),
    }
    write_json(res | provenance(sc, seed), out / "figures.json")
    return files + [str(out / "figures.json")]
