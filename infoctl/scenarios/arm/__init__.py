"""The one-link arm of Experiment 1 as a scenario kind (``kind = "arm"``).

- The GP: fitted on :func:`~infoctl.scenarios.arm.plant.arm_training_data` (a (q, qdot) grid for
  every object D, observations from the plant's force model plus sensor noise), cached by
  :func:`infoctl.scenarios.base.fitted_gp` as ``arm-gp-<key>.npz``.
- The planning model: :func:`~infoctl.scenarios.arm.dynamics.arm_dynamics` with the
  certainty-equivalent damper ``D_hat`` (the belief mean, clipped to the database range) as its one
  parameter; exponential barriers on qdot at the training range.
- The plant: :class:`~infoctl.scenarios.arm.plant.ArmPlant` on the object's D.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ...inference.belief import GaussianBelief
from ...inference.gp import GaussianProcess
from ..base import PlanningProblem, Scenario, ScenarioKind, fitted_gp, planning_problem
from .dynamics import ArmParams, arm_dynamics
from .plant import ArmPlant, arm_training_data
from .schema import DIMS, SCHEMA, check

__all__ = ["KIND", "arm_params", "figures"]


def figures(*args, **kwargs):
    """:func:`~infoctl.scenarios.arm.figures.arm_figures`, imported on first use (it pulls in
    matplotlib and the recognition loop, which planning does not need)."""
    from .figures import arm_figures

    return arm_figures(*args, **kwargs)


def arm_params(c: dict) -> ArmParams:
    """The :class:`ArmParams` of a validated arm configuration."""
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


def _training(c: dict, grid, seed: int):
    t = c["training"]
    return arm_training_data(
        arm_params(c),
        c["object"]["database"],
        grid,
        t["q_range"],
        t["qdot_range"],
        c["object"]["sensor_noise"],
        np.random.default_rng(seed),
        qdot_power=t["qdot_power"],
    )


def _gp(c: dict, refit: bool) -> GaussianProcess:
    # the uniform qdot spacing leaves qdot_power out of the key: entries of files without it stay valid
    training = {k: v for k, v in c["training"].items() if k != "qdot_power" or v != 1.0}
    return fitted_gp(
        "arm",
        {"arm": c["arm"], "object": c["object"], "training": training} | {"v": 2},
        c["gp"],
        lambda: _training(c, c["training"]["grid"], c["gp"]["seed"]),
        refit,
    )


def _load(c: dict, path: Path, refit: bool) -> dict:
    db = np.asarray(c["object"]["database"], float).reshape(-1, 1)
    return {"gp": _gp(c, refit), "names": list(c["object"]["names"]), "thetas": db}


def _problem(s: Scenario) -> PlanningProblem:
    p = s.config["planning"]
    params = arm_params(s.config)
    qd = s.config["training"]["qdot_range"]
    return planning_problem(
        s,
        lambda x, u, pd: arm_dynamics(params, x, u, pd[0], p["dt"]),
        n_dyn=1,
        nx=2,
        nu=1,
        barrier_lo=np.array([-np.inf, qd[0]]),
        barrier_hi=np.array([np.inf, qd[1]]),
    )


def _p_dyn(s: Scenario, belief: GaussianBelief) -> np.ndarray:
    # Certainty-equivalent contact model: the belief mean, kept inside the database range.
    return np.clip(belief.mean[:1], s.thetas.min(), s.thetas.max())


def _plant(s: Scenario, i: int) -> ArmPlant:
    c = s.config
    return ArmPlant(
        arm_params(c),
        D=float(s.thetas[i, 0]),
        dt=c["planning"]["dt"],
        sensor_noise=c["object"]["sensor_noise"],
        u_min=c["planning"]["u_min"],
        u_max=c["planning"]["u_max"],
    )


def _mi_map_ranges(s: Scenario) -> tuple:
    t = s.config["training"]
    return tuple(t["q_range"]), tuple(t["qdot_range"])


def _denser_training(s: Scenario, grid: int):
    # The bench's scaling in N: the same objects on a (grid x grid) grid, noise from seed 0.
    return _training(s.config, [grid, grid], 0)


KIND = ScenarioKind(
    name="arm",
    schema=SCHEMA,
    dims=DIMS,
    load=_load,
    problem=_problem,
    plant=_plant,
    p_dyn=_p_dyn,
    check=check,
    figures=figures,
    state_labels=("q (rad)", "qdot (rad/s)"),
    mi_map_ranges=_mi_map_ranges,
    denser_training=_denser_training,
)
