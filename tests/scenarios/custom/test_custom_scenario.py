"""kind = "custom": the bundled gripper (models/gripper, built through the public path only)
recognised with the CLI alone, every command on it, and the errors of a user's module and data.

Independent references: the recognised object is the database entry the plant was run on; the
plant's trajectory is re-simulated with the user's own ``step``; the error cases name what the
module did wrong."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from support import subprocess_env

from infoctl.cli import main
from infoctl.scenarios.base import load

ROOT = Path(__file__).resolve().parents[3]
GDIR = ROOT / "models" / "gripper"
GRIPPER = GDIR / "gripper.toml"
OBJECTS = ["soft", "soft-damped", "medium", "stiff"]

# A small training set for the error cases (fits in well under a second).
SMALL = """
Q_GRID = np.linspace(-0.25, 1.5, 4)
QDOT_GRID = np.linspace(-3.0, 3.0, 2)
K_GRID = (1.0, 5.0)
C_GRID = (0.1, 0.4)
"""


def user_scenario(d: Path, extra_module: str = "", toml_edit=None, name: str = "user") -> Path:
    """A copy of the gripper in ``d``: its module with ``extra_module`` appended (later definitions
    replace the gripper's) and a small training set, its TOML edited by ``toml_edit(text)``."""
    d.mkdir(parents=True, exist_ok=True)
    (d / f"{name}.py").write_text((GDIR / "gripper.py").read_text() + SMALL + extra_module)
    text = GRIPPER.read_text().replace('module = "gripper.py"', f'module = "{name}.py"')
    f = d / f"{name}.toml"
    f.write_text(toml_edit(text) if toml_edit else text)
    return f


def cli(args, capsys) -> tuple[int, str]:
    code = main([str(a) for a in args])
    return code, capsys.readouterr().err


# ---------------------------------------------------------------------- the gripper
@pytest.mark.parametrize("obj", OBJECTS)
def test_gripper_recognises_its_objects_with_the_cli_alone(obj, tmp_path, capsys):
    out = tmp_path / "ep.json"
    args = ["recognize", GRIPPER, "--object", obj, "--seed", "0", "--n-max", "3", "--json", out, "--quiet"]
    code, err = cli(args, capsys)
    assert code == 0, err
    ep = json.loads(out.read_text())
    assert ep["recognized"] == obj and ep["correct"], ep["belief"][-1]
    # the final belief is near the object's theta, within a few of its standard deviations
    sc = load(GRIPPER)
    true = sc.thetas[sc.object_index(obj)]
    b = ep["belief"][-1]
    assert np.all(np.abs(np.array(b["mean"]) - true) < np.maximum(5 * np.array(b["std"]), 0.05 * true))
    # what was executed is the user's plant: re-simulate the first update with its step()
    arr = np.load(out.with_suffix(".npz"))
    user = sc.extras["user"].module
    xs, us = arr["n0_xs"], arr["n0_us"]
    x = xs[0]
    for t in range(len(us)):
        x = user.step(x, us[t], true, None)
        np.testing.assert_allclose(x, xs[t + 1], rtol=1e-12, atol=1e-12)


def test_gripper_plan_compare_evaluate_figures(tmp_path, capsys):
    code, err = cli(["plan", GRIPPER, "--solver", "ipopt", "--json", tmp_path / "plan.json"], capsys)
    assert code == 0, err
    plan = json.loads((tmp_path / "plan.json").read_text())
    assert plan["status"] == "converged" and len(plan["mi"]) == 81 and plan["mi_sum"] > 0
    code, err = cli(["compare", GRIPPER, "--json", tmp_path / "cmp.json"], capsys)
    assert code == 0, err
    cmp_ = json.loads((tmp_path / "cmp.json").read_text())
    assert cmp_["ilqr"]["status"] == cmp_["ipopt"]["status"] == "converged"
    code, err = cli(
        [
            "evaluate",
            GRIPPER,
            "--trials",
            "1",
            "--objects",
            "medium",
            "--r",
            "0.01",
            "--n-max",
            "2",
            "--json",
            tmp_path / "e.json",
        ],
        capsys,
    )
    assert code == 0, err
    rows = json.loads((tmp_path / "e.json").read_text())["rows"]
    assert {r["controller"] for r in rows} == {
        "info r=0.01",
        "info-mpc r=0.01",
        "pd-high",
        "pd-low",
        "open-loop",
    }
    for c in ("info r=0.01", "info-mpc r=0.01"):
        assert next(r for r in rows if r["controller"] == c)["recognition_rate"] == 1.0, c
    code, err = cli(["figures", GRIPPER, "--out", tmp_path / "fig", "--n-max", "1"], capsys)
    assert code == 0, err
    for f in ("plan.png", "plan.pdf", "episode.png", "episode.pdf", "figures.json"):
        assert (tmp_path / "fig" / f).is_file(), f
    code, err = cli(["mi-map", GRIPPER, "--out", tmp_path / "map", "--grid", "5"], capsys)
    assert code == 0, err


# ---------------------------------------------------------------------- a user's errors
ERRORS = [
    ("del observe\n", "defines no function observe(x, theta, rng)"),
    (
        "def step(x, u, theta, rng):\n    return 1 / 0\n",
        "step: raised ZeroDivisionError: division by zero (line",
    ),
    (
        "def step(x, u, theta, rng):\n    return np.zeros(3)\n",
        "step: expected the next state of shape (2,), got (3,)",
    ),
    ("def observe(x, theta, rng):\n    return np.array([np.nan])\n", "observe: returned NaN or Inf"),
    ("def dynamics(x, u, theta):\n    return x[0]\n", "dynamics: expected shape (2, 1) (nx), got (1, 1)"),
    (
        "def dynamics(x, u, theta):\n    return ca.vertcat(x[0], x[1] / 0)\n",
        "dynamics: NaN or Inf at x = [-0.25, 0.0]",
    ),
    ("def dynamics(x, u, theta):\n    return ca.vertcat(x[0], theta[7])\n", "dynamics: raised"),
    ("def broken(:\n", "importing it raised SyntaxError"),
    ("import not_a_module_anywhere\n", "importing it raised ModuleNotFoundError"),
    (
        "def training_data(rng):\n    return np.zeros((5, 3)), np.zeros((5, 2)), np.zeros((5, 1))\n",
        "training_data: X: expected shape (N, 2), got (5, 3)",
    ),
    ("def training_data(rng):\n    return 1\n", "training_data: expected a tuple (X, Theta, Y)"),
    ("del training_data\n", 'training: give [training] file = "FILE.npz" or define training_data(rng)'),
]


@pytest.mark.parametrize("extra, message", ERRORS)
def test_errors_in_the_users_module_are_one_line(extra, message, tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("INFOCTL_CACHE", str(tmp_path / "cache"))
    f = user_scenario(tmp_path / "s", extra)
    code, err = cli(["plan", f], capsys)
    assert code == 2, err
    assert err.startswith("error: ") and message in err and "Traceback" not in err, err
    assert str(tmp_path / "s") in err  # names the user's file


def test_an_error_mid_episode_is_clean_in_a_fresh_process(tmp_path):
    # step fails only once the jaw squeezes the object: after load, during the first update
    extra = "_step = step\ndef step(x, u, theta, rng):\n    if x[0] > 0.2:\n        raise KeyError('sensor cable')\n    return _step(x, u, theta, rng)\n"
    f = user_scenario(tmp_path / "s", extra)
    p = subprocess.run(
        [sys.executable, "-m", "infoctl.cli", "recognize", str(f), "--object", "soft", "--quiet"],
        capture_output=True,
        text=True,
        env=subprocess_env(tmp_path / "cache", home=tmp_path),
    )
    assert p.returncode == 2, p.stderr
    assert "Traceback" not in p.stderr
    assert (
        f"error: {(tmp_path / 's' / 'user.py').resolve()}: step: raised KeyError: 'sensor cable' (line"
        in p.stderr
    )


def test_training_file_the_cache_and_its_key(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("INFOCTL_CACHE", str(tmp_path / "cache"))
    sys.path.insert(0, str(GDIR))
    try:
        import gripper
    finally:
        sys.path.remove(str(GDIR))
    X, Th, Y = gripper.training_data(np.random.default_rng(5))
    d = tmp_path / "s"
    f = user_scenario(
        d, "del training_data\n", lambda t: t.replace("[object]", '[training]\nfile = "data.npz"\n\n[object]')
    )
    code, err = cli(["plan", f], capsys)
    assert code == 2 and "training.file" in err and "data.npz: no such file" in err, err
    np.savez(d / "data.npz", X=X[:40], Theta=Th[:40], Y=Y[:40])
    sc = load(f)
    np.testing.assert_array_equal(sc.gp.Y, Y[:40])
    entries = sorted((tmp_path / "cache").glob("custom-gp-*.npz"))
    assert len(entries) == 1
    load(f)  # from the cache: no new entry
    assert sorted((tmp_path / "cache").glob("custom-gp-*.npz")) == entries
    np.savez(d / "data.npz", X=X[:41], Theta=Th[:41], Y=Y[:41])  # other data: another key
    assert load(f).gp.N == 41 and len(list((tmp_path / "cache").glob("custom-gp-*.npz"))) == 2
    np.savez(d / "data.npz", X=X[:40], Theta=Th[:40, :1], Y=Y[:40])
    code, err = cli(["plan", f], capsys)
    assert code == 2 and "Theta: expected shape (N, 2), got (40, 1)" in err, err
    np.savez(d / "data.npz", X=X[:40], Y=Y[:40])
    code, err = cli(["plan", f], capsys)
    assert code == 2 and "missing Theta" in err, err


def test_without_controllers_only_info_and_open_loop(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("INFOCTL_CACHE", str(tmp_path / "cache"))
    f = user_scenario(tmp_path / "s", toml_edit=lambda t: t.split("[controllers]")[0])
    code, err = cli(["recognize", f, "--object", "soft", "--controller", "pd-high", "--quiet"], capsys)
    assert code == 2 and "pd-high needs the [controllers] section" in err, err
    code = main(
        [
            str(x)
            for x in [
                "evaluate",
                f,
                "--trials",
                "1",
                "--objects",
                "soft",
                "--r",
                "0.01",
                "--n-max",
                "1",
                "--json",
                tmp_path / "e.json",
            ]
        ]
    )
    assert code == 0
    rows = json.loads((tmp_path / "e.json").read_text())["rows"]
    assert {r["controller"] for r in rows} == {"info r=0.01", "info-mpc r=0.01", "open-loop"}
    f2 = user_scenario(tmp_path / "t", toml_edit=lambda t: t.replace("pd_low = [1.0, 0.2]\n", ""))
    code, err = cli(["plan", f2], capsys)
    assert code == 2 and "controllers: missing key pd_low" in err, err


def test_schema_errors_name_the_key(tmp_path, capsys):
    cases = [
        (
            lambda t: t.replace("[[1.0, 0.1], [1.0, 0.4]", "[[1.0], [1.0, 0.4]"),
            "object.database[0]: expected a list of 2 numbers",
        ),
        (
            lambda t: t.replace('names = ["soft", ', "names = ["),
            "object.database: expected one row per name (3), got 4",
        ),
        (
            lambda t: t.replace('module = "user.py"', 'module = "nowhere.py"'),
            "nowhere.py: no such module file",
        ),
        (
            lambda t: t.replace("[custom]", '[custom]\ndynamics = "linear"'),
            'custom.dynamics: expected "module" or "narx:FILE.npz"',
        ),
        (
            lambda t: t.replace("barrier_lo = [-inf, -3.0]", "barrier_lo = [-3.0]"),
            "custom.barrier_lo: expected 2 values, got 1",
        ),
        (
            lambda t: t.replace("u_init = [0.5]", "u_init = [0.5, 1.0]"),
            "planning.u_init: expected 1 values, got 2",
        ),
    ]
    for i, (edit, message) in enumerate(cases):
        f = user_scenario(tmp_path / f"s{i}", toml_edit=edit)
        code, err = cli(["plan", f], capsys)
        assert code == 2 and message in err, (message, err)


def test_the_stepwise_plant_gives_the_samples_of_execute():
    sc = load(GRIPPER)
    plant = sc.plant("medium")
    policy = lambda t, x: np.array([2.0 * np.sin(0.3 * t) - 0.5 * x[1]])  # noqa: E731
    xs, us, ys = plant.execute(policy, sc.config["planning"]["x0"], 30, np.random.default_rng(4))
    rng = np.random.default_rng(4)
    x, y = plant.start(sc.config["planning"]["x0"], rng)
    np.testing.assert_array_equal(y, ys[0])
    for t in range(30):
        x, u, y = plant.advance(policy(t, x), rng)
        np.testing.assert_array_equal(x, xs[t + 1])
        np.testing.assert_array_equal(u, us[t])
        np.testing.assert_array_equal(y, ys[t + 1])
