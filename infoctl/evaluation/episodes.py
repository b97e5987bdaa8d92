"""One evaluation episode as a job: what identifies it, and running it where it lands.

A :class:`Job` is an (object, controller, solver, r, seed) of one scenario content; its key (the
store's record name) is the content hash of those and of the scenario's content hash
(:func:`scenario_hash`: the validated configuration with ``n_max`` as the run uses it).
:func:`run_job` runs a job in any process (the local pool's workers, Dask workers): it loads
the scenario once per process, checks that the file it finds has the content the job was made
from, and returns the episode's record, :func:`infoctl.recognition.episode_json` with the
calibration of the final belief and the interaction time. An episode that raises or ends with
a belief that is not finite returns a record with ``error`` instead; the run goes on.
"""

from __future__ import annotations

import copy
import time
import traceback
from dataclasses import asdict, dataclass

import numpy as np

from ..config import content_hash
from .statistics import nees, region95

__all__ = [
    "Job",
    "ScenarioMismatch",
    "effective_config",
    "scenario_hash",
    "make_jobs",
    "run_job",
    "controller_label",
    "interaction_time_s",
]


class ScenarioMismatch(RuntimeError):
    """A worker found another scenario content at the job's path than the job was made from."""


@dataclass(frozen=True)
class Job:
    scenario: str
    scenario_hash: str
    object: str
    controller: str
    solver: str | None
    r: float | None
    seed: int
    n_max: int

    @property
    def key(self) -> str:
        """The record's name in the store: hash of the scenario content hash and the episode."""
        d = asdict(self)
        del d["scenario"], d["n_max"]  # the path is where, not what; n_max is in the content hash
        return content_hash(d)

    def describe(self) -> str:
        r = "" if self.r is None else f" r={self.r:g}"
        return f"{self.object} {self.controller}{r} seed {self.seed}"


def effective_config(sc, n_max: int | None = None) -> dict:
    """The scenario's validated configuration with the run's ``belief.n_max``."""
    cfg = copy.deepcopy(sc.resolved())
    if n_max is not None:
        cfg["belief"]["n_max"] = int(n_max)
    return cfg


def scenario_hash(sc, n_max: int | None = None) -> str:
    """Content hash of the scenario as an evaluation runs it (:func:`effective_config`)."""
    return content_hash(effective_config(sc, n_max))


def make_jobs(sc, objects, controllers, r_values, seeds, solver: str, n_max: int | None) -> list[Job]:
    """Every (object, controller, r, seed), in that nesting order; r and solver only for the
    planned controllers (``recognition.PLANNED``)."""
    from ..recognition import PLANNED

    n = int(sc.config["belief"]["n_max"] if n_max is None else n_max)
    h = scenario_hash(sc, n)
    out = []
    for obj in objects:
        for ctl in controllers:
            for r in [float(v) for v in r_values] if ctl in PLANNED else [None]:
                for seed in seeds:
                    out.append(
                        Job(str(sc.path), h, obj, ctl, solver if ctl in PLANNED else None, r, int(seed), n)
                    )
    return out


def controller_label(rec: dict) -> str:
    """``<controller> r=<r>`` for a planned controller, the controller's name otherwise."""
    return rec["controller"] if rec["r"] is None else f"{rec['controller']} r={rec['r']:g}"


def interaction_time_s(rec: dict, horizon: int, dt: float) -> float:
    """Simulated seconds of motion until the stop. The episode record's own
    ``interaction_time_s`` when it has one; else (every controller here executes whole
    horizons) updates x T x dt."""
    v = rec.get("interaction_time_s")
    return float(rec["updates"] * horizon * dt) if v is None else float(v)


_SCENARIOS: dict[str, object] = {}
_THREADS_SET = [False]


def _limit_threads_once() -> None:
    # A Dask worker is started by `dask worker`, not by infoctl: set its BLAS threads as the
    # command line and the local pool do, once per process.
    if not _THREADS_SET[0]:
        from ..blas import limit_threads

        limit_threads()
        _THREADS_SET[0] = True


def _scenario(job: Job):
    sc = _SCENARIOS.get(job.scenario)
    if sc is None:
        from ..scenarios.base import load

        sc = _SCENARIOS[job.scenario] = load(job.scenario)
    h = scenario_hash(sc, job.n_max)
    if h != job.scenario_hash:
        raise ScenarioMismatch(
            f"{job.scenario}: the scenario content here (hash {h}) is not the one the jobs were made "
            f"from ({job.scenario_hash}); give every worker the same scenario files"
        )
    return sc


def _finite(rec: dict) -> str | None:
    b = rec["belief"][-1]
    if not (np.all(np.isfinite(b["mean"])) and np.all(np.isfinite(b["cov"]))):
        return "the final belief is not finite"
    if not np.isfinite(rec["energy"]["total"]):
        return "the energy is not finite"
    return None


def run_job(job: Job) -> dict:
    """Run one episode; its record (with ``error`` when the episode failed)."""
    from ..recognition import episode_json, run_episode

    _limit_threads_once()
    sc = _scenario(job)  # a wrong scenario is the run's error, not the episode's
    t0 = time.perf_counter()
    ident = {
        "object": job.object,
        "controller": job.controller,
        "solver": job.solver,
        "r": job.r,
        "seed": job.seed,
    }
    try:
        ep = run_episode(
            sc, job.object, job.controller, job.solver or "ilqr", job.r, job.seed, n_max=job.n_max
        )
        rec = episode_json(ep, sc)
        bad = _finite(rec)
        if bad is not None:
            rec = ident | {"error": bad, "stop_reason": ep.stop_reason}
        else:
            theta = np.asarray(sc.thetas[sc.object_index(job.object)], float)
            b = rec["belief"][-1]
            e2 = nees(b["mean"], b["cov"], theta)
            rec["theta_true"] = theta.tolist()
            rec["nees"] = e2
            rec["in_region95"] = bool(e2 <= region95(theta.size))
            rec["interaction_time_s"] = interaction_time_s(rec, sc.horizon, sc.dt)
    except Exception as e:  # noqa: BLE001 - a failed episode is recorded and the run goes on
        rec = ident | {"error": f"{type(e).__name__}: {e}", "traceback": traceback.format_exc(limit=8)}
    rec["key"] = job.key
    rec["scenario_hash"] = job.scenario_hash
    rec["episode_time_s"] = time.perf_counter() - t0
    return rec
