"""A user's Python module (``[custom] module``): loaded from its file, each function called through
a check, so that whatever goes wrong inside it (an exception, a wrong shape, NaN) is a
:class:`~infoctl.config.ConfigError` ``<module file>: <function>: <what>`` (the CLI's
``error: ...``, exit 2), never a traceback.

The functions (numpy arrays in and out, theta an object's parameter vector):

- ``dynamics(x, u, theta)``: the planning model's next state, a CasADi expression (nx, 1) of the
  CasADi symbols x (nx, 1), u (nu, 1), theta (dtheta, 1); built once into a CasADi Function.
- ``step(x, u, theta, rng)``: the true plant's next state (nx,) for the object theta.
- ``observe(x, theta, rng)``: the observation at x (dy,), sensor noise included.
- ``training_data(rng)`` (optional): ``(X (N, nx), Theta (N, dtheta), Y (N, dy))``.
"""

from __future__ import annotations

import hashlib
import importlib.util
import sys
import traceback
from pathlib import Path

import casadi as ca
import numpy as np

from ...config import ConfigError

__all__ = ["UserModule", "check_training_arrays"]


def _where_in(e: BaseException, path: Path) -> str:
    """`` (line N)`` of the deepest frame of the traceback inside the user's file, or ''."""
    if isinstance(e, SyntaxError) and e.lineno and e.filename and Path(e.filename).resolve() == path:
        return f" (line {e.lineno})"
    frames = [f for f in traceback.extract_tb(e.__traceback__) if Path(f.filename).resolve() == path]
    return f" (line {frames[-1].lineno})" if frames else ""


def check_training_arrays(where: str, X, Theta, Y, nx: int, dtheta: int, dy: int | None, cap: int):
    """X (N, nx), Theta (N, dtheta), Y (N, dy) as finite float arrays, 1 <= N <= cap; ConfigError
    ``<where>: ...`` naming the array otherwise. Returns the three arrays."""
    out = []
    for name, a, cols in (("X", X, nx), ("Theta", Theta, dtheta), ("Y", Y, dy)):
        try:
            a = np.asarray(a, dtype=float)
        except (TypeError, ValueError):
            raise ConfigError(f"{where}: {name}: expected a numeric array, got {type(a).__name__}") from None
        if a.ndim == 1 and cols == 1:
            a = a[:, None]
        if a.ndim != 2 or (cols is not None and a.shape[1] != cols):
            raise ConfigError(f"{where}: {name}: expected shape (N, {cols if cols else 'dy'}), got {a.shape}")
        if not np.all(np.isfinite(a)):
            bad = tuple(int(i) for i in np.argwhere(~np.isfinite(a))[0])
            raise ConfigError(f"{where}: {name}: contains NaN or Inf (first at index {bad})")
        out.append(a)
    n = {a.shape[0] for a in out}
    if len(n) != 1:
        raise ConfigError(f"{where}: X, Theta, Y: need the same number of rows, got {[a.shape for a in out]}")
    N = n.pop()
    if N < 1 or N > cap:
        raise ConfigError(f"{where}: {N} training points; the GP takes 1 to {cap}")
    return tuple(out)


