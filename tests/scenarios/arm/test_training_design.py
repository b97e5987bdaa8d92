"""The arm's training design denser near qdot = 0 (``[training] qdot_power``) and the shipped GP's
fidelity there, against the plant's own noise-free forces.

Why it matters: f2 = -sign(qdot) mu' f1 has a kink (slope mu' D l |sin q|) and a jump
(2 mu' K l cos q) at qdot = 0, where every motion from rest starts. On the paper's 15 x 15 grid
(qdot 2.14 rad/s apart) the GP smoothed it, and the short D = 5 touches saw normalised f2
residuals of +3.5 to +5.7 (docs/method.md, "Calibration on the arm").

Reference and tolerances. The normalised residual z = (f - m) / sqrt(v + sigma_s^2) of the
plant's noise-free force f against the GP's predictive mean m and variance v, with sigma_s the
sensor noise std (0.05 N), is a standard normal per sample under a calibrated GP: rms 1, and the
mean of a short motion's samples within about +-1 of 0 (its residuals are correlated, lag-1 0.7-0.9
along a motion). The bounds: rms <= 2 on the held-out grid |qdot| <= 3 and |mean| <= 1.5 along
motions from rest. Measured with the shipped design: rms 0.90 / 1.06 / 1.44 (D = 1, 3, 5), means
-1.00 to +0.78; with the paper's grid the same checks give rms 1.48 / 2.33 / 3.42 and means up to
+5.88 (D = 5, u = 2), so the bounds separate the two designs.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

from infoctl.config import ConfigError, content_hash
from infoctl.scenarios import base
from infoctl.scenarios.arm.dynamics import arm_forces
from infoctl.scenarios.arm.plant import arm_training_data, qdot_points
from tests.support import run

ARM = Path(__file__).resolve().parents[3] / "models" / "arm.toml"


# ------------------------------------------------------------------------------- the design
def test_qdot_points_closed_form():
    # p = 1: numpy's evenly spaced grid; p = 2 on [-15, 15], 25 points: 15 s |s|, s = k / 12
    np.testing.assert_array_equal(qdot_points(15, [-15.0, 15.0], 1.0), np.linspace(-15, 15, 15))
    np.testing.assert_array_equal(qdot_points(5, [-2.0, 7.0], 1.0), np.linspace(-2, 7, 5))
    k = np.arange(-12, 13)
    np.testing.assert_allclose(
        qdot_points(25, [-15.0, 15.0], 2.0), 15.0 * k * np.abs(k) / 144.0, rtol=1e-14, atol=1e-14
    )
    pts = qdot_points(25, [-15.0, 15.0], 2.0)
    assert pts[12] == 0.0 and pts[0] == -15.0 and pts[-1] == 15.0
    gaps = np.diff(pts)
    assert np.all(gaps > 0) and np.all(np.diff(gaps[12:]) > 0)  # spacing grows away from 0
    with pytest.raises(ValueError, match="qdot_range: power 2 needs a range"):
        qdot_points(9, [-5.0, 15.0], 2.0)


def test_training_data_uses_the_spacing():
    s = base.load_scenario_file(ARM)[0]
    from infoctl.scenarios.arm import arm_params

    X, Th, Y = arm_training_data(
        arm_params(s), [1.0, 5.0], [3, 25], [-1.0, 1.0], [-15.0, 15.0], [0.05, 0.05],
        np.random.default_rng(0), qdot_power=2.0,
    )  # fmt: skip
    assert X.shape == (150, 2) and Th.shape == (150, 1) and Y.shape == (150, 2)
    np.testing.assert_array_equal(np.unique(X[:, 1]), qdot_points(25, [-15.0, 15.0], 2.0))
    f1, f2 = arm_forces(arm_params(s), X[:, 0], X[:, 1], Th[:, 0])
    noise = (Y - np.c_[f1, f2]) / 0.05
    assert abs(noise.mean()) < 0.3 and 0.8 < noise.std() < 1.2  # 300 draws of N(0, 1)


# ---------------------------------------------------------------------------- validation
def _raw(**training):
    raw = tomllib.loads(ARM.read_text())
    raw["training"].update(training)
    return raw


@pytest.mark.parametrize(
    "training,message",
    [
        ({"qdot_power": 0.5}, "training.qdot_power: must be >= 1"),
        ({"qdot_power": 5.0}, "training.qdot_power: must be <= 4"),
        ({"qdot_power": "dense"}, "training.qdot_power: expected a number"),
        ({"qdot_power": 2.0, "qdot_range": [-5.0, 15.0]}, "needs qdot_range = [-a, a], got [-5.0, 15.0]"),
    ],
)
def test_bad_qdot_power(training, message):
    with pytest.raises(ConfigError, match=message.replace("[", r"\[").replace("]", r"\]")):
        base.validate(_raw(**training), "f.toml")


def test_bad_qdot_power_cli_exit_2(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text(ARM.read_text().replace("qdot_power = 2.0", "qdot_power = 0.0"))
    r = run(["plan", p], tmp_path / "cache")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.startswith(f"error: {p}: training.qdot_power: must be >= 1"), r.stderr


def test_uniform_spacing_keeps_the_gp_cache_key(tmp_path, monkeypatch):
    # a file without qdot_power and one with qdot_power = 1.0 name the same cached GP; 2.0 another
    monkeypatch.setenv("INFOCTL_CACHE", str(tmp_path))
    keys = []

    def record(kind, key_content, g, data, refit):
        keys.append(key_content)
        raise RuntimeError("stop")

    monkeypatch.setattr(base, "fitted_gp", record)
    from infoctl.scenarios import arm

    monkeypatch.setattr(arm, "fitted_gp", record)
    text = ARM.read_text()
    for t in (
        text.replace("qdot_power = 2.0", ""),
        text.replace("qdot_power = 2.0", "qdot_power = 1.0"),
        text,
    ):
        f = tmp_path / "a.toml"
        f.write_text(t)
        with pytest.raises(RuntimeError, match="stop"):
            base.load(f)
    assert content_hash(keys[0]) == content_hash(keys[1]) and "qdot_power" not in keys[0]["training"]
    assert content_hash(keys[2]) != content_hash(keys[0])
    assert keys[2]["training"]["qdot_power"] == 2.0


# ------------------------------------------------------------------ the shipped GP's fidelity
@pytest.fixture(scope="module")
def shipped():
    from infoctl.scenarios.arm import arm_params

    s = base.load(ARM)
    noise = np.asarray(s.config["object"]["sensor_noise"])

    def z(X, D):
        m, v = s.gp.predict(X, np.full((X.shape[0], 1), D))
        f1, f2 = arm_forces(arm_params(s.config), X[:, 0], X[:, 1], D)
        return (np.c_[f1, f2] - m) / np.sqrt(v + noise**2)

    return s, z


def test_shipped_design():
    c = base.load_scenario_file(ARM)[0]["training"]
    assert c["qdot_power"] == 2.0 and c["grid"].tolist() == [9, 25]


@pytest.mark.parametrize("D", [1.0, 3.0, 5.0])
def test_gp_near_qdot_zero_against_the_plant_forces(shipped, D):
    _, z = shipped
    Q, Qd = np.meshgrid(np.linspace(-np.pi / 2, np.pi / 2, 41), np.linspace(-3, 3, 81), indexing="ij")
    zz = z(np.c_[Q.ravel(), Qd.ravel()], D)
    rms = np.sqrt((zz**2).mean(0))
    assert rms[1] <= 2.0, rms  # f2; the paper's grid: 1.48 / 2.33 / 3.42
    assert rms[0] <= 1.0, rms  # f1 is smooth (linear in qdot): 0.16-0.24 either way


@pytest.mark.parametrize("u", [2.0, 3.0, 5.0])
def test_gp_along_motions_from_rest(shipped, u):
    # the plant's own trajectory from x0 = [-pi/2, 0] under a constant torque, 0.3 s (the info-mpc
    # touches are 0.16-0.26 s), for every object
    s, z = shipped
    for name, D in zip(s.names, s.thetas[:, 0], strict=True):
        plant = s.plant(name)
        x = np.asarray(s.config["planning"]["x0"], float)
        xs = [x]
        for _ in range(30):
            x = plant.step(x, np.array([u]))
            xs.append(x)
        zz = z(np.array(xs), float(D))
        assert abs(zz[:, 1].mean()) <= 1.5, (name, u, zz[:, 1].mean())
        assert abs(zz[:, 0].mean()) <= 1.0, (name, u, zz[:, 0].mean())
