"""results.installed_version (the versions recorded with every result, read without importing
the package or importlib.metadata). Reference: importlib.metadata.version."""

from __future__ import annotations

import importlib.metadata
import subprocess
import sys

import pytest

from infoctl.results import installed_version


@pytest.mark.parametrize("name", ["scipy", "matplotlib", "numpy", "casadi"])
def test_the_version_is_the_metadata_one(name):
    assert installed_version(name) == importlib.metadata.version(name)


def test_a_missing_package_is_not_installed():
    assert installed_version("no_such_package_infoctl") == "not installed"


def test_neither_scipy_nor_matplotlib_is_imported():
    code = (
        "import sys; from infoctl.results import versions; v = versions()\n"
        "print(v['scipy'] != '', 'scipy' in sys.modules, 'matplotlib' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["True", "False", "False"]
