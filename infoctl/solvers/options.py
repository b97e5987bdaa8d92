"""The one way a solver's options are read: a ``**options`` dict into its settings dataclass;
and the settings of the direct multiple shooting solvers (:mod:`infoctl.solvers.shooting`),
here so that a result's provenance records them without importing that transcription."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

__all__ = ["options_from", "IpoptOptions", "FatropOptions", "HESSIANS"]

#: ``IpoptOptions.hessian`` -> IPOPT's ``hessian_approximation``.
HESSIANS = {"exact": "exact", "limited-memory": "limited-memory"}


def options_from(cls, given: dict, solver: str, aliases: dict[str, str] | None = None):
    """``cls(**given)`` for the settings dataclass ``cls`` of ``solver``, with ``aliases`` (other
    names of fields) resolved; TypeError naming an unknown key and the valid ones."""
    fields = {f.name for f in dataclasses.fields(cls)}
    kw = {}
    for key, value in given.items():
        name = (aliases or {}).get(key, key)
        if name not in fields:
            raise TypeError(f"{solver}: unknown option {key!r} (valid: {', '.join(sorted(fields))})")
        kw[name] = value
    return cls(**kw)


def _interior_point_common(o) -> None:
    """Check and convert the options both interior-point solvers take (``max_iter``, ``tol``,
    ``verbose``) on the frozen dataclass ``o``."""
    if int(o.max_iter) < 1:
        raise ValueError(f"max_iter: expected an integer >= 1, got {o.max_iter!r}")
    object.__setattr__(o, "max_iter", int(o.max_iter))
    object.__setattr__(o, "tol", float(o.tol))
    object.__setattr__(o, "verbose", bool(o.verbose))


@dataclass(frozen=True)
class IpoptOptions:
    """Every option of :func:`solve_ipopt` (its docstring says what each does).

    ``dataclasses.asdict(IpoptOptions.from_options(given))`` is the provenance of a solve.
    Invalid values raise ValueError on creation.
    """

    hessian: str = "exact"
    expand: bool | None = None
    max_iter: int = 1000
    tol: float = 1e-8
    verbose: bool = False
    bound_relax_factor: float = 1e-10
    ipopt_options: dict[str, Any] | None = None

    def __post_init__(self) -> None:
        if self.hessian not in HESSIANS:
            raise ValueError(f"hessian: expected one of {sorted(HESSIANS)}, got {self.hessian!r}")
        _interior_point_common(self)
        object.__setattr__(self, "bound_relax_factor", float(self.bound_relax_factor))

    @classmethod
    def from_options(cls, given: dict) -> IpoptOptions:
        """The options of a ``**options`` dict; TypeError naming an unknown key."""
        return options_from(cls, given, "solve_ipopt")


@dataclass(frozen=True)
class FatropOptions:
    """Every option of :func:`solve_fatrop` (its docstring says what each does)."""

    expand: bool | None = None
    max_iter: int = 1000
    tol: float = 1e-8
    verbose: bool = False
    fatrop_options: dict[str, Any] | None = None

    def __post_init__(self) -> None:
        _interior_point_common(self)

    @classmethod
    def from_options(cls, given: dict) -> FatropOptions:
        """The options of a ``**options`` dict; TypeError naming an unknown key."""
        return options_from(cls, given, "solve_fatrop")
