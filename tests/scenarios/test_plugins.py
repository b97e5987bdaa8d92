"""Scenario kinds from installed packages (entry points of the group infoctl.scenarios): an
entry point is simulated by a temporary package on sys.path and a patched
``importlib.metadata.entry_points`` (nothing is installed)."""

from __future__ import annotations

import importlib.metadata
import sys
from pathlib import Path

import pytest

from infoctl.config import ConfigError
from infoctl.scenarios import base

ROOT = Path(__file__).resolve().parents[2]
GRIPPER = ROOT / "models" / "gripper" / "gripper.toml"

PLUGIN = """
import dataclasses
from infoctl.scenarios.base import get_kind
LOADED = True
# a lab's kind: here the custom kind under another name (a real plugin builds its own ScenarioKind)
KIND = dataclasses.replace(get_kind("custom"), name="{name}")
"""


@pytest.fixture
def plugins(tmp_path, monkeypatch):
    """Install (on sys.path only) a plugin package ``lab_kinds`` with the kinds ``lab`` (a
    ScenarioKind), ``labmod`` (a module with KIND), ``broken`` (raises on import) and ``notakind``."""
    pkg = tmp_path / "lab_kinds"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "good.py").write_text(PLUGIN.format(name="lab"))
    (pkg / "mod.py").write_text(PLUGIN.format(name="labmod"))
    (pkg / "broken.py").write_text("raise RuntimeError('the lab forgot a dependency')\n")
    (pkg / "bad.py").write_text("KIND = 42\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    EP = importlib.metadata.EntryPoint
    eps = [
        EP("lab", "lab_kinds.good:KIND", base.ENTRY_POINT_GROUP),
        EP("labmod", "lab_kinds.mod", base.ENTRY_POINT_GROUP),
        EP("broken", "lab_kinds.broken:KIND", base.ENTRY_POINT_GROUP),
        EP("notakind", "lab_kinds.bad:KIND", base.ENTRY_POINT_GROUP),
        EP("arm", "lab_kinds.broken:KIND", base.ENTRY_POINT_GROUP),  # may not shadow a bundled kind
        EP("other", "x:y", "some.other.group"),
    ]
    real = importlib.metadata.entry_points

    def entry_points(**params):
        if params.get("group") == base.ENTRY_POINT_GROUP:
            return importlib.metadata.EntryPoints(e for e in eps if e.group == base.ENTRY_POINT_GROUP)
        return real(**params)

    monkeypatch.setattr(importlib.metadata, "entry_points", entry_points)
    registry = dict(base._REGISTRY)
    yield
    base._REGISTRY.clear()
    base._REGISTRY.update(registry)
    for m in [m for m in sys.modules if m.startswith("lab_kinds")]:
        del sys.modules[m]


def test_kinds_are_listed_by_name_without_importing_them(plugins):
    names = base.kind_names()
    assert {"arm", "finger", "custom", "lab", "labmod", "broken", "notakind"} <= set(names)
    assert "other" not in names
    assert "lab_kinds.good" not in sys.modules and "lab_kinds.broken" not in sys.modules


def test_a_plugin_kind_loads_only_itself_and_runs(plugins, tmp_path):
    # the GP comes from $INFOCTL_CACHE (content-keyed, shared with the gripper's other tests)
    text = GRIPPER.read_text().replace('kind = "custom"', 'kind = "lab"')
    text = text.replace('module = "gripper.py"', f'module = "{(GRIPPER.parent / "gripper.py").as_posix()}"')
    f = tmp_path / "lab.toml"
    f.write_text(text)
    sc = base.load(f)
    assert sc.kind == "lab" and sc.spec.name == "lab" and sc.gp.N == 288
    assert "lab_kinds.good" in sys.modules and "lab_kinds.mod" not in sys.modules
    assert "lab_kinds.broken" not in sys.modules
    assert base.get_kind("labmod").name == "labmod"  # a module's KIND


def test_broken_plugins_are_clean_errors(plugins):
    with pytest.raises(ConfigError, match="kind: 'broken' .*cannot load it \\(RuntimeError: the lab forgot"):
        base.get_kind("broken")
    with pytest.raises(ConfigError, match="kind: 'notakind' .*expected a ScenarioKind"):
        base.get_kind("notakind")
    with pytest.raises(ConfigError, match="f.toml: kind: 'broken'"):
        base.validate({"kind": "broken"}, "f.toml")
    assert base.get_kind("arm").name == "arm"  # the bundled arm, not the entry point


def test_register_kind_is_public():
    import infoctl

    assert infoctl.register_kind is base.register and infoctl.ScenarioKind is base.ScenarioKind
    with pytest.raises(TypeError, match="expected a ScenarioKind"):
        infoctl.register_kind(object())
