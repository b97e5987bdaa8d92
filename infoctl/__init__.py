"""infoctl: information maximisation control for active tactile object recognition.

Plan exploratory actions that maximise the mutual information between the object parameter
theta and the touch's observations (GP observation model) while spending little energy, execute
them, update a Gaussian belief, repeat. See README.md and docs/method.md.
"""

from .gain_bound import bounded_policy
from .inference.belief import GaussianBelief, update
from .inference.database import RunningDecision, decide_by_likelihood
from .inference.gp import GaussianProcess, HyperparameterBoundWarning
from .inference.information import (
    InformationModel,
    cross_covariance,
    moments,
    mutual_information,
    trajectory_moments,
)
from .inference.online_belief import OnlineBelief
from .ocp import OCP, Solution
from .problem import InfoEnergyProblem
from .version import __version__

__all__ = [
    "__version__",
    "GaussianProcess",
    "InformationModel",
    "moments",
    "cross_covariance",
    "mutual_information",
    "trajectory_moments",
    "GaussianBelief",
    "update",
    "decide_by_likelihood",
    "RunningDecision",
    "bounded_policy",
    "OnlineBelief",
    "OCP",
    "Solution",
    "solve_ilqr",
    "ILQRSolver",
    "solve_ipopt",
    "solve_fatrop",
    "load_scenario",
    "run_episode",
    "EpisodeStore",
    "InfoEnergyProblem",
    "HyperparameterBoundWarning",
    "ScenarioKind",
    "register_kind",
    "NarxModel",
]


def __getattr__(name):
    # Solvers, scenarios and the loop are imported on first use: they pull in more of casadi's
    # machinery (and mujoco for the finger) than the core needs.
    if name == "solve_ilqr":
        from .solvers.ilqr import solve_ilqr

        return solve_ilqr
    if name == "ILQRSolver":
        from .solvers.ilqr import ILQRSolver

        return ILQRSolver
    if name == "solve_ipopt":
        from .solvers.shooting import solve_ipopt

        return solve_ipopt
    if name == "solve_fatrop":
        from .solvers.shooting import solve_fatrop

        return solve_fatrop
    if name == "load_scenario":
        from .scenarios.base import load

        return load
    if name in ("ScenarioKind", "register_kind"):
        from .scenarios.base import ScenarioKind, register

        return ScenarioKind if name == "ScenarioKind" else register
    if name == "NarxModel":
        from .narx import NarxModel

        return NarxModel
    if name == "run_episode":
        from .recognition import run_episode

        return run_episode
    if name == "EpisodeStore":
        from .evaluation.store import EpisodeStore

        return EpisodeStore
    raise AttributeError(name)
