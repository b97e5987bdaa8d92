"""Native libraries of large cache entries built off the critical path (the default
``function_cache.native_mode()``): the process that misses one serves CasADi's deserialised
entry and schedules a detached child for its exit. References: the deserialised Functions
(``INFOCTL_COMPILE=0``) and the plan of the process that scheduled the build, bit for bit; a
library that is damaged, cut short or not yet announced by its manifest is never loaded. Every
child a test starts is waited for by that test."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
from conftest import small_gp
from test_native_entries import assert_same_plan, native_manifests, plan_small_problem

from infoctl import function_cache

# -O0: a quicker compile (no contraction either: the same rounding as -O2 here), in the child too
FLAGS = ("-O0", "-ffp-contract=off", "-fPIC", "-shared")
CHILD = function_cache.CHILD.replace(
    "    from infoctl.function_cache import build_native\n",
    f"    import infoctl.function_cache as fc\n    fc.NATIVE_FLAGS = {FLAGS!r}\n"
    "    from infoctl.function_cache import build_native\n",
)
assert CHILD != function_cache.CHILD


@pytest.fixture
def background(tmp_path, monkeypatch):
    """A fresh cache, the background mode (``INFOCTL_NATIVE=1``), the test problem's derivative
    entry (0.36 MB) counted as large; nothing scheduled is left for pytest's exit."""
    monkeypatch.setenv("INFOCTL_CACHE", str(tmp_path))
    monkeypatch.setenv("INFOCTL_NATIVE", "1")
    monkeypatch.setattr(function_cache, "NATIVE_MIN_BYTES", 300_000)
    monkeypatch.setattr(function_cache, "NATIVE_FLAGS", FLAGS)
    monkeypatch.setattr(function_cache, "CHILD", CHILD)
    monkeypatch.setattr(function_cache, "_pending", [])
    children = []
    yield tmp_path, children
    for c in children:
        c.wait(timeout=600)


def _start(children):
    new = function_cache.start_native_builds()
    children.extend(new)
    return new


def test_the_modes(monkeypatch):
    for value, mode in (("1", "background"), ("0", "off"), (None, "off"), ("sync", "sync")):
        if value is None:
            monkeypatch.delenv("INFOCTL_NATIVE", raising=False)
        else:
            monkeypatch.setenv("INFOCTL_NATIVE", value)
        assert function_cache.native_mode() == mode
        monkeypatch.setenv("INFOCTL_COMPILE", "0")
        assert function_cache.native_mode() == "off"
        monkeypatch.delenv("INFOCTL_COMPILE")
    monkeypatch.setenv("INFOCTL_NATIVE", "yes")
    with pytest.raises(ValueError, match="INFOCTL_NATIVE: expected one of 0, 1, sync, got 'yes'"):
        function_cache.native_mode()


def test_the_detached_child_builds_a_library_equal_to_the_deserialised_entry(background, capsys):
    cache, children = background
    gp = small_gp(4)
    ocp, cold = plan_small_problem(gp)
    # served by CasADi's deserialisation in this process; the build waits for the exit
    assert not ocp.derivative_functions()[0].is_a("External")
    assert native_manifests(cache) == [] and len(function_cache._pending) == 1
    (child,) = _start(children)
    assert function_cache._pending == []
    # detached: its own session, no inherited pipes (a caller reading this process's output
    # does not wait for the build)
    assert os.getsid(child.pid) != os.getsid(0)
    for fd in (0, 1, 2):
        assert os.readlink(f"/proc/{child.pid}/fd/{fd}") == os.devnull
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"pid {child.pid}" in err and "INFOCTL_NATIVE=0" in err
    assert child.wait(timeout=600) == 0
    (man,) = native_manifests(cache)
    meta = json.loads(man.read_text())
    assert meta["names"] == ["fjac_map", "lhess_batch_xu", "thess", "J"]
    assert meta["sha256"] == function_cache._file_sha(man.with_suffix(".so"))
    ocp2, warm = plan_small_problem(gp)
    assert ocp2.derivative_functions()[0].is_a("External")
    assert_same_plan(warm, cold)
    assert function_cache._pending == []  # present: nothing scheduled again
    with pytest.MonkeyPatch.context() as m:
        m.setenv("INFOCTL_COMPILE", "0")  # CasADi's deserialised entry
        vm_ocp, vm = plan_small_problem(gp)
    assert not vm_ocp.derivative_functions()[0].is_a("External")
    assert_same_plan(vm, cold)
    X, U = np.linspace(-1, 1, 12).reshape(2, 6), np.linspace(0.5, -0.5, 6).reshape(1, 6)
    for f, g in zip(ocp2.derivative_functions(), vm_ocp.derivative_functions(), strict=True):
        a = (X, U, ocp2.p_value) if f.n_in() == 3 else (X[:, 0], ocp2.p_value)
        for r, s in zip(f.call(list(a)), g.call(list(a)), strict=True):
            np.testing.assert_array_equal(np.array(r), np.array(s))
    assert function_cache.build_native(meta["key"]) == "present"


