"""Scenario files (``models/*.toml``): the schema machinery, validation, and the error users see.

A scenario is a TOML file with a top-level ``kind`` and sections whose keys are checked on load
against a schema: the sections every kind has (:data:`COMMON`) and the kind's own
(``ScenarioKind.schema``, see :mod:`infoctl.scenarios.base`). Unknown keys, missing keys, wrong
types, wrong lengths, non-finite numbers and out-of-range values each raise :class:`ConfigError`,
whose message has the form ``<file>: <section.key>: <what is wrong>``. The CLI prints it as
``error: ...`` with exit status 2. This module knows no kind.
"""

from __future__ import annotations

import hashlib
import json
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "ConfigError",
    "Field",
    "COMMON",
    "validate",
    "read_toml",
    "content_hash",
    "MAX_TRAINING_POINTS",
    "MAX_SPARSE_TRAINING_POINTS",
    "MAX_INDUCING",
    "POSITIVE",
    "NONNEGATIVE",
    "MAX_GAIN",
]


class ConfigError(ValueError):
    """A scenario file or command-line value that does not fit the schema."""


@dataclass(frozen=True)
class Field:
    """One key: ``kind`` in {float, int, str, bool, vector, matrix, rows, strings}; ``length`` for
    vectors (an int, or the name of another key whose length it must match; for ``rows``, a list
    of vectors, the length of each row); ``low``/``high``
    bounds (``strict`` makes them exclusive); ``finite`` forbids inf (NaN is never allowed)."""

    kind: str
    doc: str
    length: int | str | None = None
    low: float | None = None
    high: float | None = None
    strict: bool = False
    finite: bool = True
    choices: tuple | None = None
    required: bool = True
    default: Any = None


#: Largest GP training set a scenario may ask for (the fit holds dz N x N matrices).
MAX_TRAINING_POINTS = 5000
#: Training points allowed with the sparse GP (``gp.sparse_inducing > 0``):
#: its memory is O(N M), not O(N^2).
MAX_SPARSE_TRAINING_POINTS = 50000
#: Largest number of inducing inputs of the sparse GP.
MAX_INDUCING = 2000

POSITIVE = {"low": 0.0, "strict": True}
NONNEGATIVE = {"low": 0.0}

#: ``[controllers] max_gain``, for the kinds whose controllers section offers it: the bound on the
#: info controller's executed feedback gains (infoctl.gain_bound).
MAX_GAIN = Field(
    "float",
    "bound on the info controller's executed feedback gains max |K_t| (0: none; infoctl.gain_bound)",
    low=0.0,
    required=False,
    default=0.0,
)

