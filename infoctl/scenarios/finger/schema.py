"""The finger's sections of a scenario file (``kind = "finger"``)."""

from __future__ import annotations

from ...config import MAX_GAIN, POSITIVE, Field

__all__ = ["SCHEMA", "DIMS", "dims"]

SCHEMA: dict[str, dict[str, Field]] = {
    "finger": {
        "data": Field(
            "str", "artefact with the GP training set, NARX model and manifold (relative to the file)"
        ),
        "sensor_noise": Field(
            "vector", "std of the tactile features (pressure, stiffness, rubbing)", length=3, **POSITIVE
        ),
        "dtheta": Field(
            "int",
            "dimension of theta in the artefact (its manifold's directions)",
            low=1,
            required=False,
            default=2,
        ),
    },
    "controllers": {
        "target": Field("vector", "x_d of the PD baselines", length=4),
        "pd_high": Field("vector", "[kp, kd] of the high-gain PD (per joint)", length=2, low=0.0),
        "pd_low": Field("vector", "[kp, kd] of the low-gain PD (per joint)", length=2, low=0.0),
        "max_gain": MAX_GAIN,
    },
}

#: The sizes with the default ``[finger] dtheta = 2``.
DIMS = {"__nx__": 4, "__nu__": 2, "__dtheta__": 2}


def dims(raw: dict) -> dict:
    """``DIMS`` with ``__dtheta__`` from ``[finger] dtheta`` (None when it is not a positive int:
    the key's own check then reports it)."""
    f = raw.get("finger")
    v = f.get("dtheta", 2) if isinstance(f, dict) else 2
    ok = isinstance(v, int) and not isinstance(v, bool) and v >= 1
    return DIMS | {"__dtheta__": v if ok else None}