def test_a_held_lock_means_no_second_builder(background):
    cache, children = background
    plan_small_problem(small_gp(4))
    (key,) = function_cache._pending
    lock = function_cache._try_lock(function_cache._native_side(key, ".lock"))
    assert lock is not None
    try:
        assert function_cache.build_native(key) == "busy"
        assert _start(children) == []  # another process builds it: no child
    finally:
        lock.close()
    assert native_manifests(cache) == []
    assert function_cache.build_native(key) == "built"  # in this process: what the child runs
    assert len(native_manifests(cache)) == 1


def test_a_failed_build_leaves_a_marker_and_the_entry_serves_silently(background, monkeypatch, capsys):
    cache, children = background
    gp = small_gp(4)
    _, a = plan_small_problem(gp)
    (key,) = function_cache._pending
    function_cache._pending.clear()
    monkeypatch.setattr(function_cache, "NATIVE_FLAGS", ("-fPIC", "-shared", "--no-such-flag"))
    why = function_cache.build_native(key)
    assert why.startswith("failed: ") and "no-such-flag" in why
    assert function_cache._native_side(key, ".failed").read_text() == why[len("failed: ") :]
    assert native_manifests(cache) == [] and not function_cache._native_paths(key)[0].exists()
    capsys.readouterr()
    ocp, b = plan_small_problem(gp)  # not scheduled again, no notice, the deserialised entry
    assert function_cache._pending == [] and _start(children) == []
    assert not ocp.derivative_functions()[0].is_a("External")
    assert capsys.readouterr().err == ""
    assert_same_plan(a, b)


def test_a_partial_or_corrupt_library_is_never_loaded(background, monkeypatch):
    cache, _ = background
    gp = small_gp(4)
    _, cold = plan_small_problem(gp)
    (key,) = function_cache._pending
    function_cache._pending.clear()
    assert function_cache.build_native(key) == "built"
    lib, man = function_cache._native_paths(key)
    data, text = lib.read_bytes(), man.read_text()

    def put(path, content):
        path.unlink(missing_ok=True)  # a new file: this process has the library mapped
        if content is not None:
            (path.write_bytes if isinstance(content, bytes) else path.write_text)(content)

    damages = {
        "cut short": lambda: put(lib, data[: len(data) // 2]),  # a copy interrupted half-way
        "no manifest": lambda: put(man, None),  # a writer stopped between library and manifest
        "no library": lambda: put(lib, None),
        "manifest cut short": lambda: put(man, text[:-5]),
    }
    for damage, apply in damages.items():
        apply()
        ocp, again = plan_small_problem(gp)
        assert not ocp.derivative_functions()[0].is_a("External"), damage  # the deserialised entry
        assert_same_plan(again, cold)
        assert function_cache._pending == [key], damage  # and a rebuild scheduled
        function_cache._pending.clear()
        put(lib, data)
        put(man, text)
    # a library that does not load: the builder's own check leaves its manifest unwritten
    put(man, None)
    with monkeypatch.context() as m:
        m.setattr(function_cache, "_build_library", lambda *a, **k: (b"not a shared library", ""))
        assert function_cache.build_native(key).startswith("failed: ")
    assert not man.exists()
    function_cache._native_side(key, ".failed").unlink()
    put(lib, data)
    put(man, text)
    ocp, fixed = plan_small_problem(gp)  # restored: loaded
    assert ocp.derivative_functions()[0].is_a("External")
    assert_same_plan(fixed, cold)


def test_a_child_that_cannot_work_leaves_the_marker(background, monkeypatch):
    cache, children = background
    plan_small_problem(small_gp(4))
    (key,) = function_cache._pending
    monkeypatch.setattr(
        function_cache, "CHILD", CHILD.replace("from infoctl.function_cache", "from no_such_module")
    )
    (child,) = _start(children)
    assert child.wait(timeout=600) != 0
    assert "ModuleNotFoundError" in function_cache._native_side(key, ".failed").read_text()
    plan_small_problem(small_gp(4))
    assert function_cache._pending == [] and native_manifests(cache) == []  # not scheduled again
