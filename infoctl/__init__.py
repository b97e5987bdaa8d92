"""infoctl: information maximisation control for active tactile object recognition.

Plan exploratory actions that maximise the mutual information between the object parameter
theta and the touch's observations (GP observation model) while spending little energy, execute
them, update a Gaussian belief, repeat. See README.md and docs/method.md.
"""

from typing import TYPE_CHECKING

from .version import __version__

if TYPE_CHECKING:  # the names of _HOMES, for type checkers (imported on first use at run time)
    from .gain_bound import bounded_policy
    from .inference.belief import GaussianBelief, update
    from .inference.database import RunningDecision, decide_by_likelihood, decision_gp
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
    "decision_gp",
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


#: Where each public name is defined (``from .<module> import <name>`` on first use).
_HOMES = {
    "bounded_policy": "gain_bound",
    "GaussianBelief": "inference.belief",
    "update": "inference.belief",
    "RunningDecision": "inference.database",
    "decide_by_likelihood": "inference.database",
    "decision_gp": "inference.database",
    "GaussianProcess": "inference.gp",
    "HyperparameterBoundWarning": "inference.gp",
    "InformationModel": "inference.information",
    "cross_covariance": "inference.information",
    "moments": "inference.information",
    "mutual_information": "inference.information",
    "trajectory_moments": "inference.information",
    "OnlineBelief": "inference.online_belief",
    "OCP": "ocp",
    "Solution": "ocp",
    "InfoEnergyProblem": "problem",
}


def __getattr__(name):
    # Every public name is imported on first use: a command imports the modules it runs and no
    # other (``import infoctl`` alone costs no numpy, casadi or solver module).
    home = _HOMES.get(name)
    if home is not None:
        import importlib

        value = getattr(importlib.import_module(f".{home}", __name__), name)
        globals()[name] = value
        return value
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
