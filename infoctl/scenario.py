"""Scenarios: from a validated scenario file to the GP, the plant, the prior and the planning OCP.

A :class:`Scenario` holds everything one experiment needs; its :class:`PlanningProblem` is the
info-energy OCP of ``MATH.md`` built once, symbolically, with

``l(x, u) = w exp(-rho(n) I[theta, y | x]) + r u^T u + sum_j B (exp(-s (hi_j - x_j)) + exp(-s (x_j - lo_j)))``,
``h(x) = l(x, 0)``, ``rho(n) = rho0 exp(-rho_decay n^2)``,

where I is the symbolic MI of :mod:`infoctl.information`. Everything that changes between plans
(the belief factors, rho(n), r, the dynamics' parameter estimate) is the OCP parameter vector
``p = [p_info; rho; r; p_dyn]``, so the same CasADi Functions and solver objects serve every plan.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from .belief import GaussianBelief
from .config import ConfigError, content_hash, load_scenario_file
from .dynamics import ArmParams, ArmPlant, arm_dynamics, arm_training_data
from .gp import GaussianProcess
from .information import InformationModel, information_model
from .ocp import OCP
from .sparse_gp import SparseGaussianProcess

__all__ = ["Scenario", "PlanningProblem", "load", "cache_dir", "fitted_gp"]


def cache_dir() -> Path:
    """Where fitted GPs are cached: ``$INFOCTL_CACHE`` or ``~/.cache/infoctl``."""
    return Path(os.environ.get("INFOCTL_CACHE", Path.home() / ".cache" / "infoctl"))


def load_cached(cls, path: Path, refit: bool):
    """``cls.load(path)`` of a cached GP, or None when it is absent, ``refit`` is asked for, or the
    entry is stale or broken (a ValueError of the loader): the caller then fits and saves."""
    if refit or not path.exists():
        return None
    try:
        return cls.load(path)
    except ValueError:
        return None


class PlanningProblem:
    """The info-energy OCP of one scenario, parametric in (belief, n, r).

    Args:
        model: the :class:`InformationModel` of the scenario's GP.
        dynamics: ``(x, u, p_dyn) -> x_next`` CasADi expression builder.
        n_dyn: length of ``p_dyn``.
        x0, horizon, bounds: as :class:`~infoctl.ocp.OCP`.
        barrier_lo, barrier_hi: (nx,) barrier positions (+-inf: no barrier on that state).
        info_weight, barrier_weight, barrier_slope, rho0, rho_decay: cost constants.
    """

    def __init__(
        self,
        model: InformationModel,
        dynamics,
        n_dyn: int,
        nx: int,
        nu: int,
        x0,
        horizon: int,
        u_min,
        u_max,
        x_min,
        x_max,
        barrier_lo,
        barrier_hi,
        info_weight: float,
        barrier_weight: float,
        barrier_slope: float,
        rho0: float,
        rho_decay: float,
    ) -> None:
        self.model = model
        self.rho0, self.rho_decay = float(rho0), float(rho_decay)
        self.n_dyn = n_dyn
        x = ca.MX.sym("x", nx)
        u = ca.MX.sym("u", nu)
        npi = model.n_params
        p = ca.MX.sym("p", npi + 2 + n_dyn)
        p_dyn = p[npi + 2 :]

        def cost_row(X, U, P):
            """(1, T) running costs l(x_t, u_t) of the columns of X (nx, T), U (nu, T); with
            T = 1 it is the stage cost itself, so the per-stage and the whole-trajectory paths of
            infoctl.ocp share one expression."""
            row = info_weight * ca.exp(-P[npi] * model.mi_expr(X, P[:npi])) + P[npi + 1] * ca.sum1(U**2)
            for j in range(nx):
                if np.isfinite(barrier_hi[j]):
                    row = row + barrier_weight * ca.exp(-barrier_slope * (barrier_hi[j] - X[j, :]))
                if np.isfinite(barrier_lo[j]):
                    row = row + barrier_weight * ca.exp(-barrier_slope * (X[j, :] - barrier_lo[j]))
            return row

        l = cost_row(x, u, p)
        state_cost = cost_row(x, ca.MX.zeros(nu), p)  # h(x) = l(x, 0)
        self.ocp = OCP(
            x,
            u,
            dynamics(x, u, p_dyn),
            l,
            state_cost,
            x0=x0,
            horizon=horizon,
            u_min=u_min,
            u_max=u_max,
            x_min=x_min,
            x_max=x_max,
            p=p,
            p_value=np.zeros(p.numel()),
            name="info_energy",
            stage_cost_batch=cost_row,
        )
        self.cost_row = cost_row
        Xs = ca.MX.sym("X", nx, horizon + 1)
        pi = ca.MX.sym("p", npi)
        self.mi_traj = ca.Function("mi_traj", [Xs, pi], [model.mi_expr(Xs[: model.dx, :], pi)])

    def rho(self, n: int) -> float:
        """rho(n) = rho0 exp(-rho_decay n^2)."""
        return self.rho0 * float(np.exp(-self.rho_decay * n**2))

    def parameters(self, belief: GaussianBelief, n: int, r: float, p_dyn) -> np.ndarray:
        p_info = self.model.pack(self.model.factors(belief.mean, belief.cov))
        return np.concatenate([p_info, [self.rho(n), r], np.asarray(p_dyn, float).reshape(self.n_dyn)])

    def mutual_information(self, xs: np.ndarray, p: np.ndarray) -> np.ndarray:
        """I[theta, y | x_t] along xs (T+1, nx) for the parameters p: (T+1,)."""
        return np.asarray(self.mi_traj(np.asarray(xs).T, ca.DM(p[: self.model.n_params]))).reshape(-1)


@dataclass
class Scenario:
    """One experiment: configuration, GP, objects, prior, plant factory and planning problem."""

    path: Path
    config: dict
    raw: dict
    gp: GaussianProcess
    names: list[str]
    thetas: np.ndarray  # (L, dtheta)
    extras: dict[str, Any] = field(default_factory=dict)
    _problem: PlanningProblem | None = None

    @property
    def kind(self) -> str:
        return self.config["kind"]

    @property
    def dt(self) -> float:
        return float(self.config["planning"]["dt"])

    @property
    def horizon(self) -> int:
        return int(self.config["planning"]["horizon"])

    def prior(self) -> GaussianBelief:
        b = self.config["belief"]
        return GaussianBelief(b["prior_mean"], b["prior_cov"])

    def object_index(self, name: str) -> int:
        """Index of an object by name; ConfigError listing the known names otherwise."""
        if name not in self.names:
            raise ConfigError(
                f"{self.path}: --object: unknown object {name!r} (known: {', '.join(self.names)})"
            )
        return self.names.index(name)

    def nearest(self, belief: GaussianBelief) -> int:
        """Index of the database object nearest to the belief mean (Euclidean or Mahalanobis)."""
        d = self.thetas - belief.mean
        if self.config["belief"]["nearest"] == "mahalanobis":
            sol = np.linalg.solve(belief.cov, d.T).T
            dist = np.sum(d * sol, 1)
        else:
            dist = np.sum(d**2, 1)
        return int(np.argmin(dist))

    @property
    def problem(self) -> PlanningProblem:
        if self._problem is None:
            self._problem = _BUILDERS[self.kind]["problem"](self)
        return self._problem

    def dynamics_parameters(self, belief: GaussianBelief) -> np.ndarray:
        return _BUILDERS[self.kind]["p_dyn"](self, belief)

    def plan_ocp(self, belief: GaussianBelief, n: int = 0, r: float | None = None, x0=None) -> OCP:
        """The info-energy OCP for a belief, update index n and energy weight r (default: the file's)."""
        r = float(self.config["planning"]["r"] if r is None else r)
        if not np.isfinite(r) or r < 0:
            raise ConfigError(f"{self.path}: --r: must be a finite number >= 0, got {r}")
        prob = self.problem
        ocp = prob.ocp.with_parameters(prob.parameters(belief, n, r, self.dynamics_parameters(belief)))
        return ocp if x0 is None else ocp.with_x0(x0)

    def u_init(self) -> np.ndarray:
        return np.tile(self.config["planning"]["u_init"], (self.horizon, 1))

    def plant(self, name: str):
        return _BUILDERS[self.kind]["plant"](self, self.object_index(name))

    def resolved(self) -> dict:
        """The validated configuration as plain JSON values (recorded with every result)."""
        return _to_json(self.config)


def _to_json(o):
    if isinstance(o, dict):
        return {k: _to_json(v) for k, v in o.items()}
    if isinstance(o, np.ndarray):
        return [_to_json(v) for v in o.tolist()] if o.ndim else _to_json(o.item())
    if isinstance(o, list | tuple):
        return [_to_json(v) for v in o]
    if isinstance(o, float) and not np.isfinite(o):
        return str(o)
    return o


def planning_problem(
    s: Scenario, dynamics, n_dyn: int, nx: int, nu: int, barrier_lo, barrier_hi
) -> PlanningProblem:
    """The info-energy problem of a scenario from its ``planning`` section and its dynamics."""
    p = s.config["planning"]
    return PlanningProblem(
        information_model(s.gp),
        dynamics,
        n_dyn=n_dyn,
        nx=nx,
        nu=nu,
        x0=p["x0"],
        horizon=p["horizon"],
        u_min=p["u_min"],
        u_max=p["u_max"],
        x_min=p["x_min"],
        x_max=p["x_max"],
        barrier_lo=barrier_lo,
        barrier_hi=barrier_hi,
        info_weight=p["info_weight"],
        barrier_weight=p["barrier_weight"],
        barrier_slope=p["barrier_slope"],
        rho0=p["rho0"],
        rho_decay=p["rho_decay"],
    )


# ---------------------------------------------------------------------- the arm (Experiment 1)
def _arm_params(c: dict) -> ArmParams:
    a, o, p = c["arm"], c["object"], c["planning"]
    return ArmParams(
        mass=a["mass"],
        length=a["length"],
        damping=a["damping"],
        gravity=a["gravity"],
        stiffness=o["stiffness"],
        friction=o["friction"],
        friction_smoothing=a["friction_smoothing"],
        q_min=float(p["x_min"][0]),
        q_max=float(p["x_max"][0]),
    )


def fitted_gp(kind: str, key_content: dict, g: dict, data, refit: bool) -> GaussianProcess:
    """The scenario's GP from the cache, or fitted on ``data() -> (X, Theta, Y)`` and cached.

    ``g`` is the ``[gp]`` section: full GP, or the sparse FITC GP when ``sparse_inducing`` = M > 0
    (:meth:`SparseGaussianProcess.fit`: hyper-parameters from a full fit on at most 675 points).
    The cache entry is ``<kind>-gp-<key>.npz`` (``sgp`` when sparse), ``key`` the content hash of
    ``key_content`` and ``g``; the full GP's key leaves out ``sparse_inducing = 0``, so entries
    written before the option existed stay valid.
    """
    n_inducing = int(g.get("sparse_inducing", 0))
    gcfg = {k: v for k, v in g.items() if k != "sparse_inducing" or n_inducing > 0}
    key = content_hash(key_content | {"gp": gcfg})
    cls = SparseGaussianProcess if n_inducing > 0 else GaussianProcess
    f = cache_dir() / f"{kind}-{'sgp' if n_inducing > 0 else 'gp'}-{key}.npz"
    cached = load_cached(cls, f, refit)
    if cached is not None:
        return cached
    X, Th, Y = data()
    opts = {
        "restarts": int(g["restarts"]),
        "seed": int(g["seed"]),
        "min_noise_ratio": float(g["min_noise_ratio"]),
    }
    gp = (
        SparseGaussianProcess.fit(X, Th, Y, n_inducing, **opts)
        if n_inducing > 0
        else GaussianProcess.fit(X, Th, Y, **opts)
    )
    gp.save(f)
    return gp


def _arm_gp(c: dict, path: Path, refit: bool) -> GaussianProcess:
    t = c["training"]

    def data():
        return arm_training_data(
            _arm_params(c),
            c["object"]["database"],
            t["grid"],
            t["q_range"],
            t["qdot_range"],
            c["object"]["sensor_noise"],
            np.random.default_rng(c["gp"]["seed"]),
        )

    return fitted_gp("arm", {k: c[k] for k in ("arm", "object", "training")} | {"v": 2}, c["gp"], data, refit)


def _arm_problem(s: Scenario) -> PlanningProblem:
    c = s.config
    p = c["planning"]
    params = _arm_params(c)
    qd = c["training"]["qdot_range"]
    return planning_problem(
        s,
        lambda x, u, pd: arm_dynamics(params, x, u, pd[0], p["dt"]),
        n_dyn=1,
        nx=2,
        nu=1,
        barrier_lo=np.array([-np.inf, qd[0]]),
        barrier_hi=np.array([np.inf, qd[1]]),
    )


def _arm_p_dyn(s: Scenario, belief: GaussianBelief) -> np.ndarray:
    # Certainty-equivalent contact model: the belief mean, kept inside the database range.
    return np.clip(belief.mean[:1], s.thetas.min(), s.thetas.max())


def _arm_plant(s: Scenario, i: int) -> ArmPlant:
    c = s.config
    return ArmPlant(
        _arm_params(c),
        D=float(s.thetas[i, 0]),
        dt=c["planning"]["dt"],
        sensor_noise=c["object"]["sensor_noise"],
        u_min=c["planning"]["u_min"],
        u_max=c["planning"]["u_max"],
    )


def _arm_load(c: dict, path: Path, refit: bool) -> dict:
    gp = _arm_gp(c, path, refit)
    db = np.asarray(c["object"]["database"], float).reshape(-1, 1)
    return {"gp": gp, "names": list(c["object"]["names"]), "thetas": db}


_BUILDERS: dict[str, dict] = {
    "arm": {"load": _arm_load, "problem": _arm_problem, "p_dyn": _arm_p_dyn, "plant": _arm_plant},
}


def register(kind: str, **builders) -> None:
    """Register the builders (load, problem, p_dyn, plant) of a scenario kind."""
    _BUILDERS[kind] = builders


def load(path, refit: bool = False) -> Scenario:
    """Load a scenario file, validate it, and fit (or load the cached) GP."""
    path = Path(path)
    cfg, raw = load_scenario_file(path)
    if cfg["kind"] not in _BUILDERS:
        from . import finger_scenario  # noqa: F401  (registers the finger kind; imports mujoco)
    parts = _BUILDERS[cfg["kind"]]["load"](cfg, path, refit)
    return Scenario(path=path, config=cfg, raw=raw, **parts)
