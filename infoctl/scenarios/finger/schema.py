"""The finger's sections of a scenario file (``kind = "finger"``)."""

from __future__ import annotations

from ...config import MAX_GAIN, POSITIVE, Field

__all__ = ["SCHEMA", "DIMS"]

SCHEMA: dict[str, dict[str, Field]] = {
    "finger": {
        "data": Field(
            "str", "artefact with the GP training set, NARX model and manifold (relative to the file)"
        ),
        "sensor_noise": Field(
            "vector", "std of the tactile features (pressure, stiffness, rubbing)", length=3, **POSITIVE
        ),
    },
    "controllers": {
        "target": Field("vector", "x_d of the PD baselines", length=4),
        "pd_high": Field("vector", "[kp, kd] of the high-gain PD (per joint)", length=2, low=0.0),
        "pd_low": Field("vector", "[kp, kd] of the low-gain PD (per joint)", length=2, low=0.0),
        "max_gain": MAX_GAIN,
    },
}

DIMS = {"__nx__": 4, "__nu__": 2, "__dtheta__": 2}