#: The sections every scenario kind has.
COMMON: dict[str, dict[str, Field]] = {
    "planning": {
        "horizon": Field("int", "T, number of control steps of one exploratory action", low=1),
        "dt": Field("float", "control period (s)", **POSITIVE),
        "x0": Field("vector", "initial state", length="__nx__"),
        "u_init": Field("vector", "initial guess of the input, held over the horizon", length="__nu__"),
        "u_min": Field("vector", "input lower bound", length="__nu__"),
        "u_max": Field("vector", "input upper bound", length="__nu__"),
        "x_min": Field("vector", "state lower bound (may be -inf)", length="__nx__", finite=False),
        "x_max": Field("vector", "state upper bound (may be inf)", length="__nx__", finite=False),
        "r": Field("float", "energy weight: R = r I in the running cost", **NONNEGATIVE),
        "r_values": Field("vector", "the small and large r compared by evaluate/figures", low=0.0),
        "rho0": Field("float", "rho(n) = rho0 exp(-rho_decay n^2)", **POSITIVE),
        "rho_decay": Field("float", "decay of rho(n) over the updates n", **NONNEGATIVE),
        "info_weight": Field("float", "weight of exp(-rho I) in the running cost", **POSITIVE),
        "barrier_weight": Field("float", "weight of the exponential barriers", **NONNEGATIVE),
        "barrier_slope": Field("float", "slope of the exponential barriers", **POSITIVE),
    },
    "belief": {
        "prior_mean": Field("vector", "mu_0", length="__dtheta__"),
        "prior_cov": Field("matrix", "Sigma_0 (symmetric positive definite)", length="__dtheta__"),
        "form": Field("str", "trajectory cross-covariance form", choices=("exact", "paper")),
        "eps": Field("float", "stop when ||Sigma||_F^2 < eps", **POSITIVE),
        "n_max": Field("int", "maximum number of belief updates", low=1),
        "nearest": Field("str", "distance for the recognised object", choices=("euclidean", "mahalanobis")),
        "decide": Field(
            "str",
            "the recognised object: nearest to the final mean (nearest, the paper's) or the largest "
            "likelihood of the touches under each object (likelihood: infoctl.inference.database)",
            choices=("nearest", "likelihood"),
            required=False,
            default="nearest",
        ),
        "decide_gp": Field(
            "str",
            "decide = likelihood: the GP that scores the touches: the scenario's (model) or, for a "
            "sparse GP, the full GP on its training set and hyper-parameters (full: "
            "infoctl.inference.database.decision_gp)",
            choices=("model", "full"),
            required=False,
            default="model",
        ),
        "history": Field(
            "str",
            "what each update conditions on: every touch so far, jointly (all: infoctl.OnlineBelief "
            "from the prior) or the last touch from the previous belief (touch)",
            choices=("all", "touch"),
            required=False,
            default="all",
        ),
        "stop": Field(
            "str",
            "when an episode stops before n_max: ||Sigma||_F^2 < eps (sigma, the paper's) or when the "
            "likelihood decision is settled (decision: the same object after stop_stable touches in a row, "
            "info-mpc: windows of T samples, and a margin >= stop_margin nats; "
            "infoctl.inference.database.RunningDecision)",
            choices=("sigma", "decision"),
            required=False,
            default="sigma",
        ),
        "stop_margin": Field(
            "float",
            "stop = decision: least log-likelihood margin (nats) of the best object over the second",
            low=0.0,
            required=False,
            default=0.0,
        ),
        "stop_stable": Field(
            "int",
            "stop = decision: touches in a row that must give the same object",
            low=1,
            required=False,
            default=2,
        ),
    },
    "solver": {
        "default": Field("str", "solver used by plan/recognize", choices=("ilqr", "ipopt", "fatrop")),
        "max_iter": Field("int", "iteration limit of either solver", low=1),
        "ilqr_tol_fun": Field("float", "iLQR stop when an accepted step lowers the cost by less", **POSITIVE),
        "ilqr_mu_al": Field(
            "float",
            "initial penalty of iLQR's augmented-Lagrangian state-bound loop",
            low=0.0,
            strict=True,
            required=False,
            default=1.0,
        ),
        "ilqr_al_tol_init": Field(
            "float",
            "iLQR's inner tolerances in the first AL outer iteration, times tol_fun and tol_grad",
            low=1.0,
            required=False,
            default=300.0,
        ),
        "ilqr_al_tol_factor": Field(
            "float",
            "factor on the inner tolerances after each AL outer iteration",
            low=0.0,
            strict=True,
            high=1.0,
            required=False,
            default=0.1,
        ),
        "ilqr_lambda_factor": Field(
            "float",
            "growth factor of iLQR's regularisation lambda (10, crocoddyl's, the default; Tassa's 1.6)",
            low=1.0,
            strict=True,
            required=False,
            default=10.0,
        ),
        "ilqr_regularization": Field(
            "str",
            "where iLQR's lambda goes: control (Quu + lambda I) or state (lambda/2 |dx_t|^2)",
            choices=("control", "state"),
            required=False,
            default="control",
        ),
        "ipopt_tol": Field("float", "IPOPT tolerance", **POSITIVE),
        "warm_start": Field(
            "bool",
            "start each plan after the first from the previous update's plan and multipliers "
            "(false: every plan from u_init, the paper's)",
            required=False,
            default=False,
        ),
    },
    "mpc": {
        "horizon": Field(
            "int",
            "info-mpc: receding horizon in control steps (default: planning.horizon)",
            low=1,
            required=False,
            default=None,
        ),
        "replan_every": Field(
            "int", "info-mpc: replan every k control steps", low=1, required=False, default=1
        ),
        "max_iter": Field(
            "int",
            "info-mpc: solver iterations per replan (1: real-time iteration)",
            low=1,
            required=False,
            default=1,
        ),
        "max_time_s": Field(
            "float",
            "info-mpc: stop after this many seconds of motion (default: belief.n_max touches)",
            low=0.0,
            strict=True,
            required=False,
            default=None,
        ),
        "belief_refresh": Field(
            "int",
            "info-mpc: rebuild the planning belief's factors every k control steps",
            low=1,
            required=False,
            default=10,
        ),
        "relinearize_every": Field(
            "int",
            "info-mpc: re-match the online belief's moments at its posterior every k control steps",
            low=1,
            required=False,
            default=10,
        ),
        "background_lag": Field(
            "int",
            "info-mpc: 0: the planning-belief refresh and the relinearisation on the control thread; "
            "L >= 1: by a background thread, each put to use L control steps after it starts",
            low=0,
            required=False,
            default=0,
        ),
        "window": Field(
            "int",
            "info-mpc: samples the online belief keeps before it re-anchors (infoctl.OnlineBelief)",
            low=1,
            required=False,
            default=300,
        ),
    },
    "gp": {
        "restarts": Field("int", "hyper-parameter restarts", low=1),
        "seed": Field("int", "seed of the restarts and the training noise", low=0),
        "min_noise_ratio": Field("float", "lower bound of noise_std / std(y)", **POSITIVE),
        "sparse_inducing": Field(
            "int",
            "0: full GP; M > 0: sparse FITC GP with M inducing inputs (infoctl.inference.sparse_gp)",
            low=0,
            high=MAX_INDUCING,
            required=False,
            default=0,
        ),
    },
}


