"""The scenario base (infoctl.scenarios.base): the GP cache, whose corrupted or foreign entries are
refitted. The scenario is the reduced arm of ``support.small_text``, its GP fitted once."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from support import listing, main

from infoctl import cli
from infoctl.inference.gp import GP_FILE_VERSION, GaussianProcess
from infoctl.scenarios import base as scenario


@pytest.mark.usefixtures("arm_cli")
def test_corrupted_or_foreign_cache_entry_is_refitted(env, tmp_path, monkeypatch, capsys):
    path, cache, sc = env
    monkeypatch.setattr(cli, "_load", lambda p, refit=False: scenario.load(p, refit=refit))
    (entry,) = cache.glob("arm-gp-*.npz")
    own = tmp_path / "cache"
    for kind in ("truncated", "version"):
        shutil.rmtree(own, ignore_errors=True)
        own.mkdir()
        f = own / entry.name
        if kind == "truncated":
            f.write_bytes(entry.read_bytes()[:200])
        else:
            with np.load(entry) as z:
                np.savez(f, **({k: z[k] for k in z.files} | {"version": GP_FILE_VERSION + 1}))
        with pytest.raises(ValueError, match="corrupted GP file|GP file version"):
            GaussianProcess.load(f)
        monkeypatch.setenv("INFOCTL_CACHE", str(own))
        code, _, err = main(["train", path], capsys)
        assert code == 0, err
        assert "GP: N = 147, dx = 2, dtheta = 1, dy = 2" in err and "error" not in err
        gp = GaussianProcess.load(f)  # the entry was replaced by a valid one
        np.testing.assert_array_equal(gp.X, sc.gp.X)
        assert listing(own) == [entry.name]
