"""The BLAS products of :mod:`infoctl.blas` as compiled external Functions, so that graphs that
use them can be serialised.

A :mod:`infoctl.blas` product is a Python ``casadi.Callback``: CasADi differentiates through it
(its derivatives are again products), but a Function holding one does not deserialise (CasADi
has no deserialiser for ``CallbackInternal``), so the info-energy problems' Functions were
rebuilt in every process. Once a Function is built, nothing differentiates it any more: its
callbacks are only evaluated. :func:`externalize` therefore rewrites a built Function so that
every product ``Y = op(A) B`` is a call of a ``casadi.external`` Function from a small C library
that calls the same OpenBLAS ``dgemm`` that numpy uses (the one bundled with numpy, loaded with
``dlopen`` by its path, so it is one library instance in the process and
:func:`infoctl.blas.limit_threads` applies to it). The library is generated for the set of
product shapes of the Function, compiled with the system C compiler into
``$INFOCTL_CACHE/functions/blas-<key>.so`` (key: the shapes, the BLAS library's path, the
compiler, the casadi version and the source template) and its SHA-256 is checked before it is
loaded. The rewritten Function evaluates exactly the same operations in the same order (the
products by the same BLAS routine), so its values equal the callback graph's to round-off of
the BLAS kernel, and it serialises: CasADi stores an external by its name and library path.

The rewrite (:func:`externalize`) replaces the callback calls level by level with
``casadi.graph_substitute``: the calls whose operands no other callback feeds are replaced
together, which keeps every other node of the graph (no subexpression is duplicated), and the
next level is found in the new graph. Without a compiler, or for a Function with other Python
callbacks, or with callbacks inside a nested Function, the Function is returned unchanged (it
then stays uncached).

Threads: the products run on :data:`infoctl.blas.THREADS` OpenBLAS threads, set for each product
and restored as the callbacks do (:func:`infoctl.blas.set_threads` passes the setting to the
loaded libraries).
"""

from __future__ import annotations

import ctypes
import hashlib
import os
from pathlib import Path

import casadi as ca
import numpy as np

from . import blas
from .function_cache import (
    cache_dir,
    compiler,
    content_hash,
    serialised_contains,
    serialised_decode,
    serialised_encode,
    write_atomic,
)
from .linalg import bundled_openblas

__all__ = [
    "externalize",
    "library",
    "libraries",
    "blas_library_path",
    "blas_identity",
    "set_threads_all",
    "TEMPLATE_VERSION",
]

#: Bumped whenever the generated C changes (part of every library key).
TEMPLATE_VERSION = 1
_PREFIX = "blas_"
_loaded: dict[str, ctypes.CDLL] = {}
_failed: set[str] = set()


def blas_library_path() -> str | None:
    """Path of the OpenBLAS shared library bundled with numpy (the one numpy's ``matmul`` calls),
    or None when numpy is not linked to a bundled OpenBLAS."""
    found = bundled_openblas(("scipy_cblas_dgemm64_", "cblas_dgemm64_", "cblas_dgemm"))
    return None if found is None else found[0]


def blas_identity() -> str:
    """The BLAS library the compiled products load (:func:`blas_library_path`) and numpy's
    version, computed once per process: part of the key of every cache entry that may hold
    external products, so that a numpy upgrade (another bundled OpenBLAS) rebuilds them."""
    if _IDENTITY:
        return _IDENTITY[0]
    _IDENTITY.append(f"{blas_library_path()} numpy {np.__version__}")
    return _IDENTITY[0]


_IDENTITY: list[str] = []


def _symbols(path: str) -> tuple[str, str, str, str]:
    """(dgemm, get_threads, set_threads, integer type) of the OpenBLAS at ``path``."""
    lib = ctypes.CDLL(path)
    for gemm, pre, suf, itype in (
        ("scipy_cblas_dgemm64_", "scipy_openblas", "64_", "int64_t"),
        ("cblas_dgemm64_", "openblas", "64_", "int64_t"),
        ("cblas_dgemm", "openblas", "", "int"),
    ):
        if hasattr(lib, gemm):
            get, put = f"{pre}_get_num_threads{suf}", f"{pre}_set_num_threads{suf}"
            if not (hasattr(lib, get) and hasattr(lib, put)):
                get = put = ""
            return gemm, get, put, itype
    raise OSError(f"{path}: no cblas_dgemm")