def _check_number(where: str, v, f: Field, integer: bool) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise ConfigError(f"{where}: expected {'an integer' if integer else 'a number'}, got {v!r}")
    if integer and not (isinstance(v, int) or float(v).is_integer()):
        raise ConfigError(f"{where}: expected an integer, got {v!r}")
    if isinstance(v, int) and not -(2**63) <= v < 2**63:
        raise ConfigError(f"{where}: out of range, got {v!r}")
    if math.isnan(v):
        raise ConfigError(f"{where}: is NaN")
    if f.finite and math.isinf(v):
        raise ConfigError(f"{where}: must be finite, got {v!r}")
    if f.low is not None and (v <= f.low if f.strict else v < f.low):
        raise ConfigError(f"{where}: must be {'>' if f.strict else '>='} {f.low:g}, got {v!r}")
    if f.high is not None and v > f.high:
        raise ConfigError(f"{where}: must be <= {f.high:g}, got {v!r}")
    return int(v) if integer else float(v)


def _check(where: str, v, f: Field, length: int | None):
    if f.kind in ("float", "int"):
        return _check_number(where, v, f, f.kind == "int")
    if f.kind == "bool":
        if not isinstance(v, bool):
            raise ConfigError(f"{where}: expected true or false, got {v!r}")
        return v
    if f.kind == "str":
        if not isinstance(v, str):
            raise ConfigError(f"{where}: expected a string, got {v!r}")
        if f.choices and v not in f.choices:
            raise ConfigError(f"{where}: expected one of {', '.join(f.choices)}, got {v!r}")
        return v
    if f.kind == "strings":
        if not isinstance(v, list) or not v or not all(isinstance(s, str) and s for s in v):
            raise ConfigError(f"{where}: expected a non-empty list of names, got {v!r}")
        if len(set(v)) != len(v):
            raise ConfigError(f"{where}: names must be unique, got {v!r}")
        return list(v)
    if f.kind == "vector":
        if not isinstance(v, list):
            raise ConfigError(f"{where}: expected a list of numbers, got {v!r}")
        if length is not None and len(v) != length:
            raise ConfigError(f"{where}: expected {length} values, got {len(v)}")
        if not v:
            raise ConfigError(f"{where}: is empty")
        return np.array([_check_number(f"{where}[{i}]", e, f, False) for i, e in enumerate(v)])
    if f.kind == "rows":
        if not isinstance(v, list) or not v:
            raise ConfigError(f"{where}: expected a non-empty list of rows, got {v!r}")
        rows = [[e] if isinstance(e, int | float) and length == 1 else e for e in v]
        for i, r in enumerate(rows):
            if not isinstance(r, list) or (length is not None and len(r) != length):
                n = "" if length is None else f"{length} "
                raise ConfigError(f"{where}[{i}]: expected a list of {n}numbers, got {r!r}")
        if len({len(r) for r in rows}) > 1:
            raise ConfigError(f"{where}: rows of different lengths")
        return np.array(
            [
                [_check_number(f"{where}[{i}][{j}]", e, f, False) for j, e in enumerate(r)]
                for i, r in enumerate(rows)
            ]
        )
    if f.kind == "matrix":
        if not isinstance(v, list) or not all(isinstance(r, list) for r in v):
            raise ConfigError(f"{where}: expected a list of rows, got {v!r}")
        if length is not None and (len(v) != length or any(len(r) != length for r in v)):
            raise ConfigError(f"{where}: expected a {length} x {length} matrix, got {v!r}")
        return np.array(
            [
                [_check_number(f"{where}[{i}][{j}]", e, f, False) for j, e in enumerate(r)]
                for i, r in enumerate(v)
            ]
        )
    raise AssertionError(f.kind)


def _key(k) -> str:
    """A key as the message shows it: bare if TOML would write it bare, else quoted."""
    bare = isinstance(k, str) and k and all(c.isascii() and (c.isalnum() or c in "_-") for c in k)
    return k if bare else repr(k)


