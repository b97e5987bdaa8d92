"""Gaussian-process observation model ``y_a = g_a(x, theta) + eps_a``, one GP per output a.

Notation (``docs/method.md``):

- Training inputs ``z_i = [x_i; theta_i]``: ``X`` (N, dx), ``Theta`` (N, dtheta), ``Z = [X, Theta]``
  (N, dz), outputs ``Y`` (N, dy).
- Kernel ``k_a(z, z') = alpha_a^2 exp(-1/2 (z - z')^T H_a^{-1} (z - z'))`` with
  ``H_a = diag(ell_a^2)``: ``lengthscales`` ``ell`` (dy, dz) in the order [x..., theta...],
  ``signal_std`` ``alpha`` (dy,), ``noise_std`` ``sigma`` (dy,) (standard deviations, as PILCO and
  GPflow store them).
- ``K_a = [k_a(z_i, z_j)]``, ``L_a = chol(K_a + sigma_a^2 I)``, ``beta_a = (K_a + sigma_a^2 I)^{-1} y_a``
  by two triangular solves. Zero prior mean (far from the data the mean tends to 0).

Duplicated training inputs are allowed: the noise term ``sigma_a^2 I`` keeps ``K_a + sigma_a^2 I``
positive definite, and :meth:`GaussianProcess.fit` bounds ``sigma_a`` from below (see there), so
duplicates act as repeated noisy measurements of the same point.
"""

from __future__ import annotations

import warnings

import numpy as np

from ..linalg import cho_solve, cholesky, solve_triangular

__all__ = ["GaussianProcess", "GP_FILE_VERSION", "HyperparameterBoundWarning", "warn_at_bounds"]

#: Version of the ``.npz`` layout written by :meth:`GaussianProcess.save`.
GP_FILE_VERSION = 1


class HyperparameterBoundWarning(UserWarning):
    """A fitted hyper-parameter ended on a bound of its search interval (scikit-learn's
    ConvergenceWarning for the same situation)."""


#: What a hyper-parameter on a bound usually means, per (parameter, bound).
_BOUND_MEANING = {
    ("length-scale", "lower"): "the GP interpolates its noise along this input; sample it more densely",
    ("length-scale", "upper"): "the output hardly varies along this input",
    ("signal std", "lower"): "the output is hardly more than noise",
    (
        "signal std",
        "upper",
    ): "the output grows faster than the data's spread (a trend the kernel does not model)",
    ("noise std", "lower"): "the noise is at the floor min_noise_ratio x std(y)",
    ("noise std", "upper"): "the GP explains the output as noise",
}


