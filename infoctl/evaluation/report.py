"""The summary of an evaluation, from the episode records alone: rows with intervals, paired
controller comparisons, confusion matrices, the per-episode table, the text table.

The summary depends only on the store's header and its records, sorted by (object, controller,
r, seed), never on the order in which episodes finished: ``infoctl evaluate --out DIR``, the
same run resumed, and ``infoctl report DIR`` write the same summary.
"""

from __future__ import annotations

import csv
import io
import itertools
import os
import tempfile
from pathlib import Path

import numpy as np

from ..recognition import CONTROLLERS
from ..results import umask
from .episodes import controller_label, interaction_time_s
from .statistics import mcnemar_exact, mean_interval, paired_t_test, sign_flip_test, wilson_interval

__all__ = [
    "sort_records",
    "summary_rows",
    "comparisons",
    "confusion",
    "summary",
    "episode_table",
    "write_table",
    "format_rows",
    "format_comparisons",
]


def _order(objects):
    def key(rec):
        c = rec["controller"]
        return (
            objects.index(rec["object"]) if rec["object"] in objects else len(objects),
            rec["object"],
            CONTROLLERS.index(c) if c in CONTROLLERS else len(CONTROLLERS),
            c,
            -1.0 if rec["r"] is None else float(rec["r"]),
            rec["solver"] or "",
            int(rec["seed"]),
        )

    return key


def sort_records(records: list[dict], objects: list[str]) -> list[dict]:
    return sorted(records, key=_order(list(objects)))


def _ci(iv):
    return None if iv is None else [float(iv[0]), float(iv[1])]


def summary_rows(records: list[dict], horizon: int, dt: float) -> list[dict]:
    """One row per (object, controller label), over its completed (not failed) episodes."""
    groups: dict = {}
    for e in records:
        groups.setdefault((e["object"], controller_label(e)), []).append(e)
    rows = []
    for (obj, label), all_es in groups.items():
        es = [e for e in all_es if "error" not in e]
        n, k = len(es), int(sum(bool(e["correct"]) for e in es))
        utr = [e["updates_to_recognition"] for e in es if e["updates_to_recognition"] is not None]
        upd, upd_ci = mean_interval(utr)
        en, en_ci = mean_interval([e["energy"]["total"] for e in es])
        it, it_ci = mean_interval([interaction_time_s(e, horizon, dt) for e in es])
        nees_m, nees_ci = mean_interval([e.get("nees") for e in es])
        inside = [bool(e["in_region95"]) for e in es if "in_region95" in e]
        first = [e["energy"]["per_update"][0] for e in es if e["energy"]["per_update"]]
        rows.append(
            {
                "object": obj,
                "controller": label,
                "trials": len(all_es),
                "failed": len(all_es) - n,
                "recognition_rate": None if n == 0 else k / n,
                "recognition_rate_ci95": _ci(wilson_interval(k, n)),
                "updates_mean": upd,
                "updates_ci95": _ci(upd_ci),
                "final_std_mean": mean_interval([np.mean(e["belief"][-1]["std"]) for e in es])[0],
                "energy_mean": en,
                "energy_ci95": _ci(en_ci),
                "energy_first_update_mean": mean_interval(first)[0],
                "interaction_time_s_mean": it,
                "interaction_time_s_ci95": _ci(it_ci),
                "nees_mean": nees_m,
                "nees_ci95": _ci(nees_ci),
                "coverage95": None if not inside else float(np.mean(inside)),
                "coverage95_ci95": _ci(wilson_interval(int(sum(inside)), len(inside))),
                "max_abs_gain": None if n == 0 else float(max(e["max_abs_gain"] for e in es)),
                "planning_time_s_mean": mean_interval([e["planning_time_s"] for e in es])[0],
            }
        )
    return rows


def comparisons(records: list[dict], objects: list[str]) -> list[dict]:
    """Every pair of controller labels on the same (object, seed): McNemar's exact test on
    recognised/not, the paired t-test and the exact sign-flip test on energy; per object and
    over all objects (``object = "all"``)."""
    done = [e for e in records if "error" not in e]
    labels = list(dict.fromkeys(controller_label(e) for e in done))
    by = {(e["object"], controller_label(e), e["seed"]): e for e in done}
    out = []
    for scope in [*[o for o in objects if any(e["object"] == o for e in done)], "all"]:
        for a, b in itertools.combinations(labels, 2):
            pairs = [
                (by[(o, a, s)], by[(o, b, s)])
                for (o, lab, s) in by
                if lab == a and (scope == "all" or o == scope) and (o, b, s) in by
            ]
            if not pairs:
                continue
            pairs.sort(
                key=lambda p: (
                    objects.index(p[0]["object"]) if p[0]["object"] in objects else -1,
                    p[0]["seed"],
                )
            )
            ea = [p[0]["energy"]["total"] for p in pairs]
            eb = [p[1]["energy"]["total"] for p in pairs]
            out.append(
                {
                    "object": scope,
                    "first": a,
                    "second": b,
                    "pairs": len(pairs),
                    "recognition_mcnemar": mcnemar_exact(
                        [p[0]["correct"] for p in pairs], [p[1]["correct"] for p in pairs]
                    ),
                    "energy_paired_t": paired_t_test(ea, eb),
                    "energy_sign_flip": sign_flip_test(ea, eb),
                }
            )
    return out


def confusion(records: list[dict], objects: list[str]) -> dict:
    """Per controller label, counts[i][j] of episodes on object i recognised as object j."""
    out: dict = {}
    for e in records:
        if "error" in e:
            continue
        m = out.setdefault(controller_label(e), np.zeros((len(objects), len(objects)), int))
        m[objects.index(e["object"]), objects.index(e["recognized"])] += 1
    return {k: {"objects": list(objects), "counts": v.tolist()} for k, v in out.items()}


