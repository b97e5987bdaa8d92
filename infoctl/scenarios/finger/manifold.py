"""Object manifold: an object parameter ``theta`` (2-D, or ``dim``-D) per object, learned from tactile data.

Method (Fisher discriminant embedding of action-conditioned feature statistics)
------------------------------------------------------------------------------
1. Each random exploratory trajectory ``(xs (T+1, 4), ys (T+1, 3))`` on one object is summarised by a
   descriptor ``phi`` (6,) of its in-contact samples (``P > 0.1`` N), conditioned on the action:
   ``[mean P, mean K, mean R while sliding, mean K while pushing (qdot3 > 0.02), mean R while
   rubbing (weighted by |qdot4|), std R while sliding]`` (see :func:`descriptor`; "sliding":
   ``R > 0.03``, three noise std, since R is 0 while the tip sticks). Pushing reveals stiffness (K),
   rubbing friction and ridges (R and its fluctuation).
2. The descriptors are standardised and projected on the ``dim`` leading Fisher (LDA)
   discriminant directions (``dim = 2`` by default; L objects have at most L - 1), the
   generalised eigenvectors of ``S_b v = lambda (S_w + eps I) v`` (between- and within-object
   scatter; ``scipy.linalg.eigh``, a Cholesky-based solve).
3. ``theta`` of an object is the mean embedding of its trajectories, mapped to ``[0.1, 0.9]^dim`` by
   one shift and one isotropic scale (the same factor on every axis, so the discriminant geometry,
   in units of within-object spread, is kept; the shorter axes then span less than [0.1, 0.9]).

Notation: ``Phi`` (n, 6) descriptors, ``labels`` (n,) object indices, ``W`` (6, dim) projection,
``Z`` (n, dim) embeddings, ``thetas`` (L, dim).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.linalg import eigh

__all__ = ["Manifold", "descriptor", "fit_manifold", "most_similar_pair", "CONTACT_P"]

CONTACT_P = 0.1
#: R above this (3 noise std of R) counts as a sliding sample.
SLIDING_R = 0.03


def descriptor(xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """Descriptor ``phi`` (6,) of one trajectory, ``xs`` (T+1, 4), ``ys`` (T+1, 3) (zeros if never
    in contact)."""
    xs, ys = np.asarray(xs, float), np.asarray(ys, float)
    if xs.ndim != 2 or xs.shape[1] != 4 or ys.shape != (xs.shape[0], 3):
        raise ValueError(f"need xs (T+1, 4) and ys (T+1, 3), got {xs.shape}, {ys.shape}")
    c = ys[:, 0] > CONTACT_P
    if not np.any(c):
        return np.zeros(6)
    P, K, R = ys[c].T
    push = c & (xs[:, 1] > 0.02)
    k_push = ys[push, 1].mean() if np.any(push) else K.mean()
    # R is 0 while the tip sticks (infoctl.scenarios.finger.plant): its statistics are over the sliding samples
    Rs = R[R > SLIDING_R] if np.any(R > SLIDING_R) else R
    wr = np.abs(xs[c, 3])
    r_rub = (wr @ R) / wr.sum() if wr.sum() > 0 else R.mean()
    return np.array([P.mean(), K.mean(), Rs.mean(), k_push, r_rub, Rs.std()])


@dataclass
class Manifold:
    """A fitted embedding: ``names`` (L,), ``mean``/``scale`` (6,) standardisation, ``W`` (6, dim),
    ``shift`` (dim,), ``factor`` float, ``thetas`` (L, dim)."""

    names: tuple[str, ...]
    mean: np.ndarray
    scale: np.ndarray
    W: np.ndarray
    shift: np.ndarray
    factor: float
    thetas: np.ndarray

    def embed(self, Phi: np.ndarray) -> np.ndarray:
        """Descriptors (n, 6) -> theta coordinates (n, dim)."""
        Z = ((np.atleast_2d(Phi) - self.mean) / self.scale) @ self.W
        return 0.1 + (Z - self.shift) * self.factor

    def theta(self, name: str) -> np.ndarray:
        if name not in self.names:
            raise ValueError(f"unknown object {name!r}; known objects: {', '.join(self.names)}")
        return self.thetas[self.names.index(name)].copy()

    def theta_dict(self) -> dict[str, np.ndarray]:
        return {n: self.thetas[i].copy() for i, n in enumerate(self.names)}


def fit_manifold(
    Phi: np.ndarray, labels: np.ndarray, names: Sequence[str], eps: float = 1e-6, dim: int = 2
) -> Manifold:
    """Fisher embedding of descriptors ``Phi`` (n, 6) with object indices ``labels`` (n,) on the
    ``dim`` leading discriminant directions."""
    Phi, labels = np.asarray(Phi, float), np.asarray(labels, int)
    L = len(names)
    if Phi.ndim != 2 or labels.shape != (Phi.shape[0],) or set(labels.tolist()) != set(range(L)):
        raise ValueError("need Phi (n, d), labels (n,) covering every object index 0..L-1")
    if not 1 <= int(dim) <= min(L - 1, Phi.shape[1]):
        raise ValueError(
            f"dim: need 1 <= dim <= min(L - 1, descriptor size) = {min(L - 1, Phi.shape[1])}, got {dim}"
        )
    dim = int(dim)
    mean, scale = Phi.mean(axis=0), Phi.std(axis=0) + 1e-12
    Xs = (Phi - mean) / scale
    d = Xs.shape[1]
    mus = np.stack([Xs[labels == i].mean(axis=0) for i in range(L)])
    Sw = np.zeros((d, d))
    Sb = np.zeros((d, d))
    for i in range(L):
        Di = Xs[labels == i] - mus[i]
        Sw += Di.T @ Di
        Sb += (labels == i).sum() * np.outer(mus[i], mus[i])
    Sw /= len(Xs)
    Sb /= len(Xs)
    vals, vecs = eigh(Sb, Sw + eps * np.eye(d))
    W = vecs[:, np.argsort(vals)[::-1][:dim]]
    # a deterministic sign: the largest loading of each direction positive
    W = W * np.sign(W[np.abs(W).argmax(axis=0), np.arange(dim)])
    Zm = mus @ W
    shift = Zm.min(axis=0)
    factor = 0.8 / float((Zm.max(axis=0) - shift).max())
    thetas = 0.1 + (Zm - shift) * factor
    return Manifold(tuple(names), mean, scale, W, shift, factor, thetas)


def most_similar_pair(thetas: np.ndarray, names: Sequence[str]) -> tuple[str, str, float]:
    """The two objects closest on the manifold (Euclidean) and their distance."""
    thetas = np.asarray(thetas, float)
    D = np.linalg.norm(thetas[:, None] - thetas[None], axis=-1)
    D[np.diag_indices_from(D)] = np.inf
    i, j = np.unravel_index(np.argmin(D), D.shape)
    i, j = sorted((int(i), int(j)))
    return names[i], names[j], float(D[i, j])
