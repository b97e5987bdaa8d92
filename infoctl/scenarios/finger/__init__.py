"""The finger of Experiment 2 as a scenario kind (``kind = "finger"``): artefact, GP, planning OCP
and plant; the figures are in :mod:`infoctl.scenarios.finger.figures`.

:data:`KIND` is found by name through :data:`infoctl.scenarios.base.BUILTIN_KINDS` (importing
this package imports ``mujoco``).

What comes from where
---------------------
- ``[finger].data`` (relative to the scenario file): the artefact ``models/finger_data.npz`` built
  by ``scripts/build_finger.py`` (regenerate with
  ``.venv/bin/python scripts/build_finger.py --out models/finger_data.npz --seed 0``). It holds the
  GP training set ``X`` (N, 4), ``Theta`` (N, dtheta), ``Y`` (N, 3), the objects ``names`` (L,) and
  their manifold coordinates ``thetas`` (L, dtheta), the NARX parameters ``narx_FFJ3_*``/``narx_FFJ4_*``
  and, optionally, the held-out per-trajectory embeddings ``traj_embed`` (n, dtheta), ``traj_label``
  (n,). ``dtheta`` is ``[finger] dtheta`` (default 2; models/finger10.toml has 3), and the
  artefact must agree.
- The GP: :meth:`GaussianProcess.fit` on ``(X, Theta, Y)`` with the ``[gp]`` section's restarts,
  seed and noise floor (the sparse FITC GP with ``sparse_inducing = M > 0``), by
  :func:`infoctl.scenarios.base.fitted_gp`, cached under :func:`infoctl.scenarios.base.cache_dir` as
  ``finger-gp-<key>.npz`` (``finger-sgp-``), ``key`` = content hash of the ``[gp]`` section and
  the artefact's sha256 (a rebuilt artefact or other GP settings refit; ``refit=True`` always
  refits).
- The planning OCP (:class:`~infoctl.scenarios.base.PlanningProblem`): dynamics = the NARX model in
  CasADi (nx = 4, nu = 2, no dynamics parameters, ``p_dyn`` empty); the exponential barriers sit at
  the plant's physical bounds, the joint limits and the top speed (:func:`barrier_positions`;
  the paper puts all four at the training-data range, see there why not); hard bounds, cost constants and x0 from ``[planning]``.
- The plant: :class:`~infoctl.scenarios.finger.plant.FingerPlant` on the named object, with
  ``noise_std = [finger].sensor_noise``.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from ...config import ConfigError
from ...inference.gp import GaussianProcess
from ...narx import NarxModel
from ..base import PlanningProblem, Scenario, ScenarioKind, fitted_gp, planning_problem
from .plant import OBJECTS, FingerPlant
from .schema import SCHEMA, dims
from .sysid import NARX_KEYS, finger_narx

__all__ = ["KIND", "TOP_SPEED", "barrier_positions", "REGENERATE", "figures"]


def figures(*args, **kwargs):
    """:func:`~infoctl.scenarios.finger.figures.finger_figures`, imported on first use (it pulls
    in matplotlib and the recognition loop, which planning does not need)."""
    from .figures import finger_figures

    return finger_figures(*args, **kwargs)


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
    need += list(NARX_KEYS)
    missing = [k for k in need if k not in d]
    if missing:
        raise _bad_artefact(path, f, f"missing {', '.join(missing)}")
    X, Th, Y, thetas = (np.asarray(d[k], float) for k in ("X", "Theta", "Y", "thetas"))
    names = [str(s) for s in np.asarray(d["names"]).reshape(-1)]
    N = X.shape[0] if X.ndim == 2 else -1
    dt = int(c["finger"]["dtheta"])
    if not (X.shape == (N, 4) and Th.shape == (N, dt) and Y.shape == (N, 3) and N > 0):
        raise _bad_artefact(
            path,
            f,
            f"expected X (N, 4), Theta (N, {dt}) ([finger] dtheta = {dt}), Y (N, 3), "
            f"got {X.shape}, {Th.shape}, {Y.shape}",
        )
    if thetas.shape != (len(names), dt):
        raise _bad_artefact(
            path, f, f"expected thetas ({len(names)}, {dt}) ([finger] dtheta = {dt}), got {thetas.shape}"
        )
    if not all(np.all(np.isfinite(a)) for a in (X, Th, Y, thetas)):
        raise _bad_artefact(path, f, "non-finite values in X, Theta, Y or thetas")
    unknown = [n for n in names if n not in OBJECTS]
    if unknown:
        raise _bad_artefact(path, f, f"unknown objects {unknown} (the plant has {', '.join(OBJECTS)})")
    try:
        narx = finger_narx(d)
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
#: 1 N m s/rad (infoctl.scenarios.finger.plant); where the velocity barriers sit.
TOP_SPEED = 0.4


def barrier_positions(c: dict) -> tuple[np.ndarray, np.ndarray]:
    """Where the exponential barriers sit (lo, hi), each (4,): at the plant's physical state
    bounds, the joint limits for the angles (``[planning].x_min``/``x_max``) and the top speed
    ``+-TOP_SPEED`` for the velocities.

    Deviation from the paper (docs/method.md), which puts every barrier at the range of the GP training data: the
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


def _finger_plant(s: Scenario, i: int) -> FingerPlant:
    return FingerPlant(s.names[i], noise_std=s.config["finger"]["sensor_noise"])


KIND = ScenarioKind(
    name="finger",
    schema=SCHEMA,
    dims=dims,
    load=_finger_load,
    problem=_finger_problem,
    plant=_finger_plant,
    figures=figures,
    state_labels=("q3 (rad)", "qdot3 (rad/s)", "q4 (rad)", "qdot4 (rad/s)"),
)
