"""Packaging metadata: one version string everywhere, and one list of supported CPython versions.

These run against whatever ``optistrain`` is installed: the editable install in development, the
repaired wheel in a fresh virtual environment under ``scripts/wheels.sh``.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from importlib.metadata import version as distribution_version
from pathlib import Path

import pytest

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

import optistrain

PYPROJECT = Path(__file__).resolve().parents[1] / "pyproject.toml"


def pyproject() -> dict:
    if not PYPROJECT.is_file():
        pytest.skip(f"{PYPROJECT} is absent (tests copied without the project file)")
    return tomllib.loads(PYPROJECT.read_text(encoding="utf-8"))


def test_version_is_the_distribution_version():
    assert optistrain.__version__ == distribution_version("optistrain")
    assert re.fullmatch(r"\d+\.\d+\.\d+([ab]|rc)?\d*", optistrain.__version__), optistrain.__version__


def test_version_is_defined_in_pyproject_only():
    meta = pyproject()["project"]
    assert "version" not in meta.get("dynamic", [])
    assert meta["version"] == optistrain.__version__


@pytest.mark.parametrize("how", ["script", "module"])
def test_cli_prints_one_version_string(how):
    if how == "script":
        script = shutil.which("optistrain", path=str(Path(sys.executable).parent))
        assert script, f"no optistrain console script beside {sys.executable}"
        cmd = [script, "--version"]
    else:
        cmd = [sys.executable, "-m", "optistrain", "--version"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout == f"optistrain {optistrain.__version__}\n"
    assert done.stderr == ""


def declared_pythons(meta: dict) -> list[str]:
    prefix = "Programming Language :: Python :: "
    return [c[len(prefix):] for c in meta["classifiers"] if re.fullmatch(r"3\.\d+", c[len(prefix):])]


def test_declared_pythons_agree_with_requires_python_and_cibuildwheel():
    data = pyproject()
    versions = declared_pythons(data["project"])
    assert versions, "no 'Programming Language :: Python :: 3.N' classifier"
    minors = [int(v.split(".")[1]) for v in versions]
    assert minors == list(range(minors[0], minors[-1] + 1)), f"gaps in the declared versions {versions}"
    assert data["project"]["requires-python"] == f">={versions[0]}"
    selectors = data["tool"]["cibuildwheel"]["build"].split()
    assert selectors == [f"cp3{m}-*" for m in minors]
    # The interpreter running this suite is one of them (the wheel check runs it on each).
    assert f"{sys.version_info.major}.{sys.version_info.minor}" in versions
