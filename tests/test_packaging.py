"""The package layout: every source package is installed, and kernels/ lands inside shprobe."""

from __future__ import annotations

import sys
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

import shprobe

REPO = Path(__file__).resolve().parent.parent


def _setuptools_table() -> dict:
    return tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]


def test_every_source_package_is_listed():
    table = _setuptools_table()
    listed = set(table["packages"])
    mapping = table["package-dir"]
    for name, folder in mapping.items():
        for init in (REPO / folder).rglob("__init__.py"):
            rel = init.parent.relative_to(REPO / folder)
            pkg = ".".join([name, *rel.parts]) if rel.parts else name
            assert pkg in listed, f"{pkg} ({init.parent}) is not in pyproject's packages"


def test_no_bare_top_level_packages():
    table = _setuptools_table()
    assert all(p == "shprobe" or p.startswith("shprobe.") for p in table["packages"])
    assert table["package-dir"]["shprobe.kernels"] == "kernels"


def test_kernels_import_as_shprobe_kernels():
    import shprobe.kernels.sh as ksh

    assert Path(ksh.__file__).parent.name == "kernels"
    assert ksh.__name__ == "shprobe.kernels.sh"


def test_version_matches_metadata():
    from importlib.metadata import version

    assert shprobe.__version__ == version("shprobe")
