"""infoctl.inference.gp_factors: a loaded GP's Cholesky factors and weights cached across
processes. References: ``numpy.linalg.cholesky`` of ``K_a + sigma_a^2 I`` built here from the
kernel's formula, and the factors the GP computes itself (bit for bit); every array the factors
are computed from changes the key; a damaged entry is recomputed, never trusted."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
from conftest import small_gp

from infoctl.inference import gp_factors
from infoctl.inference.gp import DATA_KEYS, GaussianProcess, data_arrays


def _saved(tmp_path, gp, name="gp.npz"):
    path = tmp_path / name
    gp.save(path)
    return path


def _entries(tmp_path):
    d = tmp_path / "gp-factors"
    return sorted(d.iterdir()) if d.exists() else []


def test_loaded_factors_equal_the_formula_and_the_computed_ones_bit_for_bit(tmp_path, monkeypatch):
    monkeypatch.setenv("INFOCTL_CACHE", str(tmp_path))
    gp = small_gp(2)
    path = _saved(tmp_path, gp)
    first = GaussianProcess.load(path)
    assert _entries(tmp_path) == []  # nothing computed until the factors are asked for
    L1, b1 = first.L, first.beta
    assert len(_entries(tmp_path)) == 1
    second = GaussianProcess.load(path)
    calls = []
    monkeypatch.setattr(second, "factors", lambda: calls.append(1))
    L2, b2 = second.L, second.beta
    assert calls == []  # read from the entry
    for L, b in ((L1, b1), (L2, b2)):
        np.testing.assert_array_equal(L, gp.L)
        np.testing.assert_array_equal(b, gp.beta)
    # the independent formula: K_a = alpha_a^2 exp(-1/2 |(z - z') / ell_a|^2), L_a = chol(K_a + sigma_a^2 I)
    Z = np.hstack([gp.X, gp.Theta])
    for a in range(gp.dy):
        d = (Z[:, None, :] - Z[None, :, :]) / gp.lengthscales[a]
        K = gp.signal_std[a] ** 2 * np.exp(-0.5 * np.sum(d**2, -1)) + gp.noise_std[a] ** 2 * np.eye(gp.N)
        np.testing.assert_allclose(L2[a], np.linalg.cholesky(K), rtol=0, atol=1e-12)
        np.testing.assert_allclose(K @ b2[a], gp.Y[:, a], rtol=0, atol=1e-9 * np.abs(gp.Y).max())
    x, th = gp.X[:3] + 0.01, gp.Theta[:3]
    for got, want in zip(second.predict(x, th), gp.predict(x, th), strict=True):
        np.testing.assert_array_equal(got, want)


def test_every_defining_array_changes_the_key():
    gp = small_gp(2)
    key = gp_factors.factors_key(gp)
    keys = set()
    for k in DATA_KEYS:
        a = {n: v.copy() for n, v in data_arrays(gp).items()}
        a[k].flat[5 % a[k].size] *= 1 + 1e-12
        keys.add(gp_factors.factors_key(GaussianProcess(**a)))
    assert len(keys) == len(DATA_KEYS) and key not in keys
    assert gp_factors.factors_key(small_gp(2)) == key  # the same data: the same key


def test_a_changed_gp_is_recomputed_not_read(tmp_path, monkeypatch):
    monkeypatch.setenv("INFOCTL_CACHE", str(tmp_path))
    gp = small_gp(2)
    GaussianProcess.load(_saved(tmp_path, gp)).L  # noqa: B018 (stores the entry)
    a = data_arrays(gp)
    a["noise_std"] = a["noise_std"] * 1.5
    other = GaussianProcess(**a)
    loaded = GaussianProcess.load(_saved(tmp_path, other, "other.npz"))
    np.testing.assert_array_equal(loaded.L, other.L)
    assert not np.allclose(loaded.L, gp.L)
    assert len(_entries(tmp_path)) == 2


def _rewrite(path, body: bytes) -> None:
    """An entry with a valid checksum around ``body`` (damage the checksum cannot see)."""
    magic = path.read_bytes().split(b"\n", 1)[0] + b"\n"
    path.write_bytes(magic + hashlib.sha256(body).hexdigest().encode() + b"\n" + body)


@pytest.mark.parametrize("damage", ["flip", "truncate", "empty", "nan", "negative diagonal", "short"])
def test_a_damaged_entry_is_recomputed_and_replaced(tmp_path, monkeypatch, damage):
    monkeypatch.setenv("INFOCTL_CACHE", str(tmp_path))
    gp = small_gp(2)
    path = _saved(tmp_path, gp)
    GaussianProcess.load(path).L  # noqa: B018
    (entry,) = _entries(tmp_path)
    raw = entry.read_bytes()
    head = raw.index(b"\n", raw.index(b"\n") + 1) + 1
    body = np.frombuffer(raw[head:], dtype="<f8").copy()
    if damage == "flip":
        b = bytearray(raw)
        b[head + 100] ^= 0x01
        entry.write_bytes(bytes(b))
    elif damage == "truncate":
        entry.write_bytes(raw[:-8])
    elif damage == "empty":
        entry.write_bytes(b"")
    elif damage == "nan":
        body[7] = np.nan
        _rewrite(entry, body.tobytes())
    elif damage == "negative diagonal":
        body[0] = -body[0]  # L_0[0, 0]
        _rewrite(entry, body.tobytes())
    else:
        _rewrite(entry, body[:-1].tobytes())
    loaded = GaussianProcess.load(path)
    np.testing.assert_array_equal(loaded.L, gp.L)
    np.testing.assert_array_equal(loaded.beta, gp.beta)
    assert entry.read_bytes() == raw  # replaced by the recomputed factors


def test_the_cache_can_be_turned_off(tmp_path, monkeypatch):
    monkeypatch.setenv("INFOCTL_CACHE", str(tmp_path))
    monkeypatch.setenv("INFOCTL_FUNCTION_CACHE", "0")
    gp = small_gp(2)
    loaded = GaussianProcess.load(_saved(tmp_path, gp))
    np.testing.assert_array_equal(loaded.L, gp.L)
    assert _entries(tmp_path) == []
