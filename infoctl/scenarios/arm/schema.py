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
    """The training grid: integers, and no more points than the (sparse) GP handles; ranges ordered."""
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
