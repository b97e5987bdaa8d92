"""Figures every scenario kind shares: the MI map (the paper's Fig. 3), plans, the solver
comparison, an episode's belief, and the evaluation summary. Matplotlib, Agg backend; every
figure is written atomically as PNG (and PDF where asked), with titles, labels and units. A
kind's own figures (the arm's Fig. 4, the finger's Figs. 6-8) live in its package.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .results import umask  # noqa: E402

__all__ = [
    "save",
    "mi_map",
    "compare_plot",
    "plan_plot",
    "belief_axis",
    "episode_plot",
    "evaluate_plot",
    "confusion_plot",
]


def save(fig, path, pdf: bool = False) -> list[Path]:
    """Write ``fig`` to ``path`` (PNG) and optionally the same name with .pdf; atomic."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    out = []
    for p, fmt in [(path, path.suffix.lstrip(".") or "png")] + (
        [(path.with_suffix(".pdf"), "pdf")] if pdf else []
    ):
        fd, tmp = tempfile.mkstemp(dir=p.parent, prefix=f".{p.name}.", suffix=".tmp")
        os.close(fd)
        try:
            fig.savefig(tmp, format=fmt, dpi=120, bbox_inches="tight")
            os.chmod(tmp, 0o666 & ~umask())  # mkstemp makes 0600 files; results are for sharing
            os.replace(tmp, p)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        out.append(p)
    plt.close(fig)
    return out


def mi_map(q, qdot, MI, path, title="Mutual information under the prior belief", pdf=False, labels=None):
    """Fig. 3: MI over two state coordinates. q (nq,), qdot (nv,), MI (nq, nv) in nats; ``labels``:
    the axes' labels (default ``x[0]``, ``x[1]``)."""
    fig, ax = plt.subplots(figsize=(6, 4.5))
    im = ax.pcolormesh(q, qdot, MI.T, shading="auto", cmap="viridis")
    fig.colorbar(im, ax=ax, label="I[theta, y | x] (nats)")
    ax.set_xlabel(labels[0] if labels else "x[0]")
    ax.set_ylabel(labels[1] if labels else "x[1]")
    ax.set_title(title)
    return save(fig, path, pdf)


def _time(n, dt):
    return np.arange(n) * dt


def compare_plot(solutions: dict, dt: float, path, state_labels=None, pdf=False):
    """Overlay u(t) and x(t) of several solutions (label -> Solution)."""
    first = next(iter(solutions.values()))
    nx, nu = first.x.shape[1], first.u.shape[1]
    fig, axes = plt.subplots(1, nx + nu, figsize=(4 * (nx + nu), 3.4))
    for label, s in solutions.items():
        for j in range(nu):
            axes[j].step(_time(len(s.u), dt), s.u[:, j], where="post", label=label)
        for i in range(nx):
            axes[nu + i].plot(_time(len(s.x), dt), s.x[:, i], label=label)
    for j in range(nu):
        axes[j].set_title(f"input u[{j}]")
        axes[j].set_xlabel("t (s)")
    for i in range(nx):
        axes[nu + i].set_title(state_labels[i] if state_labels else f"state x[{i}]")
        axes[nu + i].set_xlabel("t (s)")
    axes[0].legend()
    fig.suptitle("Planned actions")
    fig.tight_layout()
    return save(fig, path, pdf)


def plan_plot(sol, mi, dt: float, path, state_labels=None, pdf=False):
    """One plan: inputs, states and the MI along the planned trajectory."""
    nx, nu = sol.x.shape[1], sol.u.shape[1]
    fig, axes = plt.subplots(1, nu + nx + 1, figsize=(4 * (nu + nx + 1), 3.4))
    for j in range(nu):
        axes[j].step(_time(len(sol.u), dt), sol.u[:, j], where="post")
        axes[j].set_title(f"input u[{j}]")
    for i in range(nx):
        axes[nu + i].plot(_time(len(sol.x), dt), sol.x[:, i])
        axes[nu + i].set_title(state_labels[i] if state_labels else f"x[{i}]")
    axes[-1].plot(_time(len(mi), dt), mi)
    axes[-1].set_title("I[theta, y | x_t] (nats)")
    for a in axes:
        a.set_xlabel("t (s)")
    fig.suptitle(f"{sol.solver}: {sol.status}, J = {sol.cost:.4g}")
    fig.tight_layout()
    return save(fig, path, pdf)