def warn_at_bounds(a: int, dx: int, log_value: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> list[str]:
    """Warn (:class:`HyperparameterBoundWarning`) for every hyper-parameter of output ``a`` that
    ended on a bound: ``log_value``, ``lo``, ``hi`` are ``[log ell (dz), log alpha, log sigma]``
    and their bounds; the test is scikit-learn's (``numpy.isclose`` in log space). Returns the
    messages."""
    dz = log_value.size - 2
    names = [f"length-scale of input {f'x[{d}]' if d < dx else f'theta[{d - dx}]'}" for d in range(dz)]
    names += ["signal std", "noise std"]
    out = []
    for i, name in enumerate(names):
        for side, b in (("lower", lo[i]), ("upper", hi[i])):
            if np.isclose(b, log_value[i]):
                what = name.split(" of ")[0]
                msg = (
                    f"GP fit: output y[{a}]: the {name} ended at its {side} bound "
                    f"({np.exp(log_value[i]):.4g}): {_BOUND_MEANING[(what, side)]}"
                )
                warnings.warn(msg, HyperparameterBoundWarning, stacklevel=3)
                out.append(msg)
    return out


def as_array(name: str, value, ndim: int) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as e:
        raise TypeError(f"{name}: expected a numeric array, got {type(value).__name__}") from e
    if arr.ndim == 1 and ndim == 2:
        arr = arr[:, None]
    if arr.ndim != ndim:
        raise ValueError(f"{name}: expected a {ndim}-d array, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise ValueError(f"{name}: contains NaN or Inf (first at index {tuple(int(i) for i in bad)})")
    return arr


def _training_arrays(X, Theta, Y) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """X (N, dx), Theta (N, dtheta), Y (N, dy) as finite float arrays with N >= 1 equal rows."""
    X, Theta, Y = as_array("X", X, 2), as_array("Theta", Theta, 2), as_array("Y", Y, 2)
    if not (X.shape[0] == Theta.shape[0] == Y.shape[0]):
        raise ValueError(
            f"X, Theta, Y: need the same number of rows, got {X.shape}, {Theta.shape}, {Y.shape}"
        )
    if X.shape[0] < 1:
        raise ValueError("X: no training data")
    return X, Theta, Y


#: What :func:`set_data` sets from its arguments, as saved in a GP file.
DATA_KEYS = ("X", "Theta", "Y", "lengthscales", "signal_std", "noise_std")


def data_arrays(gp) -> dict[str, np.ndarray]:
    """The training data and hyper-parameters of a full or sparse GP (:data:`DATA_KEYS`)."""
    return {k: getattr(gp, k) for k in DATA_KEYS}


def set_data(gp, X, Theta, Y, lengthscales, signal_std, noise_std) -> None:
    """Validate training data and hyper-parameters and set them on ``gp`` (full or sparse GP):
    X, Theta, Y, Z, N, dx, dtheta, dy, lengthscales (dy, dz), signal_std (dy,), noise_std (dy,)."""
    X, Theta, Y = _training_arrays(X, Theta, Y)
    gp.X, gp.Theta, gp.Y = X, Theta, Y
    gp.N, gp.dx = X.shape
    gp.dtheta, gp.dy = Theta.shape[1], Y.shape[1]
    gp.Z = np.hstack([X, Theta])
    dz = gp.dx + gp.dtheta
    ell = as_array("lengthscales", lengthscales, 2)
    if ell.shape != (gp.dy, dz):
        raise ValueError(f"lengthscales: expected shape ({gp.dy}, {dz}), got {ell.shape}")
    sf = as_array("signal_std", signal_std, 1).reshape(-1)
    sn = as_array("noise_std", noise_std, 1).reshape(-1)
    for nm, a in (("signal_std", sf), ("noise_std", sn)):
        if a.shape != (gp.dy,):
            raise ValueError(f"{nm}: expected shape ({gp.dy},), got {a.shape}")
    for nm, a in (("lengthscales", ell), ("signal_std", sf), ("noise_std", sn)):
        if np.any(a <= 0):
            raise ValueError(f"{nm}: must be > 0, got {a.min():g}")
    gp.lengthscales, gp.signal_std, gp.noise_std = ell, sf, sn


def query_points(x, theta, dx: int, dtheta: int) -> tuple[np.ndarray, bool]:
    """Prediction points ``z = [x, theta]`` (n, dx + dtheta) from x (dx,) or (n, dx) and theta
    (dtheta,) or (n, dtheta), and whether a single point was given."""
    x = np.asarray(x, float)
    theta = np.asarray(theta, float)
    x2, t2 = np.atleast_2d(x), np.atleast_2d(theta)
    if x2.shape[1] != dx or t2.shape[1] != dtheta or x2.shape[0] != t2.shape[0]:
        raise ValueError(f"x, theta: expected (n, {dx}) and (n, {dtheta}), got {x.shape}, {theta.shape}")
    return np.hstack([x2, t2]), x.ndim == 1


def sqdist(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Squared Euclidean distances between rows: A (n, d), B (m, d) -> (n, m), clipped at 0."""
    d = np.sum(A**2, 1)[:, None] + np.sum(B**2, 1)[None, :] - 2.0 * A @ B.T
    return np.maximum(d, 0.0)


class GaussianProcess:
    """Independent GPs, one per output, on inputs ``z = [x; theta]``.

    Args:
        X: (N, dx) states.  Theta: (N, dtheta) object parameters.  Y: (N, dy) observations.
        lengthscales: (dy, dx + dtheta) ``ell``, order [x..., theta...].
        signal_std: (dy,) ``alpha``.  noise_std: (dy,) ``sigma``.

    Attributes:
        X, Theta, Y, Z: the training data; lengthscales, signal_std, noise_std: hyper-parameters;
        N, dx, dtheta, dy: sizes; L: (dy, N, N) Cholesky factors of ``K_a + sigma_a^2 I``;
        beta: (dy, N) (both computed at construction; for a loaded GP on first use, see
        :meth:`load`).
    """

    def __init__(self, X, Theta, Y, lengthscales, signal_std, noise_std) -> None:
        set_data(self, X, Theta, Y, lengthscales, signal_std, noise_std)
        self._factors = self.factors()

    @property
    def L(self) -> np.ndarray:
        """(dy, N, N) Cholesky factors of ``K_a + sigma_a^2 I`` (:meth:`factors`)."""
        return self._loaded_factors()[0]

    @property
    def beta(self) -> np.ndarray:
        """(dy, N) weights ``(K_a + sigma_a^2 I)^{-1} y_a`` (:meth:`factors`)."""
        return self._loaded_factors()[1]

    def _loaded_factors(self) -> tuple[np.ndarray, np.ndarray]:
        if self._factors is None:  # a loaded GP: from the factor cache on first use
            from .gp_factors import cached_factors  # (it imports casadi's cache helpers)

            self._factors = cached_factors(self, self.factors)
        return self._factors

    def factors(self) -> tuple[np.ndarray, np.ndarray]:
        """``(L (dy, N, N), beta (dy, N))`` computed from the data and hyper-parameters:
        ``L_a = chol(K_a + sigma_a^2 I)``, ``beta_a = L_a^{-T} L_a^{-1} y_a`` (Cholesky solves)."""
        sn = self.noise_std
        L = np.empty((self.dy, self.N, self.N))
        beta = np.empty((self.dy, self.N))
        for a in range(self.dy):
            Ka = self.kernel(a, self.Z, self.Z) + sn[a] ** 2 * np.eye(self.N)
            try:
                L[a] = cholesky(Ka, lower=True)
            except np.linalg.LinAlgError as e:
                raise ValueError(
                    f"K + noise_std^2 I of output {a} is not positive definite (noise_std {sn[a]:g})"
                ) from e
            beta[a] = cho_solve((L[a], True), self.Y[:, a])
        return L, beta

    # ------------------------------------------------------------------ kernel
    def kernel(self, a: int, Z1: np.ndarray, Z2: np.ndarray) -> np.ndarray:
        """k_a(Z1, Z2): (n, dz), (m, dz) -> (n, m)."""
        ell = self.lengthscales[a]
        return self.signal_std[a] ** 2 * np.exp(-0.5 * sqdist(Z1 / ell, Z2 / ell))

    # ------------------------------------------------------------------ prediction
    def predict(self, x, theta) -> tuple[np.ndarray, np.ndarray]:
        """Latent predictive mean and variance at known (x, theta).

        Args: x (dx,) or (n, dx); theta (dtheta,) or (n, dtheta).
        Returns: mean, var: (dy,) each, or (n, dy) for a batch. ``var`` excludes the noise.
        """
        z, single = query_points(x, theta, self.dx, self.dtheta)
        mean = np.empty((z.shape[0], self.dy))
        var = np.empty((z.shape[0], self.dy))
        for a in range(self.dy):
            ks = self.kernel(a, z, self.Z)  # (n, N)
            mean[:, a] = ks @ self.beta[a]
            v = solve_triangular(self.L[a], ks.T, lower=True)
            var[:, a] = np.maximum(self.signal_std[a] ** 2 - np.sum(v**2, 0), 0.0)
        return (mean[0], var[0]) if single else (mean, var)

    def log_marginal_likelihood(self) -> np.ndarray:
        """log p(y_a | Z) per output: (dy,)."""
        out = np.empty(self.dy)
        for a in range(self.dy):
            out[a] = (
                -0.5 * self.Y[:, a] @ self.beta[a]
                - np.sum(np.log(np.diag(self.L[a])))
                - 0.5 * self.N * np.log(2 * np.pi)
            )
        return out

    # ------------------------------------------------------------------ training
    @classmethod
    def fit(
        cls,
        X,
        Theta,
        Y,
        restarts: int = 3,
        seed: int = 0,
        min_noise_ratio: float = 1e-3,
        max_iter: int = 300,
    ) -> GaussianProcess:
        """Hyper-parameters per output by maximising the log marginal likelihood.

        Optimiser: L-BFGS-B on ``log(ell), log(alpha), log(sigma)`` with analytic gradients; the
        first start is a data-driven guess (ell = input std, alpha = output std, sigma = alpha/10),
        the other ``restarts - 1`` are drawn around it from ``numpy.random.default_rng(seed)``.

        Bounds (what keeps ``K + sigma^2 I`` well conditioned):
        ``ell_d`` in [1e-2, 1e1] x (std of input d) (an input with zero spread, e.g. one object,
        gets [1e-2, 1e1]); ``alpha`` in [1e-2, 1e1] x std(y_a);
        ``sigma`` in [min_noise_ratio, 1] x std(y_a), so the signal-to-noise ratio
        ``alpha/sigma`` is at most 1e1 / min_noise_ratio (1e4 by default) and the condition
        number of ``K + sigma^2 I`` at most about ``1 + N alpha^2 / sigma^2``. A hyper-parameter
        that ends on one of these bounds is reported by a :class:`HyperparameterBoundWarning`
        naming the output, the input and the value (:func:`warn_at_bounds`). The upper bounds
        matter for the moments: an unbounded fit of a linear trend (the arm's f1 is linear in
        qdot) runs to alpha ~ 100 std(y), and then the epistemic terms
        ``alpha^2 - Tr((K + sigma^2 I)^{-1} Lambda)`` cancel catastrophically.
        """
        X, Theta, Y = _training_arrays(X, Theta, Y)
        if isinstance(restarts, bool) or not isinstance(restarts, int) or restarts < 1:
            raise ValueError(f"restarts: expected an integer >= 1, got {restarts!r}")
        if isinstance(min_noise_ratio, bool) or not isinstance(min_noise_ratio, int | float | np.floating):
            raise TypeError(f"min_noise_ratio: expected a number, got {type(min_noise_ratio).__name__}")
        if not 0 < min_noise_ratio < 1:
            raise ValueError(f"min_noise_ratio: expected a number in (0, 1), got {min_noise_ratio!r}")
        Z = np.hstack([X, Theta])
        N, dz = Z.shape
        dy = Y.shape[1]
        zstd = Z.std(0)
        zscale = np.where(zstd > 0, zstd, 1.0)
        rng = np.random.default_rng(seed)
        ell = np.empty((dy, dz))
        sf = np.empty(dy)
        sn = np.empty(dy)
        D2 = np.stack([(Z[:, d : d + 1] - Z[:, d : d + 1].T) ** 2 for d in range(dz)])  # (dz, N, N)
        # scipy.optimize costs a large share of a cold start and only a fit needs it
        from scipy.optimize import minimize

        for a in range(dy):
            y = Y[:, a]
            ystd = float(y.std()) if y.std() > 0 else 1.0
            lo = np.r_[np.log(1e-2 * zscale), np.log(1e-2 * ystd), np.log(min_noise_ratio * ystd)]
            hi = np.r_[np.log(1e1 * zscale), np.log(1e1 * ystd), np.log(ystd)]
            guess = np.r_[np.log(zscale), np.log(ystd), np.log(0.1 * ystd)]
            best = None
            for r in range(restarts):
                start = guess if r == 0 else guess + rng.normal(0.0, 1.0, guess.size)
                start = np.clip(start, lo, hi)
                res = minimize(
                    _neg_lml_and_grad,
                    start,
                    args=(D2, y),
                    jac=True,
                    method="L-BFGS-B",
                    bounds=list(zip(lo, hi, strict=True)),
                    options={"maxiter": max_iter},
                )
                if np.isfinite(res.fun) and (best is None or res.fun < best.fun):
                    best = res
            if best is None:
                raise ValueError(f"Y[:, {a}]: hyper-parameter fit failed from every start")
            warn_at_bounds(a, X.shape[1], best.x, lo, hi)
            ell[a] = np.exp(best.x[:dz])
            sf[a] = np.exp(best.x[dz])
            sn[a] = np.exp(best.x[dz + 1])
        return cls(X, Theta, Y, ell, sf, sn)

    # ------------------------------------------------------------------ files
    def save(self, path) -> None:
        """Write a versioned ``.npz`` (data and hyper-parameters) atomically."""
        from ..results import write_npz

        write_npz(
            {
                "version": GP_FILE_VERSION,
                "kind": "infoctl.GaussianProcess",
                **data_arrays(self),
            },
            path,
        )

    @classmethod
    def load(cls, path) -> GaussianProcess:
        """Read a file written by :meth:`save`; ValueError on another version or a corrupt file.
        The factors (:meth:`factors`) come from the cache of :mod:`infoctl.inference.gp_factors`
        when it holds them for this data (computed and stored otherwise), on first use of
        :attr:`L` or :attr:`beta`: a plan whose Functions and parameters come from their caches
        never needs them."""
        keys = DATA_KEYS
        arrays = read_versioned_npz(path, "infoctl.GaussianProcess", GP_FILE_VERSION, keys, "GP")
        gp = cls.__new__(cls)
        set_data(gp, **arrays)
        gp._factors = None
        return gp


def read_versioned_npz(path, kind: str, version: int, keys, label: str) -> dict[str, np.ndarray]:
    """The arrays ``keys`` of an ``.npz`` written with ``kind`` and ``version`` entries.

    Every way the file can be wrong (missing, not an archive, another kind or version, a key
    missing, truncated or corrupted) is a ValueError naming the path and the problem.
    """
    try:
        fh = open(path, "rb")  # opened here so that it is closed on every path (numpy leaks it on some)
    except OSError as e:
        raise ValueError(f"{path}: cannot read {label} file ({e})") from e
    with fh:
        return _read_npz(fh, path, kind, version, keys, label)


def _read_npz(fh, path, kind: str, version: int, keys, label: str) -> dict[str, np.ndarray]:
    try:
        f = np.load(fh, allow_pickle=False)
    except (OSError, EOFError) as e:
        raise ValueError(f"{path}: cannot read {label} file ({e})") from e
    except Exception as e:  # a damaged header makes numpy take it for a pickle (its ValueError)
        raise ValueError(f"{path}: corrupted {label} file ({type(e).__name__}: {e})") from e
    if not isinstance(f, np.lib.npyio.NpzFile):
        raise ValueError(f"{path}: not an infoctl {label} file (a single array, not an .npz archive)")
    try:
        with f:
            if "version" not in f or "kind" not in f or str(f["kind"]) != kind:
                raise ValueError(f"{path}: not an infoctl {label} file")
            found = int(f["version"])
            if found != version:
                raise ValueError(
                    f"{path}: {label} file version {found}, this infoctl reads version {version}"
                )
            missing = [k for k in keys if k not in f]
            if missing:
                raise ValueError(f"{path}: {label} file lacks {', '.join(missing)}")
            return {k: f[k] for k in keys}
    except ValueError:
        raise
    except (OSError, EOFError, KeyError) as e:
        raise ValueError(f"{path}: cannot read {label} file ({e})") from e
    except Exception as e:  # zipfile.BadZipFile and friends from a corrupted file
        raise ValueError(f"{path}: corrupted {label} file ({type(e).__name__}: {e})") from e


def _neg_lml_and_grad(params: np.ndarray, D2: np.ndarray, y: np.ndarray) -> tuple[float, np.ndarray]:
    """Negative log marginal likelihood of one output and its gradient in log-parameters.

    params = [log ell (dz), log alpha, log sigma]; D2 (dz, N, N) squared input differences.
    """
    dz = D2.shape[0]
    N = y.size
    ell2 = np.exp(2 * params[:dz])
    sf2 = np.exp(2 * params[dz])
    sn2 = np.exp(2 * params[dz + 1])
    K = sf2 * np.exp(-0.5 * np.tensordot(1.0 / ell2, D2, axes=1))
    try:
        L = cholesky(K + sn2 * np.eye(N), lower=True)
    except np.linalg.LinAlgError:
        return np.inf, np.zeros_like(params)
    alpha = cho_solve((L, True), y)
    nlml = 0.5 * y @ alpha + np.sum(np.log(np.diag(L))) + 0.5 * N * np.log(2 * np.pi)
    # dL/dtheta = 1/2 tr((alpha alpha^T - (K + sn2 I)^{-1}) dK/dtheta); the N x N inverse is formed
    # by Cholesky solves against I because every trace needs all of its entries.
    W = np.outer(alpha, alpha) - cho_solve((L, True), np.eye(N))
    grad = np.empty_like(params)
    for d in range(dz):
        grad[d] = -0.5 * np.sum(W * K * D2[d]) / ell2[d]
    grad[dz] = -np.sum(W * K)
    grad[dz + 1] = -sn2 * np.trace(W)
    return float(nlml), grad
