"""The scenario loader and the config validation: only ConfigErrors, one line naming the key.

``validate`` (infoctl.scenarios.base, with the schema machinery of infoctl.config) on the
shipped scenario files, mutated at random (hypothesis) and by a table of single changes.
"""

from __future__ import annotations

import copy
import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from support import MODELS, RAWS

from infoctl.config import ConfigError
from infoctl.scenarios.base import validate

VALUES = st.one_of(
    st.text(max_size=5),
    st.integers(min_value=-(10**30), max_value=10**30),
    st.sampled_from([0, -1, 1, 2**63, -(2**64), 10**400]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308, 5e-324]),
    st.booleans(),
    st.none(),
    st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=5),
    st.lists(st.lists(st.floats(-1e3, 1e3), max_size=3), max_size=3),
    st.sampled_from([[[1e308, 1e308], [1e308, 1e308]], [[1.0, 1.0], [1.0, 1.0]], [[1e308]], [[0.0]]]),
    st.lists(st.one_of(st.text(max_size=3), st.integers(), st.lists(st.integers(), max_size=2)), max_size=4),
    st.dictionaries(st.text(max_size=3), st.integers(), max_size=2),
)


def _mutate(raw: dict, data) -> dict:
    raw = copy.deepcopy(raw)
    for _ in range(data.draw(st.integers(1, 3), label="n")):
        tables = sorted(k for k, v in raw.items() if isinstance(v, dict))
        op = data.draw(st.sampled_from(["top", "del", "set", "elem", "len", "nest", "unknown", "empty"]))
        if op == "top" or not tables:
            raw[data.draw(st.sampled_from([*sorted(raw), "zzz"]))] = data.draw(VALUES)
            continue
        sec = raw[data.draw(st.sampled_from(tables))]
        if op == "unknown":
            sec[data.draw(st.text(min_size=1, max_size=4))] = data.draw(VALUES)
            continue
        if op == "empty" or not sec:
            sec.clear()
            continue
        key = data.draw(st.sampled_from(sorted(sec)))
        v = sec[key]
        if op == "del":
            del sec[key]
        elif op == "set":
            sec[key] = data.draw(VALUES)
        elif op == "elem" and isinstance(v, list) and v:
            v[data.draw(st.integers(0, len(v) - 1))] = data.draw(VALUES)
        elif op == "len" and isinstance(v, list):
            sec[key] = v[: data.draw(st.integers(0, len(v)))] + data.draw(
                st.lists(st.floats(-5, 5), max_size=3)
            )
        elif op == "nest":
            sec[key] = [v, v] if data.draw(st.booleans()) else [[v]]
        else:
            sec[key] = data.draw(VALUES)
    return raw


@pytest.mark.parametrize("raw", RAWS, ids=[p.stem for p in MODELS])
@settings(max_examples=250, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_loader_raises_only_config_errors(raw, data):
    bad = _mutate(raw, data)
    try:
        validate(bad, "f.toml")
    except ConfigError as e:
        msg = str(e)
        assert msg.startswith("f.toml: ") and "\n" not in msg, msg


@pytest.mark.parametrize("raw", RAWS, ids=[p.stem for p in MODELS])
def test_shipped_scenarios_validate(raw):
    assert validate(raw, "f.toml")["kind"] == raw["kind"]


LOADER = [
    ({"kind": ["arm"]}, "f.toml: kind: expected one of arm, custom, finger, got ['arm']"),
    ({"name": 3}, "f.toml: name: expected a string, got 3"),
    (("planning", "horizon", 2**64), "f.toml: planning.horizon: out of range"),
    (("planning", "dt", 10**400), "f.toml: planning.dt: out of range"),
    (("training", "grid", [7.5, 7]), "f.toml: training.grid: expected integers, got [7.5, 7.0]"),
    (("training", "grid", [100, 100]), "30000 training points, more than the GP handles (5000)"),
    (("belief", "prior_cov", [[1.0, 2.0], [3.0]]), "f.toml: belief.prior_cov: expected a 1 x 1 matrix"),
    (("planning", "x0", [[0.0], [0.0]]), "f.toml: planning.x0[0]: expected a number, got [0.0]"),
    (("object", "names", []), "f.toml: object.names: expected a non-empty list of names"),
    (("object", "names", ["a", "a", "b"]), "f.toml: object.names: names must be unique"),
    (("object", "database", [1.0, 3.0]), "f.toml: object.database: expected 3 values, got 2"),
    (("training", "q_range", [1.0, -1.0]), "training.q_range: expected [low, high] with low < high"),
    (("solver", "default", True), "f.toml: solver.default: expected a string, got True"),
    (("gp", "seed", -1), "f.toml: gp.seed: must be >= 0, got -1"),
    (("solver", "ilqr_al_tol_init", 0.5), "f.toml: solver.ilqr_al_tol_init: must be >= 1, got 0.5"),
    (("solver", "ilqr_al_tol_factor", 2.0), "f.toml: solver.ilqr_al_tol_factor: must be <= 1, got 2.0"),
    (
        ("solver", "ilqr_regularization", "states"),
        "f.toml: solver.ilqr_regularization: expected one of control, state, got 'states'",
    ),
    (("solver", "ilqr_lambda_factor", 1.0), "f.toml: solver.ilqr_lambda_factor: must be > 1, got 1.0"),
    (("solver", "warm_start", "yes"), "f.toml: solver.warm_start: expected true or false, got 'yes'"),
    (("planning", "x_min", [-math.inf, -math.nan]), "f.toml: planning.x_min[1]: is NaN"),
    (("controllers", None, None), "f.toml: controllers: missing section"),
    (("arm", None, {}), "f.toml: arm.mass: missing key"),
]


def test_loader_prior_cov_singular_in_floating_point():
    finger = next((r for r in RAWS if r["kind"] == "finger"), None)
    if finger is None:
        pytest.skip("models/finger.toml not present")
    for cov in ([[1e308, 1e308], [1e308, 1e308]], [[1.0, 1.0], [1.0, 1.0 + 1e-14]]):
        raw = copy.deepcopy(finger)
        raw["belief"]["prior_cov"] = cov
        with pytest.raises(
            ConfigError, match=r"^f.toml: belief.prior_cov: not positive definite \(eigenvalues"
        ):
            validate(raw, "f.toml")


@pytest.mark.parametrize("change,message", LOADER, ids=[m[:40] for _, m in LOADER])
def test_loader_messages(change, message):
    raw = copy.deepcopy(RAWS[0])
    if isinstance(change, dict):
        raw |= change
    else:
        sec, key, value = change
        if key is None and value is None:
            del raw[sec]
        elif key is None:
            raw[sec] = value
        else:
            raw[sec][key] = value
    with pytest.raises(ConfigError) as e:
        validate(raw, "f.toml")
    assert message in str(e.value)
