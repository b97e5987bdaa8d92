"""Kill an evaluation with SIGKILL at random moments, resume it, and compare with an uninterrupted run.

    python scripts/kill_resume.py --scenario models/arm.toml --kills 3 --seed 0 --out results/kill_resume

Runs ``infoctl evaluate ... --out REF`` to the end (the reference), then on a second store: start
the same evaluation, SIGKILL its process group (the run and its pool workers) at a moment drawn
uniformly in [0, --max-delay] s (default: the reference's wall time), and ``--resume`` it, killed
again, --kills times; a last
``--resume`` completes it. After every kill each stored record must parse (no half-written
record). At the end the store must hold exactly the reference's episodes (no duplicate, none
missing) and its ``summary.json`` (``--no-timings``) must equal the reference's byte for byte.
Prints and writes (``--json``) what it measured; exit status 1 if any check fails.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np


def episodes(store: Path) -> list[str]:
    d = store / "episodes"
    return sorted(f.name for f in d.glob("*.json")) if d.is_dir() else []


def evaluate(args: list[str]) -> list[str]:
    return [sys.executable, "-m", "infoctl.cli", "evaluate", *args]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="models/arm.toml")
    p.add_argument("--out", default="results/kill_resume", help="directory of the two stores")
    p.add_argument("--kills", type=int, default=3)
    p.add_argument("--seed", type=int, default=0, help="seed of the kill moments")
    p.add_argument(
        "--max-delay",
        type=float,
        help="latest kill moment after a start (s; default: the reference's wall time)",
    )
    p.add_argument("--workers", type=int, default=2)
    p.add_argument(
        "--jobs",
        default="--objects D=1 D=5 --controllers info pd-high --r 0.01 --trials 2 --n-max 3",
        help="the evaluate options that choose the episodes",
    )
    p.add_argument("--json", help="write the measurements as JSON")
    a = p.parse_args(argv)
    out = Path(a.out)
    ref, store = out / "reference", out / "killed"
    for d in (ref, store):
        if d.exists():
            shutil.rmtree(d)
    common = [a.scenario, *a.jobs.split(), "--no-timings", "--workers", str(a.workers)]
    t0 = time.perf_counter()
    r = subprocess.run(evaluate([*common, "--out", str(ref)]), capture_output=True, text=True)
    t_ref = time.perf_counter() - t0
    if r.returncode != 0:
        print(r.stderr, file=sys.stderr)
        return 1
    n = len(episodes(ref))
    print(f"reference: {n} episodes in {t_ref:.1f} s")
    rng = np.random.default_rng(a.seed)
    trials = []
    ok = True
    for k in range(a.kills):
        delay = float(rng.uniform(0.0, t_ref if a.max_delay is None else a.max_delay))
        before = len(episodes(store))
        proc = subprocess.Popen(
            evaluate([*common, "--out", str(store), "--resume"]),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,
        )
        time.sleep(delay)
        finished = proc.poll() is not None
        if not finished:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        held = episodes(store)
        whole = True
        for f in held:
            try:
                json.loads((store / "episodes" / f).read_text())
            except ValueError:
                whole = False
        temporaries = [str(f.relative_to(store)) for f in store.rglob(".*.tmp")] if store.exists() else []
        trial = {
            "kill": k + 1,
            "moment_s": round(delay, 2),
            "killed": not finished,
            "episodes_before": before,
            "episodes_after": len(held),
            "records_whole": whole,
            "temporaries_left": temporaries,
        }
        trials.append(trial)
        ok &= whole
        print(
            f"kill {k + 1}: at {delay:.1f} s{'' if not finished else ' (the run had already ended)'}; "
            f"episodes {before} -> {len(held)}; every record whole: {whole}; temporaries left: {len(temporaries)}"
        )
    t0 = time.perf_counter()
    r = subprocess.run(evaluate([*common, "--out", str(store), "--resume"]), capture_output=True, text=True)
    t_last = time.perf_counter() - t0
    if r.returncode != 0:
        print(r.stderr, file=sys.stderr)
        return 1
    same_set = episodes(store) == episodes(ref)
    same_summary = (store / "summary.json").read_bytes() == (ref / "summary.json").read_bytes()
    recs = [json.loads((store / "episodes" / f).read_text()) for f in episodes(store)]
    ident = [(e["object"], e["controller"], e["r"], e["seed"]) for e in recs]
    no_dup = len(ident) == len(set(ident)) == n
    ok &= same_set and same_summary and no_dup
    print(
        f"final --resume: {t_last:.1f} s; episodes {len(recs)} of {n}, the reference's set: {same_set}, "
        f"no duplicate: {no_dup}; summary.json byte-identical: {same_summary}"
    )
    res = {
        "scenario": a.scenario,
        "jobs": a.jobs,
        "workers": a.workers,
        "seed": a.seed,
        "episodes": n,
        "reference_s": round(t_ref, 1),
        "final_resume_s": round(t_last, 1),
        "kills": trials,
        "same_episode_set": same_set,
        "no_duplicate": no_dup,
        "summary_identical": same_summary,
    }
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(res, indent=1))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
