"""Large cache entries compiled to a native library (``function_cache.persistent(...,
native=True)``). References: the same Functions deserialised by CasADi (``INFOCTL_COMPILE=0``)
and built in the process, bit for bit, on values and on a whole iLQR plan; a damaged or stale
library is rebuilt, never loaded; without a compiler or when compiling fails the deserialised
entry serves, with one notice."""

from __future__ import annotations

import json

import casadi as ca
import numpy as np
import pytest
from conftest import small_gp

import infoctl
from infoctl import function_cache


def _dyn(x, u, pd):
    return ca.vertcat(x[0] + 0.1 * x[1], x[1] + 0.1 * (u[0] - pd[0] * x[0]))


def plan_small_problem(gp):
    prob = infoctl.InfoEnergyProblem(
        gp, _dyn, x0=[-0.5, 0.2], horizon=6, u_min=[-2.0], u_max=[2.0], r=0.05, rho=2.0, n_dyn=1
    )
    ocp = prob.ocp(np.array([0.1]), np.array([[0.2]]), 0, p_dyn=[0.3])
    return ocp, infoctl.solve_ilqr(ocp, u_init=np.full((6, 1), 0.3))


def native_manifests(tmp_path):
    return sorted((tmp_path / "functions").glob("native-*.json"))


def _native_cache(tmp_path, monkeypatch, min_bytes: int):
    monkeypatch.setenv("INFOCTL_CACHE", str(tmp_path))
    monkeypatch.setenv("INFOCTL_NATIVE", "sync")
    monkeypatch.setattr(function_cache, "NATIVE_MIN_BYTES", min_bytes)
    # -O0: a quicker compile for the tests (no contraction either: the same rounding as -O2 here)
    monkeypatch.setattr(function_cache, "NATIVE_FLAGS", ("-O0", "-ffp-contract=off", "-fPIC", "-shared"))
    return tmp_path


@pytest.fixture
def every_entry_native(tmp_path, monkeypatch):
    """A fresh cache in which every entry counts as large (the test problems' are small)."""
    return _native_cache(tmp_path, monkeypatch, 0)


@pytest.fixture
def problem_native(tmp_path, monkeypatch):
    """A fresh cache in which the test problem's derivative entry (0.36 MB) counts as large, and
    its smaller entries (rollout, trajectory cost) do not: one compile per cold plan."""
    return _native_cache(tmp_path, monkeypatch, 300_000)


