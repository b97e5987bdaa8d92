"""Finger plant, NARX identification and object manifold (uses the shipped models/finger_data.npz)."""

from __future__ import annotations

import casadi as ca
import mujoco
import numpy as np
import pytest

from infoctl.scenarios.finger.manifold import descriptor, fit_manifold, most_similar_pair
from infoctl.scenarios.finger.plant import (
    DEFAULT_XML,
    OBJECT_SETS,
    OBJECTS,
    X0,
    FingerPlant,
    finger_xml,
    random_inputs,
)
from infoctl.scenarios.finger.sysid import evaluate_fit, finger_narx, record_excitation

DATA = DEFAULT_XML.parent / "finger_data.npz"
FOUR = OBJECT_SETS["finger"]  # the objects of models/finger.toml and its artefact


@pytest.fixture(scope="module")
def data():
    with np.load(DATA) as f:
        return dict(f)


def const(u):
    return lambda t, x: np.asarray(u, float)


def test_xml_is_generated_and_steps():
    assert DEFAULT_XML.read_text() == finger_xml()
    m = mujoco.MjModel.from_xml_path(str(DEFAULT_XML))
    assert m.opt.timestep == pytest.approx(0.001)
    d = mujoco.MjData(m)
    mujoco.mj_step(m, d, nstep=20)
    assert np.all(np.isfinite(d.qpos))


def test_execute_shapes_clipping_and_determinism():
    p = FingerPlant("sponge")
    assert p.dt == 0.01 and p.objects == tuple(OBJECTS)
    assert p.u_min.shape == p.u_max.shape == (2,)
    xs, us, ys = p.execute(const([5.0, -5.0]), X0, 12, np.random.default_rng(3))
    assert xs.shape == (13, 4) and us.shape == (12, 2) and ys.shape == (13, 3)
    np.testing.assert_array_equal(us, np.tile([p.u_max[0], p.u_min[1]], (12, 1)))
    np.testing.assert_array_equal(xs[0], X0)
    xs2, us2, ys2 = p.execute(const([5.0, -5.0]), X0, 12, np.random.default_rng(3))
    np.testing.assert_array_equal(xs, xs2)
    np.testing.assert_array_equal(ys, ys2)


def test_bad_input():
    with pytest.raises(ValueError, match="tumbler"):
        FingerPlant("mug")
    p = FingerPlant("tumbler")
    with pytest.raises(ValueError):
        p.step(np.array([0.1]))
    with pytest.raises(ValueError):
        p.reset(np.array([0.0, np.nan, 0.0, 0.0]))


def test_features_contact_stiffness_and_rubbing():
    _, _, y_free = FingerPlant(None).execute(const([0.2, 0.3]), X0, 50, None)
    np.testing.assert_array_equal(y_free, 0.0)
    rub = [0.2, 0.3]
    res = {o: FingerPlant(o).execute(const(rub), X0, 100, None) for o in FOUR}
    for o, (_, _, ys) in res.items():
        assert np.all(ys[20:, 0] > 0.5), o  # pushing with u3 = 0.2 keeps the tip in contact
        assert np.all(np.isfinite(ys))
    K = {o: r[2][20:, 1].mean() for o, r in res.items()}
    R = {o: r[2][40:, 2].mean() for o, r in res.items()}
    # the bumpy cup's tip rests on two or three ridge contacts at once: the stiffest (module doc)
    assert K["bumpycup"] > K["tumbler"] > K["sponge"] > K["papercup"]
    assert R["bumpycup"] > R["tumbler"] + 0.03
    assert R["sponge"] > 2 * max(R["papercup"], R["tumbler"], R["bumpycup"])
    # the bumpy cup's ridges make the ratio fluctuate while rubbing; the tumbler's is steady
    assert res["bumpycup"][2][40:, 2].std() > 5 * res["tumbler"][2][40:, 2].std()


def test_narx_casadi_equals_numpy(data):
    model = finger_narx(data)
    x, u = ca.SX.sym("x", 4), ca.SX.sym("u", 2)
    f = ca.Function("f", [x, u], [model.casadi(x, u)])
    xm, um = ca.MX.sym("x", 4), ca.MX.sym("u", 2)
    fm = ca.Function("fm", [xm, um], [model.casadi(xm, um)])
    rng = np.random.default_rng(0)
    for _ in range(20):
        xv = rng.uniform([0, -0.5, -0.35, -0.5], [1.5, 0.5, 0.35, 0.5])
        uv = rng.uniform(-0.5, 0.5, 2)
        ref = model.step(xv, uv)
        np.testing.assert_allclose(np.array(f(xv, uv)).ravel(), ref, atol=1e-12, rtol=0)
        np.testing.assert_allclose(np.array(fm(xv, uv)).ravel(), ref, atol=1e-12, rtol=0)


def test_narx_one_step_on_fresh_data(data):
    """One-step velocity error on records the model never saw (another seed): NRMSE below 0.06 and
    below 2/3 of the persistence forecast ``qdot[t+1] = qdot[t]``.

    The builder's held-out one-step NRMSEs are 0.02-0.05 (fit 95-98 %). Persistence already scores
    ~0.09 because the velocity is smooth at 10 ms, so a bound relative to the signal's std alone
    (e.g. 0.1) would not tell a model from copying; 0.06 and 2/3 of persistence do."""
    model = finger_narx(data)
    rng = np.random.default_rng(12345)
    recs = [record_excitation(None, 10.0, rng), record_excitation("papercup", 10.0, rng)]
    ev = evaluate_fit(model, recs)
    for j in ("FFJ3", "FFJ4"):
        k = 1 if j == "FFJ3" else 3
        v_next = np.concatenate([r["xs"][1:, k] for r in recs])
        v_prev = np.concatenate([r["xs"][:-1, k] for r in recs])
        persistence = np.sqrt(np.mean((v_next - v_prev) ** 2)) / v_next.std()
        assert ev[f"{j}_onestep_qd_nrmse"] < min(0.06, 2.0 / 3.0 * persistence), (ev, persistence)
        assert ev[f"{j}_onestep_q_nrmse"] < 0.01, ev


