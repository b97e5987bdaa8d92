"""Hardening: bad input, interrupted or refused writes, solver faults, provenance, API errors.

Complements ``tests/test_cli.py`` (its table of bad scenario files, bad command lines and the
determinism check of ``recognize`` are not repeated here). Most CLI cases call
:func:`infoctl.cli.main` in-process (one import of casadi for the whole file); a few go through
a subprocess to check the exit status and that no traceback reaches the user. The scenario is
test_cli's reduced arm (grid 7 x 7, horizon 30), its GP fitted once into a session cache.
"""

from __future__ import annotations

import copy
import json
import math
import os
import shutil
import tomllib
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_cli import run, small_text

from infoctl import cli, recognition, results
from infoctl.config import ConfigError
from infoctl.inference.belief import BeliefUpdateError, update
from infoctl.inference.gp import GP_FILE_VERSION, GaussianProcess
from infoctl.inference.information import moments, mutual_information
from infoctl.ocp import OCP, STATUSES, Solution
from infoctl.scenarios import base as scenario
from infoctl.scenarios.base import validate
from infoctl.solvers.ilqr import solve_ilqr
from infoctl.solvers.shooting import solve_ipopt

ROOT = Path(__file__).resolve().parents[1]
MODELS = [p for p in (ROOT / "models" / "arm.toml", ROOT / "models" / "finger.toml") if p.exists()]
EXISTS = "exists (use --force to overwrite)"


# ---------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="session")
def env(tmp_path_factory):
    """(scenario path, GP cache dir, loaded Scenario): the GP is fitted here, once."""
    d = tmp_path_factory.mktemp("hard")
    path = d / "arm_small.toml"
    path.write_text(small_text())
    cache = d / "cache"
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("INFOCTL_CACHE", str(cache))
        sc = scenario.load(path)
    return path, cache, sc


@pytest.fixture(autouse=True)
def _cache(env, monkeypatch):
    monkeypatch.setenv("INFOCTL_CACHE", str(env[1]))
    monkeypatch.setattr(
        cli,
        "_load",
        lambda p, refit=False: env[2] if Path(p) == env[0] and not refit else scenario.load(p, refit=refit),
    )


@pytest.fixture(scope="session")
def episode(env):
    """A real one-update episode of the info controller (reused where only the writing matters)."""
    return recognition.run_episode(env[2], "D=1", "info", "ilqr", None, 0, n_max=1)


def main(args, capsys) -> tuple[int, str, str]:
    code = cli.main([str(a) for a in args])
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def listing(d: Path) -> list[str]:
    return sorted(p.name for p in d.iterdir())


# ---------------------------------------------------------------------------- 1. the loader
def _raw(path: Path) -> dict:
    return tomllib.loads(path.read_text())


RAWS = [_raw(p) for p in MODELS]

VALUES = st.one_of(
    st.text(max_size=5),
    st.integers(min_value=-(10**30), max_value=10**30),
    st.sampled_from([0, -1, 1, 2**63, -(2**64), 10**400]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308, 5e-324]),
    st.booleans(),
    st.none(),
    st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=5),
    st.lists(st.lists(st.floats(-1e3, 1e3), max_size=3), max_size=3),
    st.sampled_from([[[1e308, 1e308], [1e308, 1e308]], [[1.0, 1.0], [1.0, 1.0]], [[1e308]], [[0.0]]]),
    st.lists(st.one_of(st.text(max_size=3), st.integers(), st.lists(st.integers(), max_size=2)), max_size=4),
    st.dictionaries(st.text(max_size=3), st.integers(), max_size=2),
)


