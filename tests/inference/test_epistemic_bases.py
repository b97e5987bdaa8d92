"""The belief-independent epistemic bases of InformationModel (planning_basis, feature_basis).

References: the per-belief QR of the whitened stack (``_epistemic_factors_qr``, the path kept for
models beyond the memory budget) and the naive formulas of infoctl.inference.reference
(``Tr((K + sigma^2 I)^{-1} Lambda_aa(x, x))`` from the explicit matrices, on small GPs); the
per-sample triangular solves of epistemic_features (budget 0) for the online belief's vectors.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import random_belief, random_gp

from infoctl.inference.information import InformationModel
from infoctl.inference.reference import phi_naive
from infoctl.inference.sparse_gp import SparseGaussianProcess


def models():
    full = random_gp(31, n_x=7, n_theta=4)
    sparse = SparseGaussianProcess.from_hyperparameters(
        full.X, full.Theta, full.Y, full.lengthscales, full.signal_std, full.noise_std, 10, seed=0
    )
    return {"full": full, "fitc": sparse}


def explained(model, E, a, xs):
    """|E_a k_a(x)|^2 for the rows of xs: the expected explained variance of output a."""
    d2 = np.sum(((xs[:, None, :] - model.Xu[None]) / model.ellx[a]) ** 2, -1)
    return np.sum((E @ np.exp(-0.5 * d2).T) ** 2, 0)


@pytest.mark.parametrize("kind", ["full", "fitc"])
@pytest.mark.parametrize("scale", [1.0, 0.05])
def test_planning_basis_gives_the_qr_factor_of_every_belief(kind, scale):
    gp = models()[kind]
    model = InformationModel(gp)
    mu, Sigma = random_belief(3, scale=0.35 * scale)
    Ls = np.linalg.cholesky(Sigma)
    xs = np.random.default_rng(2).uniform(-1.5, 1.5, (9, gp.dx))
    for a in range(gp.dy):
        fast = model._epistemic_factors(a, mu, Sigma, Ls)
        ref = model._epistemic_factors_qr(a, mu, Sigma, Ls)
        assert model.planning_basis(a) is not None
        np.testing.assert_allclose(
            fast.T @ fast, ref.T @ ref, rtol=1e-10, atol=1e-12 * np.abs(ref).max() ** 2
        )
        np.testing.assert_allclose(explained(model, fast, a, xs), explained(model, ref, a, xs), rtol=1e-10)


def test_planning_factors_match_the_naive_variance():
    # Phi_aa(x, x) = alpha^2 + sigma^2 - Tr(Kinv Lambda_aa) + belief part, from the explicit inverse
    gp = models()["full"]
    model = InformationModel(gp)
    mu, Sigma = random_belief(4)
    fac = model.factors(mu, Sigma)
    for x in np.random.default_rng(3).uniform(-1.5, 1.5, (5, gp.dx)):
        naive = phi_naive(gp, x, x, mu, Sigma, same=True)
        for a in range(gp.dy):
            d2 = np.sum(((x - model.Xu) / model.ellx[a]) ** 2, -1)
            k = np.exp(-0.5 * d2)
            G = model.G
            belief_part = k @ fac.Wm[a * G : (a + 1) * G, a * G : (a + 1) * G] @ k
            phi = model.diag_const[a] - np.sum((fac.Ep[a] @ k) ** 2) + belief_part
            assert phi == pytest.approx(naive[a, a], rel=1e-9)


@pytest.mark.parametrize("kind", ["full", "fitc"])
def test_feature_basis_gives_the_vectors_of_the_triangular_solves(kind):
    gp = models()[kind]
    fast_model, ref_model = InformationModel(gp), InformationModel(gp)
    ref_model.basis_budget = 0  # every basis over budget: the per-sample solves
    mu, Sigma = random_belief(5)
    xs = np.random.default_rng(4).uniform(-1.5, 1.5, (6, gp.dx))
    fast = fast_model.epistemic_features(xs, fast_model.factors(mu, Sigma))
    ref = ref_model.epistemic_features(xs, ref_model.factors(mu, Sigma))
    assert ref_model.feature_basis(0) is None and fast_model.feature_basis(0) is not None
    for a in range(gp.dy):
        (F, d), (Fr, dr) = fast[a], ref[a]
        np.testing.assert_allclose(F @ F.T, Fr @ Fr.T, rtol=1e-10, atol=1e-12 * np.abs(Fr).max() ** 2)
        if dr is None:
            assert d is None
        else:
            np.testing.assert_allclose(d, dr, rtol=1e-10, atol=1e-12)


def test_over_budget_models_keep_the_per_belief_qr():
    gp = models()["full"]
    model = InformationModel(gp)
    model.basis_budget = 0
    mu, Sigma = random_belief(6)
    Ls = np.linalg.cholesky(Sigma)
    assert model.planning_basis(0) is None
    np.testing.assert_array_equal(
        model._epistemic_factors(0, mu, Sigma, Ls), model._epistemic_factors_qr(0, mu, Sigma, Ls)
    )


def test_factor_parts_spread_the_factors_over_dy_pieces():
    gp = models()["full"]
    model, ref = InformationModel(gp), InformationModel(gp)
    mu, Sigma = random_belief(7)
    pieces = list(model.factor_parts(mu, Sigma))
    assert len(pieces) == gp.dy and all(p is None for p in pieces[:-1])
    fac, want = pieces[-1], ref.factors(mu, Sigma)
    np.testing.assert_array_equal(model.pack(fac), ref.pack(want))
    assert model.factors(mu, Sigma) is fac  # the refresh's result is what the OCP then packs
