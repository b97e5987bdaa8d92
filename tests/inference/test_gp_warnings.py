"""A GP hyper-parameter that ends on its bound warns with the output, the input and the value
(as scikit-learn's ConvergenceWarning): the issue's example, a contact-force bump sampled at 3
grid points, fits a length-scale at its lower bound, whose value is checked against the bound
computed here from the data (1e-2 x the input's std); sampled densely it does not."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from infoctl import HyperparameterBoundWarning
from infoctl.inference.gp import GaussianProcess
from infoctl.inference.sparse_gp import SparseGaussianProcess


def bump(n_q: int, seed: int = 0):
    """Force k exp(-q^2 / 0.02) on n_q positions x 3 velocities for k = 1, 2.5, 5, small noise."""
    rng = np.random.default_rng(seed)
    X, T, Y = [], [], []
    for k in (1.0, 2.5, 5.0):
        for qd in np.linspace(-1, 1, 3):
            for q in np.linspace(-1, 1, n_q):
                X.append([q, qd])
                T.append([k])
                Y.append([k * np.exp(-(q**2) / 0.02) + 0.01 * rng.standard_normal()])
    return np.array(X), np.array(T), np.array(Y)


def messages(fit) -> list[str]:
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        fit()
    return [str(x.message) for x in w if issubclass(x.category, HyperparameterBoundWarning)]


def test_bump_at_three_grid_points_warns_length_scale_at_lower_bound():
    X, T, Y = bump(3)
    gp = None

    def fit():
        nonlocal gp
        gp = GaussianProcess.fit(X, T, Y, restarts=2, seed=0)

    msgs = messages(fit)
    lower = 1e-2 * X[:, 0].std()
    assert gp.lengthscales[0, 0] == pytest.approx(lower, rel=1e-6)
    hit = [m for m in msgs if "length-scale of input x[0]" in m and "lower bound" in m]
    assert len(hit) == 1 and "output y[0]" in hit[0] and f"({lower:.4g})" in hit[0], msgs


def test_densely_sampled_bump_has_no_lower_bound_length_scale():
    X, T, Y = bump(21)
    msgs = messages(lambda: GaussianProcess.fit(X, T, Y, restarts=1, seed=0))
    assert not [m for m in msgs if "length-scale" in m and "lower bound" in m], msgs


def test_the_sparse_gp_fit_warns_too():
    X, T, Y = bump(3)
    msgs = messages(lambda: SparseGaussianProcess.fit(X, T, Y, n_inducing=10, restarts=2, seed=0))
    assert any("length-scale of input x[0]" in m and "lower bound" in m for m in msgs), msgs


def test_the_cli_prints_the_warning_as_one_line(tmp_path, capsys, monkeypatch):
    from pathlib import Path

    from infoctl.cli import main

    monkeypatch.setenv("INFOCTL_CACHE", str(tmp_path / "cache"))
    X, T, Y = bump(3)
    gdir = Path(__file__).resolve().parents[2] / "models" / "gripper"
    d = tmp_path / "s"
    d.mkdir()
    (d / "gripper.py").write_text((gdir / "gripper.py").read_text() + "\ndel training_data\n")
    text = (gdir / "gripper.toml").read_text()
    f = d / "bump.toml"
    f.write_text(text.replace("[object]", '[training]\nfile = "bump.npz"\n\n[object]'))
    np.savez(d / "bump.npz", X=X, Theta=np.c_[T, np.full(len(T), 0.25)], Y=Y)
    assert main(["train", str(f)]) == 0
    err = capsys.readouterr().err
    assert "warning: GP fit: output y[0]: the length-scale of input x[0] ended at its lower bound" in err, err
    assert "HyperparameterBoundWarning" not in err  # one line, not Python's two-line format
