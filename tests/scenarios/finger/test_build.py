"""Every shipped finger artefact is what ``scripts/build_finger.py`` builds from its seed.

A full rebuild takes minutes of CPU per artefact (most of it the NARX model selection), so it is
not a test: ``build_finger.py --check .`` rebuilds every shipped artefact in memory and compares
every array (floats to ``CHECK_ATOL`` = 1e-9, the rest exactly; docs/method.md gives its last
run). The tests here rebuild reduced pieces independently of the build code, from the seed's
stream replayed in the build's order (the free-motion trajectories' inputs, every trajectory's
inputs and sensor noise, the excitation's switching times, the GP draw): the first held-out
embedding ``traj_embed[0]``; and per object the drawn GP training samples (``X``, ``Y``, mirrored
where the build mirrors them) on one re-simulated trajectory, and a held-out trajectory's
embedding with the artefact's own manifold. Not covered here: the manifold's fit and the NARX
parameters, which need every trajectory and excitation record (``--check`` covers them).

Tolerance: MuJoCo is deterministic for one build on one platform, so 1e-9 absolute is round-off
only; across versions or platforms its contact solver may differ at round-off level and the
differences grow along a trajectory, so the tests are skipped when the artefact was built with
another MuJoCo version (its ``mujoco_version``).
"""

from __future__ import annotations

import json
from pathlib import Path

import mujoco
import numpy as np
import pytest

from infoctl.scenarios.finger.build import SHIPPED, compare_artefacts
from infoctl.scenarios.finger.manifold import Manifold, descriptor
from infoctl.scenarios.finger.plant import DT, OBJECT_SETS, X0, FingerPlant, random_inputs

ROOT = Path(__file__).resolve().parents[3]


def _shipped(rel: str) -> dict:
    """The shipped artefact's arrays; skips when it is not built or was built with another MuJoCo."""
    f = ROOT / rel
    if not f.exists():
        pytest.skip(f"{rel} not built")
    with np.load(f, allow_pickle=False) as z:
        d = {k: z[k] for k in z.files}
    if str(d["mujoco_version"]) != mujoco.__version__:
        pytest.skip(f"{rel} was built with MuJoCo {d['mujoco_version']}, this is {mujoco.__version__}")
    return d


@pytest.mark.parametrize("rel", sorted(SHIPPED))
def test_shipped_artefact_reproduces_from_its_seed(rel):
    d = _shipped(rel)
    kw = SHIPPED[rel]
    names = [str(n) for n in d["names"]]
    assert names == list(OBJECT_SETS[kw["objects"]])
    assert int(d["seed"]) == kw["seed"]
    if "build_args" in d:
        args = json.loads(str(d["build_args"]))
        assert {k: args[k] for k in ("objects", "seed", "n_traj", "n_per_obj")} == {
            k: kw[k] for k in ("objects", "seed", "n_traj", "n_per_obj")
        }
        assert args.get("dtheta", 2) == kw.get("dtheta", 2)
    assert d["thetas"].shape == (len(names), kw.get("dtheta", 2))
    T = 100
    rng = np.random.default_rng(kw["seed"])
    for _ in range(kw["n_traj"]):  # the free-motion trajectories draw only their inputs
        random_inputs(T, rng)
    plant = FingerPlant(names[0])
    phis = []
    for _ in range(2):
        us = random_inputs(T, rng)
        xs, _, ys = plant.execute(lambda t, x, us=us: us[t], X0, T, rng)
        phis.append(descriptor(xs, ys))
    man = Manifold(
        tuple(names), d["manifold_mean"], d["manifold_scale"], d["manifold_W"], d["manifold_shift"],
        float(d["manifold_factor"]), d["thetas"],
    )  # fmt: skip
    np.testing.assert_allclose(man.embed(phis[1])[0], d["traj_embed"][0], rtol=0, atol=1e-9)
    assert int(d["traj_label"][0]) == 0
    # the GP training set: 100 (finger) or 60 (finger10) samples per object, thetas from the manifold
    assert np.bincount(d["obj_index"]).tolist() == [kw["n_per_obj"]] * len(names)
    np.testing.assert_array_equal(d["Theta"], d["thetas"][d["obj_index"]])


def _replay_dwell(rng, n: int, dwell=(0.3, 2.0)) -> None:
    """The draws of ``record_excitation`` (its switching times), without simulating."""
    for _ in range(2):
        t, _level = 0, int(rng.integers(2))
        while t < n:
            t += max(1, int(round(rng.uniform(*dwell) / DT)))


