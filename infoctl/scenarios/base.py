"""Scenarios: the kind contract and registry, and from a validated file to the GP, the plant, the
prior and the planning OCP.

A scenario kind (the arm, the finger, ``custom``, a lab's robot) is a :class:`ScenarioKind`: its
schema, how it loads (GP, objects), its planning problem, its plant and, optionally, its figures.
Kinds are found by name: the bundled ones (:data:`BUILTIN_KINDS`, imported on first use, so this
module imports none of them), the registered ones (:func:`register`) and those of installed
packages (entry points of the group :data:`ENTRY_POINT_GROUP`, only the one named is imported).
A :class:`Scenario` holds everything one experiment needs; its :class:`PlanningProblem` is the
scenario's :class:`~infoctl.problem.InfoEnergyProblem` (the cost is written there, once), whose
parameter vector ``p = [p_info; rho; r; p_dyn]`` carries everything that changes between plans
(the belief factors, rho(n), r, the dynamics' parameter estimate), so the same CasADi Functions
and solver objects serve every plan.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from ..config import COMMON, ConfigError, Field, content_hash, read_toml
from ..config import validate as validate_sections
from ..function_cache import cache_root
from ..inference.belief import GaussianBelief
from ..inference.database import decision_gp
from ..inference.gp import GaussianProcess
from ..ocp import OCP
from ..parameter_cache import prior_parameters
from ..problem import InfoEnergyProblem

__all__ = [
    "Scenario",
    "ScenarioKind",
    "PlanningProblem",
    "BUILTIN_KINDS",
    "register",
    "ENTRY_POINT_GROUP",
    "plugin_entry_points",
    "get_kind",
    "kind_names",
    "load",
    "load_scenario_file",
    "validate",
    "planning_problem",
    "cache_dir",
    "fitted_gp",
    "load_cached",
]


def cache_dir() -> Path:
    """Where fitted GPs are cached: :func:`infoctl.function_cache.cache_root` (``$INFOCTL_CACHE``
    or ``~/.cache/infoctl``)."""
    return cache_root()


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
    """A scenario's :class:`~infoctl.problem.InfoEnergyProblem`, seen through its belief object.

    The cost is written once, in :mod:`infoctl.problem`; this layer only takes a
    :class:`GaussianBelief` and keeps the names the loop uses (``ocp`` is the problem's template
    OCP, ``parameters(belief, n, r, p_dyn)``, ``mutual_information(xs, p)``).

    Args:
        problem: the :class:`~infoctl.problem.InfoEnergyProblem`.
    """

    def __init__(self, problem: InfoEnergyProblem) -> None:
        self.info = problem
        self.model = problem.model
        self.n_dyn = problem.n_dyn
        self.rho0, self.rho_decay = problem.rho0, problem.rho_decay
        self.ocp = problem.template
        self.cost_row = problem.cost_row

    def rho(self, n: int) -> float:
        """rho(n) = rho0 exp(-rho_decay n^2)."""
        return self.info.rho(n)

    def parameters(
        self, belief: GaussianBelief, n: int, r: float, p_dyn, persist: bool = False
    ) -> np.ndarray:
        """The OCP parameter vector of the belief; ``persist``: cached across processes
        (:func:`infoctl.parameter_cache.prior_parameters`, for the scenario's prior)."""
        if persist:
            return prior_parameters(self.info, belief.mean, belief.cov, n, r, p_dyn)
        return self.info.parameters(belief.mean, belief.cov, n, r, p_dyn)

    def mutual_information(self, xs: np.ndarray, p: np.ndarray) -> np.ndarray:
        """I[theta, y | x_t] along xs (T+1, nx) for the parameters p: (T+1,)."""
        return self.info.mi_from_parameters(xs, p)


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
    _decision_gp: Any = None

    @property
    def kind(self) -> str:
        return self.config["kind"]

    @property
    def spec(self) -> ScenarioKind:
        """The :class:`ScenarioKind` this scenario is of."""
        return get_kind(self.kind)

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
            self._problem = self.spec.problem(self)
        return self._problem

    @property
    def decision_gp(self):
        """The GP of the likelihood decision (``[belief] decide_gp``,
        :func:`infoctl.inference.database.decision_gp`), built on first use."""
        if self._decision_gp is None:
            self._decision_gp = decision_gp(self.gp, self.config["belief"].get("decide_gp", "model"))
        return self._decision_gp

    def dynamics_parameters(self, belief: GaussianBelief) -> np.ndarray:
        return self.spec.p_dyn(self, belief)

    def plan_ocp(self, belief: GaussianBelief, n: int = 0, r: float | None = None, x0=None) -> OCP:
        """The info-energy OCP for a belief, update index n and energy weight r (default: the file's)."""
        r = float(self.config["planning"]["r"] if r is None else r)
        if not np.isfinite(r) or r < 0:
            raise ConfigError(f"{self.path}: --r: must be a finite number >= 0, got {r}")
        prob = self.problem
        prior = self.prior()  # its parameters (asked for by every plan command and episode) persist
        persist = np.array_equal(belief.mean, prior.mean) and np.array_equal(belief.cov, prior.cov)
        ocp = prob.ocp.with_parameters(
            prob.parameters(belief, n, r, self.dynamics_parameters(belief), persist)
        )
        return ocp if x0 is None else ocp.with_x0(x0)

    def supports(self, controller: str) -> bool:
        """Whether the scenario can run ``controller``: the PD baselines need the
        ``[controllers]`` section's target and gains (optional for some kinds)."""
        if controller.startswith("pd-"):
            c = self.config.get("controllers") or {}
            return all(c.get(k) is not None for k in ("target", "pd_high", "pd_low"))
        return True

    def u_init(self) -> np.ndarray:
        return np.tile(self.config["planning"]["u_init"], (self.horizon, 1))

    def plant(self, name: str):
        return self.spec.plant(self, self.object_index(name))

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
    """The info-energy problem of a scenario from its ``planning`` section and its dynamics
    ``(x, u, p_dyn) -> x_next`` (``p_dyn`` of length ``n_dyn``, :attr:`ScenarioKind.p_dyn`)."""
    p = s.config["planning"]
    if len(p["x0"]) != nx or len(p["u_min"]) != nu:
        raise ValueError(f"planning_problem: expected nx = {nx}, nu = {nu} in the planning section")
    return PlanningProblem(
        InfoEnergyProblem(
            s.gp,
            dynamics if n_dyn else (lambda x, u: dynamics(x, u, ca.MX(0, 1))),
            x0=p["x0"],
            horizon=p["horizon"],
            u_min=p["u_min"],
            u_max=p["u_max"],
            x_min=p["x_min"],
            x_max=p["x_max"],
            r=p["r"],
            info_weight=p["info_weight"],
            rho=p["rho0"],
            rho_decay=p["rho_decay"],
            barrier_lo=barrier_lo,
            barrier_hi=barrier_hi,
            barrier_weight=p["barrier_weight"],
            barrier_slope=p["barrier_slope"],
            n_dyn=n_dyn,
        )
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
    cls = GaussianProcess
    if n_inducing > 0:  # deferred: a full GP's scenario does not import FITC
        from ..inference.sparse_gp import SparseGaussianProcess

        cls = SparseGaussianProcess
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
    gp = cls.fit(X, Th, Y, n_inducing, **opts) if n_inducing > 0 else cls.fit(X, Th, Y, **opts)
    gp.save(f)
    return gp


# ---------------------------------------------------------------------- the kind contract
def no_dynamics_parameters(scenario: Scenario, belief: GaussianBelief) -> np.ndarray:
    """``p_dyn`` of a kind whose planning model does not depend on the belief: empty."""
    return np.zeros(0)


@dataclass(frozen=True)
class ScenarioKind:
    """What a scenario kind provides (the contract every kind, bundled or a user's, is written to).

    Attributes:
        name: the file's ``kind``.
        schema: the kind's own sections (``{section: {key: Field}}``); the :data:`COMMON`
            sections (planning, belief, solver, gp) are added to it, and a kind may override one.
        dims: ``{"__nx__": nx, "__nu__": nu, "__dtheta__": dtheta}``, the lengths of the vectors
            of the common sections; or ``raw TOML dict -> dims`` for a kind whose sizes come from
            the file (a None entry: any length).
        load: ``(config, path, refit) -> {"gp", "names", "thetas" (L, dtheta), "extras"?}``: the
            fitted (or cached, :func:`fitted_gp`) GP and the object database.
        problem: ``Scenario -> PlanningProblem`` (usually through :func:`planning_problem`).
        plant: ``(Scenario, object index) -> plant`` with ``execute(policy, x0, T, rng) -> (xs
            (T+1, nx), us (T, nu), ys (T+1, dy))`` and, for the online controller ``info-mpc``,
            the stepwise ``start(x0, rng) -> (x, y)`` and ``advance(u, rng) -> (x, u applied, y)``
            that give the same samples as ``execute`` step by step.
        p_dyn: ``(Scenario, belief) -> (n_dyn,)``, the planning model's parameters for a belief.
        check: ``(config, source) -> None``, cross-field checks beyond the schema (ConfigError).
        figures: ``(Scenario, out, seed, solver, n_max, progress) -> [written paths]``, the kind's
            own figures (``infoctl figures``); None: the kind has none.
        state_labels: axis labels of the states in the generic figures (None: ``x[i]``).
        mi_map_ranges: ``Scenario -> ((lo, hi), (lo, hi))``, the ranges of the first two states of
            the MI map (``infoctl mi-map``); None: the kind has no MI map.
        denser_training: ``(Scenario, grid) -> (X, Theta, Y)``, the training set on a denser grid
            of ``grid`` points per state axis (the bench's scaling in N); None: not available.
    """

    name: str
    schema: dict[str, dict[str, Field]]
    dims: dict[str, int] | Callable[[dict], dict]
    load: Callable[..., dict]
    problem: Callable[[Scenario], PlanningProblem]
    plant: Callable[[Scenario, int], Any]
    p_dyn: Callable[[Scenario, GaussianBelief], np.ndarray] = no_dynamics_parameters
    check: Callable[[dict, str], None] | None = None
    figures: Callable[..., list[str]] | None = None
    state_labels: tuple[str, ...] | None = None
    mi_map_ranges: Callable[[Scenario], tuple] | None = None
    denser_training: Callable[..., tuple] | None = None

    @property
    def full_schema(self) -> dict[str, dict[str, Field]]:
        """The common sections, then the kind's own."""
        return {**COMMON, **self.schema}


#: The kinds that ship with infoctl: name -> module whose ``KIND`` is the :class:`ScenarioKind`.
#: They are imported when a scenario of that kind is first loaded (the finger imports mujoco).
BUILTIN_KINDS: dict[str, str] = {
    "arm": "infoctl.scenarios.arm",
    "finger": "infoctl.scenarios.finger",
    "custom": "infoctl.scenarios.custom",
}

#: The entry-point group through which an installed package registers a kind: an entry point
#: ``name = "package.module:KIND"`` (or ``"package.module"``, a module with ``KIND``) makes
#: ``kind = "name"`` load that :class:`ScenarioKind`; it is imported only when a file names it.
ENTRY_POINT_GROUP = "infoctl.scenarios"

_REGISTRY: dict[str, ScenarioKind] = {}


def register(kind: ScenarioKind) -> ScenarioKind:
    """Register a scenario kind under ``kind.name`` (a later registration replaces an earlier one)."""
    if not isinstance(kind, ScenarioKind):
        raise TypeError(f"register: expected a ScenarioKind, got {type(kind).__name__}")
    _REGISTRY[kind.name] = kind
    return kind


def plugin_entry_points() -> dict:
    """name -> entry point of the group :data:`ENTRY_POINT_GROUP` (read from the installed
    distributions' metadata; nothing is imported). A bundled kind's name is not overridden."""
    import importlib.metadata  # deferred: 0.1-0.2 s of every process, needed only for plugins

    try:
        eps = importlib.metadata.entry_points(group=ENTRY_POINT_GROUP)
    except Exception:  # broken metadata of some installed distribution: no plugins, not a crash
        return {}
    return {ep.name: ep for ep in eps if ep.name not in BUILTIN_KINDS}


def kind_names() -> list[str]:
    """Every kind a scenario file may name: bundled, registered, and installed plugins."""
    return sorted(set(BUILTIN_KINDS) | set(_REGISTRY) | set(plugin_entry_points()))


def _load_plugin(name: str, ep) -> ScenarioKind:
    """The :class:`ScenarioKind` of an entry point (the object itself, or a module's ``KIND``)."""
    where = f"kind: {name!r} (entry point {ep.value!r} of {ENTRY_POINT_GROUP})"
    try:
        obj = ep.load()
    except Exception as e:  # a plugin's import error is the plugin's, not infoctl's: report it
        raise ConfigError(f"{where}: cannot load it ({type(e).__name__}: {e})") from None
    kind = getattr(obj, "KIND", obj)
    if not isinstance(kind, ScenarioKind):
        raise ConfigError(
            f"{where}: expected a ScenarioKind (or a module with KIND), got {type(kind).__name__}"
        )
    if kind.name != name:
        raise ConfigError(f"{where}: its ScenarioKind is called {kind.name!r}")
    return kind


def get_kind(name: str) -> ScenarioKind:
    """The :class:`ScenarioKind` called ``name``: registered, bundled (:data:`BUILTIN_KINDS`,
    imported by name) or an installed plugin (:data:`ENTRY_POINT_GROUP`, only that one loaded);
    ConfigError listing the known kinds otherwise."""
    if name not in _REGISTRY and name in BUILTIN_KINDS:
        register(importlib.import_module(BUILTIN_KINDS[name]).KIND)
    if name not in _REGISTRY:
        ep = plugin_entry_points().get(name)
        if ep is not None:
            register(_load_plugin(name, ep))
    if name not in _REGISTRY:
        raise ConfigError(f"kind: expected one of {', '.join(kind_names())}, got {name!r}")
    return _REGISTRY[name]


def validate(raw: dict, source: str = "<scenario>") -> dict:
    """Check a parsed scenario against its kind's schema; returns sections of numpy-typed values."""
    if not isinstance(raw, dict):
        raise ConfigError(f"{source}: expected a table")
    name = raw.get("kind")
    # a bundled or registered kind is known without reading the installed distributions' metadata
    known = isinstance(name, str) and (name in BUILTIN_KINDS or name in _REGISTRY)
    if not known and (not isinstance(name, str) or name not in kind_names()):
        raise ConfigError(f"{source}: kind: expected one of {', '.join(kind_names())}, got {name!r}")
    try:
        kind = get_kind(name)
    except ConfigError as e:
        raise ConfigError(f"{source}: {e}") from None
    dims = kind.dims(raw) if callable(kind.dims) else kind.dims
    return validate_sections(raw, source, name, kind.full_schema, dims, kind.check)


def load_scenario_file(path) -> tuple[dict, dict]:
    """Read and validate a scenario file: returns (validated config, raw TOML dict)."""
    raw = read_toml(path)
    return validate(raw, str(path)), raw


def load(path, refit: bool = False) -> Scenario:
    """Load a scenario file, validate it, and fit (or load the cached) GP."""
    path = Path(path)
    cfg, raw = load_scenario_file(path)
    parts = get_kind(cfg["kind"]).load(cfg, path, refit)
    return Scenario(path=path, config=cfg, raw=raw, **parts)
