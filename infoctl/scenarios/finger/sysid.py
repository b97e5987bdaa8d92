"""Nonlinear ARX identification of the finger's joint dynamics (the paper's Section IV-B procedure).

Notation and shapes
-------------------
- ``x = [q3, qdot3, q4, qdot4]`` (4,), ``u = [u3, u4]`` (2,), ``u_j = q_j^desired - q_j``, ``dt = 0.01``.
- A *record* is a dict with ``xs`` (n+1, 4) and ``us`` (n, 2) sampled every ``dt``.

Model (one per joint ``j``; the joints are treated as independent, as in the paper)::

    s = (z - z_mean) / z_scale,  z = [q_j[t], qdot_j[t], u_j[t]]                      (3,)
    qdot_j[t+1] = a qdot_j + b u_j + c q_j + d + sum_k w_k tanh(V_k . s + c_k)          (H units)
    q_j[t+1]    = q_j + dt (gamma qdot_j[t+1] + (1 - gamma) qdot_j[t])

The velocity equation is the paper's "linear part + one-layer sigmoid network" ARX with one lag
(``c`` is held at 0 by default: a linear position term made free-runs diverge outside the recorded
range, the bounded network carries the position dependence instead); the
position update is a quadrature of the velocity whose weight ``gamma`` is fitted by linear least
squares (the plant integrates at 1 kHz, so ``q[t+1] - q[t]`` is the mean velocity over the 10 ms,
between the end-point values; ``gamma = 1`` would be the plain Euler rule ``q + dt qdot[t+1]``).
The velocity parameters are fitted with ``scipy.optimize.least_squares`` (analytic Jacobian) on the
one-step velocity error, with a ridge penalty ``lam * |[w, V]|^2`` on the network weights; the
network's initial weights come from an explicit seed.

Excitation (:func:`record_excitation`): each joint's desired angle is set to its upper and lower
joint limits alternately, with random switching times (dwell uniform in ``dwell`` seconds), both
with the object removed (free motion) and in contact with each object. The input applied is then
``u = q_desired - q`` (clipped to the plant's bounds).
"""

from __future__ import annotations

from collections.abc import Sequence

import casadi as ca
import numpy as np
from scipy.optimize import least_squares

from .plant import DT, Q_MAX, Q_MIN, FingerPlant

__all__ = [
    "JointNarx",
    "NarxModel",
    "record_excitation",
    "fit_narx",
    "select_narx",
    "evaluate_fit",
    "split_record",
]

JOINTS = ("FFJ3", "FFJ4")
_QI = (0, 2)  # index of q_j in x; qdot_j is the next entry


