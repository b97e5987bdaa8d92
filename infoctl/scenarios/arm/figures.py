"""The arm's figures: the paper's Fig. 4 (torque at n = 0, arm motion, belief over the updates,
for each controller) and the arm's ``infoctl figures`` (Fig. 3, the MI map, and Fig. 4)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from ... import plots
from ...mi_map import write_mi_map
from ...plots import belief_axis
from ...recognition import episode_json, provenance, run_episode
from ...results import write_json

__all__ = ["arm_plane", "fig4", "arm_figures"]


def arm_plane(ax, qs, length: float, dt: float):
    """The arm drawn in the plane every few steps, tip path coloured by time."""
    from matplotlib.collections import LineCollection

    tips = np.c_[length * np.cos(qs), length * np.sin(qs)]
    t = dt * np.arange(len(qs))
    for k in range(0, len(qs), max(1, len(qs) // 12)):
        ax.plot([0, tips[k, 0]], [0, tips[k, 1]], color="0.75", lw=1)
    seg = np.stack([tips[:-1], tips[1:]], 1)
    lc = LineCollection(seg, cmap="plasma", array=t[:-1], lw=2.5)
    ax.add_collection(lc)
    ax.scatter(tips[:, 0], tips[:, 1], c=t, cmap="plasma", s=8, zorder=3)
    ax.axvline(0, color="k", lw=0.8, ls=":")
    ax.set_aspect("equal")
    ax.set_xlim(-0.1 * length, 1.15 * length)
    ax.set_ylim(-1.15 * length, 1.15 * length)
    ax.set_xlabel("xi_x (m)")
    ax.set_ylabel("xi_y (m)")
    return lc


def fig4(episodes: dict, scenario, path, pdf=True):
    """Fig. 4: per controller (label -> Episode): torque at n = 0, arm motion, belief over n."""
    import matplotlib.pyplot as plt

    k = len(episodes)
    fig, axes = plt.subplots(3, k, figsize=(3.8 * k, 11), squeeze=False, layout="constrained")
    length = float(scenario.config["arm"]["length"])
    dt = scenario.dt
    lc = None
    for c, (label, ep) in enumerate(episodes.items()):
        rec = ep.records[0]
        axes[0, c].step(dt * np.arange(len(rec.us)), rec.us[:, 0], where="post")
        axes[0, c].set_title(f"{label}\ninput at n = 0 (E = {rec.energy:.2f})")
        axes[0, c].set_xlabel("t (s)")
        axes[0, c].set_ylabel("u (N m)")
        lc = arm_plane(axes[1, c], rec.xs[:, 0], length, dt)
        axes[1, c].set_title("arm motion, tip by time")
        true = scenario.thetas[scenario.object_index(ep.object), 0]
        belief_axis(axes[2, c], ep, true, label="D (belief)")
        axes[2, c].set_title(f"belief, recognised {ep.recognized}")
    axes[2, 0].legend(fontsize=8)
    if lc is not None:
        fig.colorbar(lc, ax=axes[1, :].tolist(), label="t (s)", shrink=0.8)
    fig.suptitle("Experiment 1: exploratory actions and belief convergence")
    return plots.save(fig, path, pdf)


def arm_figures(
    sc,
    out: Path,
    seed: int = 0,
    solver: str = "ilqr",
    n_max: int | None = None,
    progress: Callable[[str], None] | None = None,
    obj: str | None = None,
) -> list[str]:
    """Fig. 3 (the MI map, 61 x 61) and Fig. 4 (info with the small and the large r of
    ``planning.r_values``, high- and low-gain PD, on ``obj``, default the first object) in
    ``out``, with ``fig4.json``; returns the written paths."""
    say = progress or (lambda m: None)
    out = Path(out)
    write_mi_map(sc, out, grid=61, force=True)
    files = [str(out / "mi_map.png")]
    obj = obj or sc.names[0]
    rv = list(sc.config["planning"]["r_values"])
    eps = {}
    for label, ctl, r in [
        (f"(a) info, r = {rv[0]:g}", "info", rv[0]),
        (f"(b) info, r = {rv[-1]:g}", "info", rv[-1]),
        ("(c) high-gain PD", "pd-high", None),
        ("(d) low-gain PD", "pd-low", None),
    ]:
        say(f"figures: {label} on {obj}")
        eps[label] = run_episode(sc, obj, ctl, solver, r, seed, n_max=n_max)
    files += [str(p) for p in fig4(eps, sc, out / "fig4.png", pdf=True)]
    write_json({k: episode_json(e, sc) for k, e in eps.items()} | provenance(sc, seed), out / "fig4.json")
    return files
