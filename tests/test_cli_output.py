"""What the CLI prints on a first run: the compile note, the default camera, every file written,
numbers to a few significant digits, and quick benchmarks without ratios."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys

import numpy as np
import pytest

from shprobe import cli, scenes
from shprobe.commands._progress import COMPILE_MESSAGE, announce_compiles, number_text, percent_text, rgb_text
from shprobe.imageio import read_exr

from _query_volumes import random_volume

NUMBER = r"[-+]?\d[\d.]*(?:e[-+]?\d+)?"


def numbers_after(text: str, label: str) -> np.ndarray:
    """The bracketed numbers printed after ``label``."""
    m = re.search(re.escape(label) + r" \[([^\]]*)\]", text)
    assert m, text
    return np.array([float(x) for x in m.group(1).split(",")])


def test_compile_note_only_when_warp_compiles(tmp_path):
    """A fresh kernel cache compiles (the note is printed first); the next run loads the cache silently."""
    env = dict(os.environ, WARP_CACHE_PATH=str(tmp_path / "warp-cache"))
    cmd = [sys.executable, "-m", "shprobe", "sh", "--order", "0"]
    cold = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300, cwd=tmp_path)
    assert cold.returncode == 0, cold.stderr
    assert cold.stderr.strip().splitlines() == [COMPILE_MESSAGE] and "order 0" in cold.stdout
    assert any((tmp_path / "warp-cache").iterdir())  # the modules were really built there
    warm = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300, cwd=tmp_path)
    assert warm.returncode == 0 and warm.stderr == "" and warm.stdout == cold.stdout


def test_announce_compiles_counts_builds_and_restores_warp(monkeypatch):
    from shprobe.commands import _progress

    module = _progress._warp_build_module()
    assert module is not None, "Warp's build functions moved: the compile note would never show"
    calls, said = [], []
    monkeypatch.setattr(module, "build_cpu", lambda *a, **k: calls.append(a))
    original = module.build_cpu
    with announce_compiles(write=said.append) as state:
        module.build_cpu("one")
        module.build_cpu("two")
        with announce_compiles(write=said.append):  # nested: still one note
            module.build_cpu("three")
    assert said == [COMPILE_MESSAGE] and state["compiled"] == 3 and len(calls) == 3
    assert module.build_cpu is original


def test_number_formats():
    assert number_text(0.000123456) == "0.000123" and number_text(123456.0) == "1.23e+05"
    assert number_text(0.0) == "0" and number_text(float("nan")) == "-"
    assert rgb_text([1.0, 0.04567, 12.345]) == "[1, 0.0457, 12.3]"
    assert percent_text(0.12345) == "12.3%" and percent_text(float("inf")) == "-"


@pytest.fixture
def volume_path(tmp_path):
    vol = random_volume(np.random.default_rng(5), resolution=(3, 3, 3), spacing=0.2, origin=(0.08, 0.08, 0.08),
                        invalid_fraction=0.0)
    return vol.save(tmp_path / "vol.npz")


def test_render_without_camera_uses_the_default_view(tmp_path, capsys, volume_path):
    from shprobe.render import render
    from shprobe.camera import default_camera
    from shprobe.volume import ProbeVolume

    out, png = tmp_path / "a.exr", tmp_path / "a.png"
    rc = cli.main(["render", "cornell_box", str(volume_path), "--mode", "irradiance", "--size", "10", "8",
                   "-o", str(out), "--png", str(png)])
    printed = capsys.readouterr().out
    assert rc == 0
    scene = scenes.load("cornell_box")
    cam = default_camera(scene, (10, 8))
    image = read_exr(out)
    np.testing.assert_allclose(image, render(scene, ProbeVolume.load(volume_path), cam, mode="irradiance"), rtol=1e-6)
    assert f"wrote {out}: 10x8" in printed and f"wrote {png}" in printed and png.stat().st_size > 0
    mean = numbers_after(printed, "mean irradiance")
    np.testing.assert_allclose(mean, image.reshape(-1, 3).mean(axis=0), rtol=5e-3)  # 3 significant digits
    m = re.search(r"--camera ((?:" + NUMBER + r" ?){7})\)", printed)
    assert m, printed
    np.testing.assert_allclose([float(x) for x in m.group(1).split()], [*cam.eye, *cam.target, cam.fov_y], rtol=5e-3)


def test_reference_render_default_view_and_files(tmp_path, capsys):
    out, err_path = tmp_path / "r.exr", tmp_path / "se.exr"
    rc = cli.main(["render", "cornell_box", "--reference", "--spp", "2", "--size", "6", "4", "--no-progress",
                   "-o", str(out), "--stderr", str(err_path)])
    printed = capsys.readouterr().out
    assert rc == 0 and f"wrote {out}: 6x4, 2 spp" in printed and f"wrote {err_path}" in printed
    assert "the default view of cornell_box" in printed
    np.testing.assert_allclose(numbers_after(printed, "mean radiance"), read_exr(out).reshape(-1, 3).mean(axis=0),
                               rtol=5e-3)


def test_query_and_reference_print_rounded_means(tmp_path, capsys, volume_path):
    np.save(tmp_path / "p.npy", np.array([[0.2, 0.2, 0.2], [0.3, 0.1, 0.25], [0.1, 0.4, 0.3]]))
    np.save(tmp_path / "n.npy", np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]))
    files = ["--points", str(tmp_path / "p.npy"), "--normals", str(tmp_path / "n.npy")]
    assert cli.main(["query", str(volume_path), *files, "-o", str(tmp_path / "e.npy")]) == 0
    printed = capsys.readouterr().out
    assert printed.startswith(f"wrote {tmp_path / 'e.npy'}: 3 points")
    np.testing.assert_allclose(numbers_after(printed, "mean irradiance"), np.load(tmp_path / "e.npy").mean(axis=0),
                               rtol=5e-3)
    for spp in ("1", "8"):
        assert cli.main(["reference", "cornell_box", *files, "--spp", spp, "--no-progress",
                         "-o", str(tmp_path / "r.npz")]) == 0
        printed = capsys.readouterr().out
        data = np.load(tmp_path / "r.npz")
        np.testing.assert_allclose(numbers_after(printed, "mean"), data["mean"].mean(axis=0), rtol=5e-3)
        assert "nan" not in printed
        if spp == "1":
            assert "no standard error from 1 sample per point" in printed
        else:
            lit = data["mean"] > 0
            worst = float(np.max(data["stderr"][lit] / data["mean"][lit]))
            shown = float(re.search(r"largest relative standard error (" + NUMBER + ")%", printed).group(1))
            assert shown == pytest.approx(100.0 * worst, rel=5e-3)


def test_quick_bench_prints_no_ratios(tmp_path, capsys):
    path = tmp_path / "quick.json"
    rc = cli.main(["bench", "--quick", "--only", "sh", "--repeats", "1", "--json", str(path)])
    printed = capsys.readouterr().out
    assert rc == 0
    assert "x numpy" not in printed and "x embreex" not in printed
    assert "--quick sizes only check that the benchmarks run" in printed
    doc = json.loads(path.read_text())
    assert any("ratio_vs_numpy" in r for r in doc["results"])  # the JSON keeps every field
    table = [line for line in printed.splitlines() if line.startswith("sh_")]
    assert len(table) == len(doc["results"])


def test_warnings_are_one_line_without_a_source_location(tmp_path, capsys):
    """A warning raised anywhere under a command prints as ``warning: ...`` on stderr, no file:line, no code."""
    from shprobe.cli import main

    mesh = tmp_path / "m.obj"
    mesh.write_text("mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nusemtl a\nf 1 2 3\n")
    (tmp_path / "m.mtl").write_text("newmtl a\nKd 0.5 0.5 0.5\nKs 1 1 1\nNs 10\n")
    assert main(["scene", "info", str(mesh)]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert err and all(line.startswith("warning: ") for line in err)
    assert not any(".py:" in line for line in err)
