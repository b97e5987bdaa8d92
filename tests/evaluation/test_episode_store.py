"""The episode store, the summary and the progress display on synthetic records (no scenario):
records survive as whole files or not at all, the summary does not depend on the order the
episodes finished in, and its rows, pairs and confusion counts equal direct counts."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest

from infoctl.evaluation.progress import Progress
from infoctl.evaluation.report import episode_table, summary, write_table
from infoctl.evaluation.store import EpisodeStore, StoreError

OBJECTS = ["A", "B", "C"]


def _header():
    return {
        "scenario_hash": "h0",
        "provenance": {"scenario": "x.toml", "config": {}, "versions": {}},
        "objects": OBJECTS,
        "thetas": [[1.0], [2.0], [3.0]],
        "horizon": 10,
        "dt": 0.1,
    }


def _records(seed=0, seeds=6):
    rng = np.random.default_rng(seed)
    out = []
    for obj in OBJECTS:
        for ctl, r in (("info", 0.01), ("pd-high", None)):
            for s in range(seeds):
                rec_obj = obj if rng.random() < 0.7 else OBJECTS[int(rng.integers(3))]
                upd = int(rng.integers(1, 4))
                e = rng.uniform(1, 10, upd)
                out.append(
                    {
                        "key": f"{obj}-{ctl}-{s}",
                        "scenario_hash": "h0",
                        "object": obj,
                        "controller": ctl,
                        "solver": "ilqr" if ctl == "info" else None,
                        "r": r,
                        "seed": s,
                        "recognized": rec_obj,
                        "correct": rec_obj == obj,
                        "updates": upd,
                        "updates_to_recognition": upd if rec_obj == obj else None,
                        "stop_reason": "x",
                        "belief": [{"mean": [2.0], "std": [float(rng.uniform(0.1, 1))], "cov": [[0.2]]}],
                        "energy": {"per_update": e.tolist(), "total": float(e.sum())},
                        "max_abs_gain": float(rng.uniform(0, 5)),
                        "planning_time_s": float(rng.uniform(0, 1)),
                        "nees": float(rng.chisquare(1)),
                        "in_region95": bool(rng.random() < 0.9),
                    }
                )
    out.append(
        {
            "key": "A-info-99",
            "scenario_hash": "h0",
            "object": "A",
            "controller": "info",
            "solver": "ilqr",
            "r": 0.01,
            "seed": 99,
            "error": "RuntimeError: boom",
        }
    )
    return out


def test_store_roundtrip_and_torn_writes_are_invisible(tmp_path):
    st = EpisodeStore.create(tmp_path / "s", _header())
    recs = _records()
    for r in recs[:5]:
        st.write(r)
    # What a writer killed mid-write leaves: a temporary, never a half record under a key.
    (st.root / "episodes" / ".A-x.json.abc.tmp").write_text('{"key": "A-x", "sce')
    again = EpisodeStore.open(tmp_path / "s")
    assert again.keys() == {r["key"] for r in recs[:5]}
    assert sorted(json.dumps(r, sort_keys=True) for r in again.records()) == sorted(
        json.dumps(r, sort_keys=True) for r in recs[:5]
    )
    assert again.remove_temporaries() == 1 and not list(st.root.glob("episodes/.*"))


def test_store_refuses_what_is_not_its_own(tmp_path):
    with pytest.raises(StoreError, match="not a store"):
        EpisodeStore.open(tmp_path)
    (tmp_path / "store.json").write_text("{not json")
    with pytest.raises(StoreError, match="not a store header"):
        EpisodeStore.open(tmp_path)
    (tmp_path / "store.json").write_text('{"format": "other"}')
    with pytest.raises(StoreError, match="format"):
        EpisodeStore.open(tmp_path)
    st = EpisodeStore.create(tmp_path / "s", _header())
    with pytest.raises(StoreError, match="another scenario content"):
        st.check_scenario("h1", "y.toml")
    with pytest.raises(StoreError, match="another scenario content"):
        st.write(_records()[0] | {"scenario_hash": "h1"})
    (st.root / "episodes" / "k.json").write_text(json.dumps(_records()[0]))  # key k != A-info-0
    with pytest.raises(StoreError, match="key"):
        st.records()


def test_summary_is_independent_of_finish_order_and_counts_directly():
    recs = _records()
    s = summary(_header(), recs)
    shuffled = [recs[i] for i in np.random.default_rng(5).permutation(len(recs))]
    assert json.dumps(summary(_header(), shuffled), sort_keys=True) == json.dumps(s, sort_keys=True)
    ok = [e for e in recs if "error" not in e]
    for row in s["rows"]:
        lab = "info" if row["controller"].startswith("info") else row["controller"]
        es = [e for e in ok if e["object"] == row["object"] and e["controller"] == lab]
        assert row["recognition_rate"] == pytest.approx(np.mean([e["correct"] for e in es]))
        assert row["energy_mean"] == pytest.approx(np.mean([e["energy"]["total"] for e in es]))
        # Interaction time: updates x T x dt when the record has none of its own.
        assert row["interaction_time_s_mean"] == pytest.approx(np.mean([e["updates"] for e in es]) * 1.0)
        assert row["coverage95"] == pytest.approx(np.mean([e["in_region95"] for e in es]))
        lo, hi = row["recognition_rate_ci95"]
        assert lo <= row["recognition_rate"] <= hi
        assert row["failed"] == (1 if (row["object"], lab) == ("A", "info") else 0)
    for lab, cm in s["confusion"].items():
        c = "info" if lab.startswith("info") else lab
        for i, t in enumerate(OBJECTS):
            for j, rr in enumerate(OBJECTS):
                n = sum(e["controller"] == c and e["object"] == t and e["recognized"] == rr for e in ok)
                assert cm["counts"][i][j] == n
    allpair = [c for c in s["comparisons"] if c["object"] == "all"]
    assert len(allpair) == 1 and allpair[0]["pairs"] == 18
    a = {(e["object"], e["seed"]): e["correct"] for e in ok if e["controller"] == "info"}
    b = {(e["object"], e["seed"]): e["correct"] for e in ok if e["controller"] == "pd-high"}
    assert allpair[0]["recognition_mcnemar"]["only_first"] == sum(a[k] and not b[k] for k in a)
    assert allpair[0]["recognition_mcnemar"]["only_second"] == sum(b[k] and not a[k] for k in a)


def test_table_csv(tmp_path):
    rows = episode_table(_header(), _records(), timings=False)
    files = write_table(rows, tmp_path / "e.csv")
    lines = (tmp_path / "e.csv").read_text().splitlines()
    assert len(lines) == len(_records()) + 1 and "planning_time_s" not in lines[0]
    assert lines[1].startswith("A,info r=0.01,ilqr,0.01,0,")
    if len(files) == 2:  # pyarrow installed: the same table as Parquet
        import pyarrow.parquet as pq

        assert pq.read_table(files[1]).num_rows == len(rows)


def test_progress_plain_and_live():
    s = io.StringIO()
    p = Progress(4, done=1, stream=s)
    assert not p.live
    p.started("a")
    p.finished("a", "ok")
    p.started("b")
    p.finished("b", "boom", failed=True)
    out = s.getvalue().splitlines()
    assert out[0].startswith("  [2/4] a: ok; 2/4 done, 0 running, 0 failed")
    assert "3/4 done, 0 running, 1 failed" in out[1] and "ETA" in out[1]
    s = io.StringIO()
    p = Progress(2, stream=s, live=True, width=10)
    p.started("a")
    p.finished("a", "ok")
    p.close()
    assert "\r[#####.....] 1/2 done" in s.getvalue()
