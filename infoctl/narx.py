"""Nonlinear ARX identification of joint dynamics (the paper's Section IV-B procedure), for any
robot whose state is (q, qdot) pairs, one pair and one input per joint.

Notation and shapes
-------------------
- ``x = [q_1, qdot_1, ..., q_n, qdot_n]`` (2n,), ``u = [u_1, ..., u_n]`` (n,), sampled every ``dt``.
- A *record* is a dict with ``xs`` (K+1, 2n) and ``us`` (K, n).

Model (one per joint ``j``; the joints are treated as independent, as in the paper)::

    s = (z - z_mean) / z_scale,  z = [q_j[t], qdot_j[t], u_j[t]]                      (3,)
    qdot_j[t+1] = a qdot_j + b u_j + c q_j + d + sum_k w_k tanh(V_k . s + c_k)          (H units)
    q_j[t+1]    = q_j + dt (gamma qdot_j[t+1] + (1 - gamma) qdot_j[t])

The velocity equation is the paper's "linear part + one-layer sigmoid network" ARX with one lag
(``c`` is held at 0 by default: a linear position term made free-runs diverge outside the recorded
range, the bounded network carries the position dependence instead); the
position update is a quadrature of the velocity whose weight ``gamma`` is fitted by linear least
squares (a plant integrated finer than ``dt`` moves ``q[t+1] - q[t]`` by the mean velocity over
the period, between the end-point values; ``gamma = 1`` would be the plain Euler rule
``q + dt qdot[t+1]``). The velocity parameters are fitted with ``scipy.optimize.least_squares``
(analytic Jacobian) on the one-step velocity error, with a ridge penalty ``lam * |[w, V]|^2`` on
the network weights; the network's initial weights come from an explicit seed. The model is
selected among a few (units, ridge) pairs by free-run validation (:func:`select_narx`).

Used by the finger (:mod:`infoctl.scenarios.finger`, its artefact holds the parameters) and by
``infoctl identify`` / ``[custom] dynamics = "narx:MODEL.npz"`` (a model file of
:meth:`NarxModel.save`).
"""

from __future__ import annotations

from collections.abc import Sequence

import casadi as ca
import numpy as np
from scipy.optimize import least_squares

__all__ = [
    "JointNarx",
    "NarxModel",
    "NARX_FILE_VERSION",
    "NARX_GRID",
    "fit_narx",
    "select_narx",
    "evaluate_fit",
    "split_record",
    "default_joint_names",
    "read_logs",
    "identify",
]

#: Version of the ``.npz`` layout written by :meth:`NarxModel.save`.
NARX_FILE_VERSION = 1


def default_joint_names(n: int) -> tuple[str, ...]:
    """``("j0", "j1", ...)``: the joint names of a model identified from logs."""
    return tuple(f"j{j}" for j in range(n))


def split_record(rec: dict[str, np.ndarray], frac: float) -> tuple[dict, dict]:
    """Split a record in time: the first ``frac`` for fitting, the rest held out."""
    n = rec["us"].shape[0]
    k = int(round(frac * n))
    return ({"xs": rec["xs"][: k + 1], "us": rec["us"][:k]}, {"xs": rec["xs"][k:], "us": rec["us"][k:]})


class JointNarx:
    """The NARX model of one joint. ``lin = [a, b, c, d]``, ``V`` (H, 3), ``cb`` (H,), ``w`` (H,),
    ``z_mean``, ``z_scale`` (3,), ``gamma`` scalar, ``dt`` the sampling period."""

    def __init__(self, lin, V, cb, w, z_mean, z_scale, gamma, dt: float) -> None:
        self.lin = np.asarray(lin, dtype=float).reshape(4)
        self.V = np.asarray(V, dtype=float).reshape(-1, 3)
        self.cb = np.asarray(cb, dtype=float).reshape(-1)
        self.w = np.asarray(w, dtype=float).reshape(-1)
        self.z_mean = np.asarray(z_mean, dtype=float).reshape(3)
        self.z_scale = np.asarray(z_scale, dtype=float).reshape(3)
        self.gamma = float(gamma)
        self.dt = float(dt)
        if not np.isfinite(self.dt) or self.dt <= 0:
            raise ValueError(f"dt must be > 0, got {dt}")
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
        return q + self.dt * (self.gamma * qd_next + (1.0 - self.gamma) * qd)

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
    def from_arrays(cls, arrays, prefix: str, dt: float) -> JointNarx:
        g = lambda k: np.asarray(arrays[f"{prefix}_{k}"])
        return cls(g("lin"), g("V"), g("cb"), g("w"), g("zmean"), g("zscale"), float(g("gamma")), dt)