def test_manifold_separates_objects(data):
    """Held-out per-trajectory embeddings: every pair of object means is farther apart than the sum
    of the two RMS within-object spreads (the closest pair, tumbler/bumpy cup, at ~1.3x), and the
    nearest object parameter classifies > 90 % of the trajectories."""
    Z, lab = data["traj_embed"], data["traj_label"]
    names = [str(n) for n in data["names"]]
    mus = np.stack([Z[lab == i].mean(0) for i in range(len(names))])
    spread = np.array([np.sqrt(np.mean(np.sum((Z[lab == i] - mus[i]) ** 2, 1))) for i in range(len(names))])
    for i in range(len(names)):
        for j in range(i + 1, len(names)):
            assert np.linalg.norm(mus[i] - mus[j]) > spread[i] + spread[j], (names[i], names[j])
    # nearest object parameter classifies the held-out trajectories
    pred = np.argmin(np.linalg.norm(Z[:, None] - data["thetas"][None], axis=-1), axis=1)
    assert np.mean(pred == lab) > 0.9
    a, b, _ = most_similar_pair(data["thetas"], names)
    assert [a, b] == [str(s) for s in data["most_similar"]]


def test_manifold_fit_small():
    rng = np.random.default_rng(0)
    Phi, lab = [], []
    for i, o in enumerate(FOUR):
        p = FingerPlant(o)
        for _ in range(4):
            us = np.column_stack([rng.uniform(0.1, 0.3, 60), rng.choice([-0.3, 0.3]) * np.ones(60)])
            xs, _, ys = p.execute(lambda t, x, us=us: us[t], X0, 60, rng)
            Phi.append(descriptor(xs, ys))
            lab.append(i)
    man = fit_manifold(np.array(Phi), np.array(lab), FOUR)
    assert man.thetas.shape == (4, 2)
    assert man.thetas.min() >= 0.1 - 1e-12 and man.thetas.max() <= 0.9 + 1e-12
    with pytest.raises(ValueError, match="sponge"):
        man.theta("glass")


def test_artefact_keys_and_shapes(data):
    L = len(FOUR)
    assert data["X"].shape == (400, 4) and data["Theta"].shape == (400, 2) and data["Y"].shape == (400, 3)
    assert np.bincount(data["obj_index"]).tolist() == [100] * L
    np.testing.assert_array_equal(data["Theta"], data["thetas"][data["obj_index"]])
    assert [str(n) for n in data["names"]] == list(FOUR)
    assert str(data["mujoco_version"]) == mujoco.__version__
    assert int(data["seed"]) == 0
    assert DATA.stat().st_size < 1_000_000


def test_rubbing_ratio_is_zero_while_the_tip_sticks():
    # pushing without rubbing: contact force but no sliding, so R = 0 on the stiff objects (the
    # gate of infoctl.scenarios.finger.plant); on the compliant ones flexing slides the tip along x while it
    # sinks in (the paper cup at about 2 mm/s until t = 0.3 s), so they are checked once settled
    for o in FOUR:
        _, _, ys = FingerPlant(o).execute(const([0.2, 0.0]), X0, 60, None)
        _, _, y_rub = FingerPlant(o).execute(const([0.2, 0.3]), X0, 60, None)
        assert np.all(ys[20:, 0] > 0.5), o
        assert ys[40:, 2].mean() < 0.1 * y_rub[40:, 2].mean(), o
        if o in ("tumbler", "bumpycup"):
            np.testing.assert_array_equal(ys[20:, 2], 0.0)
    # rubbing one way or the other gives the same features (the plant is mirror-symmetric in y)
    _, _, y_pos = FingerPlant("bumpycup").execute(const([0.2, 0.3]), X0, 60, None)
    _, _, y_neg = FingerPlant("bumpycup").execute(const([0.2, -0.3]), X0, 60, None)
    np.testing.assert_allclose(y_pos, y_neg, atol=1e-6)


def test_pressure_is_a_function_of_the_state():
    # The contact impedance of infoctl.scenarios.finger.plant (0.05) makes the force the spring-damper reaction
    # of the indentation, not the applied torque: on random trajectories P is explained by a
    # cubic in the indentation angle plus the speeds to 0.16 N (tumbler) and 0.07 N (paper cup),
    # 0.28-0.37 N on the creeping sponge and the ridged cup. With impedance 0.5 (the first
    # version) the same fit left 0.51-0.73 N on every object.
    resid = {}
    for o in FOUR:
        rng = np.random.default_rng(0)
        plant = FingerPlant(o)
        X, Y = [], []
        for _ in range(10):
            us = random_inputs(100, rng)
            xs, _, ys = plant.execute(lambda t, x, us=us: us[t], X0, 100, None)
            X.append(xs)
            Y.append(ys)
        X, Y = np.concatenate(X), np.concatenate(Y)
        c = Y[:, 0] > 0.1
        dq, qd3, qd4 = X[c, 0] - X0[0], X[c, 1], np.abs(X[c, 3])
        A = np.c_[np.ones(c.sum()), dq, dq**2, dq**3, qd3, qd3 * dq, qd4]
        r = Y[c, 0] - A @ np.linalg.lstsq(A, Y[c, 0], rcond=None)[0]
        resid[o] = r.std()
    assert resid["tumbler"] < 0.25 and resid["papercup"] < 0.25, resid
    assert max(resid.values()) < 0.45, resid