def validate(
    raw: dict,
    source: str,
    kind: str,
    schema: dict[str, dict[str, Field]],
    dims: dict[str, int],
    checks=None,
) -> dict:
    """Check a parsed scenario of ``kind`` against its ``schema`` (every section, common ones
    included); ``dims`` gives the lengths ``__nx__``, ``__nu__``, ``__dtheta__``; ``checks(out,
    source)`` runs the kind's own cross-field checks after the common ones. Returns sections of
    numpy-typed values."""
    known_top = {"kind", "name", "description", *schema}
    for k in raw:
        if k not in known_top:
            raise ConfigError(f"{source}: {_key(k)}: unknown key (known: {', '.join(sorted(known_top))})")
    for k in ("name", "description"):
        if k in raw and not isinstance(raw[k], str):
            raise ConfigError(f"{source}: {k}: expected a string, got {raw[k]!r}")
    out: dict[str, Any] = {
        "kind": kind,
        "name": raw.get("name", kind),
        "description": raw.get("description", ""),
    }
    for section, fields in schema.items():
        sec = raw.get(section)
        if sec is None:
            if any(f.required for f in fields.values()):
                raise ConfigError(f"{source}: {section}: missing section")
            sec = {}  # a section of optional keys only may be left out
        elif not isinstance(sec, dict):
            raise ConfigError(f"{source}: {section}: expected a table, got {sec!r}")
        for k in sec:
            if k not in fields:
                raise ConfigError(f"{source}: {section}.{_key(k)}: unknown key (known: {', '.join(fields)})")
        out[section] = {}
    # Two passes: lengths may refer to other keys ("object.names").
    for _ in range(2):
        for section, fields in schema.items():
            sec = raw.get(section) or {}  # left out (None): its defaults, as in the first pass
            for k, f in fields.items():
                where = f"{source}: {section}.{k}"
                if k in out[section]:
                    continue
                if k not in sec:
                    if f.required:
                        raise ConfigError(f"{where}: missing key ({f.doc})")
                    out[section][k] = f.default
                    continue
                length = f.length
                if isinstance(length, str):
                    if length in dims:
                        length = dims[length]
                    else:
                        s2, k2 = length.split(".")
                        if k2 not in out.get(s2, {}):
                            continue
                        length = len(out[s2][k2])
                out[section][k] = _check(where, sec[k], f, length)
    _cross_checks(out, source)
    if checks is not None:
        checks(out, source)
    return out


def _cross_checks(c: dict, source: str) -> None:
    p, b = c["planning"], c["belief"]
    for lo, hi in (("u_min", "u_max"), ("x_min", "x_max")):
        bad = np.nonzero(p[lo] > p[hi])[0]
        if bad.size:
            i = int(bad[0])
            raise ConfigError(f"{source}: planning.{lo}: {lo}[{i}] = {p[lo][i]:g} > {hi}[{i}] = {p[hi][i]:g}")
    out = np.nonzero((p["x0"] < p["x_min"]) | (p["x0"] > p["x_max"]))[0]
    if out.size:
        i = int(out[0])
        raise ConfigError(
            f"{source}: planning.x0: x0[{i}] = {p['x0'][i]:g} outside the state bounds "
            f"[{p['x_min'][i]:g}, {p['x_max'][i]:g}]"
        )
    if b["stop"] == "decision" and b["decide"] != "likelihood":
        raise ConfigError(
            f'{source}: belief.stop: "decision" stops on the likelihood decision, so it needs '
            f'belief.decide = "likelihood" (got "{b["decide"]}")'
        )
    S = b["prior_cov"]
    if not np.allclose(S, S.T):
        raise ConfigError(f"{source}: belief.prior_cov: not symmetric")
    with np.errstate(over="ignore", invalid="ignore"):
        w = np.linalg.eigvalsh(0.5 * S + 0.5 * S.T)
    # positive definite in floating point: a condition number below 1e12 (Cholesky of the prior
    # and of every later belief must succeed)
    if not np.all(np.isfinite(w)) or w.min() <= 1e-12 * w.max():
        raise ConfigError(f"{source}: belief.prior_cov: not positive definite (eigenvalues {w})")


def read_toml(path) -> dict:
    """The parsed TOML of a scenario file; ConfigError when it is missing or not TOML."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: no such scenario file")
    try:
        return tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML ({e})") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a text file") from None


def content_hash(obj) -> str:
    """Stable hash of a JSON-able object (the cache key of fitted models)."""
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=_jsonable).encode()).hexdigest()[:16]


def _jsonable(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(type(o).__name__)
