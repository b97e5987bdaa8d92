"""The arm's sections of a scenario file (``kind = "arm"``) and their cross-field checks."""

from __future__ import annotations

from ...config import (
    MAX_GAIN,
    MAX_SPARSE_TRAINING_POINTS,
    MAX_TRAINING_POINTS,
    NONNEGATIVE,
    POSITIVE,
    ConfigError,
    Field,
)

__all__ = ["SCHEMA", "DIMS", "check"]

SCHEMA: dict[str, dict[str, Field]] = {
    "arm": {
        "mass": Field("float", "link mass (kg), uniform rod", **POSITIVE),
        "length": Field("float", "link length, joint to tip (m)", **POSITIVE),
        "damping": Field("float", "joint damping b (N m s/rad)", **NONNEGATIVE),
        "gravity": Field("float", "gravity along -y (m/s^2)", **NONNEGATIVE),
        "friction_smoothing": Field(
            "float", "smoothing of sign/|.| in the planning model (m/s, N)", **POSITIVE
        ),
    },
    "object": {
        "stiffness": Field("float", "K (N/m)", **NONNEGATIVE),
        "friction": Field("float", "mu'", **NONNEGATIVE),
        "names": Field("strings", "object names (used by --object)"),
        "database": Field("vector", "theta = D of each object (N s/m)", length="object.names"),
        "sensor_noise": Field("vector", "std of the f1, f2 sensor noise (N)", length=2, **POSITIVE),
    },
    "training": {
        "grid": Field("vector", "grid points in (q, qdot)", length=2, low=2),
        "q_range": Field("vector", "q range of the grid (rad)", length=2),
        "qdot_range": Field("vector", "qdot range of the grid (rad/s)", length=2),
        "qdot_power": Field(
            "float",
            "spacing of the grid's qdot points: a sign(s) |s|^p for s evenly spaced in [-1, 1] "
            "(1: uniform; p > 1 denser near qdot = 0, where f2's sign switches; needs "
            "qdot_range = [-a, a])",
            low=1.0,
            high=4.0,
            required=False,
            default=1.0,
        ),
    },
    "controllers": {
        "target": Field("vector", "x_d of the PD baselines", length=2),
        "pd_high": Field("vector", "[kp, kd] of the high-gain PD", length=2, low=0.0),
        "pd_low": Field("vector", "[kp, kd] of the low-gain PD", length=2, low=0.0),
        "max_gain": MAX_GAIN,
    },
}

DIMS = {"__nx__": 2, "__nu__": 1, "__dtheta__": 1}


def check(c: dict, source: str) -> None:
    """The training grid: integers, and no more points than the (sparse) GP handles; ranges
    ordered; a qdot spacing power other than 1 needs a range symmetric about qdot = 0."""
    grid = c["training"]["grid"]
    if not all(float(g).is_integer() for g in grid):
        raise ConfigError(f"{source}: training.grid: expected integers, got {grid.tolist()}")
    n = int(grid[0]) * int(grid[1]) * len(c["object"]["database"])
    sparse = c["gp"]["sparse_inducing"] > 0
    cap = MAX_SPARSE_TRAINING_POINTS if sparse else MAX_TRAINING_POINTS
    if n > cap:
        raise ConfigError(
            f"{source}: training.grid: {int(grid[0])} x {int(grid[1])} x {len(c['object']['database'])} "
            f"objects = {n} training points, more than the {'sparse ' if sparse else ''}GP handles ({cap})"
        )
    for k in ("q_range", "qdot_range"):
        rng = c["training"][k]
        if not rng[0] < rng[1]:
            raise ConfigError(
                f"{source}: training.{k}: expected [low, high] with low < high, got {rng.tolist()}"
            )
    p, qd = c["training"]["qdot_power"], c["training"]["qdot_range"]
    if p != 1.0 and qd[0] != -qd[1]:
        raise ConfigError(
            f"{source}: training.qdot_power: {p:g} spaces the qdot points about qdot = 0 and needs "
            f"qdot_range = [-a, a], got {qd.tolist()}"
        )