def _name(shape: tuple[int, int, int, bool]) -> str:
    ra, ca_, n, trans = shape
    return f"{_PREFIX}{'t' if trans else 'n'}_{ra}x{ca_}x{n}"


def _source(shapes, blas_path: str) -> str:
    gemm, get, put, itype = _symbols(blas_path)
    head = f"""/* infoctl.blas_external: Y = op(A) B by OpenBLAS dgemm (generated, template {TEMPLATE_VERSION}) */
#include <stdint.h>
#include <string.h>
#include <dlfcn.h>
typedef long long int casadi_int;
typedef {itype} blasint;
typedef void (*gemm_t)(int, int, int, blasint, blasint, blasint, double, const double*, blasint,
                       const double*, blasint, double, double*, blasint);
typedef int (*get_t)(void);
typedef void (*put_t)(int);
static gemm_t gemm = 0;
static get_t get_threads = 0;
static put_t put_threads = 0;
static int threads = 1; /* 0: leave OpenBLAS's setting */
void infoctl_blas_set_threads(int n) {{ threads = n; }}
static int load(void) {{
  void* h;
  if (gemm) return 0;
  h = dlopen("{blas_path}", RTLD_NOW | RTLD_LOCAL);
  if (!h) return 1;
  get_threads = (get_t) dlsym(h, "{get}");
  put_threads = (put_t) dlsym(h, "{put}");
  gemm = (gemm_t) dlsym(h, "{gemm}");
  return gemm ? 0 : 1;
}}
static int product(const double* a, const double* b, double* y, int trans, blasint ra, blasint ca,
                   blasint n) {{
  blasint m = trans ? ca : ra, k = trans ? ra : ca;
  int old = 0;
  if (!y) return 0;
  if (!a || !b) {{ memset(y, 0, sizeof(double) * (size_t) (m * n)); return 0; }}
  if (load()) return 1;
  if (threads > 0 && get_threads && put_threads) {{
    old = get_threads();
    if (old != threads) put_threads(threads);
  }}
  /* column-major (CasADi's layout): 102 = CblasColMajor, 111/112 = NoTrans/Trans */
  gemm(102, trans ? 112 : 111, 111, m, n, k, 1.0, a, ra, b, k, 0.0, y, m);
  if (threads > 0 && get_threads && put_threads && old != threads) put_threads(old);
  return 0;
}}
"""
    body = [head]
    for shape in shapes:
        ra, ca_, n, trans = shape
        m, k = (ca_, ra) if trans else (ra, ca_)
        nm = _name(shape)
        body.append(
            f"""static const casadi_int {nm}_s[3][3] = {{{{{ra}, {ca_}, 1}}, {{{k}, {n}, 1}}, {{{m}, {n}, 1}}}};
casadi_int {nm}_n_in(void) {{ return 2; }}
casadi_int {nm}_n_out(void) {{ return 1; }}
const casadi_int* {nm}_sparsity_in(casadi_int i) {{ return i >= 0 && i < 2 ? {nm}_s[i] : 0; }}
const casadi_int* {nm}_sparsity_out(casadi_int i) {{ return i == 0 ? {nm}_s[2] : 0; }}
int {nm}_work(casadi_int* sz_arg, casadi_int* sz_res, casadi_int* sz_iw, casadi_int* sz_w) {{
  *sz_arg = 2; *sz_res = 1; *sz_iw = 0; *sz_w = 0; return 0;
}}
int {nm}(const double** arg, double** res, casadi_int* iw, double* w, int mem) {{
  return product(arg[0], arg[1], res[0], {int(trans)}, {ra}, {ca_}, {n});
}}
"""
        )
    return "\n".join(body)