def _mutate(raw: dict, data) -> dict:
    raw = copy.deepcopy(raw)
    for _ in range(data.draw(st.integers(1, 3), label="n")):
        tables = sorted(k for k, v in raw.items() if isinstance(v, dict))
        op = data.draw(st.sampled_from(["top", "del", "set", "elem", "len", "nest", "unknown", "empty"]))
        if op == "top" or not tables:
            raw[data.draw(st.sampled_from([*sorted(raw), "zzz"]))] = data.draw(VALUES)
            continue
        sec = raw[data.draw(st.sampled_from(tables))]
        if op == "unknown":
            sec[data.draw(st.text(min_size=1, max_size=4))] = data.draw(VALUES)
            continue
        if op == "empty" or not sec:
            sec.clear()
            continue
        key = data.draw(st.sampled_from(sorted(sec)))
        v = sec[key]
        if op == "del":
            del sec[key]
        elif op == "set":
            sec[key] = data.draw(VALUES)
        elif op == "elem" and isinstance(v, list) and v:
            v[data.draw(st.integers(0, len(v) - 1))] = data.draw(VALUES)
        elif op == "len" and isinstance(v, list):
            sec[key] = v[: data.draw(st.integers(0, len(v)))] + data.draw(
                st.lists(st.floats(-5, 5), max_size=3)
            )
        elif op == "nest":
            sec[key] = [v, v] if data.draw(st.booleans()) else [[v]]
        else:
            sec[key] = data.draw(VALUES)
    return raw


