"""Result files: atomic JSON and ``.npz`` writing, provenance (config, seed, versions).

Every file is written to a temporary file in the target directory and renamed, so an
interrupted or failed run leaves no partial result; an existing file is only replaced with
``force=True`` (the CLI's ``--force``).
"""

from __future__ import annotations

import json
import os
import platform
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "versions",
    "installed_version",
    "to_jsonable",
    "write_json",
    "write_npz",
    "check_writable",
    "OutputExists",
    "umask",
]


class OutputExists(ValueError):
    """The output file exists and ``--force`` was not given."""


def installed_version(name: str) -> str:
    """The version of the installed package ``name`` without importing it (matplotlib: 0.4-0.9
    s) nor ``importlib.metadata`` (0.1-0.2 s per process): the imported module's
    ``__version__``, else the ``name-VERSION.dist-info`` directory beside the package, else its
    metadata; "not installed" when there is none."""
    if name in sys.modules:
        return sys.modules[name].__version__
    import importlib.util

    spec = importlib.util.find_spec(name)
    if spec is None:
        return "not installed"
    if spec.origin:
        site = Path(spec.origin).parent.parent
        found = sorted(site.glob(f"{name}-*.dist-info"))
        if len(found) == 1:  # exactly one installed distribution of that name
            return found[0].name[len(name) + 1 : -len(".dist-info")]
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(name)
    except PackageNotFoundError:
        return "not installed"


def versions() -> dict[str, str]:
    """Versions of Python and of the packages that determine the numbers."""
    import casadi

    from .version import __version__

    out = {
        "infoctl": __version__,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": installed_version("scipy"),
        "casadi": casadi.__version__,
        "matplotlib": installed_version("matplotlib"),
    }
    if "mujoco" in sys.modules:
        out["mujoco"] = sys.modules["mujoco"].__version__
    return out


def to_jsonable(o: Any) -> Any:
    """numpy arrays and scalars to lists and floats; non-finite floats to strings."""
    if isinstance(o, dict):
        return {str(k): to_jsonable(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [to_jsonable(v) for v in o]
    if isinstance(o, np.ndarray):
        return to_jsonable(o.tolist())
    if isinstance(o, np.generic):
        return to_jsonable(o.item())
    if isinstance(o, float) and not np.isfinite(o):
        return str(o)
    if isinstance(o, Path):
        return str(o)
    return o


def check_writable(path: str | Path | None, force: bool) -> None:
    """Refuse to overwrite an existing output without force (checked before any work is done)."""
    if path is None or str(path) == "-":
        return
    p = Path(path)
    if p.exists() and not force:
        raise OutputExists(f"{p}: exists (use --force to overwrite)")
    if p.parent and not p.parent.exists():
        p.parent.mkdir(parents=True, exist_ok=True)


def umask() -> int:
    """The process's umask (read without changing it)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _atomic(path: Path, write) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        # mkstemp makes the file private (0600); a result gets the mode any new file would.
        os.chmod(tmp, 0o666 & ~umask())
        with os.fdopen(fd, "wb") as fh:
            write(fh)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_json(obj: Any, path: str | Path) -> None:
    """Write JSON to a file atomically, or to stdout for ``-``."""
    text = json.dumps(to_jsonable(obj), indent=1, sort_keys=True)
    if str(path) == "-":
        sys.stdout.write(text + "\n")
        sys.stdout.flush()
        return
    _atomic(Path(path), lambda fh: fh.write(text.encode()))


def write_npz(arrays: dict[str, np.ndarray], path: str | Path) -> None:
    """Write arrays to ``.npz`` atomically."""
    _atomic(Path(path), lambda fh: np.savez_compressed(fh, **{k: np.asarray(v) for k, v in arrays.items()}))
