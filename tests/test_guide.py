"""docs/guide.md runs as written: its ```python, ```toml and ```bash blocks, in order, in one empty
folder (a TOML block is written to the file its first line names; the shell blocks run in the
slow test, ``-m slow``), and its manifest reference names every key the loader reads."""

from __future__ import annotations

import inspect
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest

from test_readme import shell_env

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

GUIDE = Path(__file__).resolve().parent.parent / "docs" / "guide.md"
TEXT = GUIDE.read_text(encoding="utf-8")
BLOCKS = [(m.group(1), m.group(2)) for m in
          re.finditer(r"^```(python|toml|bash)[ \t]*\n(.*?)^```[ \t]*$", TEXT, re.S | re.M)]


def _toml_name(block: str) -> str:
    first = block.splitlines()[0]
    m = re.fullmatch(r"#\s*([\w.-]+\.toml)\s*", first)
    assert m, f"a TOML block of the guide must name its file on its first line, got {first!r}"
    return m.group(1)


def run_guide(folder: Path, languages=("python", "toml", "bash")) -> list[tuple[int, str, str | None]]:
    """Run the guide's blocks of ``languages`` in order in ``folder``: ``[(block number, language, error or None)]``."""
    import os

    outcomes = []
    cwd = os.getcwd()
    os.chdir(folder)
    try:
        for k, (language, block) in enumerate(BLOCKS):
            if language not in languages:
                continue
            error = None
            if language == "toml":
                (folder / _toml_name(block)).write_text(block, encoding="utf-8")
            elif language == "python":
                try:
                    exec(compile(block, f"docs/guide.md block {k + 1}", "exec"), {"__name__": "__main__"})
                except Exception as exc:  # noqa: BLE001 - reported by the tests below
                    error = f"{type(exc).__name__}: {exc}"
            else:
                proc = subprocess.run(["bash", "-euo", "pipefail", "-c", block], capture_output=True, text=True,
                                      env=shell_env(), cwd=folder, timeout=600)
                if proc.returncode != 0:
                    error = f"exit {proc.returncode}: {proc.stderr.strip()}"
            outcomes.append((k + 1, language, error))
    finally:
        os.chdir(cwd)
    return outcomes


@pytest.fixture(scope="module")
def guide_run(tmp_path_factory):
    """The guide's Python and TOML blocks run in order in one folder (the shell blocks, each a few
    command-line runs of a few seconds, are in the slow test below)."""
    folder = tmp_path_factory.mktemp("guide")
    return folder, run_guide(folder, ("python", "toml"))


def test_guide_has_python_toml_and_bash_blocks():
    languages = [language for language, _ in BLOCKS]
    assert {"python", "toml", "bash"} <= set(languages)


def test_python_and_toml_blocks_run(guide_run):
    _, outcomes = guide_run
    failed = [o for o in outcomes if o[2] is not None]
    assert len(outcomes) >= 5 and failed == [], failed


@pytest.mark.slow
def test_every_block_runs_shell_included(tmp_path):
    outcomes = run_guide(tmp_path)
    failed = [o for o in outcomes if o[2] is not None]
    assert any(language == "bash" for _, language, _ in outcomes) and failed == [], failed
    assert (tmp_path / "yard.exr").is_file() and (tmp_path / "truth.exr").is_file()  # what the last commands write


def test_manifest_example_loads_as_documented(guide_run):
    """The guide's complete manifest gives the scene its comments describe."""
    import shprobe

    folder, _ = guide_run
    (name, block), = [(_toml_name(b), b) for lang, b in BLOCKS if lang == "toml"]
    doc = tomllib.loads(block)
    scene = shprobe.load_scene(folder / name)
    assert scene.name == doc["name"]
    assert scene.sun is not None and scene.sun.irradiance == tuple(doc["sun"]["irradiance"])
    np.testing.assert_allclose(scene.sun.angular_diameter, np.deg2rad(doc["sun"]["angular_diameter"]))
    np.testing.assert_allclose(np.linalg.norm(scene.sun.direction), 1.0)
    env = scene.environment
    assert env is not None and env.intensity == doc["environment"]["intensity"]
    np.testing.assert_allclose(env.rotation, np.deg2rad(doc["environment"]["rotation"]))
    by_name = {m.name: m for m in scene.materials}
    assert by_name["lamp"].emission == tuple(doc["mesh"][1]["materials"]["lamp"]["emission"])
    assert by_name["brick"].base_color == pytest.approx((0.60, 0.28, 0.20))  # the MTL's, kept
    ground = [m for m in scene.materials if m.base_color == tuple(doc["mesh"][0]["material"]["base_color"])]
    assert len(ground) == 1 and ground[0].roughness == doc["mesh"][0]["material"]["roughness"]
    # the statue: 1 m across once its centimetres are metres, on the ground, where the matrix puts it
    statue = np.array([m.name.startswith("vertex_color") for m in scene.materials])[scene.material_ids]
    corners = scene.positions[scene.indices[statue]].reshape(-1, 3)
    lo, hi = corners.min(axis=0), corners.max(axis=0)
    np.testing.assert_allclose(hi - lo, 1.0, atol=0.03)
    matrix = np.asarray(doc["mesh"][2]["matrix"])
    np.testing.assert_allclose(0.5 * (lo + hi), matrix[:3, 3] + [0.0, 0.5, 0.0], atol=0.03)
    assert lo[1] == pytest.approx(0.0, abs=1e-4)  # z-up was turned to +y up
    # the block: 3 m tall in the file, scaled by 1.2 in y
    brick = np.array([m.name == "brick" for m in scene.materials])[scene.material_ids]
    corners = scene.positions[scene.indices[brick]].reshape(-1, 3)
    assert corners[:, 1].max() == pytest.approx(3.0 * doc["mesh"][1]["scale"][1], rel=1e-6)


def test_guide_names_every_manifest_key():
    """Each key the manifest loader reads appears, as `key`, in the guide's manifest section."""
    from shprobe.scene import manifest as reader  # the manifest reader

    source = inspect.getsource(reader)
    source = source[source.index("class _Keys"):]  # the manifest reader: the calls that read a key
    keys = set(re.findall(r'\.(?:number|vector|string|boolean|raw|table_of|has)\(\s*"(\w+)"', source))
    assert {"unit_scale", "matrix", "angular_diameter", "procedural", "base_color"} <= keys  # the scan works
    section = TEXT[TEXT.index("## The TOML manifest"):TEXT.index("## Environment maps and suns")]
    missing = sorted(k for k in keys if f"`{k}`" not in section and f"`[{k}]`" not in section
                     and f"`[[{k}]]`" not in section and f"`[mesh.{k}]`" not in section)
    assert missing == [], f"docs/guide.md does not describe manifest keys {missing}"