def _file_sha(path: Path) -> str:
    try:
        return hashlib.sha256(path.read_bytes()).hexdigest()
    except OSError:
        return ""


def library(shapes) -> Path | None:
    """The compiled product library for ``shapes`` ((ra, ca, n, trans) tuples), built into the
    cache directory once; None without a compiler or a bundled OpenBLAS, or when compiling
    fails. An existing library is used only when its SHA-256 matches the one stored with it."""
    shapes = sorted(set(shapes))
    blas_path = blas_library_path()
    cc = compiler()
    if blas_path is None or cc is None:
        return None
    key = content_hash("blas_external", TEMPLATE_VERSION, shapes, blas_path, cc)[:40]
    lib = cache_dir() / f"blas-{key}.so"
    sig = lib.with_suffix(".sha256")
    if lib.exists() and sig.exists() and _file_sha(lib) == sig.read_text().strip():
        return lib
    if key in _failed:
        return None
    import subprocess  # only to compile (a process with every library cached never does)
    import tempfile

    try:
        with tempfile.TemporaryDirectory() as tmp:
            src = Path(tmp, "blas.c")
            src.write_text(_source(shapes, blas_path))
            out = Path(tmp, "blas.so")
            r = subprocess.run(
                [cc, "-O2", "-fPIC", "-shared", str(src), "-o", str(out), "-ldl"],
                capture_output=True,
                text=True,
            )
            if r.returncode != 0:
                _failed.add(key)
                return None
            data = out.read_bytes()
        write_atomic(lib, data)
        write_atomic(sig, hashlib.sha256(data).hexdigest().encode())
    except OSError:
        _failed.add(key)
        return None
    return lib


def _sync_threads(path: Path) -> None:
    """Pass :data:`infoctl.blas.THREADS` to the library at ``path`` (0: leave OpenBLAS alone)."""
    lib = _loaded.get(str(path))
    if lib is None:
        lib = _loaded[str(path)] = ctypes.CDLL(str(path))
    lib.infoctl_blas_set_threads(ctypes.c_int(0 if blas.THREADS is None else int(blas.THREADS)))


def set_threads_all() -> None:
    """Pass the current :data:`infoctl.blas.THREADS` to every product library loaded in this
    process (those CasADi loaded from a cache entry are found in ``/proc/self/maps``)."""
    paths = set(_loaded)
    try:
        prefix = f"{cache_dir()}{os.sep}{_PREFIX[:-1]}-"
        with open("/proc/self/maps") as fh:
            for line in fh:
                i = line.find(prefix)
                if i >= 0 and line.rstrip().endswith(".so"):
                    paths.add(line[i:].rstrip())
    except OSError:
        pass
    for path in paths:
        _sync_threads(Path(path))


blas.THREAD_HOOKS.append(set_threads_all)


def _is_product(fn: ca.Function) -> bool:
    return fn.class_name() == "CallbackInternal" and fn.name().startswith(_PREFIX)


def _callback_calls(fn: ca.Function):
    """(level-0 product calls, any other callback or nested Function holding one?) of ``fn``.

    Level 0: product calls none of whose operands depends on another product call."""
    taint: dict[int, bool] = {}
    ready, other = [], False
    nested: dict[str, bool] = {}
    for k in range(fn.n_instructions()):
        op = fn.instruction_id(k)
        ins = [i for i in fn.instruction_input(k) if i >= 0]
        tainted = any(taint.get(i, False) for i in ins)
        if op == ca.OP_CALL:
            node = fn.instruction_MX(k)
            f = node.which_function()
            if _is_product(f):
                if not tainted:
                    ready.append(node)
                tainted = True
            elif f.class_name() == "CallbackInternal":
                other = True
            elif not f.is_a("External") and not f.is_a("SXFunction"):
                if f.name() not in nested:
                    nested[f.name()] = _holds_callback(f)
                other = other or nested[f.name()]
        for o in fn.instruction_output(k):
            if o >= 0:
                taint[o] = tainted
    return ready, other


