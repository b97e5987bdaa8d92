"""The finger scenario (Experiment 2): artefact, GP, planning OCP, plant and the finger's figures.

Registers the scenario kind ``"finger"`` with :mod:`infoctl.scenario` (``scenario.load`` imports
this module for a kind it does not know; importing it imports ``mujoco``).

What comes from where
---------------------
- ``[finger].data`` (relative to the scenario file): the artefact ``models/finger_data.npz`` built
  by ``scripts/build_finger.py`` (regenerate with
  ``.venv/bin/python scripts/build_finger.py --out models/finger_data.npz --seed 0``). It holds the
  GP training set ``X`` (N, 4), ``Theta`` (N, 2), ``Y`` (N, 3), the objects ``names`` (L,) and their
  manifold coordinates ``thetas`` (L, 2), the NARX parameters ``narx_FFJ3_*``/``narx_FFJ4_*`` and,
  optionally, the held-out per-trajectory embeddings ``traj_embed`` (n, 2), ``traj_label`` (n,).
- The GP: :meth:`GaussianProcess.fit` on ``(X, Theta, Y)`` with the ``[gp]`` section's restarts,
  seed and noise floor (the sparse FITC GP with ``sparse_inducing = M > 0``), by
  :func:`infoctl.scenario.fitted_gp`, cached under :func:`infoctl.scenario.cache_dir` as
  ``finger-gp-<key>.npz`` (``finger-sgp-``), ``key`` = content hash of the ``[gp]`` section and
  the artefact's sha256 (a rebuilt artefact or other GP settings refit; ``refit=True`` always
  refits).
- The planning OCP (:class:`~infoctl.scenario.PlanningProblem`): dynamics = the NARX model in
  CasADi (nx = 4, nu = 2, no dynamics parameters, ``p_dyn`` empty); the exponential barriers sit at
  the plant's physical bounds, the joint limits and the top speed (:func:`barrier_positions`;
  MATH.md puts all four at the training-data range, see there why not); hard bounds, cost constants and x0 from ``[planning]``.
- The plant: :class:`~infoctl.finger.FingerPlant` on the named object, with
  ``noise_std = [finger].sensor_noise``.
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from . import finger as fg
from .belief import GaussianBelief
from .config import ConfigError
from .finger import FingerPlant
from .gp import GaussianProcess
from .scenario import PlanningProblem, Scenario, fitted_gp, planning_problem, register
from .sysid import NarxModel

__all__ = ["TOP_SPEED", "barrier_positions", "finger_figures", "plan_motion", "tip_positions", "REGENERATE"]

REGENERATE = ".venv/bin/python scripts/build_finger.py --out {path} --seed 0"
_GP_CACHE_VERSION = 1


# ---------------------------------------------------------------------- artefact and GP
def _data_path(c: dict, path: Path) -> Path:
    p = Path(c["finger"]["data"]).expanduser()
    return p if p.is_absolute() else Path(path).resolve().parent / p


def _bad_artefact(path: Path, f: Path, what: str) -> ConfigError:
    return ConfigError(f"{path}: finger.data: {f}: {what}; regenerate it with `{REGENERATE.format(path=f)}`")


def _read_artefact(c: dict, path: Path) -> dict:
    f = _data_path(c, path)
    if not f.is_file():
        raise _bad_artefact(path, f, "no such file")
    try:
        raw = f.read_bytes()
        sha = hashlib.sha256(raw).hexdigest()
        with np.load(f, allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
    except Exception as e:  # zip/npy errors come as many types (BadZipFile, ValueError, OSError...)
        raise _bad_artefact(path, f, f"cannot read it ({type(e).__name__}: {e})") from None
    need = ["X", "Theta", "Y", "names", "thetas"]
    need += [f"narx_{j}_{k}" for j in ("FFJ3", "FFJ4") for k in ("lin", "V", "cb", "w", "zmean", "zscale")]
    missing = [k for k in need if k not in d]
    if missing:
        raise _bad_artefact(path, f, f"missing {', '.join(missing)}")
    X, Th, Y, thetas = (np.asarray(d[k], float) for k in ("X", "Theta", "Y", "thetas"))
    names = [str(s) for s in np.asarray(d["names"]).reshape(-1)]
    N = X.shape[0] if X.ndim == 2 else -1
    if not (X.shape == (N, 4) and Th.shape == (N, 2) and Y.shape == (N, 3) and N > 0):
        raise _bad_artefact(
            path, f, f"expected X (N, 4), Theta (N, 2), Y (N, 3), got {X.shape}, {Th.shape}, {Y.shape}"
        )
    if thetas.shape != (len(names), 2):
        raise _bad_artefact(path, f, f"expected thetas ({len(names)}, 2), got {thetas.shape}")
    if not all(np.all(np.isfinite(a)) for a in (X, Th, Y, thetas)):
        raise _bad_artefact(path, f, "non-finite values in X, Theta, Y or thetas")
    unknown = [n for n in names if n not in fg.OBJECTS]
    if unknown:
        raise _bad_artefact(path, f, f"unknown objects {unknown} (the plant has {', '.join(fg.OBJECTS)})")
    try:
        narx = NarxModel.from_arrays(d)
    except (KeyError, ValueError) as e:
        raise _bad_artefact(path, f, f"bad NARX parameters ({e})") from None
    return {
        "file": f,
        "sha256": sha,
        "X": X,
        "Theta": Th,
        "Y": Y,
        "names": names,
        "thetas": thetas,
        "narx": narx,
        "most_similar": [str(s) for s in np.asarray(d.get("most_similar", [])).reshape(-1)],
        "traj_embed": np.asarray(d["traj_embed"], float) if "traj_embed" in d else None,
        "traj_label": np.asarray(d["traj_label"], int) if "traj_label" in d else None,
    }


def _finger_gp(c: dict, art: dict, refit: bool) -> GaussianProcess:
    return fitted_gp(
        "finger",
        {"data_sha256": art["sha256"], "v": _GP_CACHE_VERSION},
        c["gp"],
        lambda: (art["X"], art["Theta"], art["Y"]),
        refit,
    )


#: The plant's top joint speed (rad/s): actuator torque limit 0.4 N m over the joint damping
#: 1 N m s/rad (infoctl.finger); where the velocity barriers sit.
TOP_SPEED = 0.4


def barrier_positions(c: dict) -> tuple[np.ndarray, np.ndarray]:
    """Where the exponential barriers sit (lo, hi), each (4,): at the plant's physical state
    bounds, the joint limits for the angles (``[planning].x_min``/``x_max``) and the top speed
    ``+-TOP_SPEED`` for the velocities.

    Deviation from MATH.md, which puts every barrier at the range of the GP training data: the
    contact with the object confines the training angles to a few hundredths of a rad (q3 in
    [0.25, 0.34], qdot3 in [-0.15, 0.25] rad/s), and a slope-10 barrier pair over such a range is
    a bowl that costs about 2 per step everywhere (more than the information term can win back)
    instead of a wall at the edges. At the physical bounds the same slope-10 barriers are walls
    (at x0 they cost 0.07 for q3, 0.06 for q4 and 0.04 per velocity). Outside the training data
    the GP's mean loses its theta dependence, so the information term itself keeps the plan
    where the GP has data.
    """
    p = c["planning"]
    lo = np.array([p["x_min"][0], -TOP_SPEED, p["x_min"][2], -TOP_SPEED], float)
    hi = np.array([p["x_max"][0], TOP_SPEED, p["x_max"][2], TOP_SPEED], float)
    return lo, hi


def _finger_load(c: dict, path: Path, refit: bool) -> dict:
    art = _read_artefact(c, path)
    gp = _finger_gp(c, art, refit)
    lo, hi = barrier_positions(c)
    extras = {
        "narx": art["narx"],
        "barrier_lo": lo,
        "barrier_hi": hi,
        "data_file": art["file"],
        "data_sha256": art["sha256"],
        "most_similar": art["most_similar"],
        "traj_embed": art["traj_embed"],
        "traj_label": art["traj_label"],
    }
    return {"gp": gp, "names": art["names"], "thetas": art["thetas"], "extras": extras}


def _finger_problem(s: Scenario) -> PlanningProblem:
    narx: NarxModel = s.extras["narx"]
    return planning_problem(
        s,
        lambda x, u, pd: narx.casadi(x, u),
        n_dyn=0,
        nx=4,
        nu=2,
        barrier_lo=s.extras["barrier_lo"],
        barrier_hi=s.extras["barrier_hi"],
    )


def _finger_p_dyn(s: Scenario, belief: GaussianBelief) -> np.ndarray:
    return np.zeros(0)


def _finger_plant(s: Scenario, i: int) -> FingerPlant:
    return FingerPlant(s.names[i], noise_std=s.config["finger"]["sensor_noise"])


register("finger", load=_finger_load, problem=_finger_problem, p_dyn=_finger_p_dyn, plant=_finger_plant)


# ---------------------------------------------------------------------- kinematics and summaries
def tip_positions(xs: np.ndarray) -> np.ndarray:
    """Fingertip centre (m) in world coordinates for states ``xs`` (n, 4) -> (n, 3).

    The knuckle is at ``(0, 0, H)``; FFJ4 (``q4``) rotates about world z, FFJ3 (``q3``) about the
    rotated y axis, positive flexing the tip down: ``tip = knuckle + L (cos q3 cos q4,
    cos q3 sin q4, -sin q3)`` (geometry of :mod:`infoctl.finger`).
    """
    xs = np.atleast_2d(np.asarray(xs, float))
    q3, q4 = xs[:, 0], xs[:, 2]
    return np.c_[fg._L * np.cos(q3) * np.cos(q4), fg._L * np.cos(q3) * np.sin(q4), fg._H - fg._L * np.sin(q3)]


def plan_motion(x: np.ndarray, K: np.ndarray | None = None) -> dict:
    """How much each joint moves along a trajectory ``x`` (T+1, 4) and the largest gain |K|."""
    x = np.asarray(x, float)
    out = {
        "q3_range_rad": float(np.ptp(x[:, 0])),
        "q4_range_rad": float(np.ptp(x[:, 2])),
        "q3_min_max": [float(x[:, 0].min()), float(x[:, 0].max())],
        "q4_min_max": [float(x[:, 2].min()), float(x[:, 2].max())],
    }
    tips = tip_positions(x)
    out["tip_range_mm"] = (1e3 * np.ptp(tips, axis=0)).tolist()
    if K is not None:
        out["max_abs_gain"] = float(np.abs(K).max())
    return out


# ---------------------------------------------------------------------- figures
def _fig7(rec, sc: Scenario, path: Path):
    import matplotlib.pyplot as plt

    from . import plots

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

    from . import plots

    xs = rec.xs
    dt = sc.dt
    T = len(xs) - 1
    ts = list(range(0, T + 1, 20)) + ([T] if T % 20 else [])
    tips = tip_positions(xs)
    cmap = plt.get_cmap("viridis")
    fig, ax = plt.subplots(1, 3, figsize=(14, 4.4))
    knuckle = np.array([0.0, 0.0, fg._H])
    z_top = fg._ZT  # the object's top surface, under the tip at x0
    for k, t in enumerate(ts):
        col = cmap(k / max(1, len(ts) - 1))
        tip = tips[t]
        lab = f"t = {t * dt:.1f} s"
        ax[0].plot([knuckle[0], tip[0]], [knuckle[2], tip[2]], "-", color=col, lw=2.5, label=lab)
        ax[0].add_patch(plt.Circle((tip[0], tip[2]), fg._TIP_R, color=col, alpha=0.35))
        ax[1].plot([knuckle[0], tip[0]], [knuckle[1], tip[1]], "-", color=col, lw=2.5, label=lab)
        ax[1].add_patch(plt.Circle((tip[0], tip[1]), fg._TIP_R, color=col, alpha=0.35))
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

    from . import plots

    fig, ax = plt.subplots(figsize=(6.4, 5))
    cols = plt.get_cmap("tab10")
    emb, lab = sc.extras.get("traj_embed"), sc.extras.get("traj_label")
    for i, name in enumerate(sc.names):
        if emb is not None and lab is not None:
            e = emb[lab == i]
            ax.scatter(
                e[:, 0], e[:, 1], s=10, color=cols(i), alpha=0.35, label=f"{name} (held-out trajectories)"
            )
        ax.scatter(*sc.thetas[i], s=140, color=cols(i), edgecolor="k", marker="*", zorder=4)
        ax.annotate(name, sc.thetas[i], xytext=(6, 6), textcoords="offset points", fontsize=10, weight="bold")
    prior = sc.prior()
    w, V = np.linalg.eigh(prior.cov)
    ang = float(np.degrees(np.arctan2(V[1, -1], V[0, -1])))
    for k in (1, 2):
        ax.add_patch(
            Ellipse(
                prior.mean,
                2 * k * np.sqrt(w[-1]),
                2 * k * np.sqrt(w[0]),
                angle=ang,
                fill=False,
                ls="--" if k == 2 else "-",
                color="k",
                label=f"prior {k} std" if k == 1 else "prior 2 std",
            )
        )
    ax.plot(*prior.mean, "k+", ms=10)
    ax.set_xlabel("theta[0] (manifold coordinate, -)")
    ax.set_ylabel("theta[1] (manifold coordinate, -)")
    ax.set_title("Fig. 6: objects on the learned manifold (stars: object theta)")
    ax.legend(fontsize=7, loc="best")
    ax.set_aspect("equal", adjustable="datalim")
    return plots.save(fig, path, pdf=True)


def _belief_fig(episodes: dict, sc: Scenario, path: Path):
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    from . import plots

    k = len(episodes)
    fig, axes = plt.subplots(2, k, figsize=(3.6 * k, 6.4), squeeze=False)
    for c, (name, ep) in enumerate(episodes.items()):
        true = sc.thetas[sc.object_index(name)]
        for j in range(2):
            plots._belief_axis(axes[j, c], ep, true[j], j, label=f"theta[{j}] (belief)")
        axes[0, c].set_title(
            f"{name}: recognised {ep.recognized}\n({ep.updates} update{'s' if ep.updates != 1 else ''})"
        )
        for j in range(2):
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
) -> list[str]:
    """The finger's figures in ``out``: Fig. 6 (manifold), Fig. 7 (the plan at n = 0), Fig. 8
    (poses at t = 0, 20, ..., T), the belief convergence per object (one info-controller episode
    of at most ``n_max`` updates per object, seed ``seed``), and ``finger_figures.json`` with the
    numbers shown. Returns the written paths."""
    from .recognition import run_episode
    from .results import to_jsonable, write_json

    out = Path(out)
    say = progress or (lambda m: None)
    files = [str(p) for p in _fig6(sc, out / "fig6_manifold.png")]
    episodes = {}
    for name in sc.names:
        say(f"figures: info episode on {name}")
        t0 = time.perf_counter()
        episodes[name] = run_episode(sc, name, "info", solver, None, seed, n_max=n_max)
        say(f"figures: {name}: recognised {episodes[name].recognized} in {time.perf_counter() - t0:.1f} s")
    first = sc.names[0]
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
