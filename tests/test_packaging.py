"""The package layout: every source package is installed, and kernels/ lands inside shprobe."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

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


def test_cli_version(capsys):
    from shprobe import cli

    with pytest.raises(SystemExit) as info:
        cli.main(["--version"])
    assert info.value.code == 0
    assert capsys.readouterr().out.strip() == f"shprobe {shprobe.__version__}"


def _pip(*args: str, cwd: Path) -> None:
    import subprocess

    subprocess.run([sys.executable, "-m", "pip", "--disable-pip-version-check", "-q", *args], cwd=cwd, check=True,
                   capture_output=True, text=True, timeout=600)


@pytest.mark.slow
def test_wheel_holds_only_the_shprobe_package(tmp_path):
    """``pip install .`` installs this wheel: everything lies under shprobe/ (kernels/ as shprobe/kernels/)."""
    import zipfile

    _pip("wheel", "--no-deps", "-w", str(tmp_path), str(REPO), cwd=tmp_path)
    (wheel,) = tmp_path.glob("shprobe-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    tops = {n.split("/")[0] for n in names}
    assert tops == {"shprobe", next(t for t in tops if t.endswith(".dist-info"))}, tops
    assert "shprobe/kernels/sh.py" in names and "shprobe/kernels/bake.py" in names
    assert any(n.startswith("shprobe/scenes/") for n in names)


@pytest.mark.slow
def test_editable_install_in_a_fresh_venv(tmp_path):
    """``pip install -e .`` in a new environment: shprobe.kernels imports, a bare ``kernels`` does not."""
    import subprocess
    import venv

    import sysconfig

    env_dir = tmp_path / "venv"
    venv.EnvBuilder(with_pip=True).create(env_dir)
    python = env_dir / "bin" / "python"
    # the dependencies from this environment (a path line: its own .pth files, shprobe's editable
    # finder among them, are not run), shprobe itself from the new install
    purelib = subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                             check=True, capture_output=True, text=True).stdout.strip()
    (Path(purelib) / "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    subprocess.run([str(python), "-m", "pip", "--disable-pip-version-check", "-q", "install", "--no-deps", "-e",
                    str(REPO)], check=True, capture_output=True, text=True, timeout=600)
    probe = ("import importlib.util, shprobe.kernels.sh as k; "
             "assert importlib.util.find_spec('kernels') is None; print(k.__name__, k.__file__)")
    out = subprocess.run([str(python), "-c", probe], cwd=tmp_path, check=True, capture_output=True, text=True,
                         timeout=300)
    name, file = out.stdout.split()
    assert name == "shprobe.kernels.sh" and Path(file) == REPO / "kernels" / "sh.py"