def _stream(kw, names, simulate: dict[int, set]):
    """Replay the build's random stream from its seed: returns the GP picks per object and the
    simulated trajectories ``{(i, j): (xs, ys)}`` for the objects' trajectory indices in
    ``simulate`` (the others only draw their inputs and their 3 (T + 1) noise values)."""
    T = 100
    rng = np.random.default_rng(kw["seed"])
    for _ in range(kw["n_traj"]):  # the free-motion trajectories draw only their inputs
        random_inputs(T, rng)
    sims = {}
    for i, o in enumerate(names):
        plant = FingerPlant(o) if simulate.get(i) else None
        for j in range(kw["n_traj"]):
            us = random_inputs(T, rng)
            if j in simulate.get(i, ()):
                xs, _, ys = plant.execute(lambda t, x, us=us: us[t], X0, T, rng)
                sims[(i, j)] = (xs, ys)
            else:
                rng.standard_normal((T + 1) * 3)
    _replay_dwell(rng, int(round(kw["free_s"] / DT)))
    for _ in names:
        _replay_dwell(rng, int(round(kw["contact_s"] / DT)))
    per_obj = kw["n_traj"] * (T + 1)
    picks = [
        rng.choice(np.arange(i * per_obj, (i + 1) * per_obj), kw["n_per_obj"], replace=False)
        for i in range(len(names))
    ]
    return picks, sims


@pytest.mark.parametrize("rel", sorted(SHIPPED))
def test_shipped_training_set_and_embeddings_rebuild(rel):
    """The GP training samples of the shipped artefact, re-simulated from the seed: the seed's
    stream is replayed in the build's order (inputs, sensor noise, excitation switching times, the
    GP draw), and for every object the first trajectory that holds a drawn sample, and the
    first held-out one, are simulated; every drawn sample on them (mirrored where the build
    mirrors it) and the held-out trajectory's embedding must match the artefact to 1e-9."""
    d = _shipped(rel)
    kw = SHIPPED[rel]
    names = [str(n) for n in d["names"]]
    T1 = 101
    picks, _ = _stream(kw, names, {})
    simulate = {}
    for i, p in enumerate(picks):
        held = sorted({int(q) // T1 - i * kw["n_traj"] for q in p})
        simulate[i] = {held[0], 1}
    picks2, sims = _stream(kw, names, simulate)
    for a, b in zip(picks, picks2, strict=True):
        np.testing.assert_array_equal(a, b)
    man = Manifold(
        tuple(names), d["manifold_mean"], d["manifold_scale"], d["manifold_W"], d["manifold_shift"],
        float(d["manifold_factor"]), d["thetas"],
    )  # fmt: skip
    flip = np.array([1.0, 1.0, -1.0, -1.0])
    checked = 0
    for i, p in enumerate(picks):
        for pos, q in enumerate(p):
            j, t = int(q) // T1 - i * kw["n_traj"], int(q) % T1
            if (i, j) not in sims:
                continue
            xs, ys = sims[(i, j)]
            row = i * kw["n_per_obj"] + pos
            np.testing.assert_allclose(d["X"][row], xs[t] * (flip if pos % 2 else 1.0), rtol=0, atol=1e-9)
            np.testing.assert_allclose(d["Y"][row], ys[t], rtol=0, atol=1e-9)
            assert int(d["obj_index"][row]) == i
            checked += 1
        # trajectory j = 1 of object i is held out (odd global index); its embedding's row
        xs, ys = sims[(i, 1)]
        k = (i * kw["n_traj"] + 1) // 2
        np.testing.assert_allclose(man.embed(descriptor(xs, ys))[0], d["traj_embed"][k], rtol=0, atol=1e-9)
        assert int(d["traj_label"][k]) == i
    assert checked >= len(names), checked
    print(f"{rel}: {checked} training samples and {len(names)} embeddings re-simulated")


def test_compare_artefacts_reports_what_differs():
    a = {
        "X": np.zeros((2, 4)),
        "names": np.array(["a", "b"]),
        "seed": np.array(0),
        "fit_report": np.array(json.dumps({"all": {"fit": 0.5}, "n": 3})),
    }
    b = {k: v.copy() for k, v in a.items()} | {"build_args": np.array("{}")}
    assert compare_artefacts(a, b) == []
    b["X"][1, 2] = 5e-10  # within CHECK_ATOL
    b["fit_report"] = np.array(json.dumps({"all": {"fit": 0.5 + 1e-12}, "n": 3}))
    assert compare_artefacts(a, b) == []
    b["X"][0, 0] = 2e-9
    b["names"] = np.array(["a", "c"])
    b["fit_report"] = np.array(json.dumps({"all": {"fit": 0.6}, "n": 3}))
    del b["seed"]
    assert compare_artefacts(a, b) == [
        "X: max |shipped - rebuilt| = 2e-09 > 1e-09",
        "fit_report: differs",
        "names: differs",
        "seed: missing in the rebuild",
    ]
    assert compare_artefacts({"X": np.zeros(3)}, {"X": np.zeros(2)}) == [
        "X: shape (3,) shipped, (2,) rebuilt"
    ]
