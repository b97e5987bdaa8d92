"""An evaluation run: check the store, run the missing episodes, store each as it finishes, and
write the summary (JSON), the per-episode table (CSV, Parquet), the summary figure and the
confusion matrices.

Everything that can refuse the run (a store that is not a store, a store of another scenario
content, an existing store without ``--resume``, an unreachable scheduler) is checked before the
store is created or written.
"""

from __future__ import annotations

from pathlib import Path

from .episodes import Job, effective_config, scenario_hash
from .progress import Progress
from .report import episode_table, summary
from .store import EpisodeStore, StoreError

__all__ = ["store_header", "check_store", "run_episodes", "write_outputs", "STORE_FILES"]

#: What a store directory holds beside its records (rewritten by every run and by ``report``).
STORE_FILES = {
    "json": "summary.json",
    "csv": "episodes.csv",
    "plot": "summary.png",
    "confusion": "confusion.png",
}


def store_header(sc, n_max: int | None) -> dict:
    """The header of a store of this scenario content: hash, provenance, objects, thetas, T, dt."""
    from ..recognition import provenance

    n = int(sc.config["belief"]["n_max"] if n_max is None else n_max)
    prov = provenance(sc)
    prov["config"] = effective_config(sc, n)
    return {
        "scenario_hash": scenario_hash(sc, n),
        "provenance": prov,
        "objects": list(sc.names),
        "thetas": [list(map(float, t)) for t in sc.thetas],
        "horizon": int(sc.horizon),
        "dt": float(sc.dt),
    }


def check_store(out, resume: bool) -> EpisodeStore | None:
    """The existing store at ``out`` to resume, or None when a new one is to be made there;
    StoreError (nothing touched) when neither is allowed. The caller checks the store's scenario
    content (:meth:`EpisodeStore.check_scenario`) once the scenario is loaded."""
    if not EpisodeStore.exists(out):
        return None  # missing or empty: a new store (also for --resume: nothing to resume yet)
    p = Path(out)
    if p.is_dir() and not (p / "store.json").exists():
        raise StoreError(f"{p}: not a store (no store.json) and not empty; give a new directory to --out")
    store = EpisodeStore.open(p)
    if not resume:
        raise StoreError(
            f"{p}: is a store already; add --resume to run its missing episodes, or give another --out"
        )
    return store


def run_episodes(jobs: list[Job], store: EpisodeStore | None, workers: int = 1, client=None, progress=None):
    """Run the jobs the store does not hold yet; (the records of this run, the jobs the cluster
    lost with why). Each record is stored the moment it arrives."""
    from .runners import run_dask, run_pool, run_serial

    have = store.keys() if store is not None else set()
    todo, seen = [], set()
    for j in jobs:
        if j.key not in seen:
            seen.add(j.key)
            if j.key not in have:
                todo.append(j)
    prog = progress if progress is not None else Progress(len(seen), len(seen) - len(todo))
    new = []
    slots = [0]  # on a cluster: its worker threads (the cluster does not say when a task starts)

    def on_start(j):
        prog.started(j.describe())

    def on_done(j, rec):
        if store is not None:
            store.write(rec)
        new.append(rec)
        failed = "error" in rec
        outcome = (
            rec["error"]
            if failed
            else f"recognised {rec['recognized']} ({'correct' if rec['correct'] else 'wrong'})"
        )
        if slots[0]:
            prog.running = min(slots[0], len(todo) - len(new)) + 1  # finished() takes this one off
        prog.finished(j.describe(), outcome, failed)

    lost = []
    if not todo:
        pass
    elif client is not None:
        slots[0] = sum(w.get("nthreads", 1) for w in client.scheduler_info()["workers"].values())
        prog.running = min(len(todo), slots[0])
        lost = run_dask(todo, client, on_done)
    elif workers <= 1:
        lost = run_serial(todo, on_done, on_start)
    else:
        lost = run_pool(todo, workers, on_done, on_start)
    prog.close()
    return new, lost


def write_outputs(header: dict, records: list[dict], files: dict, timings: bool = True, strip=None) -> dict:
    """Write the summary and its files; ``files``: json, csv, plot, confusion paths (None: skip);
    ``timings=False`` (``--no-timings``): the JSON through ``strip`` and the table without its
    wall-clock columns. The summary (unfiltered)."""
    from ..results import write_json
    from .report import write_table

    s = summary(header, records)
    if files.get("json"):
        write_json(s if timings or strip is None else strip(s), files["json"])
    if files.get("csv"):
        write_table(episode_table(header, records, timings=timings), files["csv"])
    if files.get("plot") or files.get("confusion"):
        from .. import plots  # matplotlib: only when a figure is asked for

        if files.get("plot"):
            plots.evaluate_plot(s["rows"], files["plot"])
        if files.get("confusion") and s["confusion"]:
            plots.confusion_plot(s["confusion"], files["confusion"])
    return s
