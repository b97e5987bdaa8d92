"""The finger's figures: Fig. 6 (the objects on the learned manifold), Fig. 7 (the planned
action at n = 0 and its gains), Fig. 8 (finger poses during the touch), and the belief per object."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ... import plots
from ...recognition import run_episode
from ...results import to_jsonable, write_json
from ...scenarios.base import Scenario
from .plant import KNUCKLE_HEIGHT, TIP_RADIUS, Z_TOP, plan_motion, tip_positions

__all__ = ["finger_figures", "confusion_figure", "budget_figure"]


def _fig7(rec, sc: Scenario, path: Path):
    import matplotlib.pyplot as plt

    dt = sc.dt
    t_u = np.arange(len(rec.plan_u)) * dt
    t_x = np.arange(len(rec.plan_x)) * dt
    fig, ax = plt.subplots(1, 3, figsize=(13, 3.6))
    for j, name in enumerate(("FFJ3 (push)", "FFJ4 (rub)")):
        ax[j].step(t_u, rec.plan_u[:, j], where="post", label="planned u_bar")
        ax[j].step(t_u, rec.us[:, j], where="post", ls="--", label="executed (with feedback)")
        ax[j].axhline(sc.config["planning"]["u_init"][j], color="0.6", lw=0.8, ls=":", label="u_init")
        ax[j].set_title(f"input u_{name.split()[0]} {name.split()[1]}")
        ax[j].set_xlabel("t (s)")
        ax[j].set_ylabel("u = q_desired - q (rad)")
    ax[0].legend(fontsize=8)
    gains = np.abs(rec.plan_K).reshape(len(rec.plan_K), -1).max(1)
    ax[2].plot(t_u, gains, color="tab:red")
    ax[2].set_title("feedback gain max |L_t|")
    ax[2].set_xlabel("t (s)")
    ax[2].set_ylabel("max |L_t| (rad per state unit)")
    m = plan_motion(rec.plan_x)
    fig.suptitle(
        f"Fig. 7: planned exploratory action at n = 0 (q3 range {m['q3_range_rad']:.3f} rad, "
        f"q4 range {m['q4_range_rad']:.3f} rad, T = {len(t_x) - 1} steps)"
    )
    fig.tight_layout()
    return plots.save(fig, path, pdf=True)


def _fig8(rec, obj: str, sc: Scenario, path: Path):
    import matplotlib.pyplot as plt

    xs = rec.xs
    dt = sc.dt
    T = len(xs) - 1
    ts = list(range(0, T + 1, 20)) + ([T] if T % 20 else [])
    tips = tip_positions(xs)
    cmap = plt.get_cmap("viridis")
    fig, ax = plt.subplots(1, 3, figsize=(14, 4.4))
    knuckle = np.array([0.0, 0.0, KNUCKLE_HEIGHT])
    z_top = Z_TOP  # the object's top surface, under the tip at x0
    for k, t in enumerate(ts):
        col = cmap(k / max(1, len(ts) - 1))
        tip = tips[t]
        lab = f"t = {t * dt:.1f} s"
        ax[0].plot([knuckle[0], tip[0]], [knuckle[2], tip[2]], "-", color=col, lw=2.5, label=lab)
        ax[0].add_patch(plt.Circle((tip[0], tip[2]), TIP_RADIUS, color=col, alpha=0.35))
        ax[1].plot([knuckle[0], tip[0]], [knuckle[1], tip[1]], "-", color=col, lw=2.5, label=lab)
        ax[1].add_patch(plt.Circle((tip[0], tip[1]), TIP_RADIUS, color=col, alpha=0.35))
    ax[0].plot(tips[:, 0], tips[:, 2], "k:", lw=0.8)
    ax[1].plot(tips[:, 0], tips[:, 1], "k:", lw=0.8)
    ax[0].axhline(z_top, color="tab:brown", lw=1.5, label="object top (at x0)")
    ax[0].set_xlabel("x (m)")
    ax[0].set_ylabel("z (m)")
    ax[1].set_xlabel("x (m)")
    ax[1].set_ylabel("y (m)")
    # the motion is millimetres on a 95 mm finger: zoom both views on the tip (same scale on both
    # axes, 12 mm around the tip's path), the link runs in from the knuckle off the view
    half = 0.012 + 0.5 * max(float(np.ptp(tips[:, i])) for i in range(3))
    for a, (i, k) in ((ax[0], (0, 2)), (ax[1], (0, 1))):
        c = 0.5 * (tips[:, [i, k]].min(0) + tips[:, [i, k]].max(0))
        a.set_xlim(c[0] - half, c[0] + half)
        a.set_ylim(c[1] - half, c[1] + half)
        a.set_aspect("equal")
        a.ticklabel_format(useOffset=False)
    ax[0].set_title("side view (x-z, zoom on the tip): FFJ3 pushes down")
    ax[1].set_title("top view (x-y, zoom on the tip): FFJ4 rubs sideways")
    ax[0].legend(fontsize=7, loc="upper right")
    d = 1e3 * (tips - tips[0])
    t_all = np.arange(T + 1) * dt
    for i, lab in enumerate(("x (along the finger)", "y (rubbing)", "z (pushing)")):
        ax[2].plot(t_all, d[:, i], label=lab)
    for t in ts:
        ax[2].axvline(t * dt, color="0.85", lw=0.8, zorder=0)
    ax[2].set_title("tip displacement from t = 0")
    ax[2].set_xlabel("t (s)")
    ax[2].set_ylabel("tip - tip(0) (mm)")
    ax[2].legend(fontsize=8)
    fig.suptitle(
        f"Fig. 8: finger poses at t = 0, 0.2, ..., {T * dt:.1f} s (executed plan n = 0 on {obj}; "
        f"dq3 = {np.ptp(xs[:, 0]):.3f} rad, dq4 = {np.ptp(xs[:, 2]):.3f} rad)"
    )
    fig.tight_layout()
    return plots.save(fig, path, pdf=True)


def _fig6(sc: Scenario, path: Path):
    import matplotlib.pyplot as plt
    from matplotlib.patches import Ellipse

    fig, ax = plt.subplots(figsize=(6.4, 5))
    cols = plt.get_cmap("tab10")
    emb, lab = sc.extras.get("traj_embed"), sc.extras.get("traj_label")
    for i, name in enumerate(sc.names):
        if emb is not None and lab is not None:
            e = emb[lab == i]
            ax.scatter(
                e[:, 0], e[:, 1], s=10, color=cols(i), alpha=0.35, label=f"{name} (held-out trajectories)"
            )
        ax.scatter(*sc.thetas[i][:2], s=140, color=cols(i), edgecolor="k", marker="*", zorder=4)
        ax.annotate(
            name, sc.thetas[i][:2], xytext=(6, 6), textcoords="offset points", fontsize=10, weight="bold"
        )
    prior = sc.prior()
    # a theta of more than two dimensions is drawn on its first two (the leading discriminant directions)
    pm, pc = prior.mean[:2], prior.cov[:2, :2]
    w, V = np.linalg.eigh(pc)
    ang = float(np.degrees(np.arctan2(V[1, -1], V[0, -1])))
    for k in (1, 2):
        ax.add_patch(
            Ellipse(
                pm,
                2 * k * np.sqrt(w[-1]),
                2 * k * np.sqrt(w[0]),
                angle=ang,
                fill=False,
                ls="--" if k == 2 else "-",
                color="k",
                label=f"prior {k} std" if k == 1 else "prior 2 std",
            )
        )
    ax.plot(*pm, "k+", ms=10)
    ax.set_xlabel("theta[0] (manifold coordinate, -)")
    ax.set_ylabel("theta[1] (manifold coordinate, -)")
    ax.set_title("Fig. 6: objects on the learned manifold (stars: object theta)")
    ax.legend(fontsize=7, loc="best")
    ax.set_aspect("equal", adjustable="datalim")
    return plots.save(fig, path, pdf=True)


def _belief_fig(episodes: dict, sc: Scenario, path: Path):
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    k = len(episodes)
    dt = sc.thetas.shape[1]
    fig, axes = plt.subplots(dt, k, figsize=(3.6 * k, 3.2 * dt), squeeze=False)
    for c, (name, ep) in enumerate(episodes.items()):
        true = sc.thetas[sc.object_index(name)]
        for j in range(dt):
            plots.belief_axis(axes[j, c], ep, true[j], j, label=f"theta[{j}] (belief)")
        axes[0, c].set_title(
            f"{name}: recognised {ep.recognized}\n({ep.updates} update{'s' if ep.updates != 1 else ''})"
        )
        for j in range(dt):
            axes[j, c].xaxis.set_major_locator(MaxNLocator(integer=True))
    axes[0, 0].legend(fontsize=8)
    fig.suptitle("Belief convergence per object (mean +- 1 std; cyan: true theta)")
    fig.tight_layout()
    return plots.save(fig, path, pdf=True)


def finger_figures(
    sc: Scenario,
    out: Path,
    seed: int = 0,
    solver: str = "ilqr",
    n_max: int | None = None,
    progress: Callable[[str], None] | None = None,
    obj: str | None = None,
) -> list[str]:
    """The finger's figures in ``out``: Fig. 6 (manifold), Fig. 7 (the plan at n = 0), Fig. 8
    (poses at t = 0, 20, ..., T), the belief convergence per object (one info-controller episode
    of at most ``n_max`` updates per object, seed ``seed``), and ``finger_figures.json`` with the
    numbers shown; Figs. 7 and 8 show the episode on ``obj`` (default the first object). Returns
    the written paths."""
    out = Path(out)
    say = progress or (lambda m: None)
    files = [str(p) for p in _fig6(sc, out / "fig6_manifold.png")]
    episodes = {}
    for name in sc.names:
        say(f"figures: info episode on {name}")
        t0 = time.perf_counter()
        episodes[name] = run_episode(sc, name, "info", solver, None, seed, n_max=n_max)
        say(f"figures: {name}: recognised {episodes[name].recognized} in {time.perf_counter() - t0:.1f} s")
    first = obj or sc.names[0]
    ep0 = episodes[first]
    summary: dict = {"objects": {}}
    if ep0.records and ep0.records[0].plan_u is not None:
        rec = ep0.records[0]
        files += [str(p) for p in _fig7(rec, sc, out / "fig7_inputs.png")]
        files += [str(p) for p in _fig8(rec, first, sc, out / "fig8_poses.png")]
        summary["plan_n0"] = plan_motion(rec.plan_x, rec.plan_K) | {
            "status": rec.status,
            "iterations": rec.iterations,
            "planning_time_s": rec.planning_time_s,
            "executed_on": first,
            "executed": plan_motion(rec.xs),
        }
    else:
        say(f"figures: no plan on {first} ({ep0.stop_reason}); Fig. 7 and 8 skipped")
    files += [str(p) for p in _belief_fig(episodes, sc, out / "belief_per_object.png")]
    for name, ep in episodes.items():
        summary["objects"][name] = {
            "recognized": ep.recognized,
            "correct": bool(ep.correct),
            "updates": ep.updates,
            "stop_reason": ep.stop_reason,
            "final_mean": ep.beliefs[-1].mean,
            "final_std": ep.beliefs[-1].std,
            "max_abs_gain": ep.max_abs_gain,
            "planning_time_s": ep.planning_time_s,
        }
    summary |= {"scenario": str(sc.path), "seed": seed, "solver": solver, "config": sc.resolved()}
    write_json(to_jsonable(summary), out / "finger_figures.json")
    files.append(str(out / "finger_figures.json"))
    return files


def confusion_figure(
    confusion: dict[str, list[list[int]]], names: list[str], path, pdf: bool = False
) -> list[Path]:
    """One confusion matrix per controller label (rows: the true object, columns: the recognised
    one; counts of episodes), side by side; ``confusion`` as :func:`~infoctl.scenarios.finger.study.summarise`
    returns it."""
    import matplotlib.pyplot as plt

    labels = list(confusion)
    n = len(labels)
    fig, axes = plt.subplots(
        1, n, figsize=(0.55 * len(names) * n + 1.5, 0.5 * len(names) + 1.8), squeeze=False
    )
    for ax, lab in zip(axes[0], labels, strict=True):
        C = np.asarray(confusion[lab])
        ax.imshow(C, cmap="Blues", vmin=0, vmax=max(1, C.sum(1).max()))
        for i in range(C.shape[0]):
            for j in range(C.shape[1]):
                if C[i, j]:
                    ax.text(
                        j, i, str(C[i, j]), ha="center", va="center", fontsize=7, color="k" if i != j else "w"
                    )
        ax.set_xticks(range(len(names)), names, rotation=90, fontsize=7)
        ax.set_yticks(range(len(names)), names if ax is axes[0][0] else [], fontsize=7)
        ax.set_title(lab, fontsize=8)
        ax.set_xlabel("recognised", fontsize=8)
    axes[0][0].set_ylabel("true object", fontsize=8)
    fig.tight_layout()
    return plots.save(fig, path, pdf)


def budget_figure(table: dict, scopes: list[str], path, pdf: bool = False) -> list[Path]:
    """The recognition rate against the touch budget k, one panel per scope ("all" and objects),
    one line per controller label with its Wilson 95 % interval as a band: the answer after
    ``min(k, n_stop)`` touches solid, settled by the stopping rule within k touches dashed
    (``table`` as :func:`~infoctl.scenarios.finger.budget.budget_table` returns it)."""
    import matplotlib.pyplot as plt

    scopes = [s for s in scopes if s in table["rates"]]
    ncol = min(4, len(scopes))
    nrow = -(-len(scopes) // ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 3.4 * nrow), squeeze=False)
    for ax in axes.flat[len(scopes) :]:
        ax.set_visible(False)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, scope in zip(axes.flat, scopes, strict=False):
        labs = list(table["rates"][scope])
        for i, (lab, r) in enumerate(table["rates"][scope].items()):
            c = colours[i % len(colours)]
            dx = 0.07 * (i - (len(labs) - 1) / 2)  # side by side, so equal rates stay visible
            for outcome, ls in (("answer", "-"), ("settled", "--")):
                k = [v["k"] + dx for v in r[outcome]]
                rate = [v["rate"] for v in r[outcome]]
                lo = [v["ci95"][0] for v in r[outcome]]
                hi = [v["ci95"][1] for v in r[outcome]]
                ax.plot(k, rate, ls=ls, color=c, marker="o", ms=3, label=f"{lab} ({outcome})")
                ax.fill_between(k, lo, hi, color=c, alpha=0.12 if outcome == "answer" else 0.06)
        n = next(iter(table["rates"][scope].values()))["answer"][0]["n"]
        ax.set_title(f"{'all objects' if scope == 'all' else scope} (n = {n} per controller)", fontsize=9)
        ax.set_xlabel("touch budget k")
        ax.set_ylim(-0.03, 1.03)
        ax.set_xticks(range(1, table["n_max"] + 1))
    for row in axes:
        row[0].set_ylabel("recognised within k touches")
    axes[0][0].legend(fontsize=6, loc="lower right")
    fig.suptitle(
        f"Recognition against the touch budget (stop = decision, stable {table['stable']}, "
        f"margin {table['margin']:g} nats); bands: Wilson 95 %",
        fontsize=9,
    )
    fig.tight_layout()
    return plots.save(fig, path, pdf)
