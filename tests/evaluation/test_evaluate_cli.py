"""``infoctl evaluate --out/--resume/--scheduler`` and ``infoctl report`` end to end on a reduced
arm scenario. The reference is an uninterrupted serial run: a run on a process pool killed with
SIGKILL (with its workers) and resumed, a run on a local Dask cluster (scheduler and 2 workers on
127.0.0.1) that loses a worker mid-run, and ``report`` must each write its summary byte for
byte (``--no-timings``)."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from support import ROOT, main, small_text, subprocess_env

# 2 objects x (info r = 0.01, pd-high) x 3 seeds = 12 episodes of about 0.3 s each.
JOBS = ["--objects", "D=1", "D=5", "--controllers", "info", "pd-high", "--r", "0.01", "--trials", "3"]
JOBS += ["--n-max", "2", "--no-timings"]
N_EPISODES = 12


def _env(cache):
    return subprocess_env(
        cache,
        PATH=str(Path(sys.executable).parent) + os.pathsep + os.environ.get("PATH", ""),
        PYTHONPATH=str(ROOT),
    )


def run(args, cache, timeout=300):
    return subprocess.run(
        [sys.executable, "-m", "infoctl.cli", *map(str, args)],
        capture_output=True,
        text=True,
        env=_env(cache),
        timeout=timeout,
    )


def start(args, cache):
    """A run in its own process group (so that SIGKILL takes its pool workers with it)."""
    return subprocess.Popen(
        [sys.executable, "-m", "infoctl.cli", *map(str, args)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=_env(cache),
        start_new_session=True,
    )


def tree_digest(d: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(d.rglob("*")):
        h.update(str(p.relative_to(d)).encode())
        if p.is_file():
            h.update(p.read_bytes())
            h.update(str(p.stat().st_mtime_ns).encode())
    return h.hexdigest()


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    d = tmp_path_factory.mktemp("evalstore")
    cache = d / "cache"
    scen = d / "arm_small.toml"
    scen.write_text(small_text())
    ref = d / "ref"
    r = run(["evaluate", scen, *JOBS, "--out", ref], cache)
    assert r.returncode == 0, r.stderr
    return scen, cache, ref


def _episodes(store: Path) -> list[Path]:
    return sorted((store / "episodes").glob("*.json"))


def test_store_holds_every_episode_once_and_the_summary(setup):
    scen, cache, ref = setup
    files = _episodes(ref)
    assert len(files) == N_EPISODES
    s = json.loads((ref / "summary.json").read_text())
    recs = [json.loads(f.read_text()) for f in files]
    ident = {(e["object"], e["controller"], e["r"], e["seed"]) for e in recs}
    assert len(ident) == N_EPISODES
    assert [e["key"] for e in s["episodes"]] != [] and len(s["episodes"]) == N_EPISODES
    # Rows against the stored records directly.
    for row in s["rows"]:
        es = [
            e for e in recs if e["object"] == row["object"] and row["controller"].startswith(e["controller"])
        ]
        assert row["trials"] == 3 and row["failed"] == 0
        assert row["recognition_rate"] == pytest.approx(np.mean([e["correct"] for e in es]))
        assert row["energy_mean"] == pytest.approx(np.mean([e["energy"]["total"] for e in es]))
        assert len(row["recognition_rate_ci95"]) == 2
    assert "planning_time_s" not in s["episodes"][0] and "interaction_time_s" in s["episodes"][0]
    csv = (ref / "episodes.csv").read_text().splitlines()
    assert len(csv) == N_EPISODES + 1
    for f in ("summary.png", "confusion.png"):
        assert (ref / f).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_kill_9_then_resume_gives_the_same_summary(setup, tmp_path):
    scen, cache, ref = setup
    store = tmp_path / "killed"
    rng = np.random.default_rng(17)
    wait_for = int(rng.integers(1, 5))
    p = start(["evaluate", scen, *JOBS, "--out", store, "--workers", "2"], cache)
    try:
        t0 = time.monotonic()
        while len(_episodes(store)) < wait_for and p.poll() is None and time.monotonic() - t0 < 240:
            time.sleep(0.05)
        time.sleep(float(rng.uniform(0, 0.3)))
        os.killpg(p.pid, signal.SIGKILL)
    finally:
        p.wait(timeout=60)
    held = len(_episodes(store))
    assert 0 < held < N_EPISODES, f"the kill came at {held} of {N_EPISODES} episodes"
    for f in _episodes(store):  # every record that is there is whole
        json.loads(f.read_text())
    r = run(["evaluate", scen, *JOBS, "--out", store, "--resume"], cache)
    assert r.returncode == 0, r.stderr
    assert f"{N_EPISODES} episodes ({held} already in the store)" in r.stderr
    assert [f.name for f in _episodes(store)] == [f.name for f in _episodes(ref)]
    assert (store / "summary.json").read_bytes() == (ref / "summary.json").read_bytes()
    assert not list(store.rglob(".*.tmp"))


def test_report_rebuilds_the_summary_from_the_store(setup, tmp_path, capsys):
    scen, cache, ref = setup
    import shutil

    store = tmp_path / "copy"
    shutil.copytree(ref, store)
    for f in ("summary.json", "episodes.csv", "summary.png", "confusion.png"):
        (store / f).unlink()
    code, out, err = main(["report", store, "--no-timings", "--json", tmp_path / "s.json"], capsys)
    assert code == 0, err
    assert (store / "summary.json").read_bytes() == (ref / "summary.json").read_bytes()
    assert (tmp_path / "s.json").read_bytes() == (ref / "summary.json").read_bytes()
    assert (store / "episodes.csv").read_bytes() == (ref / "episodes.csv").read_bytes()
    assert (store / "confusion.png").exists()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_bad_input_exits_2_and_leaves_the_store_untouched(setup, tmp_path, capsys, monkeypatch):
    scen, cache, ref = setup
    monkeypatch.setenv("INFOCTL_CACHE", str(cache))  # in-process: no interpreter start per case
    import shutil

    store = tmp_path / "store"
    shutil.copytree(ref, store)
    notstore = tmp_path / "notstore"
    notstore.mkdir()
    (notstore / "data.txt").write_text("mine")
    other = tmp_path / "other.toml"
    other.write_text(scen.read_text().replace("eps = 1e-4", "eps = 2e-4"))
    before = tree_digest(store), tree_digest(notstore)
    cases = [
        (["evaluate", scen, *JOBS, "--resume"], "--resume: needs --out"),
        (["evaluate", scen, *JOBS, "--out", notstore, "--resume"], "not a store"),
        (["evaluate", other, *JOBS, "--out", store, "--resume"], "another scenario content"),
        (["evaluate", scen, *JOBS, "--out", store], "--resume"),
        (
            [
                "evaluate",
                scen,
                *JOBS,
                "--out",
                store,
                "--resume",
                "--scheduler",
                f"tcp://127.0.0.1:{_free_port()}",
            ]
            + ["--scheduler-timeout", "1"],
            "--scheduler",
        ),
        (["report", notstore], "not a store"),
    ]
    for args, msg in cases:
        code, out, err = main(args, capsys)
        assert code == 2, (args, err)
        assert err.strip().splitlines()[-1].startswith("error: ") and msg in err, err
    assert (tree_digest(store), tree_digest(notstore)) == before


@pytest.fixture
def cluster(setup, tmp_path):
    """A Dask scheduler and 2 workers on 127.0.0.1, stopped at the end (each by its pid)."""
    pytest.importorskip("distributed")
    scen, cache, ref = setup
    dask = str(Path(sys.executable).parent / "dask")
    sched_file = tmp_path / "scheduler.json"
    env = _env(cache)
    procs = []
    logs = []

    def spawn(args, name):
        log = open(tmp_path / f"{name}.log", "w")  # noqa: SIM115 - closed below
        logs.append(log)
        procs.append(subprocess.Popen([dask, *args], stdout=log, stderr=subprocess.STDOUT, env=env))
        return procs[-1]

    try:
        spawn(
            [
                "scheduler",
                "--host",
                "127.0.0.1",
                "--port",
                "0",
                "--no-dashboard",
                "--scheduler-file",
                sched_file,
            ],
            "scheduler",
        )
        t0 = time.monotonic()
        while not sched_file.exists() and time.monotonic() - t0 < 60:
            time.sleep(0.1)
        address = json.loads(sched_file.read_text())["address"]
        workers = [
            spawn(
                ["worker", address, "--nthreads", "1", "--no-nanny", "--host", "127.0.0.1", "--no-dashboard"],
                f"w{i}",
            )
            for i in range(2)
        ]
        from distributed import Client

        with Client(address, timeout=30) as c:
            c.wait_for_workers(2, timeout=90)
        yield address, workers
    finally:
        for p in reversed(procs):  # workers first (SIGKILL: nothing of theirs to keep), then the scheduler
            if p.poll() is None and p is procs[0]:
                p.terminate()
            elif p.poll() is None:
                p.kill()
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=20)
        for log in logs:
            log.close()


def test_dask_cluster_losing_a_worker_gives_the_local_summary(setup, cluster, tmp_path):
    scen, cache, ref = setup
    address, workers = cluster
    store = tmp_path / "dask"
    p = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "infoctl.cli",
            "evaluate",
            scen,
            *JOBS,
            "--out",
            store,
            "--scheduler",
            address,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=_env(cache),
    )
    try:
        t0 = time.monotonic()
        while len(_episodes(store)) < 2 and p.poll() is None and time.monotonic() - t0 < 240:
            time.sleep(0.05)
        held = len(_episodes(store))
        workers[0].kill()  # a worker lost mid-run: its episode goes to the other worker
        out, err = p.communicate(timeout=300)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 0, err
    assert held < N_EPISODES, "the worker was lost only after the run"
    assert [f.name for f in _episodes(store)] == [f.name for f in _episodes(ref)]
    assert (store / "summary.json").read_bytes() == (ref / "summary.json").read_bytes()


def test_a_failing_episode_is_recorded_with_its_error(setup, monkeypatch):
    scen, cache, ref = setup
    monkeypatch.setenv("INFOCTL_CACHE", str(cache))
    from infoctl.evaluation.episodes import Job, run_job
    from infoctl.scenarios.base import load

    sc = load(scen)
    good = json.loads(_episodes(ref)[0].read_text())
    job = Job(str(scen), good["scenario_hash"], "D=1", "info", "ilqr", float("nan"), 0, 2)
    rec = run_job(job)  # r = nan: the episode raises; the job returns its record
    assert "error" in rec and "r:" in rec["error"] and rec["key"] == job.key
    assert rec["scenario_hash"] == good["scenario_hash"] and sc.names == ["D=1", "D=3", "D=5"]
    other = Job(str(scen), "0" * 16, "D=1", "pd-high", None, None, 0, 2)
    with pytest.raises(RuntimeError, match="not the one the jobs were made from"):
        run_job(other)  # another scenario content is the run's error, not an episode's
