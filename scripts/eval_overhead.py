"""What the episode store and a Dask cluster cost against the episodes themselves, in one run.

    python scripts/eval_overhead.py --scenario models/arm.toml --out results/eval_overhead

1. ``infoctl evaluate ... --workers 2 --out LOCAL``: wall time on the local process pool.
2. A local cluster (``dask scheduler`` and 2 ``dask worker`` processes on 127.0.0.1, started and
   stopped here): ``infoctl evaluate ... --scheduler ADDRESS --out DASK``: wall time.
3. The local pool again (the ratio is against the mean of both local runs: the load drifts).
   The three summaries (``--no-timings``) must be byte-identical.
4. The store's cost: every record of LOCAL written again through ``EpisodeStore.write`` (fsync
   and rename included) into a fresh store, timed, against the episodes' own time (the sum of
   their ``episode_time_s``).
Prints and writes (``--json``) the measurements.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def timed(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        sys.exit(f"failed: {' '.join(cmd)}\n{r.stderr}")
    return time.perf_counter() - t0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="models/arm.toml")
    p.add_argument("--out", default="results/eval_overhead")
    p.add_argument(
        "--jobs", default="--objects D=1 D=5 --controllers info pd-high --r 0.01 --trials 2 --n-max 3"
    )
    p.add_argument("--json")
    a = p.parse_args(argv)
    from infoctl.evaluation.store import EpisodeStore

    out = Path(a.out)
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    base = [sys.executable, "-m", "infoctl.cli", "evaluate", a.scenario, *a.jobs.split(), "--no-timings"]
    t_local = [timed([*base, "--workers", "2", "--out", str(out / "local")])]
    print(f"local pool, 2 workers: {t_local[0]:.1f} s")

    dask = str(Path(sys.executable).parent / "dask")
    sched_file = out / "scheduler.json"
    procs = []
    try:
        procs.append(
            subprocess.Popen(
                [dask, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard"]
                + ["--scheduler-file", str(sched_file)],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
        )
        t0 = time.monotonic()
        while not sched_file.exists() and time.monotonic() - t0 < 60:
            time.sleep(0.1)
        address = json.loads(sched_file.read_text())["address"]
        for _ in range(2):
            procs.append(
                subprocess.Popen(
                    [dask, "worker", address, "--nthreads", "1", "--no-nanny", "--host", "127.0.0.1"]
                    + ["--no-dashboard"],
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.DEVNULL,
                )
            )
        from distributed import Client

        with Client(address, timeout=30) as c:
            c.wait_for_workers(2, timeout=120)
        t_dask = timed([*base, "--scheduler", address, "--out", str(out / "dask")])
        print(f"Dask, 1 scheduler + 2 workers: {t_dask:.1f} s")
    finally:
        for pr in procs[1:]:  # the workers: nothing of theirs to keep
            pr.kill()
        procs[0].terminate()
        for pr in procs:
            pr.wait(timeout=60)
    # The local pool again after the cluster: the machine's load drifts, so the ratio is against
    # the mean of the runs before and after.
    t_local.append(timed([*base, "--workers", "2", "--out", str(out / "local2")]))
    print(f"local pool again: {t_local[1]:.1f} s")
    t_mean = sum(t_local) / 2
    print(f"Dask / local pool (mean of both): {t_dask / t_mean:.3f}")
    ref = (out / "local" / "summary.json").read_bytes()
    same = all((out / k / "summary.json").read_bytes() == ref for k in ("dask", "local2"))
    print(f"summaries byte-identical: {same}")

    src = EpisodeStore.open(out / "local")
    recs = src.records()
    episode_s = {
        k: sum(r["episode_time_s"] for r in EpisodeStore.open(out / k).records()) for k in ("local", "dask")
    }
    with tempfile.TemporaryDirectory(dir=out) as d:
        dst = EpisodeStore.create(Path(d) / "s", src.header)
        t0 = time.perf_counter()
        for r in recs:
            dst.write(r)
        t_write = time.perf_counter() - t0
    print(
        f"store: {len(recs)} records written in {t_write * 1e3:.1f} ms ({t_write / len(recs) * 1e3:.2f} ms each), "
        f"{t_write / episode_s['local']:.2e} of the episodes' {episode_s['local']:.1f} s"
    )
    res = {
        "scenario": a.scenario,
        "jobs": a.jobs,
        "episodes": len(recs),
        "local_pool_2_workers_s": [round(t, 2) for t in t_local],
        "dask_2_workers_s": round(t_dask, 2),
        "dask_over_local": round(t_dask / t_mean, 4),
        "episode_time_sum_s": {k: round(v, 2) for k, v in episode_s.items()},
        "store_write_s": t_write,
        "store_write_fraction_of_episode_time": t_write / episode_s["local"],
        "summaries_identical": same,
    }
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=1))
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
