"""infoctl.parameter_cache: the prior's parameter vector cached across processes. Reference: the
vector computed directly (``InfoEnergyProblem.parameters``), bit for bit; every input it is
computed from changes the key; a damaged entry is recomputed, never trusted; only the prior is
stored."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import casadi as ca
import numpy as np
import pytest
from conftest import small_gp

import infoctl
from infoctl import content, parameter_cache
from infoctl.inference.belief import GaussianBelief
from infoctl.inference.gp import GaussianProcess


def _dyn(x, u, pd):
    return ca.vertcat(x[0] + 0.1 * x[1], x[1] + 0.1 * (u[0] - pd[0] * x[0]))


def _problem(gp, **kw):
    args = dict(x0=[-0.5, 0.2], horizon=6, u_min=[-2.0], u_max=[2.0], r=0.05, rho=2.0, n_dyn=1)
    return infoctl.InfoEnergyProblem(gp, _dyn, **(args | kw))


MU, SIGMA = np.array([0.1]), np.array([[0.2]])
PD = np.array([0.3])


def _files(tmp_path):
    d = tmp_path / "parameters"
    return sorted(d.iterdir()) if d.exists() else []


def test_a_stored_vector_is_the_computed_one_and_is_reused(tmp_path, monkeypatch):
    monkeypatch.setenv("INFOCTL_CACHE", str(tmp_path))
    prob = _problem(small_gp(1))
    direct = prob.parameters(MU, SIGMA, 0, 0.05, PD)
    first = parameter_cache.prior_parameters(prob, MU, SIGMA, 0, 0.05, PD)
    assert len(_files(tmp_path)) == 1
    np.testing.assert_array_equal(first, direct)
    calls = []
    monkeypatch.setattr(prob, "parameters", lambda *a: calls.append(a))
    again = parameter_cache.prior_parameters(prob, MU, SIGMA, 0, 0.05, PD)
    assert calls == []  # read, not computed
    np.testing.assert_array_equal(again, direct)


def test_the_key_is_the_same_in_another_process():
    code = (
        "import sys; sys.path.insert(0, 'tests'); import numpy as np\n"
        "from test_parameter_cache import _problem, small_gp, MU, SIGMA, PD\n"
        "from infoctl.parameter_cache import parameters_key\n"
        "print(parameters_key(_problem(small_gp(1)), MU, SIGMA, 0, 0.05, PD))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == parameter_cache.parameters_key(_problem(small_gp(1)), MU, SIGMA, 0, 0.05, PD)


def test_every_input_changes_the_key():
    gp = small_gp(1)
    prob = _problem(gp)
    key = parameter_cache.parameters_key(prob, MU, SIGMA, 0, 0.05, PD)

    def bumped(name):
        a = {k: getattr(gp, k).copy() for k in ("X", "Theta", "Y", "lengthscales", "signal_std", "noise_std")}
        a[name].flat[3 % a[name].size] += 1e-12
        return _problem(GaussianProcess(**a))

    keys = [parameter_cache.parameters_key(bumped(k), MU, SIGMA, 0, 0.05, PD) for k in ("X", "Theta", "Y")]
    keys += [
        parameter_cache.parameters_key(bumped(k), MU, SIGMA, 0, 0.05, PD)
        for k in ("lengthscales", "signal_std", "noise_std")
    ]
    keys += [
        parameter_cache.parameters_key(prob, MU + 1e-15, SIGMA, 0, 0.05, PD),
        parameter_cache.parameters_key(prob, MU, SIGMA * (1 + 1e-15), 0, 0.05, PD),
        parameter_cache.parameters_key(prob, MU, SIGMA, 1, 0.05, PD),
        parameter_cache.parameters_key(prob, MU, SIGMA, 0, 0.05 + 1e-15, PD),
        parameter_cache.parameters_key(prob, MU, SIGMA, 0, 0.05, PD + 1e-15),
        parameter_cache.parameters_key(_problem(gp, rho=2.0 + 1e-12), MU, SIGMA, 0, 0.05, PD),
        parameter_cache.parameters_key(_problem(gp, rho_decay=1e-9), MU, SIGMA, 0, 0.05, PD),
    ]
    assert key not in keys and len(set(keys)) == len(keys)


def test_a_changed_source_module_changes_the_key(tmp_path, monkeypatch):
    prob = _problem(small_gp(1))
    key = parameter_cache.parameters_key(prob, MU, SIGMA, 0, 0.05, PD)
    src = tmp_path / "module.py"
    src.write_text("x = 1\n")
    monkeypatch.setattr(parameter_cache, "SOURCES", (*parameter_cache.SOURCES, str(src)))
    k1 = parameter_cache.parameters_key(prob, MU, SIGMA, 0, 0.05, PD)
    src.write_text("x = 2\n")
    content._source_digest.cache_clear()  # read once per process: a new process reads it again
    k2 = parameter_cache.parameters_key(prob, MU, SIGMA, 0, 0.05, PD)
    assert len({key, k1, k2}) == 3


@pytest.mark.parametrize("damage", ["flip", "truncate", "empty", "nan"])
def test_a_damaged_entry_is_recomputed_and_replaced(tmp_path, monkeypatch, damage):
    monkeypatch.setenv("INFOCTL_CACHE", str(tmp_path))
    prob = _problem(small_gp(1))
    direct = prob.parameters(MU, SIGMA, 0, 0.05, PD)
    parameter_cache.prior_parameters(prob, MU, SIGMA, 0, 0.05, PD)
    (path,) = _files(tmp_path)
    raw = bytearray(path.read_bytes())
    if damage == "flip":
        raw[-5] ^= 0x10
    elif damage == "truncate":
        raw = raw[:-8]
    elif damage == "empty":
        raw = bytearray()
    else:  # a NaN written with a matching checksum: not a vector the problem computes
        import hashlib

        head = len(b"infoctl-parameters 1\n")
        body = bytearray(raw[head + 65 :])
        body[:8] = np.array([np.nan]).tobytes()
        raw = raw[:head] + hashlib.sha256(body).hexdigest().encode() + b"\n" + body
    path.write_bytes(bytes(raw))
    got = parameter_cache.prior_parameters(prob, MU, SIGMA, 0, 0.05, PD)
    np.testing.assert_array_equal(got, direct)
    np.testing.assert_array_equal(parameter_cache.prior_parameters(prob, MU, SIGMA, 0, 0.05, PD), direct)
    assert path.read_bytes() != bytes(raw)  # replaced


def test_the_cache_can_be_turned_off(tmp_path, monkeypatch):
    monkeypatch.setenv("INFOCTL_CACHE", str(tmp_path))
    monkeypatch.setenv("INFOCTL_FUNCTION_CACHE", "0")
    prob = _problem(small_gp(1))
    parameter_cache.prior_parameters(prob, MU, SIGMA, 0, 0.05, PD)
    assert _files(tmp_path) == []


def test_a_scenario_stores_its_prior_only(env, tmp_path, monkeypatch):
    sc = dataclasses.replace(env[2], _problem=None)
    monkeypatch.setenv("INFOCTL_CACHE", str(tmp_path))
    prior = sc.prior()
    ocp = sc.plan_ocp(prior, 0)
    assert len(_files(tmp_path)) == 1
    direct = sc.problem.parameters(prior, 0, sc.config["planning"]["r"], sc.dynamics_parameters(prior))
    np.testing.assert_array_equal(ocp.p_value, direct)
    other = GaussianBelief(prior.mean + 0.01, prior.cov)
    sc.plan_ocp(other, 1)
    assert len(_files(tmp_path)) == 1  # another belief is computed, not stored
    again = dataclasses.replace(env[2], _problem=None).plan_ocp(prior, 0)  # a new problem: read
    np.testing.assert_array_equal(again.p_value, direct)
