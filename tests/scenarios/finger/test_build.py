"""Every shipped finger artefact is what ``scripts/build_finger.py`` builds from its seed.

A full rebuild takes minutes (``build_finger.py --all DIR``, compared in docs/method.md), so the test
rebuilds a reduced piece independently of the build code: the first two exploratory trajectories on
the artefact's first object, drawn from the seed in the build's order (the free-motion
trajectories' inputs first), simulated on the plant, summarised by the descriptor and embedded
with the artefact's own manifold; the second one is the first held-out embedding
``traj_embed[0]``. Tolerance: MuJoCo is deterministic for one build on one platform; across
versions or platforms its contact solver may differ at round-off level, so the test is skipped
when the artefact was built with another MuJoCo version, and it allows 1e-9.
"""

from __future__ import annotations

import json
from pathlib import Path

import mujoco
import numpy as np
import pytest

from infoctl.scenarios.finger.build import SHIPPED
from infoctl.scenarios.finger.manifold import Manifold, descriptor
from infoctl.scenarios.finger.plant import OBJECT_SETS, X0, FingerPlant, random_inputs

ROOT = Path(__file__).resolve().parents[3]


@pytest.mark.parametrize("rel", sorted(SHIPPED))
def test_shipped_artefact_reproduces_from_its_seed(rel):
    f = ROOT / rel
    if not f.exists():
        pytest.skip(f"{rel} not built")
    with np.load(f, allow_pickle=False) as z:
        d = {k: z[k] for k in z.files}
    if str(d["mujoco_version"]) != mujoco.__version__:
        pytest.skip(f"{rel} was built with MuJoCo {d['mujoco_version']}, this is {mujoco.__version__}")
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
