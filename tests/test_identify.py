"""infoctl identify and the shared NARX model: a system the model class contains exactly (a
damped, driven joint, linear in qdot and u, integrated by the same quadrature) is identified to
a near-perfect held-out fit, the model file round-trips, [custom] dynamics = "narx:..." plans
with it, and bad logs are one-line errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from infoctl.cli import main
from infoctl.narx import NarxModel, identify, read_logs
from infoctl.scenarios.base import load

ROOT = Path(__file__).resolve().parents[1]
GDIR = ROOT / "models" / "gripper"
DT = 0.025


def linear_logs(K=6, T=120, seed=0, nu=1):
    """qdot' = 0.9 qdot + 0.05 u, q' = q + dt (0.5 qdot' + 0.5 qdot), piecewise-constant u."""
    rng = np.random.default_rng(seed)
    x = np.zeros((K, T + 1, 2 * nu))
    u = np.zeros((K, T, nu))
    for k in range(K):
        level = rng.uniform(-1, 1, nu)
        for t in range(T):
            if rng.uniform() < 0.1:
                level = rng.uniform(-1, 1, nu)
            u[k, t] = level
            q, qd = x[k, t, 0::2], x[k, t, 1::2]
            qdn = 0.9 * qd + 0.05 * level
            x[k, t + 1, 0::2], x[k, t + 1, 1::2] = q + DT * (0.5 * qdn + 0.5 * qd), qdn
    return x, u


def test_identify_recovers_a_system_in_its_model_class():
    x, u = linear_logs()
    model, report = identify(x, u, DT, seed=0)
    ev = report["held_out"]
    assert report["trajectories"] == {"fit": 5, "held_out": 1}
    assert ev["j0_onestep_qd_fit"] > 99.0 and ev["j0_freerun_q_fit"] > 98.0, ev
    assert model.joints[0].gamma == pytest.approx(0.5, abs=1e-3)
    # the free-run of the identified model against the true recursion from a fresh input
    rng = np.random.default_rng(9)
    us = rng.uniform(-1, 1, (50, 1))
    xs = model.simulate(np.zeros(2), us)
    xt = np.zeros(2)
    for t in range(50):
        qdn = 0.9 * xt[1] + 0.05 * us[t, 0]
        xt = np.array([xt[0] + DT * (0.5 * qdn + 0.5 * xt[1]), qdn])
    assert np.abs(xs[-1] - xt).max() < 0.02 * np.abs(xt).max() + 1e-4


def test_cli_identify_writes_a_model_that_a_custom_scenario_plans_with(tmp_path, capsys):
    x, u = linear_logs(nu=1)
    np.savez(tmp_path / "logs.npz", x=x, u=u, dt=DT)
    assert (
        main(
            [
                "identify",
                str(tmp_path / "logs.npz"),
                "--out",
                str(tmp_path / "m.npz"),
                "--json",
                str(tmp_path / "r.json"),
            ]
        )
        == 0
    )
    err = capsys.readouterr().err
    assert "held-out fit" in err and "narx:" in err
    m = NarxModel.load(tmp_path / "m.npz")
    report = json.loads((tmp_path / "r.json").read_text())
    assert m.dt == DT and m.names == ("j0",) and report["held_out"]["j0_onestep_q_fit"] > 99
    xv, uv = np.random.default_rng(1).normal(size=(7, 2)), np.random.default_rng(2).normal(size=(7, 1))
    import casadi as ca

    xs, us = ca.SX.sym("x", 2), ca.SX.sym("u", 1)
    F = ca.Function("F", [xs, us], [m.casadi(xs, us)])
    np.testing.assert_allclose(
        np.hstack([np.asarray(F(a, b)) for a, b in zip(xv, uv, strict=True)]).T, m.step(xv, uv), atol=1e-12
    )
    # a custom scenario whose planning model is the identified one
    d = tmp_path / "s"
    d.mkdir()
    (d / "g.py").write_text((GDIR / "gripper.py").read_text() + "\ndel dynamics\n")
    text = (
        (GDIR / "gripper.toml")
        .read_text()
        .replace('module = "gripper.py"', 'module = "g.py"\ndynamics = "narx:../m.npz"')
    )
    (d / "g.toml").write_text(text)
    sc = load(d / "g.toml")
    assert sc.problem.n_dyn == 0
    ocp = sc.plan_ocp(sc.prior(), 0)
    np.testing.assert_allclose(
        ocp.rollout(sc.u_init())[1:], m.simulate(sc.config["planning"]["x0"], sc.u_init())[1:], atol=1e-12
    )
    assert main(["plan", str(d / "g.toml")]) == 0
    # identified at another dt
    np.savez(tmp_path / "logs2.npz", x=x, u=u, dt=0.05)
    assert main(["identify", str(tmp_path / "logs2.npz"), "--out", str(tmp_path / "m.npz"), "--force"]) == 0
    capsys.readouterr()
    assert main(["plan", str(d / "g.toml")]) == 2
    assert "custom.dynamics" in capsys.readouterr().err


@pytest.mark.parametrize(
    "arrays, args, message",
    [
        ({"u": np.zeros((2, 30, 1))}, [], "x: missing"),
        ({"x": np.zeros((2, 30, 2)), "u": np.zeros((2, 30, 1))}, [], "x: expected shape (2, 31, nx)"),
        ({"x": np.zeros((2, 31, 3)), "u": np.zeros((2, 30, 1))}, [], "(nx = 2 nu), got nx = 3, nu = 1"),
        ({"x": np.full((2, 31, 2), np.nan), "u": np.zeros((2, 30, 1))}, [], "x: contains NaN"),
        ({"x": np.zeros((2, 31, 2)), "u": np.zeros((2, 30, 1))}, [], "dt: not in the file; give --dt"),
        (
            {"x": np.zeros((2, 31, 2)), "u": np.zeros((2, 30, 1)), "dt": 0.1},
            ["--dt", "0.2"],
            "--dt: 0.2 differs",
        ),
        ({"x": np.zeros((2, 11, 2)), "u": np.zeros((2, 10, 1)), "dt": 0.1}, [], "too short"),
    ],
)
def test_bad_logs_are_one_line_errors(arrays, args, message, tmp_path, capsys):
    np.savez(tmp_path / "logs.npz", **arrays)
    assert main(["identify", str(tmp_path / "logs.npz"), "--out", str(tmp_path / "m.npz"), *args]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and message in err, err


def test_read_logs_names_the_file(tmp_path):
    (tmp_path / "junk.npz").write_text("not an archive")
    with pytest.raises(ValueError, match="junk.npz: cannot read it"):
        read_logs(tmp_path / "junk.npz")
    with pytest.raises(ValueError, match="not an infoctl NARX model file"):
        np.savez(tmp_path / "other.npz", a=1)
        NarxModel.load(tmp_path / "other.npz")