def summary(header: dict, records: list[dict]) -> dict:
    """The whole summary of a store: rows, comparisons, confusion matrices, the episodes, and
    the provenance recorded when the store was made."""
    objects = list(header["objects"])
    recs = sort_records(records, objects)
    return {
        "rows": summary_rows(recs, header["horizon"], header["dt"]),
        "comparisons": comparisons(recs, objects),
        "confusion": confusion(recs, objects),
        "episodes": recs,
        "store": {
            "scenario_hash": header["scenario_hash"],
            "episodes": len(recs),
            "failed": sum("error" in e for e in recs),
        },
    } | header["provenance"]


#: Columns of the per-episode table (the wall-clock ones last).
TABLE_COLUMNS = (
    "object",
    "controller",
    "solver",
    "r",
    "seed",
    "recognized",
    "correct",
    "updates",
    "updates_to_recognition",
    "energy",
    "interaction_time_s",
    "max_abs_gain",
    "final_std_mean",
    "nees",
    "in_region95",
    "stop_reason",
    "error",
    "planning_time_s",
    "episode_time_s",
)
WALL_CLOCK_COLUMNS = ("planning_time_s", "episode_time_s")


def episode_table(header: dict, records: list[dict], timings: bool = True) -> list[dict]:
    """One row per episode (sorted as the summary), the columns of :data:`TABLE_COLUMNS`."""
    rows = []
    for e in sort_records(records, list(header["objects"])):
        ok = "error" not in e
        row = {
            "object": e["object"],
            "controller": controller_label(e),
            "solver": e["solver"],
            "r": e["r"],
            "seed": e["seed"],
            "recognized": e.get("recognized"),
            "correct": e.get("correct"),
            "updates": e.get("updates"),
            "updates_to_recognition": e.get("updates_to_recognition"),
            "energy": e["energy"]["total"] if ok else None,
            "interaction_time_s": interaction_time_s(e, header["horizon"], header["dt"]) if ok else None,
            "max_abs_gain": e.get("max_abs_gain"),
            "final_std_mean": float(np.mean(e["belief"][-1]["std"])) if ok else None,
            "nees": e.get("nees"),
            "in_region95": e.get("in_region95"),
            "stop_reason": e.get("stop_reason"),
            "error": e.get("error"),
            "planning_time_s": e.get("planning_time_s"),
            "episode_time_s": e.get("episode_time_s"),
        }
        if not timings:
            for k in WALL_CLOCK_COLUMNS:
                del row[k]
        rows.append(row)
    return rows


def _atomic_bytes(path: Path, write) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, 0o666 & ~umask())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_table(rows: list[dict], path) -> list[Path]:
    """The per-episode table as CSV at ``path`` and, when pyarrow is installed, as Parquet beside
    it (``.parquet``); the files written."""
    path = Path(path)
    cols = list(rows[0]) if rows else list(TABLE_COLUMNS)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: "" if v is None else v for k, v in r.items()})
    text = buf.getvalue()

    def put(tmp):
        Path(tmp).write_text(text)

    _atomic_bytes(path, put)
    out = [path]
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return out
    pq_path = path.with_suffix(".parquet")
    table = pa.Table.from_pylist(rows) if rows else pa.table({c: [] for c in cols})
    _atomic_bytes(pq_path, lambda tmp: pq.write_table(table, tmp))
    out.append(pq_path)
    return out


def _f(v, fmt):
    return "-" if v is None else format(v, fmt)


def _iv(iv, fmt):
    return "-" if iv is None else f"[{iv[0]:{fmt}},{iv[1]:{fmt}}]"


def format_rows(rows: list[dict]) -> str:
    head = (
        f"{'object':<10}{'controller':<15}{'n':>3}{'fail':>5}{'rate':>6}{'95% CI':>13}{'upd':>6}"
        f"{'energy':>9}{'energy 95% CI':>20}{'t_int s':>8}{'NEES':>8}{'cov95':>6}{'max|K|':>9}{'plan s':>8}"
    )
    lines = [head]
    for r in rows:
        lines.append(
            f"{r['object']:<10}{r['controller']:<15}{r['trials']:>3}{r['failed']:>5}"
            f"{_f(r['recognition_rate'], '.2f'):>6}{_iv(r['recognition_rate_ci95'], '.2f'):>13}"
            f"{_f(r['updates_mean'], '.1f'):>6}{_f(r['energy_mean'], '.3g'):>9}"
            f"{_iv(r['energy_ci95'], '.3g'):>20}{_f(r['interaction_time_s_mean'], '.2f'):>8}"
            f"{_f(r['nees_mean'], '.3g'):>8}{_f(r['coverage95'], '.2f'):>6}"
            f"{_f(r['max_abs_gain'], '.3g'):>9}{_f(r['planning_time_s_mean'], '.1f'):>8}"
        )
    return "\n".join(lines)


def format_comparisons(comps: list[dict]) -> str:
    lines = [
        f"{'object':<10}{'first':<15}{'second':<15}{'pairs':>6}{'A only':>7}{'B only':>7}"
        f"{'McNemar p':>10}{'dE mean':>10}{'t-test p':>10}{'flip p':>9}"
    ]
    for c in comps:
        m, t, s = c["recognition_mcnemar"], c["energy_paired_t"], c["energy_sign_flip"]
        lines.append(
            f"{c['object']:<10}{c['first']:<15}{c['second']:<15}{c['pairs']:>6}{m['only_first']:>7}"
            f"{m['only_second']:>7}{m['p_value']:>10.3g}{_f(t['mean_difference'], '.3g'):>10}"
            f"{_f(t['p_value'], '.3g'):>10}{_f(s['p_value'], '.3g'):>9}"
        )
    return "\n".join(lines)
