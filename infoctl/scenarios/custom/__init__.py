"""A scenario from a user's own files (``kind = "custom"``), with no change to infoctl.

What comes from where
---------------------
- ``[custom] module`` (relative to the scenario file): the user's Python module
  (:mod:`infoctl.scenarios.custom.user`: ``dynamics``, ``step``, ``observe``, optionally
  ``training_data``). It is loaded, and every function called once at its first use (dynamics
  at x0, u_init and the prior mean; step and observe from x0 on the first object), so that a
  broken module fails on load with ``<module file>: <function>: ...``.
- The planning model: the module's ``dynamics(x, u, theta)`` with theta the belief mean clipped
  to the box of the object database (certainty-equivalent planning, as the arm), or with
  ``[custom] dynamics = "narx:MODEL.npz"`` the NARX model of ``infoctl identify``
  (:mod:`infoctl.narx`; its dt must equal ``planning.dt``). The exponential barriers sit at
  ``[custom] barrier_lo``/``barrier_hi`` (default: the finite entries of the state bounds).
- The GP: fitted (full or FITC, the ``[gp]`` section) on ``[training] file`` (X, Theta, Y) or on the
  module's ``training_data(numpy.random.default_rng(gp.seed))``, cached by
  :func:`infoctl.scenarios.base.fitted_gp` as ``custom-gp-<key>.npz`` with ``key`` the content
  hash of the data file's bytes, or of the module's bytes when it generates the data (an edited
  module refits), and the ``[gp]`` section.
- The plant: :class:`~infoctl.scenarios.custom.plant.CustomPlant` (the module's step and observe).
- The figures: the generic ones (:func:`infoctl.figures.generic_figures`).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from ...config import MAX_SPARSE_TRAINING_POINTS, MAX_TRAINING_POINTS, ConfigError
from ...figures import generic_figures
from ...inference.belief import GaussianBelief
from ...narx import NarxModel
from ..base import PlanningProblem, Scenario, ScenarioKind, fitted_gp, planning_problem
from .plant import CustomPlant
from .schema import SCHEMA, check, dims
from .user import UserModule, check_training_arrays

__all__ = ["KIND"]

_GP_CACHE_VERSION = 1


def _relative(path: Path, name: str) -> Path:
    p = Path(name).expanduser()
    return p if p.is_absolute() else Path(path).resolve().parent / p


def _read_training(c: dict, path: Path, f: Path, nx: int, dtheta: int, dy: int, cap: int):
    where = f"{path}: training.file: {f}"
    if not f.is_file():
        raise ConfigError(f"{where}: no such file")
    try:
        with np.load(f, allow_pickle=False) as z:
            missing = [k for k in ("X", "Theta", "Y") if k not in z.files]
            if missing:
                raise ConfigError(f"{where}: missing {', '.join(missing)} (expected X, Theta, Y)")
            X, Th, Y = z["X"], z["Theta"], z["Y"]
    except ConfigError:
        raise
    except Exception as e:  # zip/npy errors come as many types (BadZipFile, ValueError, OSError...)
        raise ConfigError(f"{where}: cannot read it ({type(e).__name__}: {e})") from None
    return check_training_arrays(where, X, Th, Y, nx, dtheta, dy, cap)


def _narx(c: dict, path: Path, nx: int, nu: int) -> NarxModel | None:
    d = c["custom"]["dynamics"]
    if d == "module":
        return None
    f = _relative(path, d[len("narx:") :])
    try:
        m = NarxModel.load(f)
    except ValueError as e:
        raise ConfigError(f"{path}: custom.dynamics: {e}") from None
    if (m.nx, m.nu) != (nx, nu):
        raise ConfigError(
            f"{path}: custom.dynamics: {f}: a model of nx = {m.nx}, nu = {m.nu}; the scenario has nx = {nx}, nu = {nu}"
        )
    dt = float(c["planning"]["dt"])
    if not np.isclose(m.dt, dt, rtol=1e-9, atol=0):
        raise ConfigError(f"{path}: custom.dynamics: {f}: identified at dt = {m.dt:g}, planning.dt is {dt:g}")
    return m


def _load(c: dict, path: Path, refit: bool) -> dict:
    p = c["planning"]
    nx, nu, dtheta = len(p["x0"]), len(p["u_min"]), len(c["belief"]["prior_mean"])
    narx = _narx(c, path, nx, nu)
    user = UserModule(_relative(path, c["custom"]["module"]), nx, nu, dtheta, need_dynamics=narx is None)
    db = np.asarray(c["object"]["database"], float)
    # every function once, so that a broken module fails here rather than mid-episode
    rng = np.random.default_rng(0)
    user.observe(np.asarray(p["x0"], float), db[0], rng)
    user.step(np.asarray(p["x0"], float), np.asarray(p["u_init"], float), db[0], rng)
    F = None
    if narx is None:
        F = user.dynamics_function()
        user.check_dynamics(F, p["x0"], p["u_init"], c["belief"]["prior_mean"])
    cap = MAX_SPARSE_TRAINING_POINTS if c["gp"]["sparse_inducing"] > 0 else MAX_TRAINING_POINTS
    tf = c["training"]["file"]
    if tf is not None:
        f = _relative(path, tf)
        sha = hashlib.sha256(f.read_bytes()).hexdigest() if f.is_file() else ""
        key = {"training_sha256": sha}
        data = lambda: _read_training(c, path, f, nx, dtheta, user.dy, cap)
        if not f.is_file():
            data()  # the error naming the missing file
    elif user.has_training_data:
        key = {"module_sha256": user.sha256}
        data = lambda: user.training_data(np.random.default_rng(c["gp"]["seed"]), cap)
    else:
        raise ConfigError(
            f'{path}: training: give [training] file = "FILE.npz" or define training_data(rng) in {user.path}'
        )
    gp = fitted_gp("custom", key | {"v": _GP_CACHE_VERSION}, c["gp"], data, refit)
    if (gp.dx, gp.dtheta, gp.dy) != (nx, dtheta, user.dy):
        raise ConfigError(
            f"{path}: training: the data has dx = {gp.dx}, dtheta = {gp.dtheta}, dy = {gp.dy}; the scenario has "
            f"nx = {nx}, dtheta = {dtheta} and observe gives dy = {user.dy}"
        )
    cu = c["custom"]
    lo = p["x_min"] if cu["barrier_lo"] is None else cu["barrier_lo"]
    hi = p["x_max"] if cu["barrier_hi"] is None else cu["barrier_hi"]
    extras = {"user": user, "dynamics": F, "narx": narx, "barrier_lo": lo, "barrier_hi": hi}
    return {"gp": gp, "names": list(c["object"]["names"]), "thetas": db, "extras": extras}


def _problem(s: Scenario) -> PlanningProblem:
    p = s.config["planning"]
    nx, nu = len(p["x0"]), len(p["u_min"])
    narx: NarxModel | None = s.extras["narx"]
    if narx is not None:
        dyn, n_dyn = (lambda x, u, pd: narx.casadi(x, u)), 0
    else:
        F = s.extras["dynamics"]
        dyn, n_dyn = (lambda x, u, pd: F(x, u, pd)), s.thetas.shape[1]
    return planning_problem(s, dyn, n_dyn, nx, nu, s.extras["barrier_lo"], s.extras["barrier_hi"])


def _p_dyn(s: Scenario, belief: GaussianBelief) -> np.ndarray:
    if s.extras["narx"] is not None:
        return np.zeros(0)
    # certainty-equivalent planning model: the belief mean, kept inside the database's box
    return np.clip(belief.mean, s.thetas.min(0), s.thetas.max(0))


def _plant(s: Scenario, i: int) -> CustomPlant:
    p = s.config["planning"]
    return CustomPlant(s.extras["user"], s.thetas[i], p["u_min"], p["u_max"])


def _mi_map_ranges(s: Scenario) -> tuple:
    X = s.gp.X
    if X.shape[1] < 2:
        raise ConfigError(f"{s.path}: mi-map: needs at least two states, the scenario has {X.shape[1]}")
    return (float(X[:, 0].min()), float(X[:, 0].max())), (float(X[:, 1].min()), float(X[:, 1].max()))


KIND = ScenarioKind(
    name="custom",
    schema=SCHEMA,
    dims=dims,
    load=_load,
    problem=_problem,
    plant=_plant,
    p_dyn=_p_dyn,
    check=check,
    figures=generic_figures,
    mi_map_ranges=_mi_map_ranges,
)
