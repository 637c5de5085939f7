"""README.md's examples run as pasted: every ```python block, and every ```bash block but the
first (the install commands, which CI runs itself). The ```sh blocks are for a machine with a
GPU: here their commands are only checked to name real markers, modules and options."""

from __future__ import annotations

import argparse
import importlib
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

from shprobe.commands import bench as bench_cmd

README = Path(__file__).resolve().parent.parent / "README.md"


def fenced_blocks(text: str, language: str) -> list[str]:
    """The bodies of the ```language fenced blocks of a Markdown text, in order."""
    return [m.group(1) for m in re.finditer(rf"^```{language}[ \t]*\n(.*?)^```[ \t]*$", text, re.S | re.M)]


def shell_env() -> dict:
    """The environment a pasted command sees: this interpreter's scripts (``shprobe``) on PATH."""
    env = dict(os.environ)
    env["PATH"] = os.pathsep.join([str(Path(sys.executable).parent), env.get("PATH", "")])
    return env


TEXT = README.read_text(encoding="utf-8")
PYTHON = fenced_blocks(TEXT, "python")
BASH = fenced_blocks(TEXT, "bash")


def test_readme_has_the_blocks_this_file_runs():
    assert len(PYTHON) >= 1, "README.md lost its Python example"
    assert len(BASH) >= 1 and "pip install" in BASH[0], "the first bash block should be the install commands"


@pytest.mark.parametrize("index", range(len(PYTHON)))
def test_python_block_runs_as_pasted(index, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    namespace: dict = {"__name__": "__main__"}
    exec(compile(PYTHON[index], f"README.md python block {index + 1}", "exec"), namespace)
    if index == 0:  # "What it does": what its comments promise
        n = len(namespace["points"])
        assert n > 0 and namespace["normals"].shape == (n, 3)
        for name in ("E", "L"):
            value = np.asarray(namespace[name])
            assert value.shape == (n, 3) and np.all(np.isfinite(value)), name
        ref = namespace["ref"]
        assert ref.mean.shape == ref.stderr.shape == (n, 3) and np.all(ref.mean >= 0)
        import shprobe

        saved = shprobe.ProbeVolume.load(tmp_path / "cornell.npz")
        assert saved.coefficients.shape == (saved.probe_count, (saved.order + 1) ** 2, 3)


def test_bash_blocks_after_the_install_commands_run(tmp_path):
    rest = BASH[1:]
    if not rest:
        pytest.skip("README.md has no bash block besides the install commands (which CI runs itself)")
    for block in rest:
        proc = subprocess.run(["bash", "-euo", "pipefail", "-c", block], capture_output=True, text=True,
                              env=shell_env(), cwd=tmp_path, timeout=600)
        assert proc.returncode == 0, proc.stderr


def test_gpu_commands_name_real_markers_modules_and_options():
    (block,) = fenced_blocks(TEXT, "sh")
    markers = tomllib.loads((README.parent / "pyproject.toml").read_text())["tool"]["pytest"]["ini_options"]["markers"]
    assert any(m.startswith("cuda:") for m in markers)
    suite = bench_cmd._suite()
    for line in block.splitlines():
        words = shlex.split(line, comments=True)
        if words[:3] == ["python3", "-m", "pytest"]:
            assert words[3] == "-m" and "cuda" in words[4]
        elif words[:2] == ["python3", "-m"] and words[2].startswith("benchmarks"):
            module = importlib.import_module(words[2].replace("benchmarks", suite.__package__, 1))
            if words[2] == "benchmarks":
                parser = argparse.ArgumentParser()
                suite.add_arguments(parser)
                args = parser.parse_args(words[3:])
                assert args.device == "cuda" and args.json
            else:
                assert hasattr(module, "main")