class NarxModel:
    """All joints: ``x[t+1] = f(x[t], u[t])`` with ``f`` from one :class:`JointNarx` per joint;
    joint j has the states ``x[2j]`` (q_j), ``x[2j+1]`` (qdot_j) and the input ``u[j]``.

    Args: joints (one :class:`JointNarx` each, all of one ``dt``); names (default
    :func:`default_joint_names`), the keys of the arrays and of :func:`evaluate_fit`.
    """

    def __init__(self, joints: Sequence[JointNarx], names: Sequence[str] | None = None) -> None:
        if len(joints) < 1:
            raise ValueError("need one JointNarx per joint")
        self.joints = tuple(joints)
        self.names = tuple(default_joint_names(len(joints)) if names is None else names)
        if len(self.names) != len(self.joints):
            raise ValueError(f"names: expected {len(self.joints)} joint names, got {self.names}")
        if len({m.dt for m in self.joints}) != 1:
            raise ValueError("every joint must have the same dt")
        self.dt = self.joints[0].dt
        self.nu = len(self.joints)
        self.nx = 2 * self.nu

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """``x`` (..., nx), ``u`` (..., nu) -> next state (..., nx) (numpy, vectorised)."""
        x, u = np.asarray(x, float), np.asarray(u, float)
        out = np.empty(np.broadcast_shapes(x.shape[:-1], u.shape[:-1]) + (self.nx,))
        for j, m in enumerate(self.joints):
            i = 2 * j
            q, qd = x[..., i], x[..., i + 1]
            qdn = m.qdot_next(q, qd, u[..., j])
            out[..., i], out[..., i + 1] = m.q_next(q, qd, qdn), qdn
        return out

    def casadi(self, x, u):
        """CasADi expression of ``x[t+1]`` (nx, 1) for SX/MX symbols ``x`` (nx, 1), ``u`` (nu, 1)."""
        parts = []
        for j, m in enumerate(self.joints):
            i = 2 * j
            q, qd = x[i], x[i + 1]
            qdn = m.qdot_next(q, qd, u[j])
            parts += [m.q_next(q, qd, qdn), qdn]
        return ca.vertcat(*parts)

    def simulate(self, x0: np.ndarray, us: np.ndarray) -> np.ndarray:
        """Free-run: ``x0`` (nx,) or (B, nx), ``us`` (T, nu) or (T, B, nu) -> ``xs`` (T+1, ..., nx)."""
        xs = [np.asarray(x0, float)]
        for u in us:
            xs.append(self.step(xs[-1], u))
        return np.stack(xs)

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The parameters as ``narx_<name>_<key>`` arrays (the finger's artefact layout)."""
        out: dict[str, np.ndarray] = {}
        for name, m in zip(self.names, self.joints, strict=True):
            out.update(m.to_arrays(f"narx_{name}"))
        return out

    @classmethod
    def from_arrays(cls, arrays, names: Sequence[str], dt: float) -> NarxModel:
        """The model of :meth:`to_arrays`' arrays for the joints ``names``, sampled every ``dt``."""
        return cls([JointNarx.from_arrays(arrays, f"narx_{name}", dt) for name in names], names)

    def save(self, path, report: dict | None = None) -> None:
        """Write a versioned model file (``infoctl identify --out``) atomically; ``report`` (the
        held-out fit) is stored beside the parameters as JSON."""
        import json

        from .results import write_npz

        arrays = {
            "version": NARX_FILE_VERSION,
            "kind": "infoctl.NarxModel",
            "dt": self.dt,
            "names": np.array(self.names),
            **self.to_arrays(),
        }
        if report is not None:
            arrays["report"] = json.dumps(report)
        write_npz(arrays, path)

    @classmethod
    def load(cls, path) -> NarxModel:
        """Read a file of :meth:`save`; ValueError naming the path and the problem otherwise."""
        from .inference.gp import read_versioned_npz

        head = read_versioned_npz(path, "infoctl.NarxModel", NARX_FILE_VERSION, ("dt", "names"), "NARX model")
        names = [str(s) for s in np.asarray(head["names"]).reshape(-1)]
        keys = [f"narx_{n}_{k}" for n in names for k in ("lin", "V", "cb", "w", "zmean", "zscale", "gamma")]
        arrays = read_versioned_npz(path, "infoctl.NarxModel", NARX_FILE_VERSION, keys, "NARX model")
        try:
            return cls.from_arrays(arrays, names, float(head["dt"]))
        except (ValueError, TypeError) as e:
            raise ValueError(f"{path}: bad NARX parameters ({e})") from None


def _pairs(records: Sequence[dict], j: int) -> tuple[np.ndarray, ...]:
    """Stack (q, qd, u, qd_next, q_next) of joint j over records."""
    i = 2 * j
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
    records,
    j: int,
    n_hidden: int,
    lam: float,
    rng: np.random.Generator,
    max_nfev: int,
    dt: float,
    no_c: bool = True,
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
    dq = qn - q - dt * qd
    dv = dt * (qdn - qd)
    gamma = float(dv @ dq / (dv @ dv)) if dv @ dv > 0 else 1.0
    return JointNarx(lin, V, cb, w, z_mean, z_scale, gamma, dt)


def fit_narx(
    records: Sequence[dict],
    dt: float,
    names: Sequence[str] | None = None,
    n_hidden: int = 6,
    lam: float = 1e-4,
    seed: int = 0,
    max_nfev: int = 200,
) -> NarxModel:
    """Fit one NARX model per joint on the pooled ``records`` (e.g. free motion and contact),
    sampled every ``dt``; the number of joints is the records' input count."""
    if n_hidden < 1:
        raise ValueError(f"n_hidden must be >= 1, got {n_hidden}")
    nu = records[0]["us"].shape[1]
    rng = np.random.default_rng(seed)
    return NarxModel([_fit_joint(records, j, n_hidden, lam, rng, max_nfev, dt) for j in range(nu)], names)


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
        U = np.stack([us[s : s + horizon] for s in starts], axis=1)  # (horizon, B, nu)
        sim = model.simulate(xs[starts], U)[1:]
        x_free.append(sim.transpose(1, 0, 2).reshape(-1, model.nx))
        x_free_t.append(np.concatenate([xs[s + 1 : s + horizon + 1] for s in starts]))
    X, X1 = np.concatenate(x_true), np.concatenate(x_one)
    out: dict[str, float] = {"n_samples": float(len(X))}
    have_free = bool(x_free)
    if have_free:
        XF, XFt = np.concatenate(x_free), np.concatenate(x_free_t)
        out["n_windows"] = float(len(XF) // horizon)
    for j, name in enumerate(model.names):
        for k, sig in ((2 * j, "q"), (2 * j + 1, "qd")):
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
    records: Sequence[dict],
    dt: float,
    names: Sequence[str] | None = None,
    grid: Sequence[tuple[int, float]] = NARX_GRID,
    seed: int = 0,
    frac: float = 0.8,
    horizon: int = 100,
) -> tuple[NarxModel, dict]:
    """Model selection by free-run validation: fit each ``(n_hidden, lam)`` of ``grid`` on the first
    ``frac`` of every record and keep the one whose ``horizon``-step free-run position fit (mean
    over the joints) on the rest is best. One-step fits are all ~96 %; what differs is how the network
    extrapolates when a free-run leaves the recorded region, which only a free-run shows.

    Returns the selected model and ``{"choice": (n_hidden, lam), "scores": [...]}``.
    """
    fit_part, val_part = zip(*[split_record(r, frac) for r in records], strict=True)
    best, best_score, scores = None, -np.inf, []
    for n_hidden, lam in grid:
        m = fit_narx(fit_part, dt, names, n_hidden=n_hidden, lam=lam, seed=seed)
        ev = evaluate_fit(m, val_part, horizon=horizon)
        fits = [ev.get(f"{n}_freerun_q_fit", -np.inf) for n in m.names]
        score = sum(fits) / len(fits)
        score = score if np.isfinite(score) else -np.inf
        scores.append((n_hidden, lam, float(score)))
        if score > best_score:
            best, best_score, choice = m, score, (n_hidden, lam)
    return best, {"choice": choice, "scores": scores}


def read_logs(path) -> tuple[np.ndarray, np.ndarray, float | None]:
    """Logged trajectories for :func:`identify`: ``x`` (K, T+1, nx), ``u`` (K, T, nu) and, if the
    file has it, ``dt``; ValueError ``<path>: <key>: ...`` when the file or an array is wrong."""
    try:
        with np.load(path, allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
    except Exception as e:  # zip/npy errors come as many types (BadZipFile, ValueError, OSError...)
        raise ValueError(f"{path}: cannot read it ({type(e).__name__}: {e})") from None
    for k in ("x", "u"):
        if k not in d:
            raise ValueError(f"{path}: {k}: missing (expected x (K, T+1, nx) and u (K, T, nu))")
    x, u = np.asarray(d["x"], float), np.asarray(d["u"], float)
    if x.ndim != 3 or u.ndim != 3:
        raise ValueError(
            f"{path}: x, u: expected x (K, T+1, nx) and u (K, T, nu), got {x.shape} and {u.shape}"
        )
    K, T = u.shape[:2]
    if x.shape[:2] != (K, T + 1):
        raise ValueError(f"{path}: x: expected shape ({K}, {T + 1}, nx) to match u {u.shape}, got {x.shape}")
    if x.shape[2] != 2 * u.shape[2]:
        raise ValueError(
            f"{path}: x: the state must be (q, qdot) pairs, one per input (nx = 2 nu), got nx = {x.shape[2]}, "
            f"nu = {u.shape[2]}"
        )
    for k, a in (("x", x), ("u", u)):
        if not np.all(np.isfinite(a)):
            raise ValueError(
                f"{path}: {k}: contains NaN or Inf (first at index {tuple(np.argwhere(~np.isfinite(a))[0])})"
            )
    dt = None
    if "dt" in d:
        dt = float(np.asarray(d["dt"]).reshape(-1)[0]) if np.asarray(d["dt"]).size == 1 else -1.0
        if not np.isfinite(dt) or dt <= 0:
            raise ValueError(f"{path}: dt: expected one number > 0, got {d['dt']!r}")
    return x, u, dt


def identify(
    x: np.ndarray, u: np.ndarray, dt: float, seed: int = 0, holdout: float = 0.2, grid=NARX_GRID
) -> tuple[NarxModel, dict]:
    """The NARX model of logged trajectories x (K, T+1, 2n), u (K, T, n), and its held-out fit.

    With K >= 2 the last ``max(1, round(holdout K))`` trajectories are held out, else the last
    ``holdout`` of the one trajectory in time. The model is :func:`select_narx` on the rest
    (its own validation split inside that); the report is :func:`evaluate_fit` on the held-out
    data (free-runs of ``min(100, T)`` steps), which the fit never saw.
    """
    if not 0 < holdout < 1:
        raise ValueError(f"--holdout: expected a number in (0, 1), got {holdout}")
    recs = [{"xs": xk, "us": uk} for xk, uk in zip(x, u, strict=True)]
    K = len(recs)
    if K >= 2:
        k = max(1, int(round(holdout * K)))
        fit, held = recs[: K - k], recs[K - k :]
    else:
        a, b = split_record(recs[0], 1 - holdout)
        fit, held = [a], [b]
    n_val = min(int(round((1 - 0.8) * r["us"].shape[0])) for r in fit)
    n_held = min(r["us"].shape[0] for r in held)
    if n_val < 5 or n_held < 5:
        raise ValueError(
            f"x, u: trajectories too short to validate (T = {u.shape[1]}); need at least 25 steps"
        )
    names = default_joint_names(u.shape[2])
    model, selection = select_narx(fit, dt, names, grid=grid, seed=seed, horizon=min(100, n_val))
    horizon = min(100, n_held)
    report = {
        "trajectories": {"fit": len(fit), "held_out": len(held)},
        "dt": dt,
        "selection": {"choice": list(selection["choice"]), "scores": [list(s) for s in selection["scores"]]},
        "freerun_horizon": horizon,
        "held_out": evaluate_fit(model, held, horizon=horizon),
        "seed": seed,
    }
    return model, report