def _holds_callback(fn: ca.Function) -> bool:
    """Whether a nested Function (an MX Function, a map, ...) calls a Python callback."""
    try:
        return serialised_contains(fn.serialize(), b"CallbackInternal")
    except RuntimeError:
        return True


def _externalize_one(fn: ca.Function, lib: Path) -> ca.Function | None:
    if fn.is_a("SXFunction") or fn.is_a("External"):
        return fn
    if not fn.is_a("MXFunction"):
        return fn if not _holds_callback(fn) else None
    ins = fn.mx_in()
    outs = fn.call(ins, True, False)
    exts: dict[str, ca.Function] = {}
    changed = False
    while True:
        g = ca.Function("externalize", ins, outs, {"allow_free": True})
        ready, other = _callback_calls(g)
        if other:
            return None
        if not ready:
            break
        new = []
        for node in ready:
            nm = _name(_shape(node))
            if nm not in exts:
                exts[nm] = ca.external(nm, str(lib))
            new.append(exts[nm](node.dep(0), node.dep(1)))
        outs = ca.graph_substitute(outs, [n.get_output(0) for n in ready], new)
        changed = True
    if not changed:
        return fn
    return ca.Function(fn.name(), ins, outs, fn.name_in(), fn.name_out())


def _product_shapes(fn: ca.Function) -> set[tuple[int, int, int, bool]]:
    """The (ra, ca, n, trans) of every product call in ``fn``'s own graph (any level)."""
    shapes = set()
    for k in range(fn.n_instructions()):
        if fn.instruction_id(k) == ca.OP_CALL:
            node = fn.instruction_MX(k)
            if _is_product(node.which_function()):
                shapes.add(_shape(node))
    return shapes


def _shape(node) -> tuple[int, int, int, bool]:
    return (
        node.dep(0).size1(),
        node.dep(0).size2(),
        node.dep(1).size2(),
        node.which_function().name()[5] == "t",
    )


def externalize(value):
    """``value`` (a Function or a tuple of them) with every :mod:`infoctl.blas` product call
    replaced by the compiled external product (see the module docstring); None when that is not
    possible (no compiler, other Python callbacks, callbacks inside nested Functions). A value
    without callbacks is returned as it is."""
    single = isinstance(value, ca.Function)
    fns = [value] if single else list(value)
    if not all(isinstance(f, ca.Function) for f in fns):
        return None
    shapes: set = set()
    for f in fns:
        if f.is_a("MXFunction"):
            shapes |= _product_shapes(f)
    if not shapes:
        return value if not any(_holds_callback(f) for f in fns if not f.is_a("SXFunction")) else None
    lib = library(shapes)  # one library for every product these Functions use
    if lib is None:
        return None
    _sync_threads(lib)
    out = []
    for f in fns:
        g = _externalize_one(f, lib)
        if g is None:
            return None
        out.append(g)
    return out[0] if single else tuple(out)


def libraries(data) -> list[Path]:
    """The product libraries a serialised Function (or tuple of them; str or bytes, as
    :func:`infoctl.function_cache.persistent` passes it) loads: the paths CasADi stores with
    each external. The cache checks their SHA-256 before it trusts an entry that refers to
    them."""
    text = data.decode("ascii", "replace") if isinstance(data, bytes) else data
    if text[:1] in ("F", "T"):  # the kind letter of a cache payload
        text = text[1:]
    needle = serialised_encode(f"{cache_dir()}{os.sep}{_PREFIX[:-1]}-".encode())
    found = set()
    i = text.find(needle)
    while i >= 0:
        if i % 2 == 0:  # byte-aligned
            tail = serialised_decode(text[i : i + 2 * 1024])
            end = tail.find(b".so")
            if end > 0:
                found.add(Path(tail[: end + 3].decode("utf-8", "replace")))
        i = text.find(needle, i + 1)
    return sorted(found)
