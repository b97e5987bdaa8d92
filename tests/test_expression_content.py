"""The info-energy OCP's content key from its inputs (problem.expression_content). Reference: the
key from CasADi's serialisation of the expressions themselves (an OCP built from the same
expressions without ``content``): over a set of changed inputs, two problems get the same key
only when their serialised expressions are the same; the same problem gets the same key in
another process; a changed source module changes it."""

from __future__ import annotations

import subprocess
import sys

import casadi as ca
import numpy as np
import pytest
from conftest import small_gp

import infoctl
from infoctl import blas, content
from infoctl.inference.gp import GaussianProcess
from infoctl.ocp import OCP


def _dyn(a=0.1):
    return lambda x, u, pd: ca.vertcat(x[0] + a * x[1], x[1] + 0.1 * (u[0] - pd[0] * x[0]))


def _problem(gp=None, dyn=None, **kw):
    args = dict(x0=[-0.5, 0.2], horizon=6, u_min=[-2.0], u_max=[2.0], r=0.05, rho=2.0, n_dyn=1)
    return infoctl.InfoEnergyProblem(small_gp(1) if gp is None else gp, dyn or _dyn(), **(args | kw))


def _serialised_key(prob) -> str:
    """The content key CasADi's serialisation of the same expressions gives."""
    x, u, p, f, lc, tc = prob.template.symbols
    o = prob.template
    plain = OCP(
        x, u, f, lc, tc, x0=o.x0, horizon=o.horizon, p=p, p_value=o.p_value, stage_cost_batch=prob.cost_row
    )
    return plain.content_key()


def _bumped_gp(name):
    gp = small_gp(1)
    a = {k: getattr(gp, k).copy() for k in ("X", "Theta", "Y", "lengthscales", "signal_std", "noise_std")}
    a[name].flat[3 % a[name].size] += 1e-9
    return GaussianProcess(**a)


def test_one_key_only_for_the_same_expressions():
    variants = {
        "base": _problem(),
        "same again": _problem(),
        "x0": _problem(x0=[0.3, 0.1]),  # not in any expression
        "r": _problem(r=0.5),  # a parameter
        "rho": _problem(rho=3.0),  # a parameter
        "u bounds": _problem(u_min=[-1.0], u_max=[1.0]),  # inputs of the Functions, not expressions
        **{
            f"gp {k}": _problem(_bumped_gp(k))
            for k in ("X", "Theta", "Y", "lengthscales", "signal_std", "noise_std")
        },
        "dynamics": _problem(dyn=_dyn(0.1 + 1e-12)),
        "horizon": _problem(horizon=7),
        "info_weight": _problem(info_weight=10.0 + 1e-9),
        "barrier_hi": _problem(barrier_hi=[2.0, np.inf]),
        "barrier_lo": _problem(barrier_lo=[-np.inf, -2.0]),
        "barrier_weight": _problem(barrier_hi=[2.0, np.inf], barrier_weight=1.5),
        "barrier_slope": _problem(barrier_hi=[2.0, np.inf], barrier_slope=11.0),
    }
    given = {k: v.template.content_key() for k, v in variants.items()}
    serial = {k: _serialised_key(v) for k, v in variants.items()}
    names = list(variants)
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            if given[a] == given[b]:  # never one key for two different sets of expressions
                assert serial[a] == serial[b], (a, b)
    # the inputs no expression holds share the key (their problems reuse the entries) ...
    assert {given[k] for k in ("base", "same again", "x0", "r", "rho", "u bounds")} == {given["base"]}
    # ... and every other change gives a key of its own (Y and the noise enter only through
    # p, so their serialised expressions are the base's: a rebuild, never a stale entry)
    others = [k for k in names if k not in ("base", "same again", "x0", "r", "rho", "u bounds")]
    assert len({given[k] for k in others} | {given["base"]}) == len(others) + 1


def test_native_products_change_the_key():
    key = _problem().template.content_key()
    with blas.native():
        native = _problem()
    assert native.template.content_key() != key  # (this small GP's products are native anyway)


def test_the_key_is_the_same_in_another_process():
    code = (
        "import sys; sys.path.insert(0, 'tests')\n"
        "from test_expression_content import _problem\n"
        "print(_problem().template.content_key())\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == _problem().template.content_key()


def test_a_changed_source_changes_the_key(monkeypatch):
    import infoctl.problem as problem_module

    key = _problem().template.content_key()
    monkeypatch.setattr(problem_module, "SOURCES", (*problem_module.SOURCES[1:],))  # problem.py left out
    assert _problem().template.content_key() != key
    content._source_digest.cache_clear()


def test_content_must_be_bytes():
    x, u = ca.SX.sym("x"), ca.SX.sym("u")
    with pytest.raises(TypeError, match="content: expected bytes"):
        OCP(x, u, x + u, u**2, x**2, x0=[0.0], horizon=3, content="text")