class UserModule:
    """The user's module, with checked calls.

    Args:
        path: the module file.  nx, nu, dtheta: the scenario's sizes.
        need_dynamics: whether ``dynamics`` must be defined (not with ``narx:`` dynamics).

    Attributes: path, sha256 (of the file's bytes: the GP cache key), dy (None until
    :meth:`observe` ran once), has_training_data.
    """

    def __init__(self, path: Path, nx: int, nu: int, dtheta: int, need_dynamics: bool = True) -> None:
        self.path = Path(path).resolve()
        self.nx, self.nu, self.dtheta = nx, nu, dtheta
        if not self.path.is_file():
            raise ConfigError(f"{self.path}: no such module file")
        data = self.path.read_bytes()
        self.sha256 = hashlib.sha256(data).hexdigest()
        name = f"infoctl_user_{self.sha256[:12]}"
        spec = importlib.util.spec_from_file_location(name, self.path)
        if spec is None or spec.loader is None:
            raise ConfigError(f"{self.path}: not a Python module")
        mod = importlib.util.module_from_spec(spec)
        try:
            sys.modules[name] = mod  # dataclasses and pickling look the module up by name
            spec.loader.exec_module(mod)
        except BaseException as e:  # the user's import-time code: any exception is its error
            sys.modules.pop(name, None)
            if isinstance(e, KeyboardInterrupt):
                raise
            raise ConfigError(
                f"{self.path}: importing it raised {type(e).__name__}: {e}{_where_in(e, self.path)}"
            ) from None
        self.module = mod
        need = ["step", "observe"] + (["dynamics"] if need_dynamics else [])
        sigs = {
            "dynamics": "dynamics(x, u, theta)",
            "step": "step(x, u, theta, rng)",
            "observe": "observe(x, theta, rng)",
        }
        for f in need:
            if not callable(getattr(mod, f, None)):
                raise ConfigError(f"{self.path}: defines no function {sigs[f]}")
        td = getattr(mod, "training_data", None)
        if td is not None and not callable(td):
            raise ConfigError(f"{self.path}: training_data: expected a function training_data(rng)")
        self.has_training_data = td is not None
        self.dy: int | None = None

    # ------------------------------------------------------------------ calls
    def _call(self, fn: str, *args):
        try:
            return getattr(self.module, fn)(*args)
        except Exception as e:  # the user's code: report it as theirs, with the line
            raise ConfigError(
                f"{self.path}: {fn}: raised {type(e).__name__}: {e}{_where_in(e, self.path)}"
            ) from None

    def _vector(self, fn: str, value, n: int | None, what: str) -> np.ndarray:
        try:
            a = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            raise ConfigError(
                f"{self.path}: {fn}: expected {what} as numbers, got {type(value).__name__}"
            ) from None
        if a.ndim > 1 and a.size == max(a.shape):
            a = a.reshape(-1)
        if a.ndim == 0 and n == 1:
            a = a.reshape(1)
        if a.ndim != 1 or (n is not None and a.size != n):
            raise ConfigError(
                f"{self.path}: {fn}: expected {what} of shape ({n if n else 'dy'},), got {a.shape}"
            )
        if not np.all(np.isfinite(a)):
            raise ConfigError(f"{self.path}: {fn}: returned NaN or Inf ({a}) at the arguments given")
        return a

    def step(self, x, u, theta, rng) -> np.ndarray:
        """The plant's next state (nx,)."""
        return self._vector(
            "step", self._call("step", x.copy(), u.copy(), theta.copy(), rng), self.nx, "the next state"
        )

    def observe(self, x, theta, rng) -> np.ndarray:
        """The observation (dy,); the first call sets :attr:`dy`, later ones must match it."""
        y = self._vector(
            "observe", self._call("observe", x.copy(), theta.copy(), rng), self.dy, "the observation"
        )
        if self.dy is None:
            self.dy = y.size
        return y

    def training_data(self, rng, cap: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The module's ``training_data(rng)``, checked."""
        out = self._call("training_data", rng)
        if not isinstance(out, tuple | list) or len(out) != 3:
            raise ConfigError(
                f"{self.path}: training_data: expected a tuple (X, Theta, Y), got {type(out).__name__}"
            )
        return check_training_arrays(f"{self.path}: training_data", *out, self.nx, self.dtheta, self.dy, cap)

    def dynamics_function(self) -> ca.Function:
        """``F(x, u, theta) -> x_next`` (nx, 1), the module's ``dynamics`` built once on SX symbols
        (MX when the function does not take SX)."""
        errors = []
        for sym in (ca.SX, ca.MX):
            x, u, th = sym.sym("x", self.nx), sym.sym("u", self.nu), sym.sym("theta", self.dtheta)
            try:
                f = self.module.dynamics(x, u, th)
            except Exception as e:  # the user's code; tried with both symbol types
                errors.append(f"{type(e).__name__}: {e}{_where_in(e, self.path)}")
                continue
            if isinstance(f, list | tuple):
                try:
                    f = ca.vertcat(*f)
                except Exception as e:  # entries that are not CasADi expressions
                    raise ConfigError(
                        f"{self.path}: dynamics: cannot stack the returned list ({e})"
                    ) from None
            if isinstance(f, ca.DM | np.ndarray | float | int):
                f = sym(ca.DM(f))
            if not isinstance(f, ca.SX | ca.MX) or type(f) is not sym:
                raise ConfigError(
                    f"{self.path}: dynamics: expected a CasADi expression of the symbols it is given, "
                    f"got {type(f).__name__}"
                )
            if f.shape == (1, self.nx):
                f = f.T
            if f.shape != (self.nx, 1):
                raise ConfigError(f"{self.path}: dynamics: expected shape ({self.nx}, 1) (nx), got {f.shape}")
            try:
                return ca.Function("user_dynamics", [x, u, th], [f], ["x", "u", "theta"], ["x_next"])
            except RuntimeError as e:  # free symbols: the expression uses symbols of its own
                raise ConfigError(f"{self.path}: dynamics: the expression uses other symbols ({e})") from None
        raise ConfigError(f"{self.path}: dynamics: raised {errors[-1]}")

    def check_dynamics(self, F: ca.Function, x, u, theta) -> None:
        """F at one point is finite (ConfigError naming the point otherwise)."""
        try:
            v = np.asarray(F(x, u, theta), float).reshape(-1)
        except RuntimeError as e:
            raise ConfigError(f"{self.path}: dynamics: evaluating it failed ({e})") from None
        if not np.all(np.isfinite(v)):
            raise ConfigError(
                f"{self.path}: dynamics: NaN or Inf at x = {np.asarray(x).tolist()}, u = {np.asarray(u).tolist()}, "
                f"theta = {np.asarray(theta).tolist()}: {v.tolist()}"
            )
