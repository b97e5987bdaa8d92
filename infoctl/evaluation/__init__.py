"""Evaluation at scale: every object x controller x seed, stored episode by episode.

- :mod:`~infoctl.evaluation.episodes`: a job (object, controller, solver, r, seed of one
  scenario content) and running it in any process;
- :mod:`~infoctl.evaluation.store`: the directory of atomic per-episode records that a kill
  cannot corrupt and ``--resume`` completes;
- :mod:`~infoctl.evaluation.runners`: this process, a local process pool, a Dask cluster;
- :mod:`~infoctl.evaluation.statistics`: Wilson and Student-t intervals, McNemar's exact test,
  paired tests, NEES;
- :mod:`~infoctl.evaluation.report`: the summary, the per-episode table, the text tables;
- :mod:`~infoctl.evaluation.progress`: the progress bar;
- :mod:`~infoctl.evaluation.run`: a run of ``infoctl evaluate`` put together.
"""

from __future__ import annotations

import importlib

__all__ = [
    "EpisodeStore",
    "StoreError",
    "Job",
    "make_jobs",
    "run_job",
    "summary",
    "wilson_interval",
    "mean_interval",
    "mcnemar_exact",
    "paired_t_test",
    "sign_flip_test",
    "nees",
]

_WHERE = {
    "EpisodeStore": "store",
    "StoreError": "store",
    "Job": "episodes",
    "make_jobs": "episodes",
    "run_job": "episodes",
    "summary": "report",
    "wilson_interval": "statistics",
    "mean_interval": "statistics",
    "mcnemar_exact": "statistics",
    "paired_t_test": "statistics",
    "sign_flip_test": "statistics",
    "nees": "statistics",
}


def __getattr__(name):
    # The report imports the recognition loop (casadi); load each module on first use.
    if name in _WHERE:
        return getattr(importlib.import_module(f".{_WHERE[name]}", __name__), name)
    raise AttributeError(name)
