"""Where the episodes run: in this process, a local process pool, or a Dask distributed cluster.

Each runner calls ``on_done(job, record)`` in this process as each episode finishes (in the
order they finish), so the caller can store it at once; ``on_start(job)`` when one starts where
the runner can tell. Every worker process sets its BLAS threads with
:func:`infoctl.blas.limit_threads` (the local pool as its initializer; Dask workers, started by
``dask worker`` outside infoctl, in :func:`~infoctl.evaluation.episodes.run_job`'s first call). Dask reruns the task of a worker that is lost mid-episode on another worker
(up to the scheduler's ``allowed-failures``); an episode whose task still cannot finish (or
whose local pool worker died) is not recorded but returned as lost, so ``--resume`` runs it again.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

from .episodes import Job, run_job

__all__ = ["run_serial", "run_pool", "run_dask", "connect", "ClusterUnavailable"]

OnDone = Callable[[Job, dict], None]


class ClusterUnavailable(ValueError):
    """The scheduler cannot be reached, or the cluster extra is not installed."""


def run_serial(jobs: Sequence[Job], on_done: OnDone, on_start=None) -> list[tuple[Job, str]]:
    for j in jobs:
        if on_start:
            on_start(j)
        on_done(j, run_job(j))
    return []


def run_pool(jobs: Sequence[Job], workers: int, on_done: OnDone, on_start=None) -> list[tuple[Job, str]]:
    """A spawn process pool of ``workers`` processes; the jobs whose worker failed (with why)."""
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    from ..blas import limit_threads

    ctx = mp.get_context("spawn")
    lost = []
    with ProcessPoolExecutor(workers, mp_context=ctx, initializer=limit_threads) as ex:
        pending = {}
        todo = list(jobs)
        # Keep exactly `workers` episodes submitted, so "running" is what runs.
        while todo or pending:
            while todo and len(pending) < workers:
                j = todo.pop(0)
                pending[ex.submit(run_job, j)] = j
                if on_start:
                    on_start(j)
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for f in done:
                j = pending.pop(f)
                try:
                    rec = f.result()
                except BrokenProcessPool as e:  # a worker died: nothing more runs in this pool
                    lost += [(k, f"BrokenProcessPool: {e}") for k in [j, *pending.values(), *todo]]
                    return lost
                except Exception as e:  # noqa: BLE001 - outside the episode (run_job records those)
                    lost.append((j, f"{type(e).__name__}: {e}"))
                    continue
                on_done(j, rec)
    return lost


def connect(address: str, timeout: float = 10.0):
    """A ``distributed.Client`` of the scheduler at ``address``; ClusterUnavailable if it cannot."""
    try:
        from distributed import Client
    except ImportError:
        raise ClusterUnavailable(
            '--scheduler: needs Dask distributed, the cluster extra: pip install -e ".[cluster]"'
        ) from None
    try:
        return Client(address, timeout=timeout)
    except (OSError, TimeoutError, ValueError) as e:
        raise ClusterUnavailable(
            f"--scheduler: {address}: cannot connect ({type(e).__name__}: {e})"
        ) from None


def run_dask(jobs: Sequence[Job], client, on_done: OnDone, on_start=None) -> list[tuple[Job, str]]:
    """Every job as one task on the cluster of ``client``; the jobs whose task failed (with why)."""
    from distributed import as_completed

    futures = {}
    for j in jobs:
        futures[client.submit(run_job, j, key=f"infoctl-episode-{j.key}", pure=False, retries=0)] = j
    lost = []
    for f in as_completed(list(futures)):
        j = futures[f]
        try:
            rec = f.result()
        except Exception as e:  # noqa: BLE001 - a task the cluster could not finish is not an episode
            lost.append((j, f"{type(e).__name__}: {e}"))
            continue
        finally:
            f.release()
        on_done(j, rec)
    return lost
