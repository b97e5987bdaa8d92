"""OCP.derivative_functions and OCP.cost_function stored as one cache entry. Reference: the same
Functions built without the cache (``INFOCTL_FUNCTION_CACHE=0``), evaluated at random points;
and the cost against ``OCP.cost`` (the per-stage path)."""

from __future__ import annotations

import numpy as np
from test_content_key import problem


def _evaluate(o, rng):
    T, nx, nu = o.horizon, o.nx, o.nu
    X, U = rng.uniform(-1, 1, (nx, T + 1)), rng.uniform(-1, 1, (nu, T))
    p = rng.uniform(-1, 1, o.np)
    fj, lh, th = o.derivative_functions()
    outs = [*fj(X[:, :T], U, p), *lh(X[:, :T], U, p), *th(X[:, T], p), o.cost_function()(X, U, p)]
    return X, U, p, [np.asarray(v, dtype=float) for v in outs]


def test_one_entry_serves_both_and_matches_the_uncached_build(tmp_path, monkeypatch):
    monkeypatch.setenv("INFOCTL_FUNCTION_CACHE", "0")
    _, _, _, ref = _evaluate(problem(), np.random.default_rng(3))
    monkeypatch.setenv("INFOCTL_FUNCTION_CACHE", "1")
    monkeypatch.setenv("INFOCTL_CACHE", str(tmp_path))
    _evaluate(problem(), np.random.default_rng(3))  # builds and stores
    entries = set((tmp_path / "functions").glob("*.casadi"))
    fresh = problem()  # a copy built apart, as another process builds it
    calls = []
    for name in ("_make_cost_function", "_make_derivative_functions", "_batch_functions"):
        monkeypatch.setattr(fresh, name, lambda name=name: calls.append(name))
    fresh.cost_function()  # the cost alone loads the entry that holds the derivatives too
    X, U, p, got = _evaluate(fresh, np.random.default_rng(3))
    assert calls == [] and set((tmp_path / "functions").glob("*.casadi")) == entries
    for a, b in zip(got, ref, strict=True):
        np.testing.assert_array_equal(a, b)
    o = problem().with_parameters(p)
    np.testing.assert_allclose(float(got[-1][0, 0]), o.cost(X.T, U.T), rtol=1e-13)