def belief_axis(ax, episode, true_theta, j: int = 0, label="theta"):
    means = np.array([b.mean[j] for b in episode.beliefs])
    stds = np.array([b.std[j] for b in episode.beliefs])
    n = np.arange(len(means))
    ax.plot(n, means, "k-o", ms=3, label="mean")
    ax.fill_between(n, means - stds, means + stds, color="0.7", alpha=0.6, label="+-1 std")
    ax.axhline(true_theta, color="tab:cyan", lw=2, label="true")
    ax.set_xlabel("update n")
    ax.set_ylabel(label)


def episode_plot(episode, scenario, path, pdf=False):
    """One episode: executed inputs per update, states, and the belief over the updates."""
    dt = scenario.dt
    dth = len(episode.beliefs[0].mean)
    fig, axes = plt.subplots(1, 2 + dth, figsize=(4.2 * (2 + dth), 3.6))
    cmap = plt.get_cmap("viridis")
    for i, rec in enumerate(episode.records):
        col = cmap(i / max(1, len(episode.records) - 1))
        axes[0].step(_time(len(rec.us), dt), rec.us[:, 0], where="post", color=col)
        axes[1].plot(_time(len(rec.xs), dt), rec.xs[:, 0], color=col)
    axes[0].set_title("executed input u[0] per update")
    axes[1].set_title("x[0] per update")
    for a in axes[:2]:
        a.set_xlabel("t (s)")
    true = scenario.thetas[scenario.object_index(episode.object)]
    for j in range(dth):
        belief_axis(axes[2 + j], episode, true[j], j, label=f"theta[{j}]")
    axes[2].legend(fontsize=8)
    fig.suptitle(f"{episode.controller} on {episode.object}: recognised {episode.recognized}")
    fig.tight_layout()
    return save(fig, path, pdf)


def evaluate_plot(rows: list[dict], path, pdf=False):
    """Evaluation summary per (object, controller): recognition rate, energy, updates to
    recognition and interaction time, each with its 95 % interval as error bars (Wilson for the
    rate, Student-t for the means; rows without an interval have none), and max |K|."""
    labels = [f"{r['object']}\n{r['controller']}" for r in rows]
    keys = [
        ("recognition_rate", "recognition_rate_ci95", "recognition rate"),
        ("energy_mean", "energy_ci95", "energy per episode (sum u^2 dt)"),
        ("updates_mean", "updates_ci95", "updates to recognition"),
        ("interaction_time_s_mean", "interaction_time_s_ci95", "interaction time (s, simulated)"),
        ("max_abs_gain", None, "max |K|"),
    ]
    fig, axes = plt.subplots(len(keys), 1, figsize=(max(6, 0.7 * len(rows)), 2.6 * len(keys)))
    x = np.arange(len(rows))
    for a, (k, ci, title) in zip(axes, keys, strict=True):
        vals = np.array([np.nan if r.get(k) is None else float(r[k]) for r in rows])
        err = None
        if ci is not None:
            lo = np.array([np.nan if r.get(ci) is None else r[ci][0] for r in rows])
            hi = np.array([np.nan if r.get(ci) is None else r[ci][1] for r in rows])
            err = np.nan_to_num(np.vstack([vals - lo, hi - vals]), nan=0.0).clip(min=0.0)
        a.bar(x, vals, color="tab:blue", yerr=err, capsize=3, ecolor="k")
        a.set_title(title)
        a.set_xticks(x, labels if a is axes[-1] else [""] * len(rows), fontsize=7)
    fig.suptitle("Evaluation over objects, controllers and seeds (bars: 95 % intervals)")
    fig.tight_layout()
    return save(fig, path, pdf)


def confusion_plot(confusion: dict, path, pdf=False):
    """One confusion matrix per controller: ``confusion[label] = {"objects": names, "counts":
    counts}``, counts[i][j] the episodes on object i recognised as object j."""
    labels = list(confusion)
    fig, axes = plt.subplots(1, len(labels), figsize=(3.4 * len(labels), 3.4), squeeze=False)
    for a, lab in zip(axes[0], labels, strict=True):
        names, C = confusion[lab]["objects"], np.asarray(confusion[lab]["counts"])
        a.imshow(C, cmap="Blues", vmin=0, vmax=max(1, int(C.sum(1).max())))
        for i, j in np.ndindex(C.shape):
            a.text(j, i, str(C[i, j]), ha="center", va="center", color="k" if C[i, j] <= C.max() / 2 else "w")
        a.set_xticks(range(len(names)), names, rotation=45, fontsize=7)
        a.set_yticks(range(len(names)), names, fontsize=7)
        a.set_xlabel("recognised")
        a.set_ylabel("true")
        a.set_title(lab)
    fig.tight_layout()
    return save(fig, path, pdf)
