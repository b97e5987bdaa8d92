"""The finger scenario (Experiment 2): loading, the planning OCP, a short plan, a short episode.

Kept fast: the scenario is a copy of ``models/finger.toml`` with ``horizon = 10``, ``n_max = 1``,
one GP restart, and an artefact reduced to 10 GP training samples per object (everything else,
NARX and manifold, is the shipped artefact's), written to ``tmp_path``; the GP cache lives in a
temporary directory, so the GP is fitted once per session.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from infoctl.config import ConfigError
from infoctl.scenarios import base as scenario

ROOT = Path(__file__).resolve().parents[3]
TOML = ROOT / "models" / "finger.toml"
DATA = ROOT / "models" / "finger_data.npz"

pytestmark = pytest.mark.skipif(not DATA.exists(), reason="models/finger_data.npz not built")


def _write_toml(path: Path, data: Path, **planning) -> Path:
    text = TOML.read_text()
    text = re.sub(r'^data = "[^"]*"', f'data = "{data.as_posix()}"', text, flags=re.M)
    text = re.sub(r"^restarts = \d+", "restarts = 1", text, flags=re.M)
    text = re.sub(r"^n_max = \d+", "n_max = 1", text, flags=re.M)
    for k, v in planning.items():
        text = re.sub(rf"^{k} = \S+", f"{k} = {v}", text, flags=re.M)
    path.write_text(text)
    return path


@pytest.fixture(scope="session")
def small(tmp_path_factory):
    """(scenario path, loaded Scenario): horizon 10, n_max 1, N = 40 GP samples."""
    d = tmp_path_factory.mktemp("finger")
    mp = pytest.MonkeyPatch()
    mp.setenv("INFOCTL_CACHE", str(d / "cache"))
    with np.load(DATA, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    idx = np.concatenate([np.nonzero(arrays["obj_index"] == i)[0][:10] for i in range(len(arrays["names"]))])
    for k in ("X", "Theta", "Y", "obj_index"):
        arrays[k] = arrays[k][idx]
    data = d / "finger_small.npz"
    np.savez(data, **arrays)
    path = _write_toml(d / "finger.toml", data, horizon=10)
    sc = scenario.load(path)
    yield path, sc
    mp.undo()


def test_scenario_loads(small):
    _, sc = small
    assert sc.kind == "finger"
    assert sc.names == ["tumbler", "sponge", "papercup", "bumpycup"]
    assert sc.thetas.shape == (4, 2)
    assert sc.gp.X.shape == (40, 4) and sc.gp.Y.shape == (40, 3)
    # barriers at the physical bounds: joint limits and the top speed (torque limit / damping)
    np.testing.assert_allclose(sc.extras["barrier_lo"], [0.0, -0.4, -np.pi / 9, -0.4])
    np.testing.assert_allclose(sc.extras["barrier_hi"], [np.pi / 2, 0.4, np.pi / 9, 0.4])
    np.testing.assert_allclose(sc.config["planning"]["x0"], [np.pi / 12, 0, 0, 0])
    assert sc.prior().mean.shape == (2,)
    assert sc.dynamics_parameters(sc.prior()).shape == (0,)


def test_shipped_file_matches_the_plant_and_artefact():
    from infoctl.scenarios.base import load_scenario_file
    from infoctl.scenarios.finger.plant import NOISE_STD, U_MAX, X0, FingerPlant

    cfg, _ = load_scenario_file(TOML)
    p = cfg["planning"]
    np.testing.assert_allclose(p["x0"], X0)
    np.testing.assert_allclose(p["u_max"], U_MAX)
    np.testing.assert_allclose(p["u_min"], -U_MAX)
    np.testing.assert_allclose(p["x_min"][[0, 2]], [0, -np.pi / 9])
    np.testing.assert_allclose(p["x_max"][[0, 2]], [np.pi / 2, np.pi / 9])
    np.testing.assert_allclose(cfg["finger"]["sensor_noise"], NOISE_STD)
    plant = FingerPlant("tumbler")
    np.testing.assert_allclose(plant.u_max, p["u_max"])
    with np.load(DATA, allow_pickle=False) as z:
        names, thetas, similar = list(z["names"]), z["thetas"], list(z["most_similar"])
        np.testing.assert_allclose(cfg["finger"]["sensor_noise"], z["noise_std"])
    a, b = (thetas[names.index(n)] for n in similar)
    np.testing.assert_allclose(cfg["belief"]["prior_mean"], (a + b) / 2, atol=1e-3)
    std = np.sqrt(np.diag(cfg["belief"]["prior_cov"]))
    assert np.all(np.abs(a - b) / 2 < std)  # the prior covers both similar objects


def test_planning_ocp_shapes(small):
    _, sc = small
    prob = sc.problem
    ocp = sc.plan_ocp(sc.prior(), 0)
    assert ocp.nx == 4 and ocp.nu == 2 and ocp.horizon == 10
    assert prob.n_dyn == 0
    assert prob.rho(0) == prob.rho(5) == sc.config["planning"]["rho0"] == 5.0
    p = prob.parameters(sc.prior(), 0, 0.1, sc.dynamics_parameters(sc.prior()))
    assert p.shape == (prob.model.n_params + 2,)
    assert sc.u_init().shape == (10, 2)
    mi = prob.mutual_information(np.tile(sc.config["planning"]["x0"], (11, 1)), p)
    assert mi.shape == (11,) and np.all(np.isfinite(mi)) and np.all(mi >= 0)


def test_short_plan_respects_bounds(small):
    from infoctl.recognition import plan

    _, sc = small
    sol = plan(sc, sc.prior(), 0, "ilqr", max_iter=5)
    pl = sc.config["planning"]
    assert sol.u.shape == (10, 2) and sol.x.shape == (11, 4) and sol.K.shape == (10, 2, 4)
    assert np.all(np.isfinite(sol.u)) and np.all(np.isfinite(sol.x)) and np.all(np.isfinite(sol.K))
    assert np.all(sol.u >= pl["u_min"] - 1e-9) and np.all(sol.u <= pl["u_max"] + 1e-9)
    assert np.all(sol.x >= pl["x_min"] - 1e-6) and np.all(sol.x <= pl["x_max"] + 1e-6)
    np.testing.assert_allclose(sol.x[0], pl["x0"])


def test_short_episode_runs_end_to_end(small):
    from infoctl.recognition import run_episode

    _, sc = small
    ep = run_episode(sc, "bumpycup", "info", "ilqr", seed=0, n_max=1, solver_options={"max_iter": 3})
    assert ep.updates == 1, ep.stop_reason
    rec = ep.records[0]
    assert rec.xs.shape == (11, 4) and rec.ys.shape == (11, 3)
    assert ep.recognized in sc.names
    post = ep.beliefs[-1]
    assert np.all(np.isfinite(post.mean))
    assert np.all(np.linalg.eigvalsh(post.cov) > 0)
    assert np.trace(post.cov) <= np.trace(sc.prior().cov) + 1e-12


def test_pd_baseline_episode_runs(small):
    from infoctl.recognition import run_episode

    _, sc = small
    ep = run_episode(sc, "sponge", "pd-low", n_max=1)
    assert ep.updates == 1, ep.stop_reason
    assert ep.records[0].max_abs_gain == 0.5


def test_tip_kinematics_agree_with_mujoco():
    from infoctl.scenarios.finger.plant import FingerPlant, tip_positions

    plant = FingerPlant(None)
    for x in ([np.pi / 12, 0, 0, 0], [0.9, 0, 0.3, 0], [0.1, 0, -0.25, 0]):
        plant.reset(np.array(x, float))
        site = plant.data.site("tip").xpos
        np.testing.assert_allclose(tip_positions(np.array([x]))[0], site, atol=1e-9)


def test_missing_artefact_names_the_file(tmp_path):
    path = _write_toml(tmp_path / "finger.toml", tmp_path / "nowhere.npz")
    with pytest.raises(ConfigError, match=r"nowhere\.npz.*no such file.*build_finger\.py"):
        scenario.load(path)


def test_corrupt_artefact_names_the_file(tmp_path):
    bad = tmp_path / "broken.npz"
    bad.write_bytes(b"not a zip file")
    path = _write_toml(tmp_path / "finger.toml", bad)
    with pytest.raises(ConfigError, match=r"broken\.npz.*cannot read.*build_finger\.py"):
        scenario.load(path)
    np.savez(bad, X=np.zeros((3, 4)))
    with pytest.raises(ConfigError, match=r"broken\.npz.*missing Theta"):
        scenario.load(path)


def test_relative_data_path_resolves_next_to_the_file(tmp_path):
    path = tmp_path / "finger.toml"
    path.write_text(TOML.read_text())  # data = "finger_data.npz", not next to this copy
    with pytest.raises(ConfigError, match=re.escape(str(tmp_path / "finger_data.npz"))):
        scenario.load(path)


@pytest.fixture(scope="module")
def shipped(tmp_path_factory):
    """The shipped models/finger.toml as it is (full GP, N = 400), its GP cache in tmp."""
    mp = pytest.MonkeyPatch()
    mp.setenv("INFOCTL_CACHE", str(tmp_path_factory.mktemp("finger_cache")))
    yield scenario.load(TOML)
    mp.undo()


def test_first_plan_pushes_and_rubs(shipped):
    # issue 5: the planned action both pushes (FFJ3) and rubs (FFJ4). Measured on the shipped
    # artefact: q3 +0.023 rad, q4 0.205 rad, MI 0.55 nats on average against 0.060 at x0.
    from infoctl.recognition import plan
    from infoctl.scenarios.finger.plant import plan_motion

    sc = shipped
    sol = plan(sc, sc.prior(), 0, "ilqr")
    assert sol.status == "converged", sol.message
    mo = plan_motion(sol.x, sol.K)
    assert mo["q3_range_rad"] > 0.01 and mo["q3_min_max"][1] > sc.config["planning"]["x0"][0] + 0.01
    assert mo["q4_range_rad"] > 0.05
    p = sc.problem.parameters(sc.prior(), 0, 0.0, sc.dynamics_parameters(sc.prior()))
    mi = sc.problem.mutual_information(sol.x, p)
    assert mi.mean() > 3 * mi[0]


def test_sparse_gp_is_selectable_for_the_finger(small, tmp_path, monkeypatch):
    """``[gp] sparse_inducing = M`` gives the finger the FITC GP too (one shared loader)."""
    from infoctl.inference.sparse_gp import SparseGaussianProcess

    path, full = small
    monkeypatch.setenv("INFOCTL_CACHE", str(tmp_path / "cache"))
    text = path.read_text().replace("[gp]\n", "[gp]\nsparse_inducing = 12\n", 1)
    f = tmp_path / "finger_sparse.toml"
    f.write_text(text)  # the data path in the file is absolute
    s = scenario.load(f)
    assert isinstance(s.gp, SparseGaussianProcess) and s.gp.M == 12 and s.gp.N == full.gp.N
    assert len(list((tmp_path / "cache").glob("finger-sgp-*.npz"))) == 1
    ocp = s.plan_ocp(s.prior(), 0)
    mi = s.problem.mutual_information(ocp.rollout(s.u_init()), ocp.p_value)
    assert np.all(np.isfinite(mi)) and mi.max() > 0
