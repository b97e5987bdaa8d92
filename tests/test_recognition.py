"""The recognition loop (infoctl.recognition): solver faults, statuses and provenance in the
results, and the scenario's solver section reaching the solvers.

The scenario is the reduced arm of ``support.small_text``, its GP fitted once.
"""

from __future__ import annotations

import copy
import json

import pytest
from support import RAWS, main, nan_plan

from infoctl import recognition
from infoctl.inference.belief import BeliefUpdateError
from infoctl.inference.online_belief import OnlineBelief
from infoctl.ocp import STATUSES
from infoctl.scenarios.base import validate

pytestmark = pytest.mark.usefixtures("arm_cli")


def test_a_failed_later_plan_or_update_keeps_the_earlier_updates(env, monkeypatch):
    real = recognition.plan
    monkeypatch.setattr(
        recognition, "plan", lambda sc, b, n, *a, **k: real(sc, b, n, *a, **k) if n == 0 else nan_plan(sc)
    )
    ep = recognition.run_episode(env[2], "D=1", "info", "ilqr", None, 0, n_max=3)
    assert ep.updates == 1 and ep.stop_reason.startswith("plan 1 is not finite (solver status failed")
    assert ep.records[0].status in STATUSES and len(ep.beliefs) == 2
    assert abs(ep.beliefs[1].mean[0] - 1.0) < abs(ep.beliefs[0].mean[0] - 1.0)
    monkeypatch.undo()

    def update_fails(*a, **k):
        raise BeliefUpdateError("joint covariance of theta and the observations is indefinite")

    monkeypatch.setattr(recognition, "update", update_fails)
    monkeypatch.setattr(OnlineBelief, "observe_trajectory", update_fails)  # history "all"
    ep = recognition.run_episode(env[2], "D=1", "pd-high", None, None, 0, n_max=2)
    assert ep.updates == 0 and ep.stop_reason == (
        "belief update 0 failed: joint covariance of theta and the observations is indefinite"
    )


def test_unconverged_finite_plan_is_executed_and_recorded(env, monkeypatch, capsys):
    real = recognition.plan

    def capped(*a, **k):
        sol = real(*a, **k)
        sol.status, sol.message = "max_iterations", "iteration limit"
        return sol

    monkeypatch.setattr(recognition, "plan", capped)
    code, out, err = main(
        ["recognize", env[0], "--object", "D=5", "--n-max", "2", "--json", "-", "--quiet"], capsys
    )
    assert code == 0, err
    j = json.loads(out)
    assert j["updates"] == 2 and [p["status"] for p in j["plans"]] == ["max_iterations"] * 2


def test_solver_statuses_in_the_json(env, episode, capsys):
    code, out, err = main(["plan", env[0], "--solver", "ipopt", "--json", "-"], capsys)
    assert code == 0, err
    j = json.loads(out)
    assert j["solver"] == "ipopt" and j["status"] in STATUSES and j["message"]  # IPOPT's return status
    ep = recognition.episode_json(episode, env[2])
    assert ep["solver"] == "ilqr" and ep["plans"][0]["status"] in STATUSES


# ---------------------------------------------------------------------------- provenance
def test_results_record_scenario_seed_versions_and_solver_options(
    env, episode, tmp_path, monkeypatch, capsys
):
    monkeypatch.setattr(recognition, "run_episode", lambda *a, **k: episode)
    f = tmp_path / "e.json"
    code, _, err = main(
        ["recognize", env[0], "--object", "D=1", "--seed", "0", "--json", f, "--quiet"], capsys
    )
    assert code == 0, err
    j = json.loads(f.read_text())
    assert j["scenario"] == str(env[0]) and j["seed"] == 0
    assert j["config"] == json.loads(json.dumps(env[2].resolved()))
    assert j["config"]["planning"]["x_min"][1] == "-inf" and j["config"]["training"]["grid"] == [7, 7]
    assert set(j["versions"]) >= {"infoctl", "python", "numpy", "scipy", "casadi"}
    so = j["solver_options"]
    assert so["ilqr"]["max_iter"] == 40 and so["ilqr"]["tol_fun"] == 1e-7 and so["ilqr"]["gains"] == "plain"
    assert so["ipopt"]["max_iter"] == 40 and so["ipopt"]["tol"] == 1e-8 and so["ipopt"]["hessian"] == "exact"
    code, out, _ = main(["plan", env[0], "--json", "-"], capsys)
    assert json.loads(out)["solver_options"] == so


def test_solver_section_reaches_the_solvers():
    from types import SimpleNamespace

    from infoctl.recognition import solver_options
    from infoctl.solvers.ilqr import ILQROptions

    raw = copy.deepcopy(RAWS[0])
    assert (
        solver_options(SimpleNamespace(config=validate(raw, "f.toml")), "ilqr")["regularization"] == "control"
    )
    default = solver_options(SimpleNamespace(config=validate(copy.deepcopy(RAWS[0]), "f.toml")), "ilqr")
    assert default["lambda_factor"] == ILQROptions().lambda_factor
    raw["solver"] |= {
        "ilqr_al_tol_init": 50.0,
        "ilqr_al_tol_factor": 0.5,
        "ilqr_regularization": "state",
        "ilqr_lambda_factor": 1.6,
    }
    sc = SimpleNamespace(config=validate(raw, "f.toml"))
    opts = solver_options(sc, "ilqr")
    assert (opts["al_tol_init"], opts["al_tol_factor"], opts["regularization"]) == (50.0, 0.5, "state")
    assert opts["lambda_factor"] == 1.6
    assert opts["tol_fun"] == raw["solver"]["ilqr_tol_fun"]
    assert solver_options(sc, "ipopt") == {
        "max_iter": raw["solver"]["max_iter"],
        "tol": raw["solver"]["ipopt_tol"],
    }
