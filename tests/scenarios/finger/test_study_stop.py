"""The replay of ``[belief] stop = "decision"`` on study episodes (infoctl.scenarios.finger.study.stop_rules).

Reference: hand-made decision traces whose stopping touches and decisions are worked out by hand
(the live rule's prefix property is checked on episodes in tests/test_recognition_stop.py).
"""

from __future__ import annotations

import pytest

from infoctl.scenarios.finger.study import stop_rules


def _ep(obj, seed, trace):
    return {"names": ["a", "b"], "object": obj, "seed": seed, "label": "info", "trace": trace}


def test_replayed_stop_touches_and_decisions():
    eps = [
        # a: wrong first, then right with growing margins
        _ep("a", 0, [(1, 20.0), (0, 60.0), (0, 400.0), (0, 900.0)]),
        # b: right twice, then drifts to a (every touch: wrong)
        _ep("b", 0, [(1, 370.0), (1, 410.0), (1, 90.0), (0, 10.0)]),
    ]
    out = {
        (r["stable"], r["margin"]): r
        for r in stop_rules(eps, None, [(1, 0.0), (2, 0.0), (2, 100.0), (3, 500.0)])
    }
    # stable 1: both stop after touch 1: a wrong (b), b right
    r = out[(1, 0.0)]
    assert r["correct"] == 1 and r["touches"] == 1.0 and r["correct_all_touches"] == 1
    assert r["changed"] == ["a/0", "b/0"] and r["touches_all"] == 4.0
    # stable 2: a after touch 3 (touches 2-3 both a), b after touch 2
    r = out[(2, 0.0)]
    assert r["correct"] == 2 and r["touches"] == pytest.approx(2.5) and r["changed"] == ["b/0"]
    # margin 100: a's touch 3 has 400 >= 100; b's touch 2 has 410
    assert out[(2, 100.0)]["touches"] == pytest.approx(2.5)
    # stable 3, margin 500: a at touch 4 (900); b never (its last three differ): all 4 touches, wrong
    r = out[(3, 500.0)]
    assert r["correct"] == 1 and r["touches"] == 4.0 and r["changed"] == []
    assert r["per_object"] == {
        "a": {"n": 1, "correct": 1, "touches": 4.0},
        "b": {"n": 1, "correct": 0, "touches": 4.0},
    }
