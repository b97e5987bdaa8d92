"""The sections of a scenario from a user's own files (``kind = "custom"``), their sizes and
their cross-field checks.

The sizes are the file's: nx = len(planning.x0), nu = len(planning.u_min) and dtheta =
len(belief.prior_mean); every other vector is checked against them.
"""

from __future__ import annotations

from ...config import ConfigError, Field

__all__ = ["SCHEMA", "dims", "check"]

SCHEMA: dict[str, dict[str, Field]] = {
    "custom": {
        "module": Field(
            "str",
            "Python file defining dynamics(x, u, theta), step(x, u, theta, rng), observe(x, theta, rng) "
            "and optionally training_data(rng) (relative to the scenario file)",
        ),
        "dynamics": Field(
            "str",
            '"module" (the module\'s dynamics) or "narx:MODEL.npz" (a model of infoctl identify, '
            "relative to the scenario file)",
            required=False,
            default="module",
        ),
        "barrier_lo": Field(
            "vector",
            "lower positions of the exponential barriers (-inf: none; default planning.x_min)",
            length="__nx__",
            finite=False,
            required=False,
        ),
        "barrier_hi": Field(
            "vector",
            "upper positions of the exponential barriers (inf: none; default planning.x_max)",
            length="__nx__",
            finite=False,
            required=False,
        ),
    },
    "training": {
        "file": Field(
            "str",
            ".npz with X (N, nx), Theta (N, dtheta), Y (N, dy) (relative to the scenario file); "
            "default: the module's training_data(rng)",
            required=False,
        ),
    },
    "object": {
        "names": Field("strings", "object names (used by --object)"),
        "database": Field("rows", "theta of each object: a list of dtheta numbers each", length="__dtheta__"),
    },
    "controllers": {
        "target": Field("vector", "x_d of the PD baselines", length="__nx__", required=False),
        "pd_high": Field("vector", "[kp, kd] of the high-gain PD", length=2, low=0.0, required=False),
        "pd_low": Field("vector", "[kp, kd] of the low-gain PD", length=2, low=0.0, required=False),
    },
}


def dims(raw: dict) -> dict:
    """``__nx__``, ``__nu__``, ``__dtheta__`` from the file (None where the key is not a list: its
    own check then reports it)."""

    def n(section: str, key: str):
        v = raw.get(section, {}).get(key) if isinstance(raw.get(section), dict) else None
        return len(v) if isinstance(v, list) and v else None

    return {
        "__nx__": n("planning", "x0"),
        "__nu__": n("planning", "u_min"),
        "__dtheta__": n("belief", "prior_mean"),
    }


def check(c: dict, source: str) -> None:
    """One theta per object name; the [controllers] keys all or none, and the PD convention."""
    names, db = c["object"]["names"], c["object"]["database"]
    if db.shape[0] != len(names):
        raise ConfigError(
            f"{source}: object.database: expected one row per name ({len(names)}), got {db.shape[0]}"
        )
    ctl = c["controllers"]
    given = [k for k in ("target", "pd_high", "pd_low") if ctl[k] is not None]
    if given and len(given) < 3:
        missing = sorted({"target", "pd_high", "pd_low"} - set(given))
        raise ConfigError(f"{source}: controllers: missing key {', '.join(missing)} (give all three or none)")
    nx, nu = len(c["planning"]["x0"]), len(c["planning"]["u_min"])
    if given and nx != 2 * nu:
        raise ConfigError(
            f"{source}: controllers: the PD baselines take the state as (q, qdot) pairs, one per input "
            f"(nx = 2 nu), got nx = {nx}, nu = {nu}"
        )
    d = c["custom"]["dynamics"]
    if d != "module" and not (d.startswith("narx:") and len(d) > 5):
        raise ConfigError(f'{source}: custom.dynamics: expected "module" or "narx:FILE.npz", got {d!r}')