def record_excitation(
    obj: str | None,
    duration: float,
    rng: np.random.Generator,
    dwell: tuple[float, float] = (0.3, 2.0),
    x0: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """Record ``duration`` seconds of limit-to-limit excitation on the finger touching ``obj``.

    Returns ``{"xs": (n+1, 4), "us": (n, 2), "qdes": (n, 2)}`` with ``n = round(duration / dt)``.
    """
    if duration <= 0 or dwell[0] <= 0 or dwell[1] < dwell[0]:
        raise ValueError(f"need duration > 0 and 0 < dwell[0] <= dwell[1], got {duration}, {dwell}")
    plant = FingerPlant(obj)
    n = int(round(duration / DT))
    lo, hi = Q_MIN, Q_MAX
    qdes = np.empty((n, 2))
    for j in range(2):
        t, level = 0, int(rng.integers(2))
        while t < n:
            k = max(1, int(round(rng.uniform(*dwell) / DT)))
            qdes[t : t + k, j] = hi[j] if level else lo[j]
            t, level = t + k, 1 - level
    xs = np.empty((n + 1, 4))
    us = np.empty((n, 2))
    xs[0] = plant.reset(x0)
    for t in range(n):
        us[t] = plant.clip(qdes[t] - xs[t, [0, 2]])
        xs[t + 1], _ = plant.step(us[t], sense=False)
    return {"xs": xs, "us": us, "qdes": qdes}


def split_record(rec: dict[str, np.ndarray], frac: float) -> tuple[dict, dict]:
    """Split a record in time: the first ``frac`` for fitting, the rest held out."""
    n = rec["us"].shape[0]
    k = int(round(frac * n))
    return ({"xs": rec["xs"][: k + 1], "us": rec["us"][:k]}, {"xs": rec["xs"][k:], "us": rec["us"][k:]})


class JointNarx:
    """The NARX model of one joint. ``lin = [a, b, c, d]``, ``V`` (H, 3), ``cb`` (H,), ``w`` (H,),
    ``z_mean``, ``z_scale`` (3,), ``gamma`` scalar."""

    def __init__(self, lin, V, cb, w, z_mean, z_scale, gamma) -> None:
        self.lin = np.asarray(lin, dtype=float).reshape(4)
        self.V = np.asarray(V, dtype=float).reshape(-1, 3)
        self.cb = np.asarray(cb, dtype=float).reshape(-1)
        self.w = np.asarray(w, dtype=float).reshape(-1)
        self.z_mean = np.asarray(z_mean, dtype=float).reshape(3)
        self.z_scale = np.asarray(z_scale, dtype=float).reshape(3)
        self.gamma = float(gamma)
        if not (self.V.shape[0] == self.cb.size == self.w.size):
            raise ValueError("V, cb and w must have the same number of hidden units")

    @property
    def n_hidden(self) -> int:
        return self.w.size

    def qdot_next(self, q, qd, u):
        """Next velocity; numpy arrays broadcast (any shape) or CasADi scalars."""
        a, b, c, d = self.lin
        if isinstance(q, ca.SX | ca.MX | ca.DM):
            s = ca.vertcat((q - self.z_mean[0]) / self.z_scale[0], (qd - self.z_mean[1]) / self.z_scale[1])
            s = ca.vertcat(s, (u - self.z_mean[2]) / self.z_scale[2])
            h = ca.mtimes(ca.DM(self.V), s) + ca.DM(self.cb)
            return a * qd + b * u + c * q + d + ca.dot(ca.DM(self.w), ca.tanh(h))
        q, qd, u = np.asarray(q, float), np.asarray(qd, float), np.asarray(u, float)
        s = (np.stack([q, qd, u], axis=-1) - self.z_mean) / self.z_scale
        h = s @ self.V.T + self.cb
        return a * qd + b * u + c * q + d + np.tanh(h) @ self.w

    def q_next(self, q, qd, qd_next):
        return q + DT * (self.gamma * qd_next + (1.0 - self.gamma) * qd)

    def to_arrays(self, prefix: str) -> dict[str, np.ndarray]:
        return {
            f"{prefix}_lin": self.lin,
            f"{prefix}_V": self.V,
            f"{prefix}_cb": self.cb,
            f"{prefix}_w": self.w,
            f"{prefix}_zmean": self.z_mean,
            f"{prefix}_zscale": self.z_scale,
            f"{prefix}_gamma": np.array(self.gamma),
        }

    @classmethod
    def from_arrays(cls, arrays, prefix: str) -> JointNarx:
        g = lambda k: np.asarray(arrays[f"{prefix}_{k}"])
        return cls(g("lin"), g("V"), g("cb"), g("w"), g("zmean"), g("zscale"), float(g("gamma")))


class NarxModel:
    """Both joints: ``x[t+1] = f(x[t], u[t])`` with ``f`` from one :class:`JointNarx` per joint."""

    def __init__(self, joints: Sequence[JointNarx]) -> None:
        if len(joints) != 2:
            raise ValueError("need one JointNarx per joint (FFJ3, FFJ4)")
        self.joints = tuple(joints)

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """``x`` (..., 4), ``u`` (..., 2) -> next state (..., 4) (numpy, vectorised)."""
        x, u = np.asarray(x, float), np.asarray(u, float)
        out = np.empty(np.broadcast_shapes(x.shape[:-1], u.shape[:-1]) + (4,))
        for j, m in enumerate(self.joints):
            i = _QI[j]
            q, qd = x[..., i], x[..., i + 1]
            qdn = m.qdot_next(q, qd, u[..., j])
            out[..., i], out[..., i + 1] = m.q_next(q, qd, qdn), qdn
        return out

    def casadi(self, x, u):
        """CasADi expression of ``x[t+1]`` (4, 1) for SX/MX symbols ``x`` (4, 1), ``u`` (2, 1)."""
        parts = []
        for j, m in enumerate(self.joints):
            i = _QI[j]
            q, qd = x[i], x[i + 1]
            qdn = m.qdot_next(q, qd, u[j])
            parts += [m.q_next(q, qd, qdn), qdn]
        return ca.vertcat(*parts)

    def simulate(self, x0: np.ndarray, us: np.ndarray) -> np.ndarray:
        """Free-run: ``x0`` (4,) or (B, 4), ``us`` (T, 2) or (T, B, 2) -> ``xs`` (T+1, ...,  4)."""
        xs = [np.asarray(x0, float)]
        for u in us:
            xs.append(self.step(xs[-1], u))
        return np.stack(xs)

    def to_arrays(self) -> dict[str, np.ndarray]:
        out: dict[str, np.ndarray] = {}
        for name, m in zip(JOINTS, self.joints, strict=True):
            out.update(m.to_arrays(f"narx_{name}"))
        return out

    @classmethod
    def from_arrays(cls, arrays) -> NarxModel:
        return cls([JointNarx.from_arrays(arrays, f"narx_{name}") for name in JOINTS])

    def save(self, path) -> None:
        np.savez(path, **self.to_arrays())

    @classmethod
    def load(cls, path) -> NarxModel:
        with np.load(path) as f:
            return cls.from_arrays(f)


def _pairs(records: Sequence[dict], j: int) -> tuple[np.ndarray, ...]:
    """Stack (q, qd, u, qd_next, q_next) of joint j over records."""
    i = _QI[j]
    cols = [[], [], [], [], []]
    for r in records:
        xs, us = r["xs"], r["us"]
        cols[0].append(xs[:-1, i])
        cols[1].append(xs[:-1, i + 1])
        cols[2].append(us[:, j])
        cols[3].append(xs[1:, i + 1])
        cols[4].append(xs[1:, i])
    return tuple(np.concatenate(c) for c in cols)


def _fit_joint(
    records, j: int, n_hidden: int, lam: float, rng: np.random.Generator, max_nfev: int, no_c: bool = True
) -> JointNarx:
    q, qd, u, qdn, qn = _pairs(records, j)
    Z = np.stack([q, qd, u], axis=1)
    z_mean, z_scale = Z.mean(axis=0), Z.std(axis=0) + 1e-12
    S = (Z - z_mean) / z_scale
    y_scale = qdn.std() + 1e-12
    # c is held at 0: a position term in the linear part extrapolates unboundedly in free-run
    # outside the recorded range; the bounded network carries the position dependence instead
    A = np.stack([qd, u, np.zeros_like(q) if no_c else q, np.ones_like(q)], axis=1)
    lin0 = np.linalg.lstsq(A, qdn, rcond=None)[0]
    H = n_hidden
    p0 = np.concatenate([lin0, np.zeros(H), rng.normal(0.0, 1.0, 3 * H), rng.normal(0.0, 1.0, H)])
    sq = np.sqrt(lam)

    def unpack(p):
        return p[:4], p[4 : 4 + H], p[4 + H : 4 + 4 * H].reshape(H, 3), p[4 + 4 * H :]

    def resid(p):
        lin, w, V, cb = unpack(p)
        t = np.tanh(S @ V.T + cb)
        r = (A @ lin + t @ w - qdn) / y_scale
        return np.concatenate([r, sq * w, sq * V.ravel()])

    def jac(p):
        lin, w, V, cb = unpack(p)
        t = np.tanh(S @ V.T + cb)
        dt_ = (1.0 - t**2) * w  # (N, H)
        Jd = np.concatenate([A, t, (dt_[:, :, None] * S[:, None, :]).reshape(len(S), 3 * H), dt_], axis=1)
        Jr = np.zeros((4 * H, p.size))
        Jr[:H, 4 : 4 + H] = sq * np.eye(H)
        Jr[H:, 4 + H : 4 + 4 * H] = sq * np.eye(3 * H)
        return np.concatenate([Jd / y_scale, Jr], axis=0)

    sol = least_squares(resid, p0, jac=jac, method="lm", max_nfev=max_nfev)
    lin, w, V, cb = unpack(sol.x)
    # the position rule's weight: q_next - q - dt qd = gamma dt (qd_next - qd), one scalar
    dq = qn - q - DT * qd
    dv = DT * (qdn - qd)
    gamma = float(dv @ dq / (dv @ dv)) if dv @ dv > 0 else 1.0
    return JointNarx(lin, V, cb, w, z_mean, z_scale, gamma)


def fit_narx(
    records: Sequence[dict], n_hidden: int = 6, lam: float = 1e-4, seed: int = 0, max_nfev: int = 200
) -> NarxModel:
    """Fit one NARX model per joint on the pooled ``records`` (free motion and contact)."""
    if n_hidden < 1:
        raise ValueError(f"n_hidden must be >= 1, got {n_hidden}")
    rng = np.random.default_rng(seed)
    return NarxModel([_fit_joint(records, j, n_hidden, lam, rng, max_nfev) for j in range(2)])


def evaluate_fit(model: NarxModel, data: dict | Sequence[dict], horizon: int = 100) -> dict[str, float]:
    """Fit of ``model`` on held-out records ``data``.

    Keys ``{joint}_{mode}_{signal}_{metric}``: ``mode`` is ``onestep`` (from the measured state) or
    ``freerun`` (simulated from the measured state at the start of each non-overlapping
    ``horizon``-step window with the recorded inputs, the planner's use); ``signal`` ``q`` or
    ``qd``; ``metric`` ``nrmse`` (RMSE / std of the signal over ``data``) or ``fit`` (percent,
    ``100 (1 - nrmse)``, MATLAB's ``compare``). Also ``n_samples`` and ``n_windows``.
    """
    records = [data] if isinstance(data, dict) else list(data)
    x_true, x_one, x_free_t, x_free = [], [], [], []
    for r in records:
        xs, us = r["xs"], r["us"]
        x_true.append(xs[1:])
        x_one.append(model.step(xs[:-1], us))
        n_win = us.shape[0] // horizon
        if n_win == 0:
            continue
        starts = np.arange(n_win) * horizon
        U = np.stack([us[s : s + horizon] for s in starts], axis=1)  # (horizon, B, 2)
        sim = model.simulate(xs[starts], U)[1:]
        x_free.append(sim.transpose(1, 0, 2).reshape(-1, 4))
        x_free_t.append(np.concatenate([xs[s + 1 : s + horizon + 1] for s in starts]))
    X, X1 = np.concatenate(x_true), np.concatenate(x_one)
    out: dict[str, float] = {"n_samples": float(len(X))}
    have_free = bool(x_free)
    if have_free:
        XF, XFt = np.concatenate(x_free), np.concatenate(x_free_t)
        out["n_windows"] = float(len(XF) // horizon)
    for j, name in enumerate(JOINTS):
        for k, sig in ((_QI[j], "q"), (_QI[j] + 1, "qd")):
            pairs = [("onestep", X[:, k], X1[:, k])]
            if have_free:
                pairs.append(("freerun", XFt[:, k], XF[:, k]))
            for mode, yt, yp in pairs:
                nrmse = float(np.sqrt(np.mean((yt - yp) ** 2)) / (np.std(yt) + 1e-300))
                out[f"{name}_{mode}_{sig}_nrmse"] = nrmse
                out[f"{name}_{mode}_{sig}_fit"] = 100.0 * (1.0 - nrmse)
    return out


#: (hidden units, ridge weight) candidates tried by :func:`select_narx`.
NARX_GRID = ((4, 1e-3), (6, 1e-3), (6, 3e-2), (8, 1e-2))


def select_narx(
    records: Sequence[dict], grid: Sequence[tuple[int, float]] = NARX_GRID, seed: int = 0, frac: float = 0.8
) -> tuple[NarxModel, dict]:
    """Model selection by free-run validation: fit each ``(n_hidden, lam)`` of ``grid`` on the first
    ``frac`` of every record and keep the one whose 100-step free-run position fit (mean of the two
    joints) on the rest is best. One-step fits are all ~96 %; what differs is how the network
    extrapolates when a free-run leaves the recorded region, which only a free-run shows.

    Returns the selected model and ``{"choice": (n_hidden, lam), "scores": [...]}``.
    """
    fit_part, val_part = zip(*[split_record(r, frac) for r in records], strict=True)
    best, best_score, scores = None, -np.inf, []
    for n_hidden, lam in grid:
        m = fit_narx(fit_part, n_hidden=n_hidden, lam=lam, seed=seed)
        ev = evaluate_fit(m, val_part)
        score = 0.5 * (ev["FFJ3_freerun_q_fit"] + ev["FFJ4_freerun_q_fit"])
        score = score if np.isfinite(score) else -np.inf
        scores.append((n_hidden, lam, float(score)))
        if score > best_score:
            best, best_score, choice = m, score, (n_hidden, lam)
    return best, {"choice": choice, "scores": scores}
