"""infoctl.blas_external: graphs with BLAS-callback products rewritten to compiled external
products, so that they serialise: values and exact derivatives against the callback graph and
finite differences, the cross-process cache (another Python process loads the entry), and the
checks that keep a damaged, missing or stale library or entry from being trusted."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from conftest import random_belief, random_gp

import infoctl
from infoctl import blas, blas_external, function_cache

pytestmark = pytest.mark.skipif(
    function_cache.compiler() is None or blas_external.blas_library_path() is None,
    reason="no C compiler or no OpenBLAS bundled with numpy",
)


def _graph():
    """y = sum(B * (A B)) + sum(A^T B) over A (8, 8), B (8, 5), its gradient in B and the Hessian
    (forward over reverse) in B along a seed: products, transposed products and their
    derivatives through the callbacks."""
    A, B = ca.MX.sym("A", 8, 8), ca.MX.sym("B", 8, 5)
    old = blas.MIN_FLOPS
    blas.MIN_FLOPS = 1
    try:
        y = ca.sum1(ca.sum2(B * blas.mtimes(A, B))) + ca.sum1(ca.sum2(blas.mtimes(A.T, B) ** 2))
        g = ca.gradient(y, B)
        H = ca.jtimes(g, B, ca.DM(np.arange(40.0).reshape(8, 5) / 40))
    finally:
        blas.MIN_FLOPS = old
    return ca.Function("F", [A, B], [y, g, H])


def _data(seed=0):
    rng = np.random.default_rng(seed)
    return rng.standard_normal((8, 8)), rng.standard_normal((8, 5))


def _products(fn: ca.Function) -> dict[str, int]:
    out: dict[str, int] = {}
    for k in range(fn.n_instructions()):
        if fn.instruction_id(k) == ca.OP_CALL:
            c = fn.instruction_MX(k).which_function().class_name()
            out[c] = out.get(c, 0) + 1
    return out


def test_externalized_graph_equals_the_callbacks_and_finite_differences(tmp_path, monkeypatch):
    monkeypatch.setenv("INFOCTL_CACHE", str(tmp_path))
    F = _graph()
    assert _products(F).get("CallbackInternal", 0) >= 4
    E = blas_external.externalize(F)
    assert "CallbackInternal" not in _products(E) and _products(E)["External"] >= 4
    An, Bn = _data()
    ref, got = F(An, Bn), E(An, Bn)
    for r, g in zip(ref, got, strict=True):
        np.testing.assert_allclose(np.asarray(g), np.asarray(r), rtol=1e-13, atol=1e-13)
    # the gradient and the Hessian-vector product against central differences of y and g
    y = lambda B: float(E(An, B)[0])  # noqa: E731
    h = 1e-6
    fd = np.zeros((8, 5))
    for i in range(8):
        for j in range(5):
            d = np.zeros((8, 5))
            d[i, j] = h
            fd[i, j] = (y(Bn + d) - y(Bn - d)) / (2 * h)
    np.testing.assert_allclose(np.asarray(got[1]), fd, rtol=1e-7, atol=1e-7)
    v = np.arange(40.0).reshape(8, 5) / 40
    hv = (np.asarray(E(An, Bn + h * v)[1]) - np.asarray(E(An, Bn - h * v)[1])) / (2 * h)
    np.testing.assert_allclose(np.asarray(got[2]), hv, rtol=1e-6, atol=1e-6)
    # it serialises, and another process loads and evaluates it (the cross-process claim)
    text = E.serialize()
    path = tmp_path / "E.txt"
    path.write_text(text)
    np.save(tmp_path / "A.npy", An)
    np.save(tmp_path / "B.npy", Bn)
    code = (
        "import casadi as ca, numpy as np, sys; d = sys.argv[1]; "
        "F = ca.Function.deserialize(open(d + '/E.txt').read()); "
        "print(repr(float(F(np.load(d + '/A.npy'), np.load(d + '/B.npy'))[0])))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code, str(tmp_path)], capture_output=True, text=True, check=True
    )
    assert float(out.stdout) == pytest.approx(float(ref[0]), rel=1e-13)


def _cached(key, calls):
    def make():
        calls.append(1)
        return blas_external.externalize(_graph())

    return function_cache.persistent(key, make, files=blas_external.libraries)


def test_cache_entry_with_a_library_is_reused_and_a_damaged_library_is_rebuilt(tmp_path, monkeypatch):
    """The entry records its library's SHA-256: a changed, truncated or missing library makes the
    entry (and the library) rebuilt, never loaded."""
    monkeypatch.setenv("INFOCTL_CACHE", str(tmp_path))
    calls: list = []
    key = function_cache.content_hash("blas-external-test")
    An, Bn = _data(1)
    ref = float(_graph()(An, Bn)[0])
    f1 = _cached(key, calls)
    f2 = _cached(key, calls)
    assert len(calls) == 1 and float(f2(An, Bn)[0]) == pytest.approx(ref, rel=1e-13)
    (lib,) = (tmp_path / "functions").glob("blas-*.so")
    assert blas_external.libraries(f1.serialize()) == [lib]
    good = lib.read_bytes()
    for damaged in (good[:-64] + b"\0" * 64, good[: len(good) // 3], None):
        # a new file renamed over it: the loaded library's pages must not change under it
        if damaged is None:
            lib.unlink()
        else:
            tmp = lib.with_suffix(".damaged")
            tmp.write_bytes(damaged)
            os.replace(tmp, lib)
        f3 = _cached(key, calls)
        assert float(f3(An, Bn)[0]) == pytest.approx(ref, rel=1e-13)
        assert lib.read_bytes() == good  # rebuilt: the same compiler gives the same library
    assert len(calls) == 4


def test_stale_entries_are_not_used_after_a_version_or_template_change(tmp_path, monkeypatch):
    """The library key holds the casadi version and the C template's version; the OCP's content
    key the casadi version: a change builds anew."""
    monkeypatch.setenv("INFOCTL_CACHE", str(tmp_path))
    shapes = [(8, 8, 5, False)]
    lib1 = blas_external.library(shapes)
    monkeypatch.setattr(blas_external, "TEMPLATE_VERSION", blas_external.TEMPLATE_VERSION + 1)
    lib2 = blas_external.library(shapes)
    monkeypatch.setattr(ca, "__version__", "0.0-test")
    lib3 = blas_external.library(shapes)
    monkeypatch.setattr(
        blas_external, "blas_library_path", lambda: str(Path(lib1).parent / "other-openblas.so")
    )
    monkeypatch.setattr(blas_external, "_symbols", lambda path: ("cblas_dgemm", "", "", "int"))
    lib4 = blas_external.library(shapes)  # another BLAS (a numpy upgrade): another library
    assert len({lib1, lib2, lib3, lib4}) == 4 and all(p.exists() for p in (lib1, lib2, lib3, lib4))
    k1 = function_cache.content_hash("x")
    monkeypatch.setattr(ca, "__version__", "0.1-test")
    assert function_cache.content_hash("x") != k1


def test_other_python_callbacks_are_neither_rewritten_nor_stored(tmp_path, monkeypatch):
    monkeypatch.setenv("INFOCTL_CACHE", str(tmp_path))

    class Twice(ca.Callback):
        def __init__(self):
            ca.Callback.__init__(self)
            self.construct("twice", {})

        def eval(self, arg):
            return [2 * arg[0]]

    cb = Twice()
    x = ca.MX.sym("x")
    F = ca.Function("G", [x], [cb(x) + 1])
    assert blas_external.externalize(F) is None
    calls: list = []

    def make():
        calls.append(1)
        return F

    for _ in range(2):
        assert (
            float(function_cache.persistent("user-callback", make, files=blas_external.libraries)(3.0)) == 7.0
        )
    assert len(calls) == 2 and not list((tmp_path / "functions").glob("*.casadi"))


def test_info_energy_problem_loads_its_functions_from_the_cache(tmp_path, monkeypatch):
    """An info-energy OCP with BLAS products: a second problem of the same content loads every
    Function from disk (nothing rebuilt), and its derivatives equal those of the callback graph
    built without the cache."""
    monkeypatch.setenv("INFOCTL_CACHE", str(tmp_path))
    monkeypatch.setattr(blas, "MIN_FLOPS", 1)
    gp = random_gp(5)
    mu, Sigma = random_belief(6)

    def problem():
        return infoctl.InfoEnergyProblem(
            gp,
            lambda x, u: ca.vertcat(x[0] + 0.1 * x[1], x[1] + 0.1 * (u[0] - 0.5 * x[0])),
            x0=[-0.5, 0.2],
            horizon=6,
            u_min=[-2.0],
            u_max=[2.0],
            r=0.05,
            info_weight=3.0,
        ).ocp(mu, Sigma)

    us = np.linspace(-1, 1, 6)[:, None]
    monkeypatch.setenv("INFOCTL_FUNCTION_CACHE", "0")
    ref_ocp = problem()
    assert "CallbackInternal" in _products(ref_ocp.derivative_functions()[1])
    xs = ref_ocp.rollout(us)
    ref = ref_ocp.derivatives(xs, us)
    monkeypatch.setenv("INFOCTL_FUNCTION_CACHE", "1")
    problem().derivatives(xs, us)  # builds and stores
    stored = sorted(p.name for p in (tmp_path / "functions").glob("*.casadi"))
    assert stored
    seen = []
    real = function_cache.persistent

    def spy(key, make, enabled=True, files=None, **options):
        def wrapped():
            seen.append(key)
            return make()

        return real(key, wrapped, enabled, files, **options)

    monkeypatch.setattr(infoctl.ocp, "persistent", spy)
    again = problem()
    got = again.derivatives(xs, us)
    assert seen == []  # every Function came from disk
    assert "CallbackInternal" not in _products(again.derivative_functions()[1])
    for name in ("l", "lx", "lu", "lxx", "luu", "lux", "fx", "fu", "hx", "hxx"):
        np.testing.assert_allclose(getattr(got, name), getattr(ref, name), rtol=1e-11, atol=1e-12)
    assert got.h == pytest.approx(ref.h, rel=1e-12)
    assert again.cost(xs, us) == pytest.approx(ref_ocp.cost(xs, us), rel=1e-12)
    assert Path(tmp_path / "functions").is_dir()


def test_thread_setting_reaches_loaded_libraries(tmp_path, monkeypatch):
    """blas.set_threads passes its setting to the product libraries loaded in the process; the
    values do not depend on it."""
    monkeypatch.setenv("INFOCTL_CACHE", str(tmp_path))
    E = blas_external.externalize(_graph())
    An, Bn = _data(2)
    ref = np.asarray(E(An, Bn)[2])
    (lib,) = (tmp_path / "functions").glob("blas-*.so")
    old = blas.THREADS
    try:
        blas.set_threads(2)
        assert str(lib) in Path("/proc/self/maps").read_text()  # loaded, so the hook reached it
        np.testing.assert_allclose(np.asarray(E(An, Bn)[2]), ref, rtol=1e-13, atol=1e-13)
    finally:
        blas.set_threads(old)
