"""Atomic writes and existing outputs (infoctl.results and every command that writes).

Nothing is overwritten without --force, and an interrupted or refused write leaves nothing
behind. The scenario is the reduced arm of ``support.small_text``, its GP fitted once.
"""

from __future__ import annotations

import os

import numpy as np
import pytest
from support import EXISTS, listing, main, run

from infoctl import cli, recognition, results
from infoctl.inference.gp import GaussianProcess

pytestmark = pytest.mark.usefixtures("arm_cli")


def test_train_out_refused_then_forced(env, tmp_path, capsys):
    out = tmp_path / "gp.npz"
    out.write_bytes(b"keep")
    r = run(["train", env[0], "--out", out], env[1])
    assert r.returncode == 2, r.stderr
    assert r.stderr == f"error: {out}: {EXISTS}\n"
    assert out.read_bytes() == b"keep"
    code, _, err = main(["train", env[0], "--out", out, "--force"], capsys)
    assert code == 0, err
    np.testing.assert_array_equal(GaussianProcess.load(out).Y, env[2].gp.Y)
    assert listing(tmp_path) == ["gp.npz"]
    assert out.stat().st_mode & 0o777 == 0o666 & ~_umask()


def _umask() -> int:
    m = os.umask(0o022)
    os.umask(m)
    return m


def _existing_cases(s):
    """(command line, files that exist beforehand) of every command that writes."""
    return [
        (["plan", s, "--json", "{d}/p.json"], ["p.json"]),
        (["plan", s, "--plot", "{d}/p.png"], ["p.png"]),
        (["compare", s, "--json", "{d}/c.json"], ["c.json"]),
        (["compare", s, "--plot", "{d}/c.png"], ["c.png"]),
        (["recognize", s, "--object", "D=1", "--json", "{d}/e.json"], ["e.json"]),
        (["recognize", s, "--object", "D=1", "--json", "{d}/e.json"], ["e.npz"]),
        (["recognize", s, "--object", "D=1", "--plot", "{d}"], ["episode_info_D_1.png"]),
        (["evaluate", s, "--json", "{d}/ev.json"], ["ev.json"]),
        (["evaluate", s, "--plot", "{d}/ev.png"], ["ev.png"]),
        (["mi-map", s, "--out", "{d}"], ["mi_map.npz"]),
        (["mi-map", s, "--out", "{d}"], ["mi_map.pdf"]),
        (["train", s, "--out", "{d}/gp.npz"], ["gp.npz"]),
        (["bench", "--quick", "--json", "{d}/b.json"], ["b.json"]),
        (["bench", "--quick", "--plot", "{d}/b.png"], ["b.png"]),
    ]


@pytest.mark.parametrize(
    "k",
    range(14),
    ids=lambda k: " ".join(map(str, _existing_cases("S")[k][0][:1] + _existing_cases("S")[k][1])),
)
def test_existing_output_is_not_overwritten(env, tmp_path, capsys, k):
    args, files = _existing_cases(env[0])[k]
    for f in files:
        (tmp_path / f).write_text("keep")
    code, out, err = main([str(a).format(d=tmp_path) for a in args], capsys)
    assert code == 2
    assert err == f"error: {tmp_path / files[0]}: {EXISTS}\n"
    assert listing(tmp_path) == sorted(files)
    assert all((tmp_path / f).read_text() == "keep" for f in files)


class _Boom(OSError):
    pass


def _half_then_raise(exc):
    def write(fh, *args, **kwargs):
        fh.write(b"PK\x03\x04 half an archive")
        fh.flush()
        raise exc

    return write


@pytest.mark.parametrize(
    "exc", [_Boom("disk full"), KeyboardInterrupt()], ids=["OSError", "KeyboardInterrupt"]
)
def test_interrupted_writes_leave_nothing(tmp_path, monkeypatch, exc):
    monkeypatch.setattr(np, "savez_compressed", _half_then_raise(exc))
    monkeypatch.setattr(np, "savez", _half_then_raise(exc))
    with pytest.raises(type(exc)):
        results.write_npz({"a": np.zeros(3)}, tmp_path / "a.npz")
    gp = GaussianProcess([[0.0]], [[0.0]], [[1.0]], [[1.0, 1.0]], [1.0], [0.1])
    with pytest.raises(type(exc)):
        gp.save(tmp_path / "gp.npz")
    real = os.fdopen

    class Half:
        def __init__(self, fh):
            self.fh = fh

        def __enter__(self):
            return self

        def __exit__(self, *a):
            self.fh.close()

        def write(self, b):
            self.fh.write(b[:5])
            self.fh.flush()
            raise exc

    monkeypatch.setattr(results.os, "fdopen", lambda fd, mode: Half(real(fd, mode)))
    with pytest.raises(type(exc)):
        results.write_json({"a": [1, 2, 3]}, tmp_path / "a.json")
    assert listing(tmp_path) == []


def test_unserialisable_result_leaves_nothing(tmp_path):
    with pytest.raises(TypeError):
        results.write_json({"a": object()}, tmp_path / "a.json")
    assert listing(tmp_path) == []


def test_recognize_failed_write_leaves_neither_file(env, episode, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(recognition, "run_episode", lambda *a, **k: episode)
    monkeypatch.setattr(np, "savez_compressed", _half_then_raise(_Boom("No space left on device")))
    f = tmp_path / "e.json"
    code, _, err = main(["recognize", env[0], "--object", "D=1", "--json", f, "--quiet"], capsys)
    assert code == 2 and err.endswith("error: No space left on device\n"), err
    assert listing(tmp_path) == []
    monkeypatch.undo()
    monkeypatch.setenv("INFOCTL_CACHE", str(env[1]))
    monkeypatch.setattr(cli, "_load", lambda p, refit=False: env[2])
    monkeypatch.setattr(recognition, "run_episode", lambda *a, **k: episode)
    real = results.write_json

    def json_fails(obj, path):
        if str(path) != "-":
            raise _Boom("quota exceeded")
        real(obj, path)

    monkeypatch.setattr(results, "write_json", json_fails)
    code, _, err = main(["recognize", env[0], "--object", "D=1", "--json", f, "--quiet"], capsys)
    assert code == 2 and err.endswith("error: quota exceeded\n"), err
    assert listing(tmp_path) == []  # the .npz written before the JSON is removed again
