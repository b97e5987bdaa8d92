"""The PHR augmented Lagrangian of the state box, the constraint iLQR handles by an outer loop.

With ``g = x - x_max`` (upper) and ``g = x_min - x`` (lower) on x_1..x_T, the term added to J is
``sum 1/(2 mu) (max(0, lam + mu g)^2 - lam^2)``; its gradient and generalised Hessian are added to
the iLQR derivatives (:meth:`AugmentedLagrangian.augment`).
"""

from __future__ import annotations

import numpy as np

from infoctl.ocp import OCP, Derivatives

__all__ = ["AugmentedLagrangian", "state_violation"]


class AugmentedLagrangian:
    """PHR augmented Lagrangian of the state box on x_1..x_T (x_0 is given and not constrained).

    With ``g = x - x_max`` (upper) and ``g = x_min - x`` (lower), the term added to J is
    ``sum 1/(2 mu) (max(0, lam + mu g)^2 - lam^2)``. Multipliers ``lam_up``, ``lam_lo`` are (T, nx).
    """

    def __init__(self, ocp: OCP, mu: float) -> None:
        T, nx = ocp.horizon, ocp.nx
        self.up = np.isfinite(ocp.x_max)
        self.lo = np.isfinite(ocp.x_min)
        # Infinite bounds become 0 under the masks, so no inf - inf appears.
        self.x_max = np.where(self.up, ocp.x_max, 0.0)
        self.x_min = np.where(self.lo, ocp.x_min, 0.0)
        self.lam_up = np.zeros((T, nx))
        self.lam_lo = np.zeros((T, nx))
        self.mu = float(mu)

    def _shifted(self, xs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x = xs[1:]
        cu = np.where(self.up, self.lam_up + self.mu * (x - self.x_max), 0.0)
        cl = np.where(self.lo, self.lam_lo + self.mu * (self.x_min - x), 0.0)
        return cu, cl

    def cost(self, xs: np.ndarray) -> float:
        cu, cl = self._shifted(xs)
        s = np.maximum(cu, 0.0) ** 2 - self.lam_up**2 + np.maximum(cl, 0.0) ** 2 - self.lam_lo**2
        return float(np.sum(s) / (2.0 * self.mu))

    def terms(self, xs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(grad, curv)`` (T, nx) each, rows for x_1..x_T: the gradient of the AL term and the
        diagonal of its (generalised) Hessian."""
        cu, cl = self._shifted(xs)
        grad = np.maximum(cu, 0.0) - np.maximum(cl, 0.0)
        curv = self.mu * ((cu > 0).astype(float) + (cl > 0).astype(float))
        return grad, curv

    def augment(self, d: Derivatives, xs: np.ndarray) -> Derivatives:
        """``d`` with the AL gradient and (generalised) Hessian added to lx, lxx (t >= 1), hx, hxx."""
        grad, curv = self.terms(xs)
        T, nx = grad.shape
        lx = d.lx.copy()
        lxx = d.lxx.copy()
        lx[1:] += grad[:-1]
        idx = np.arange(nx)
        lxx[1:, idx, idx] += curv[:-1]
        hxx = d.hxx.copy()
        hxx[idx, idx] += curv[-1]
        return Derivatives(
            fx=d.fx,
            fu=d.fu,
            l=d.l,
            lx=lx,
            lu=d.lu,
            lxx=lxx,
            luu=d.luu,
            lux=d.lux,
            h=d.h,
            hx=d.hx + grad[-1],
            hxx=hxx,
        )

    def estimate(self, xs: np.ndarray) -> dict[str, np.ndarray]:
        """The first-order multiplier estimates max(0, lam + mu g) at ``xs``, (T, nx) each."""
        cu, cl = self._shifted(xs)
        return {"lower": np.maximum(cl, 0.0), "upper": np.maximum(cu, 0.0)}

    def update(self, xs: np.ndarray) -> None:
        cu, cl = self._shifted(xs)
        self.lam_up = np.maximum(cu, 0.0)
        self.lam_lo = np.maximum(cl, 0.0)


def state_violation(ocp: OCP, xs: np.ndarray) -> float:
    """Largest violation of the state box on x_1..x_T (0 when inside)."""
    with np.errstate(invalid="ignore"):
        v = np.maximum(ocp.x_min - xs[1:], xs[1:] - ocp.x_max)
    return float(max(0.0, np.nanmax(v)))
