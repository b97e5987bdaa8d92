"""The command line and the recognition loop on a reduced arm scenario (small grid, short horizon)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from support import listing, main, nan_plan, run, small_text

from infoctl import recognition


@pytest.fixture(scope="session")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("cache")


@pytest.fixture(scope="session")
def small(tmp_path_factory, cache):
    d = tmp_path_factory.mktemp("scen")
    p = d / "arm_small.toml"
    p.write_text(small_text())
    return p


def strip_timing(o):
    if isinstance(o, dict):
        return {k: strip_timing(v) for k, v in o.items() if "time" not in k and k != "timings"}
    if isinstance(o, list):
        return [strip_timing(v) for v in o]
    return o


def test_recognize_end_to_end_and_deterministic(small, cache, tmp_path):
    outs = []
    for k in range(2):
        f = tmp_path / f"ep{k}.json"
        r = run(["recognize", small, "--object", "D=1", "--seed", "3", "--json", f, "--quiet"], cache)
        assert r.returncode == 0, r.stderr
        outs.append(json.loads(f.read_text()))
        assert f.with_suffix(".npz").exists()
    j = outs[0]
    need = {
        "object",
        "recognized",
        "correct",
        "updates",
        "belief",
        "energy",
        "max_abs_gain",
        "planning_time_s",
    }
    assert need <= set(j)
    means = [b["mean"][0] for b in j["belief"]]
    stds = [b["std"][0] for b in j["belief"]]
    # The prior is N(3, 5^2) and the truth D = 1: the belief moves toward 1 and shrinks.
    assert abs(means[-1] - 1.0) < abs(means[0] - 1.0)
    assert stds[-1] < 0.5 * stds[0]
    assert all(b <= a + 1e-12 for a, b in zip(stds, stds[1:], strict=False))
    assert j["config"]["planning"]["horizon"] == 30 and j["seed"] == 3 and "casadi" in j["versions"]
    assert strip_timing(outs[0]) == strip_timing(outs[1])


def test_plan_json_keys_and_bounds(small, cache):
    r = run(["plan", small, "--solver", "ilqr", "--json", "-"], cache)
    assert r.returncode == 0, r.stderr
    j = json.loads(r.stdout)
    need = {"solver", "status", "cost", "iterations", "wall_time_s", "u", "x", "mi", "energy", "max_abs_gain"}
    assert need <= set(j)
    u, x = np.array(j["u"]), np.array(j["x"])
    assert u.shape == (30, 1) and x.shape == (31, 2) and len(j["mi"]) == 31
    assert np.all(np.abs(u) <= 10.0)
    assert np.all(np.abs(x[:, 0]) <= np.pi / 2 + 1e-3)
    assert j["energy"] == pytest.approx(float(np.sum(u**2) * 0.03))


def test_evaluate_rates_consistent(small, cache, tmp_path):
    f = tmp_path / "ev.json"
    args = ["evaluate", small, "--trials", "2", "--objects", "D=1", "--controllers", "pd-high", "open-loop"]
    r = run([*args, "--n-max", "2", "--json", f, "--plot", tmp_path / "ev.png"], cache)
    assert r.returncode == 0, r.stderr
    j = json.loads(f.read_text())
    for row in j["rows"]:
        eps = [e for e in j["episodes"] if e["controller"] == row["controller"]]
        assert len(eps) == 2 == row["trials"]
        assert row["recognition_rate"] == pytest.approx(np.mean([e["correct"] for e in eps]))
        assert row["energy_mean"] == pytest.approx(np.mean([e["energy"]["total"] for e in eps]))
    assert (tmp_path / "ev.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_mi_map_shows_the_papers_shape(small, cache, tmp_path):
    r = run(["mi-map", small, "--out", tmp_path, "--grid", "21"], cache)
    assert r.returncode == 0, r.stderr
    d = np.load(tmp_path / "mi_map.npz")
    q, mi = d["q"], d["mi"]
    assert mi.shape == (21, 21) and np.all(mi >= 0)
    assert mi[np.abs(q) >= 1.3].mean() > 3 * mi[np.abs(q) <= 0.2].mean()
    assert (tmp_path / "mi_map.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_figures_arm(small, cache, tmp_path):
    r = run(["figures", small, "--out", tmp_path, "--n-max", "2"], cache)
    assert r.returncode == 0, r.stderr
    for f in ("mi_map.png", "fig4.png", "fig4.pdf"):
        data = (tmp_path / f).read_bytes()
        assert data[:4] in (b"\x89PNG", b"%PDF") and len(data) > 5000


BAD = [
    ("horizon = 30", "horizon = 0", "planning.horizon: must be >= 1"),
    ("horizon = 30", "horizon = 3.5", "planning.horizon: expected an integer"),
    ("dt = 0.03", "dt = -0.01", "planning.dt: must be > 0"),
    ("u_min = [-10.0]", "u_min = [20.0]", "u_min[0] = 20 > u_max[0] = 10"),
    ("u_min = [-10.0]", "u_min = [-10.0, 1.0]", "planning.u_min: expected 1 values, got 2"),
    ("prior_cov = [[25.0]]", "prior_cov = [[-1.0]]", "belief.prior_cov: not positive definite"),
    ("x0 = [-1.5707963267948966, 0.0]", "x0 = [2.0, 0.0]", "planning.x0: x0[0] = 2 outside the state bounds"),
    ("sensor_noise = [0.05, 0.05]", "sensor_noise = [0.0, 0.05]", "object.sensor_noise[0]: must be > 0"),
    ("r = 0.01 ", "r = nan ", "planning.r: is NaN"),
    ("mass = 0.5 ", "mass = 0.5\nmasss = 1.0 ", "arm.masss: unknown key"),
    ("eps = 1e-4 ", "", "belief.eps: missing key"),
    ('form = "exact"', 'form = "fancy"', "belief.form: expected one of exact, paper"),
    ("n_max = 3", 'n_max = "three"', "belief.n_max: expected an integer"),
    ("[arm]", "[arm", "not valid TOML"),
    ('kind = "arm"', 'kind = "robot"', "kind: expected one of arm, custom, finger, got 'robot'"),
    ("grid = [7, 7]", "grid = [7.5, 7]", "training.grid: expected integers, got [7.5, 7.0]"),
    ("horizon = 30", "horizon = 99999999999999999999", "planning.horizon: out of range"),
    ("u_init = [3.0]", "u_init = 3.0", "planning.u_init: expected a list of numbers, got 3.0"),
    (
        "prior_cov = [[25.0]]",
        "prior_cov = [[25.0, 0.0], [0.0, 25.0]]",
        "belief.prior_cov: expected a 1 x 1 matrix",
    ),
    ('names = ["D=1", "D=3", "D=5"]', 'names = ["D=1", "D=3"]', "object.database: expected 2 values, got 3"),
    (
        "x_min = [-1.5707963267948966, -inf]",
        "x_min = [-1.5707963267948966, nan]",
        "planning.x_min[1]: is NaN",
    ),
    ("[controllers]", "[controllerz]", "controllerz: unknown key"),
]


@pytest.mark.parametrize("old,new,message", BAD, ids=[b[2][:40] for b in BAD])
def test_bad_scenario_files(tmp_path, cache, old, new, message):
    text = small_text()
    assert old in text
    p = tmp_path / "bad.toml"
    p.write_text(text.replace(old, new, 1))
    out = tmp_path / "out.json"
    r = run(["plan", p, "--json", out], cache)
    assert r.returncode == 2
    assert message in r.stderr, r.stderr
    assert r.stderr.startswith("error: ") and "Traceback" not in r.stderr
    assert str(p) in r.stderr or "TOML" in r.stderr
    assert not out.exists()


def test_bad_command_lines(small, cache, tmp_path):
    cases = [
        (["recognize", small, "--object", "D=7"], "unknown object 'D=7' (known: D=1, D=3, D=5)"),
        (["recognize", tmp_path / "nope.toml", "--object", "D=1"], "no such scenario file"),
        (["recognize", small, "--object", "D=1", "--r", "-1"], "--r: must be a finite number >= 0"),
        (["evaluate", small, "--trials", "0"], "--trials: must be >= 1"),
        (["plna", small], "invalid choice: 'plna'"),
        (["plan", small, "--solver", "nope"], "invalid choice: 'nope'"),
        (["plan", small, "--frobnicate"], "unrecognized arguments: --frobnicate"),
        # an output under a file: the path and the reason, not Python's "[Errno 20] ..."
        (["evaluate", small, "--trials", "1", "--out", tmp_path / "f" / "x"], f"{tmp_path / 'f'}"),
    ]
    (tmp_path / "f").write_text("a file")
    for args, msg in cases:
        r = run(args, cache)
        assert r.returncode == 2, (args, r.stderr)
        assert msg in r.stderr and "Traceback" not in r.stderr and "Errno" not in r.stderr, r.stderr


def test_existing_output_needs_force(small, cache, tmp_path):
    f = tmp_path / "plan.json"
    f.write_text("keep")
    r = run(["plan", small, "--json", f], cache)
    assert r.returncode == 2 and "exists (use --force" in r.stderr
    assert f.read_text() == "keep"


def test_bench_quick_runs_on_a_small_scenario(small, cache, tmp_path):
    f, png = tmp_path / "bench.json", tmp_path / "bench.png"
    r = run(["bench", "--quick", "--scenario", small, "--json", f, "--plot", png], cache)
    assert r.returncode == 0, r.stderr
    j = json.loads(f.read_text())
    assert j["quick"] is True and j["N"] == 7 * 7 * 3 and j["T"] == 30
    # The fast paths are measured against the naive reference in the same run (ratios, not times).
    assert {"mi", "trajectory", "plans", "scaling", "peak_mb", "solvers"} <= set(j)
    assert set(j["solvers"]["problems"]) == {"unicycle", "unicycle_boxed", "pendulum"}
    assert j["plans"]["ilqr"]["fast"]["status"] == "converged"
    # T scaling in both series: the motion grows with T (fixed dt), or the grid refines (fixed T dt).
    series = {(r["series"], r["T"]): r["dt"] for r in j["scaling"] if "series" in r}
    assert series[("fixed dt", 100)] == pytest.approx(j["dt"])
    assert series[("fixed duration", 100)] == pytest.approx(j["T"] * j["dt"] / 100)
    assert "at fixed T dt" in r.stdout
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "vs naive" in r.stdout


def test_no_timings_gives_bit_identical_json(small, cache, tmp_path):
    files = [tmp_path / f"e{k}.json" for k in range(2)]
    for f in files:
        args = [
            "recognize",
            small,
            "--object",
            "D=3",
            "--seed",
            "5",
            "--n-max",
            "2",
            "--quiet",
            "--no-timings",
        ]
        r = run([*args, "--json", f], cache)
        assert r.returncode == 0, r.stderr
    a, b = (f.read_bytes() for f in files)
    assert a == b
    assert b"planning_time_s" not in a and b"timings" not in a  # interaction_time_s is simulated time


# ---------------------------------------------------------------------------- exit codes (in-process)
@pytest.mark.usefixtures("arm_cli")
def test_non_finite_first_plan_stops_with_reason_and_exit_3(env, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(recognition, "plan", nan_plan)
    f = tmp_path / "e.json"
    code, _, err = main(["recognize", env[0], "--object", "D=3", "--json", f, "--quiet"], capsys)
    reason = "plan 0 is not finite (solver status failed: initial guess: rollout is not finite)"
    assert code == 3, err
    assert err.endswith(f"error: no belief update was made: {reason}\n") and "Traceback" not in err
    j = json.loads(f.read_text())
    assert j["stop_reason"] == reason and j["updates"] == 0 and j["plans"] == []
    assert len(j["belief"]) == 1 and j["recognized"] == "D=3"  # the prior mean, nothing learnt
    assert listing(tmp_path) == ["e.json", "e.npz"]


@pytest.mark.usefixtures("arm_cli")
def test_plan_and_compare_exit_3_on_non_finite_plan(env, monkeypatch, capsys):
    monkeypatch.setattr(recognition, "plan", nan_plan)
    code, out, err = main(["plan", env[0], "--json", "-"], capsys)
    assert code == 3, err
    j = json.loads(out)
    assert j["status"] == "failed" and j["u"][0] == ["nan"] and "rollout is not finite" in j["message"]
    code, out, err = main(["compare", env[0], "--json", "-"], capsys)
    assert code == 3, err
    assert json.loads(out)["ipopt"]["status"] == "failed"