@pytest.mark.parametrize("raw", RAWS, ids=[p.stem for p in MODELS])
@settings(max_examples=250, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_loader_raises_only_config_errors(raw, data):
    bad = _mutate(raw, data)
    try:
        validate(bad, "f.toml")
    except ConfigError as e:
        msg = str(e)
        assert msg.startswith("f.toml: ") and "\n" not in msg, msg


@pytest.mark.parametrize("raw", RAWS, ids=[p.stem for p in MODELS])
def test_shipped_scenarios_validate(raw):
    assert validate(raw, "f.toml")["kind"] == raw["kind"]


LOADER = [
    ({"kind": ["arm"]}, "f.toml: kind: expected one of arm, custom, finger, got ['arm']"),
    ({"name": 3}, "f.toml: name: expected a string, got 3"),
    (("planning", "horizon", 2**64), "f.toml: planning.horizon: out of range"),
    (("planning", "dt", 10**400), "f.toml: planning.dt: out of range"),
    (("training", "grid", [7.5, 7]), "f.toml: training.grid: expected integers, got [7.5, 7.0]"),
    (("training", "grid", [100, 100]), "30000 training points, more than the GP handles (5000)"),
    (("belief", "prior_cov", [[1.0, 2.0], [3.0]]), "f.toml: belief.prior_cov: expected a 1 x 1 matrix"),
    (("planning", "x0", [[0.0], [0.0]]), "f.toml: planning.x0[0]: expected a number, got [0.0]"),
    (("object", "names", []), "f.toml: object.names: expected a non-empty list of names"),
    (("object", "names", ["a", "a", "b"]), "f.toml: object.names: names must be unique"),
    (("object", "database", [1.0, 3.0]), "f.toml: object.database: expected 3 values, got 2"),
    (("training", "q_range", [1.0, -1.0]), "training.q_range: expected [low, high] with low < high"),
    (("solver", "default", True), "f.toml: solver.default: expected a string, got True"),
    (("gp", "seed", -1), "f.toml: gp.seed: must be >= 0, got -1"),
    (("solver", "ilqr_al_tol_init", 0.5), "f.toml: solver.ilqr_al_tol_init: must be >= 1, got 0.5"),
    (("solver", "ilqr_al_tol_factor", 2.0), "f.toml: solver.ilqr_al_tol_factor: must be <= 1, got 2.0"),
    (
        ("solver", "ilqr_regularization", "states"),
        "f.toml: solver.ilqr_regularization: expected one of control, state, got 'states'",
    ),
    (("solver", "warm_start", "yes"), "f.toml: solver.warm_start: expected true or false, got 'yes'"),
    (("planning", "x_min", [-math.inf, -math.nan]), "f.toml: planning.x_min[1]: is NaN"),
    (("controllers", None, None), "f.toml: controllers: missing section"),
    (("arm", None, {}), "f.toml: arm.mass: missing key"),
]


def test_loader_prior_cov_singular_in_floating_point():
    finger = next((r for r in RAWS if r["kind"] == "finger"), None)
    if finger is None:
        pytest.skip("models/finger.toml not present")
    for cov in ([[1e308, 1e308], [1e308, 1e308]], [[1.0, 1.0], [1.0, 1.0 + 1e-14]]):
        raw = copy.deepcopy(finger)
        raw["belief"]["prior_cov"] = cov
        with pytest.raises(
            ConfigError, match=r"^f.toml: belief.prior_cov: not positive definite \(eigenvalues"
        ):
            validate(raw, "f.toml")


@pytest.mark.parametrize("change,message", LOADER, ids=[m[:40] for _, m in LOADER])
def test_loader_messages(change, message):
    raw = copy.deepcopy(RAWS[0])
    if isinstance(change, dict):
        raw |= change
    else:
        sec, key, value = change
        if key is None and value is None:
            del raw[sec]
        elif key is None:
            raw[sec] = value
        else:
            raw[sec][key] = value
    with pytest.raises(ConfigError) as e:
        validate(raw, "f.toml")
    assert message in str(e.value)


# ---------------------------------------------------------------------------- 2. files and outputs
def test_corrupted_or_foreign_cache_entry_is_refitted(env, tmp_path, monkeypatch, capsys):
    path, cache, sc = env
    monkeypatch.setattr(cli, "_load", lambda p, refit=False: scenario.load(p, refit=refit))
    (entry,) = cache.glob("arm-gp-*.npz")
    own = tmp_path / "cache"
    for kind in ("truncated", "version"):
        shutil.rmtree(own, ignore_errors=True)
        own.mkdir()
        f = own / entry.name
        if kind == "truncated":
            f.write_bytes(entry.read_bytes()[:200])
        else:
            with np.load(entry) as z:
                np.savez(f, **({k: z[k] for k in z.files} | {"version": GP_FILE_VERSION + 1}))
        with pytest.raises(ValueError, match="corrupted GP file|GP file version"):
            GaussianProcess.load(f)
        monkeypatch.setenv("INFOCTL_CACHE", str(own))
        code, _, err = main(["train", path], capsys)
        assert code == 0, err
        assert "GP: N = 147, dx = 2, dtheta = 1, dy = 2" in err and "error" not in err
        gp = GaussianProcess.load(f)  # the entry was replaced by a valid one
        np.testing.assert_array_equal(gp.X, sc.gp.X)
        assert listing(own) == [entry.name]


def test_train_out_refused_then_forced(env, tmp_path, capsys):
    out = tmp_path / "gp.npz"
    out.write_bytes(b"keep")
    r = run(["train", env[0], "--out", out], env[1])
    assert r.returncode == 2, r.stderr
    assert r.stderr == f"error: {out}: {EXISTS}\n"
    assert out.read_bytes() == b"keep"
    code, _, err = main(["train", env[0], "--out", out, "--force"], capsys)
    assert code == 0, err
    np.testing.assert_array_equal(GaussianProcess.load(out).Y, env[2].gp.Y)
    assert listing(tmp_path) == ["gp.npz"]
    assert out.stat().st_mode & 0o777 == 0o666 & ~_umask()


def _umask() -> int:
    m = os.umask(0o022)
    os.umask(m)
    return m


def _existing_cases(s):
    """(command line, files that exist beforehand) of every command that writes."""
    return [
        (["plan", s, "--json", "{d}/p.json"], ["p.json"]),
        (["plan", s, "--plot", "{d}/p.png"], ["p.png"]),
        (["compare", s, "--json", "{d}/c.json"], ["c.json"]),
        (["compare", s, "--plot", "{d}/c.png"], ["c.png"]),
        (["recognize", s, "--object", "D=1", "--json", "{d}/e.json"], ["e.json"]),
        (["recognize", s, "--object", "D=1", "--json", "{d}/e.json"], ["e.npz"]),
        (["recognize", s, "--object", "D=1", "--plot", "{d}"], ["episode_info_D_1.png"]),
        (["evaluate", s, "--json", "{d}/ev.json"], ["ev.json"]),
        (["evaluate", s, "--plot", "{d}/ev.png"], ["ev.png"]),
        (["mi-map", s, "--out", "{d}"], ["mi_map.npz"]),
        (["mi-map", s, "--out", "{d}"], ["mi_map.pdf"]),
        (["train", s, "--out", "{d}/gp.npz"], ["gp.npz"]),
        (["bench", "--quick", "--json", "{d}/b.json"], ["b.json"]),
        (["bench", "--quick", "--plot", "{d}/b.png"], ["b.png"]),
    ]


@pytest.mark.parametrize(
    "k",
    range(14),
    ids=lambda k: " ".join(map(str, _existing_cases("S")[k][0][:1] + _existing_cases("S")[k][1])),
)
def test_existing_output_is_not_overwritten(env, tmp_path, capsys, k):
    args, files = _existing_cases(env[0])[k]
    for f in files:
        (tmp_path / f).write_text("keep")
    code, out, err = main([str(a).format(d=tmp_path) for a in args], capsys)
    assert code == 2
    assert err == f"error: {tmp_path / files[0]}: {EXISTS}\n"
    assert listing(tmp_path) == sorted(files)
    assert all((tmp_path / f).read_text() == "keep" for f in files)


class _Boom(OSError):
    pass


def _half_then_raise(exc):
    def write(fh, *args, **kwargs):
        fh.write(b"PK\x03\x04 half an archive")
        fh.flush()
        raise exc

    return write


@pytest.mark.parametrize(
    "exc", [_Boom("disk full"), KeyboardInterrupt()], ids=["OSError", "KeyboardInterrupt"]
)
def test_interrupted_writes_leave_nothing(tmp_path, monkeypatch, exc):
    monkeypatch.setattr(np, "savez_compressed", _half_then_raise(exc))
    monkeypatch.setattr(np, "savez", _half_then_raise(exc))
    with pytest.raises(type(exc)):
        results.write_npz({"a": np.zeros(3)}, tmp_path / "a.npz")
    gp = GaussianProcess([[0.0]], [[0.0]], [[1.0]], [[1.0, 1.0]], [1.0], [0.1])
    with pytest.raises(type(exc)):
        gp.save(tmp_path / "gp.npz")
    real = os.fdopen

    class Half:
        def __init__(self, fh):
            self.fh = fh

        def __enter__(self):
            return self

        def __exit__(self, *a):
            self.fh.close()

        def write(self, b):
            self.fh.write(b[:5])
            self.fh.flush()
            raise exc

    monkeypatch.setattr(results.os, "fdopen", lambda fd, mode: Half(real(fd, mode)))
    with pytest.raises(type(exc)):
        results.write_json({"a": [1, 2, 3]}, tmp_path / "a.json")
    assert listing(tmp_path) == []


def test_unserialisable_result_leaves_nothing(tmp_path):
    with pytest.raises(TypeError):
        results.write_json({"a": object()}, tmp_path / "a.json")
    assert listing(tmp_path) == []


def test_recognize_failed_write_leaves_neither_file(env, episode, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(recognition, "run_episode", lambda *a, **k: episode)
    monkeypatch.setattr(np, "savez_compressed", _half_then_raise(_Boom("No space left on device")))
    f = tmp_path / "e.json"
    code, _, err = main(["recognize", env[0], "--object", "D=1", "--json", f, "--quiet"], capsys)
    assert code == 2 and err.endswith("error: No space left on device\n"), err
    assert listing(tmp_path) == []
    monkeypatch.undo()
    monkeypatch.setenv("INFOCTL_CACHE", str(env[1]))
    monkeypatch.setattr(cli, "_load", lambda p, refit=False: env[2])
    monkeypatch.setattr(recognition, "run_episode", lambda *a, **k: episode)
    real = results.write_json

    def json_fails(obj, path):
        if str(path) != "-":
            raise _Boom("quota exceeded")
        real(obj, path)

    monkeypatch.setattr(results, "write_json", json_fails)
    code, _, err = main(["recognize", env[0], "--object", "D=1", "--json", f, "--quiet"], capsys)
    assert code == 2 and err.endswith("error: quota exceeded\n"), err
    assert listing(tmp_path) == []  # the .npz written before the JSON is removed again


def test_api_training_data_and_files(tmp_path):
    rng = np.random.default_rng(0)
    X, Th, Y = rng.uniform(size=(10, 2)), rng.uniform(size=(10, 1)), rng.uniform(size=(10, 1))
    Xi = X.copy()
    Xi[2, 1] = np.inf
    Tn = Th.copy()
    Tn[4, 0] = np.nan
    cases = [
        (
            lambda: GaussianProcess.fit(Xi, Th, Y),
            ValueError,
            r"X: contains NaN or Inf \(first at index \(2, 1\)\)",
        ),
        (
            lambda: GaussianProcess.fit(X, Tn, Y),
            ValueError,
            r"Theta: contains NaN or Inf \(first at index \(4, 0\)\)",
        ),
        (lambda: GaussianProcess.fit("abc", Th, Y), TypeError, "X: expected a numeric array, got str"),
        (
            lambda: GaussianProcess.fit(X[:, :, None], Th, Y),
            ValueError,
            r"X: expected a 2-d array, got shape \(10, 2, 1\)",
        ),
        (
            lambda: GaussianProcess.fit(X, Th[:9], Y),
            ValueError,
            r"need the same number of rows, got \(10, 2\), \(9, 1\), \(10, 1\)",
        ),
        (lambda: GaussianProcess.fit(X[:0], Th[:0], Y[:0]), ValueError, "X: no training data"),
        (
            lambda: GaussianProcess.fit(X, Th, Y, min_noise_ratio=0.0),
            ValueError,
            r"min_noise_ratio: expected a number in \(0, 1\), got 0.0",
        ),
        (
            lambda: GaussianProcess.fit(X, Th, Y, min_noise_ratio="1e-3"),
            TypeError,
            "min_noise_ratio: expected a number, got str",
        ),
        (
            lambda: GaussianProcess.fit(X, Th, Y, restarts=True),
            ValueError,
            "restarts: expected an integer >= 1, got True",
        ),
        (
            lambda: GaussianProcess(
                np.vstack([X, X]), np.vstack([Th, Th]), np.vstack([Y, Y]), [[1, 1, 1]], [1], [1e-12]
            ),
            ValueError,
            r"K \+ noise_std\^2 I of output 0 is not positive definite \(noise_std 1e-12\)",
        ),
    ]
    for fn, exc, msg in cases:
        with pytest.raises(exc, match=msg):
            fn()
    # duplicated inputs with different observations: the noise term absorbs them (fit floors sigma)
    gp = GaussianProcess.fit(np.vstack([X, X]), np.vstack([Th, Th]), np.vstack([Y, Y + 0.1]), restarts=1)
    assert gp.N == 20 and gp.noise_std[0] >= 1e-3 * np.vstack([Y, Y + 0.1]).std() * (1 - 1e-9)
    assert np.all(np.isfinite(gp.predict(X, Th)[0]))


# ---------------------------------------------------------------------------- 3. solver faults
def _nan_plan(*args, **kwargs) -> Solution:
    sc = args[0]
    T = sc.horizon
    return Solution(
        x=np.full((T + 1, 2), np.nan),
        u=np.full((T, 1), np.nan),
        K=np.zeros((T, 1, 2)),
        cost=math.nan,
        cost_history=[math.nan],
        iterations=0,
        status="failed",
        solver="ilqr",
        message="initial guess: rollout is not finite",
    )


def test_non_finite_first_plan_stops_with_reason_and_exit_3(env, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(recognition, "plan", _nan_plan)
    f = tmp_path / "e.json"
    code, _, err = main(["recognize", env[0], "--object", "D=3", "--json", f, "--quiet"], capsys)
    reason = "plan 0 is not finite (solver status failed: initial guess: rollout is not finite)"
    assert code == 3, err
    assert err.endswith(f"error: no belief update was made: {reason}\n") and "Traceback" not in err
    j = json.loads(f.read_text())
    assert j["stop_reason"] == reason and j["updates"] == 0 and j["plans"] == []
    assert len(j["belief"]) == 1 and j["recognized"] == "D=3"  # the prior mean, nothing learnt
    assert listing(tmp_path) == ["e.json", "e.npz"]


def test_plan_and_compare_exit_3_on_non_finite_plan(env, monkeypatch, capsys):
    monkeypatch.setattr(recognition, "plan", _nan_plan)
    code, out, err = main(["plan", env[0], "--json", "-"], capsys)
    assert code == 3, err
    j = json.loads(out)
    assert j["status"] == "failed" and j["u"][0] == ["nan"] and "rollout is not finite" in j["message"]
    code, out, err = main(["compare", env[0], "--json", "-"], capsys)
    assert code == 3, err
    assert json.loads(out)["ipopt"]["status"] == "failed"


def test_a_failed_later_plan_or_update_keeps_the_earlier_updates(env, monkeypatch):
    real = recognition.plan
    monkeypatch.setattr(
        recognition, "plan", lambda sc, b, n, *a, **k: real(sc, b, n, *a, **k) if n == 0 else _nan_plan(sc)
    )
    ep = recognition.run_episode(env[2], "D=1", "info", "ilqr", None, 0, n_max=3)
    assert ep.updates == 1 and ep.stop_reason.startswith("plan 1 is not finite (solver status failed")
    assert ep.records[0].status in STATUSES and len(ep.beliefs) == 2
    assert abs(ep.beliefs[1].mean[0] - 1.0) < abs(ep.beliefs[0].mean[0] - 1.0)
    monkeypatch.undo()

    def update_fails(*a, **k):
        raise BeliefUpdateError("joint covariance of theta and the observations is indefinite")

    monkeypatch.setattr(recognition, "update", update_fails)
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


# ---------------------------------------------------------------------------- 4. provenance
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


# ---------------------------------------------------------------------------- 5. the Python API
_x, _u = ca.SX.sym("x", 2), ca.SX.sym("u")
_f = ca.vertcat(_x[0] + 0.1 * _x[1], _x[1] + 0.1 * _u)
_OCP = dict(
    x=_x,
    u=_u,
    dynamics=_f,
    running_cost=_u**2 + ca.sumsqr(_x),
    terminal_cost=ca.sumsqr(_x),
    x0=[1, 0],
    horizon=5,
)
_ocp = OCP(**_OCP, u_min=[-1], u_max=[1])


API = [
    (
        "OCP x numpy",
        lambda: OCP(**_OCP | {"x": np.zeros(2)}),
        TypeError,
        "x: expected a CasADi SX or MX column symbol, got ndarray",
    ),
    (
        "OCP x matrix",
        lambda: OCP(**_OCP | {"x": ca.SX.sym("x", 2, 2)}),
        TypeError,
        "x: expected a CasADi SX or MX column symbol, got SX",
    ),
    (
        "OCP u expression",
        lambda: OCP(**_OCP | {"u": 2 * _u}),
        TypeError,
        "u: expected a CasADi SX or MX column symbol",
    ),
    (
        "OCP p numpy",
        lambda: OCP(**_OCP | {"p": np.zeros(2)}),
        TypeError,
        "p: expected a CasADi SX or MX column symbol, got ndarray",
    ),
    (
        "OCP dynamics (3, 1)",
        lambda: OCP(**_OCP | {"dynamics": ca.vertcat(_x, _u)}),
        ValueError,
        r"dynamics: expected shape \(2, 1\), got \(3, 1\)",
    ),
    (
        "OCP dynamics row",
        lambda: OCP(**_OCP | {"dynamics": _f.T}),
        ValueError,
        r"dynamics: expected shape \(2, 1\), got \(1, 2\)",
    ),
    (
        "OCP running cost vector",
        lambda: OCP(**_OCP | {"running_cost": ca.vertcat(_u, _u)}),
        ValueError,
        r"running_cost: expected a scalar expression, got shape \(2, 1\)",
    ),
    (
        "OCP terminal cost in u",
        lambda: OCP(**_OCP | {"terminal_cost": _u}),
        ValueError,
        "terminal_cost: must depend on x",
    ),
    (
        "OCP x0 length",
        lambda: OCP(**_OCP | {"x0": [1, 2, 3]}),
        ValueError,
        r"x0: expected shape \(2,\), got \(3,\)",
    ),
    ("OCP x0 inf", lambda: OCP(**_OCP | {"x0": [np.inf, 0]}), ValueError, "x0: must be finite"),
    (
        "OCP horizon 0",
        lambda: OCP(**_OCP | {"horizon": 0}),
        ValueError,
        "horizon: expected an integer >= 1, got 0",
    ),
    (
        "OCP horizon 2.5",
        lambda: OCP(**_OCP | {"horizon": 2.5}),
        ValueError,
        "horizon: expected an integer >= 1, got 2.5",
    ),
    (
        "OCP u_min length",
        lambda: OCP(**_OCP, u_min=[1, 2]),
        ValueError,
        r"u_min: expected shape \(1,\), got \(2,\)",
    ),
    (
        "OCP x_max length",
        lambda: OCP(**_OCP, x_max=[1, 2, 3]),
        ValueError,
        r"x_max: expected shape \(2,\), got \(3,\)",
    ),
    (
        "OCP u_min > u_max",
        lambda: OCP(**_OCP, u_min=[2], u_max=[1]),
        ValueError,
        r"u_min\[0\] = 2.0 > u_max\[0\] = 1.0",
    ),
    (
        "OCP x_min > x_max",
        lambda: OCP(**_OCP, x_min=[0, 1], x_max=[1, 0]),
        ValueError,
        r"x_min\[1\] = 1.0 > x_max\[1\] = 0.0",
    ),
    ("OCP u_min NaN", lambda: OCP(**_OCP, u_min=[np.nan]), ValueError, "u_min: contains NaN"),
    pytest.param("OCP dynamics str", lambda: OCP(**_OCP | {"dynamics": "f"}), TypeError, "dynamics"),
    pytest.param("OCP x SX, u MX", lambda: OCP(**_OCP | {"u": ca.MX.sym("u")}), TypeError, "u:"),
    pytest.param(
        "OCP running cost str",
        lambda: OCP(**_OCP | {"running_cost": "l"}),
        TypeError,
        "running_cost",
    ),
    pytest.param("OCP x0 str", lambda: OCP(**_OCP | {"x0": "ab"}), TypeError, "x0"),
    (
        "ilqr u_init (4, 1)",
        lambda: solve_ilqr(_ocp, np.zeros((4, 1))),
        ValueError,
        r"u_init: expected shape \(5, 1\), got \(4, 1\)",
    ),
    (
        "ilqr u_init (5, 2)",
        lambda: solve_ilqr(_ocp, np.zeros((5, 2))),
        ValueError,
        r"u_init: expected shape \(5, 1\), got \(5, 2\)",
    ),
    (
        "ilqr u_init (5, 1, 1)",
        lambda: solve_ilqr(_ocp, np.zeros((5, 1, 1))),
        ValueError,
        r"u_init: expected shape \(5, 1\), got \(5, 1, 1\)",
    ),
    (
        "ilqr u_init NaN",
        lambda: solve_ilqr(_ocp, np.full((5, 1), np.nan)),
        ValueError,
        "u_init: contains NaN or Inf",
    ),
    (
        "ilqr unknown option",
        lambda: solve_ilqr(_ocp, np.zeros((5, 1)), maxiter=3),
        TypeError,
        "solve_ilqr: unknown option 'maxiter'",
    ),
    pytest.param("ilqr u_init str", lambda: solve_ilqr(_ocp, "abc"), TypeError, "u_init"),
    (
        "ipopt u_init (4, 1)",
        lambda: solve_ipopt(_ocp, np.zeros((4, 1))),
        ValueError,
        r"u_init: expected shape \(5, 1\), got \(4, 1\)",
    ),
    (
        "ipopt x_init (5, 2)",
        lambda: solve_ipopt(_ocp, x_init=np.zeros((5, 2))),
        ValueError,
        r"x_init: expected shape \(6, 2\), got \(5, 2\)",
    ),
    ("ipopt hessian", lambda: solve_ipopt(_ocp, hessian="bfgs"), ValueError, "hessian: expected one of"),
]


@pytest.mark.parametrize(
    "name,fn,exc,message", API, ids=lambda v: v if isinstance(v, str) and " " in v else ""
)
def test_api_errors_name_the_argument(name, fn, exc, message):
    with pytest.raises(exc, match=message):
        fn()


def test_api_ipopt_nan_initial_guess_is_a_status():
    sol = solve_ipopt(_ocp, np.full((5, 1), np.nan))
    assert sol.status == "failed" and "u_init is not finite" in sol.message


def test_api_moments_mi_and_update_shapes(gp, belief):
    mu, S = belief
    rng = np.random.default_rng(1)
    xs, ys = rng.uniform(size=(4, 2)), rng.uniform(size=(4, 3))
    cases = [
        (lambda: moments(gp, np.zeros(3), mu, S), r"x: expected shape \(2,\), got \(3,\)"),
        (lambda: moments(gp, np.zeros((1, 2)), mu, S), r"x: expected shape \(2,\), got \(1, 2\)"),
        (lambda: moments(gp, np.zeros(2), np.zeros(3), S), r"mu: expected shape \(2,\), got \(3,\)"),
        (lambda: moments(gp, np.zeros(2), mu, np.ones(2)), r"Sigma: expected shape \(2, 2\), got \(2,\)"),
        (lambda: moments(gp, np.array([np.nan, 0.0]), mu, S), "x: must be finite"),
        (lambda: mutual_information(gp, np.zeros(1), mu, S), r"x: expected shape \(2,\), got \(1,\)"),
        (lambda: mutual_information(gp, np.zeros(2), [np.nan, 0.0], S), "mu, Sigma: must be finite"),
        (lambda: mutual_information(gp, np.zeros(2), mu, -np.eye(2)), "Sigma: not positive definite"),
        (lambda: update(gp, xs[:, :1], ys, mu, S), r"xs: expected shape \(T\+1, 2\), got \(4, 1\)"),
        (lambda: update(gp, xs[0], ys[0], mu, S), r"xs: expected shape \(T\+1, 2\), got \(2,\)"),
        (
            lambda: update(gp, xs, ys.ravel(), mu, S),
            r"ys: expected shape \(4, 3\) to match xs \(4, 2\), got \(12,\)",
        ),
        (lambda: update(gp, np.where(xs > 0.5, np.nan, xs), ys, mu, S), "xs: must be finite"),
        (lambda: update(gp, xs, np.where(ys > 0.5, np.inf, ys), mu, S), "ys: contains NaN or Inf"),
        (lambda: update(gp, xs, ys, mu, np.eye(3)), r"Sigma: expected shape \(2, 2\), got \(3, 3\)"),
        (lambda: update(gp, xs, ys, mu, S, form="x"), "form: expected one of"),
    ]
    for fn, msg in cases:
        with pytest.raises(ValueError, match=msg):
            fn()


def test_solver_section_reaches_the_solvers():
    from types import SimpleNamespace

    from infoctl.recognition import solver_options

    raw = copy.deepcopy(RAWS[0])
    assert (
        solver_options(SimpleNamespace(config=validate(raw, "f.toml")), "ilqr")["regularization"] == "control"
    )
    raw["solver"] |= {"ilqr_al_tol_init": 50.0, "ilqr_al_tol_factor": 0.5, "ilqr_regularization": "state"}
    sc = SimpleNamespace(config=validate(raw, "f.toml"))
    opts = solver_options(sc, "ilqr")
    assert (opts["al_tol_init"], opts["al_tol_factor"], opts["regularization"]) == (50.0, 0.5, "state")
    assert opts["tol_fun"] == raw["solver"]["ilqr_tol_fun"]
    assert solver_options(sc, "ipopt") == {
        "max_iter": raw["solver"]["max_iter"],
        "tol": raw["solver"]["ipopt_tol"],
    }
