"""Bad input to ``scripts/finger_study.py --summary`` exits 2 with a message naming the flag."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[3]


def _main():
    spec = importlib.util.spec_from_file_location("finger_study", ROOT / "scripts" / "finger_study.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.main


@pytest.mark.parametrize(
    "argv,msg",
    [
        (["--summary", "DIR", "--budget"], "--budget: needs the scenario"),
        (["--summary", "DIR", "--budget-plot", "x.png"], "--budget-plot: needs --budget"),
        (["models/finger.toml", "--summary", "DIR", "--budget", "teapot"], "--budget: unknown object"),
        (["--summary", "DIR", "--stop-rules", "2"], "--stop-rules: expected STABLE:MARGIN"),
    ],
)
def test_summary_flags_exit_2(argv, msg, capsys, monkeypatch):
    monkeypatch.chdir(ROOT)
    with pytest.raises(SystemExit) as e:
        _main()(argv)
    assert e.value.code == 2
    assert msg in capsys.readouterr().err


def test_build_check_of_a_missing_root_exits_2(tmp_path, capsys):
    from infoctl.scenarios.finger.build import main

    with pytest.raises(SystemExit) as e:
        main(["--check", str(tmp_path / "nowhere")])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("error: --check ") and "finger.xml" in err
