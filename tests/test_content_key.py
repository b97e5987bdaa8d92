"""OCP.content_key (CasADi's binary serialisation): the same problem built in another process
has the same key; changing one number of the problem changes it; an entry stored under a key
is reused, and a damaged one is rebuilt."""

from __future__ import annotations

import subprocess
import sys

import casadi as ca
import numpy as np

from infoctl import function_cache

BUILD = '''
import casadi as ca, numpy as np
from infoctl.ocp import OCP

def problem(bump=0.0, horizon=20, gain=0.1, n_p=3000):
    """An MX problem shaped like the info-energy OCP: a long dense parameter vector, a constant
    matrix embedded in the cost, and a whole-trajectory cost row."""
    x, u = ca.MX.sym("x", 2), ca.MX.sym("u", 1)
    p = ca.MX.sym("p", n_p)
    data = np.random.default_rng(0).standard_normal((40, 2))
    data[7, 1] += bump
    def row(X, U, P):
        d = ca.sum1(ca.exp(-ca.mtimes(ca.DM(data), X) ** 2))
        return 1e-3 * ca.sum1(P[:40] ** 2) * d + ca.sum1(U**2)
    f = ca.vertcat(x[0] + gain * x[1], x[1] + gain * u[0])
    return OCP(x, u, f, row(x, u, p), row(x, ca.MX.zeros(1), p), x0=[1.0, 0.0], horizon=horizon,
               u_min=[-1.0], u_max=[1.0], p=p, p_value=np.zeros(n_p), stage_cost_batch=row)
'''
ns: dict = {}
exec(BUILD, ns)
problem = ns["problem"]


def test_the_key_is_the_same_in_another_process():
    code = BUILD + "\nprint(problem().content_key())\n"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    key = problem().content_key()
    assert len(key) == 64 and out.stdout.strip() == key
    assert problem().content_key() == key  # two copies built in one process


def test_one_changed_number_changes_the_key():
    key = problem().content_key()
    changed = [
        problem(bump=1e-12),  # one entry of the embedded matrix
        problem(gain=0.1 + 1e-12),  # the dynamics
        problem(horizon=21),
        problem(n_p=3001),  # the parameter vector's length
    ]
    keys = [o.content_key() for o in changed]
    assert key not in keys and len(set(keys)) == len(keys)


def test_an_entry_is_reused_and_a_damaged_one_rebuilt(tmp_path, monkeypatch):
    monkeypatch.setenv("INFOCTL_CACHE", str(tmp_path))
    calls: list = []

    def make():
        calls.append(1)
        o = problem()
        x, u = o._sym[:2]
        return ca.Function("g", [x, u], [o._sym[3]])

    key = function_cache.content_hash(problem().content_key(), "g")
    g1 = function_cache.persistent(key, make)
    g2 = function_cache.persistent(key, make)
    assert len(calls) == 1
    np.testing.assert_array_equal(np.asarray(g1([1.0, 2.0], 0.5)), np.asarray(g2([1.0, 2.0], 0.5)))
    (entry,) = (tmp_path / "functions").glob("*.casadi")
    raw = bytearray(entry.read_bytes())
    raw[-10] ^= 1  # one flipped bit in the payload: its SHA-256 no longer matches
    entry.write_bytes(bytes(raw))
    g3 = function_cache.persistent(key, make)
    assert len(calls) == 2
    np.testing.assert_allclose(np.asarray(g3([1.0, 2.0], 0.5)).ravel(), [1.2, 2.05])


def test_function_bytes_round_trip(tmp_path):
    """The bytes are CasADi's binary stream: read back, the Function gives the same values."""
    x = ca.MX.sym("x", 3)
    f = ca.Function("f", [x], [ca.sin(x) * ca.DM([1.0, 2.0, 3.0])])
    data = function_cache.function_bytes(f)
    assert function_cache.function_bytes(f) == data  # deterministic
    path = tmp_path / "f.bin"
    path.write_bytes(data)
    g = ca.FileDeserializer(str(path)).unpack()
    v = [0.1, -0.4, 2.0]
    np.testing.assert_allclose(np.asarray(g(v)).ravel(), np.sin(v) * [1.0, 2.0, 3.0], rtol=1e-15)
