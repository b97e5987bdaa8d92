"""The paired energy comparison of infoctl.scenarios.finger.study.summarise.

Reference: the sign-flip p of 3 pairs worked out by hand (all 2^3 sign patterns).
"""

from __future__ import annotations

import numpy as np
import pytest

from infoctl.scenarios.finger.study import summarise


def _episode(path, ctl, seed, energy, max_gain=0.0):
    np.savez(
        path / f"a_{ctl}{'g' if max_gain else ''}_{seed}.npz",
        object=np.array("a"), controller=np.array(ctl), seed=np.array(seed),
        recognized=np.array("a"), correct=np.array(True), stop_reason=np.array(""),
        names=np.array(["a", "b"]), thetas=np.array([[0.0, 0.0], [1.0, 0.0]]),
        means=np.array([[0.5, 0.0], [0.1, 0.0]]), covs=np.array([np.eye(2), 0.01 * np.eye(2)]),
        xs=np.zeros((2, 3, 4)), ys=np.zeros((2, 3, 3)), us=np.zeros((2, 2, 2)),
        planned_gain=np.array([7.0, 9.0]), executed_gain=np.array([5.0, 5.0]),
        energy=np.array([energy / 2, energy / 2]), status=np.array(["converged"] * 2),
        iterations=np.array([3, 3]), max_gain=np.array(max_gain),
    )  # fmt: skip


def test_energy_paired_by_object_and_seed(tmp_path):
    for seed, (ea, eb) in enumerate([(1.0, 0.5), (2.0, 1.5), (3.0, 2.5)]):
        _episode(tmp_path, "info", seed, ea)
        _episode(tmp_path, "info", seed, eb, max_gain=5.0)
    out = summarise(tmp_path)
    (t,) = [t for t in out["energy_tests"] if t["a"] == "info"]
    assert t["b"] == "info max_gain=5" and t["pairs"] == 3 and t["b_lower"] == 3
    assert t["a_mean"] == pytest.approx(2.0) and t["b_mean"] == pytest.approx(1.5)
    # d = (0.5, 0.5, 0.5), |sum| = 1.5: of the 8 sign patterns only all + and all - reach 1.5
    assert t["p"] == pytest.approx(0.25)
    assert (
        "energy per episode, paired by (object, seed): info 2.000 vs info max_gain=5 1.500 (0.75x)"
        in out["text"]
    )