def assert_same_plan(a, b):
    for name in ("x", "u", "K"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert a.cost == b.cost and a.iterations == b.iterations


def test_a_native_entry_plans_as_the_deserialised_one_bit_for_bit(every_entry_native, monkeypatch):
    gp = small_gp(4)
    _, cold = plan_small_problem(gp)  # builds, stores and compiles
    natives = native_manifests(every_entry_native)
    assert natives
    # the whole problem is one library (fjac, lhess, thess, J); the entries built inside its
    # make() stay CasADi's
    names = [json.loads(m.read_text())["names"] for m in natives]
    assert ["fjac_map", "lhess_batch_xu", "thess", "J"] in names
    assert not any("lbatch_xu" in n for n in names)
    calls = []
    deserialize = function_cache._deserialize
    monkeypatch.setattr(function_cache, "_deserialize", lambda p: calls.append(1) or deserialize(p))
    ocp, warm = plan_small_problem(gp)
    assert ocp.derivative_functions()[0].is_a("External")
    assert_same_plan(warm, cold)
    monkeypatch.setenv("INFOCTL_COMPILE", "0")  # CasADi's deserialised entries
    vm_ocp, vm = plan_small_problem(gp)
    assert not vm_ocp.derivative_functions()[0].is_a("External")
    assert_same_plan(vm, cold)
    assert calls  # the reference did deserialise
    # and the Functions' values at another point
    X, U = np.linspace(-1, 1, 12).reshape(2, 6), np.linspace(0.5, -0.5, 6).reshape(1, 6)
    for f, g in zip(ocp.derivative_functions(), vm_ocp.derivative_functions(), strict=True):
        a = (X, U, ocp.p_value) if f.n_in() == 3 else (X[:, 0], ocp.p_value)
        for r, s in zip(f.call(list(a)), g.call(list(a)), strict=True):
            np.testing.assert_array_equal(np.array(r), np.array(s))


@pytest.mark.parametrize("damage", ["library", "manifest", "linked library changed", "other key"])
def test_a_damaged_or_stale_library_is_rebuilt(problem_native, damage):
    gp = small_gp(4)
    _, cold = plan_small_problem(gp)
    (man,) = native_manifests(problem_native)
    lib = man.with_suffix(".so")
    meta = json.loads(man.read_text())
    if damage == "library":
        b = bytearray(lib.read_bytes())
        b[len(b) // 2] ^= 0xFF
        lib.unlink()  # a new file: this process has the library mapped
        lib.write_bytes(bytes(b))
    elif damage == "manifest":
        man.write_text(man.read_text()[:-5])
    elif damage == "linked library changed":
        meta["files"].append([str(problem_native / "gone.so"), "0" * 64])
        man.write_text(json.dumps(meta))
    else:
        meta["key"] = "0" * 64
        man.write_text(json.dumps(meta))
    ocp, again = plan_small_problem(gp)
    assert_same_plan(again, cold)
    assert ocp.derivative_functions()[0].is_a("External")  # rebuilt and loaded
    fresh = json.loads(man.read_text())
    assert fresh["sha256"] == function_cache._file_sha(lib)
    assert fresh["key"] != "0" * 64


def test_no_compiler_or_a_failed_compile_keeps_the_deserialised_entry(problem_native, monkeypatch, capsys):
    gp = small_gp(4)
    monkeypatch.setattr(function_cache, "_notified", set())
    with monkeypatch.context() as m:
        m.setattr(function_cache, "compiler", lambda: None)
        ocp, a = plan_small_problem(gp)
        plan_small_problem(gp)
    assert not ocp.derivative_functions()[0].is_a("External")
    assert native_manifests(problem_native) == []
    assert capsys.readouterr().err.count("no C compiler found") == 1
    monkeypatch.setattr(function_cache, "NATIVE_FLAGS", ("-fPIC", "-shared", "--no-such-flag"))
    ocp, b = plan_small_problem(gp)
    assert not ocp.derivative_functions()[0].is_a("External")
    assert "compiling fjac_map failed" in capsys.readouterr().err
    assert_same_plan(a, b)


def test_small_entries_are_not_compiled(tmp_path, monkeypatch):
    monkeypatch.setenv("INFOCTL_CACHE", str(tmp_path))
    monkeypatch.setenv("INFOCTL_NATIVE", "sync")
    plan_small_problem(small_gp(4))
    assert native_manifests(tmp_path) == []


def test_by_default_no_library_is_built_in_the_process(tmp_path, monkeypatch):
    # every entry large enough, INFOCTL_NATIVE not set (or 0): CasADi's deserialised entries
    # serve and nothing is left to a child at exit; INFOCTL_NATIVE=1: the build is left to a
    # child at exit (tests/test_native_background.py)
    monkeypatch.setattr(function_cache, "NATIVE_MIN_BYTES", 0)
    monkeypatch.setattr(function_cache, "_pending", [])
    for i, value in enumerate((None, "0")):
        monkeypatch.setenv("INFOCTL_CACHE", str(tmp_path / str(i)))
        if value is None:
            monkeypatch.delenv("INFOCTL_NATIVE", raising=False)
        else:
            monkeypatch.setenv("INFOCTL_NATIVE", value)
        ocp, _ = plan_small_problem(small_gp(4))
        assert native_manifests(tmp_path / str(i)) == [] and function_cache._pending == []
        assert not ocp.derivative_functions()[0].is_a("External")
    monkeypatch.setenv("INFOCTL_NATIVE", "1")
    monkeypatch.setenv("INFOCTL_CACHE", str(tmp_path / "background"))
    plan_small_problem(small_gp(4))
    assert native_manifests(tmp_path / "background") == []
    assert function_cache._pending  # the problem's entry and the rollout's
    function_cache._pending.clear()  # (no child at pytest's exit)
