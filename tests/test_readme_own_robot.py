"""The README's "Your own robot" material: its InfoEnergyProblem example runs as written (from
the repository's root) and both solvers converge on it, and its kind-contract table names every
field of ScenarioKind."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from infoctl.scenarios.base import ScenarioKind

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"


def test_info_energy_problem_example_runs(monkeypatch):
    blocks = README.read_text().split("```python")[1:]
    code = next(b.split("```", 1)[0] for b in blocks if "InfoEnergyProblem(" in b)
    monkeypatch.chdir(ROOT)
    monkeypatch.setattr("sys.path", list(__import__("sys").path))
    env: dict = {}
    exec(compile(code, str(README), "exec"), env)  # noqa: S102 - the project's own README
    a, b, mi = env["plan_ilqr"], env["plan_ipopt"], env["mi"]
    assert a.status == b.status == "converged"
    assert mi.shape == (81,) and np.all(mi >= 0) and mi.max() > 0.1
    # a plan that squeezes (q > 0) learns more than one that stays open (u = 0)
    still = env["prob"].mutual_information(np.tile([-0.25, 0.0], (81, 1)), env["mu"], env["Sigma"])
    assert mi.sum() > 10 * still.sum()


def test_kind_contract_table_lists_every_field():
    section = README.read_text().split("## Your own robot", 1)[1].split("\n## ", 1)[0]
    for f in dataclasses.fields(ScenarioKind):
        assert f"`{f.name}" in section, f.name
