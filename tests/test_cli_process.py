"""The ``infoctl`` program's process. Its start: one OpenBLAS thread asked for before numpy
loads (a user's setting kept; more threads can still be set). Its exit (``cli.run``): exit
handlers run, output is flushed, the exit status is main's, and the interpreter's teardown is
skipped only when no other thread runs. Reference: what a plain ``sys.exit(main())`` process
does with the same handlers and objects (the handler's line, the complete JSON, the status),
and OpenBLAS's own thread count, observed from outside the process."""

from __future__ import annotations

import json
import subprocess
import sys

from support import ROOT, subprocess_env

# the program as ``python -m infoctl.cli`` runs it, with an exit handler and an object whose
# finalizer prints at the interpreter's teardown; THREAD=1 leaves a non-daemon thread running
CODE = """
import atexit, os, runpy, sys, threading
atexit.register(print, "exit handler ran")
class Teardown:
    def __del__(self):
        os.write(1, b"teardown ran\\n")
kept = Teardown()
done = threading.Event()
if os.environ.get("THREAD") == "1":  # running until the program has decided how to exit
    threading.Thread(target=done.wait, args=(60,)).start()
sys.argv = ["infoctl", *sys.argv[1:]]
try:
    runpy.run_module("infoctl.cli", run_name="__main__")
finally:
    done.set()
"""


def _program(args, cache, cwd, **extra):
    env = subprocess_env(cache, home=cwd, PYTHONPATH=str(ROOT), **extra)
    return subprocess.run(
        [sys.executable, "-c", CODE, *map(str, args)], capture_output=True, text=True, env=env, cwd=cwd
    )


def test_a_plan_writes_all_of_its_output_and_runs_the_exit_handlers(env, tmp_path):
    path, cache, sc = env
    r = _program(["plan", path, "--json", "-"], cache, tmp_path)
    assert r.returncode == 0, r.stderr
    body, sep, rest = r.stdout.partition("exit handler ran\n")
    assert sep and rest == ""  # the handler ran, after the output, and no teardown followed
    out = json.loads(body)
    assert len(out["u"]) == sc.horizon and out["status"] == "converged"


def test_bad_input_keeps_its_status_and_a_running_thread_keeps_the_usual_exit(env, tmp_path):
    _, cache, _ = env
    missing = tmp_path / "missing.toml"
    r = _program(["plan", missing], cache, tmp_path)
    assert r.returncode == 2 and r.stderr.startswith("error: ") and str(missing) in r.stderr
    assert r.stdout == "exit handler ran\n"  # no teardown: the objects are not freed one by one
    r = _program(["plan", missing], cache, tmp_path, THREAD="1")
    assert r.returncode == 2 and r.stderr.startswith("error: ")
    assert r.stdout == "exit handler ran\nteardown ran\n"  # the interpreter's own exit


THREADS = """
import os, sys
import infoctl.cli  # as the program starts: before numpy
from infoctl.blas import _openblas_threads
get, put = _openblas_threads("numpy")
print(os.environ.get("OPENBLAS_NUM_THREADS"), get(), len(os.listdir("/proc/self/task")))
put(2)
print(get())
"""


def test_the_program_starts_numpy_with_one_openblas_thread_and_keeps_a_users_setting(tmp_path):
    env = subprocess_env(tmp_path, PYTHONPATH=str(ROOT))
    r = subprocess.run([sys.executable, "-c", THREADS], capture_output=True, text=True, env=env, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    # one thread, no pool started (the process runs one task), and two can still be asked for
    assert r.stdout.split() == ["1", "1", "1", "2"]
    r = subprocess.run(
        [sys.executable, "-c", THREADS],
        capture_output=True,
        text=True,
        env=env | {"OPENBLAS_NUM_THREADS": "2"},
        cwd=tmp_path,
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.split()[:2] == ["2", "2"]
