"""``shprobe reference`` and ``shprobe render --reference`` end to end."""

from __future__ import annotations

import numpy as np
import pytest

from shprobe import reference
from shprobe.cli import main

scenes = pytest.importorskip("shprobe.scenes")


def test_reference_command_matches_api(tmp_path, capsys):
    points = np.array([[0.278, 0.0, 0.2795], [0.001, 0.27, 0.28]])
    normals = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    np.save(tmp_path / "p.npy", points)
    np.save(tmp_path / "n.npy", normals)
    out = tmp_path / "e.npz"
    rc = main(["reference", "cornell_box", "--points", str(tmp_path / "p.npy"), "--normals", str(tmp_path / "n.npy"),
               "--spp", "64", "--seed", "3", "-o", str(out), "--no-progress"])
    assert rc == 0
    data = np.load(out)
    api = reference.irradiance(scenes.load("cornell_box"), points, normals, spp=64, seed=3)
    np.testing.assert_array_equal(data["mean"], api.mean)
    np.testing.assert_array_equal(data["stderr"], api.stderr)
    assert int(data["spp"]) == 64
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []  # no temp file left


def test_render_command_writes_exr(tmp_path):
    from shprobe import Camera, read_exr

    out = tmp_path / "ref.exr"
    err = tmp_path / "err.exr"
    rc = main(["render", "furnace", "--reference", "--camera", "0", "0", "0.5", "0", "0", "-1", "60",
               "--size", "5", "3", "--spp", "16", "-o", str(out), "--stderr", str(err), "--no-progress"])
    assert rc == 0
    image, stderr = read_exr(out), read_exr(err)
    assert image.shape == stderr.shape == (3, 5, 3)
    api = reference.render(scenes.load("furnace"), Camera((0, 0, 0.5), (0, 0, -1), fov_y=60.0, width=5, height=3), spp=16)
    np.testing.assert_allclose(image, api.mean.astype(np.float32))
    np.testing.assert_allclose(stderr, api.stderr.astype(np.float32))


@pytest.mark.parametrize("operator", ["clamp", "reinhard", "aces"])
def test_reference_render_png_uses_the_tone_mapping_asked_for(tmp_path, operator):
    from PIL import Image

    from shprobe.imageio import read_exr, tonemap

    out, png = tmp_path / "ref.exr", tmp_path / "ref.png"
    rc = main(["render", "cornell_box", "--reference", "--camera", "0.278", "0.273", "-0.8", "0.278", "0.273", "0.28",
               "39.3", "--size", "6", "4", "--spp", "8", "-o", str(out), "--png", str(png), "--exposure", "1",
               "--tonemap", operator, "--no-progress"])
    assert rc == 0
    expected = np.round(tonemap(read_exr(out), exposure=1.0, operator=operator) * 255.0).astype(np.uint8)
    np.testing.assert_array_equal(np.asarray(Image.open(png).convert("RGB")), expected)


@pytest.mark.parametrize(
    "argv,message",
    [
        (["reference", "furnace", "--points", "{d}/p.npy", "--normals", "{d}/missing.npy", "--spp", "4", "-o", "{d}/e.npz"], "missing.npy"),
        (["reference", "furnace", "--points", "{d}/p.npy", "--normals", "{d}/n.npy", "--spp", "0", "-o", "{d}/e.npz"], "spp"),
        (["reference", "furnace", "--points", "{d}/p.npy", "--normals", "{d}/bad.npy", "--spp", "4", "-o", "{d}/e.npz"], "normals"),
        (["render", "furnace", "--reference", "--camera", "0", "0", "0", "0", "0", "0", "40", "--size", "4", "4", "--spp", "4", "-o", "{d}/x.exr"], "target"),
        (["render", "furnace", "--reference", "--camera", "0", "0", "1", "0", "0", "0", "40", "--size", "0", "4", "--spp", "4", "-o", "{d}/x.exr"], "width"),
    ],
)
def test_bad_input_is_one_line(tmp_path, capsys, argv, message):
    np.save(tmp_path / "p.npy", np.zeros((2, 3)))
    np.save(tmp_path / "n.npy", np.tile([0.0, 1.0, 0.0], (2, 1)))
    np.save(tmp_path / "bad.npy", np.zeros((2, 3)))  # zero normals
    rc = main([a.format(d=tmp_path) for a in argv])
    assert rc == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err and "Traceback" not in err
    assert not (tmp_path / "e.npz").exists() and not (tmp_path / "x.exr").exists()


def test_render_needs_a_mode(capsys):
    with pytest.raises(SystemExit) as info:
        main(["render", "furnace", "--camera", "0", "0", "1", "0", "0", "0", "40", "--size", "4", "4", "--spp", "4", "-o", "x.exr"])
    assert info.value.code == 2
    assert "--reference" in capsys.readouterr().err


def test_cluster_options_live_in_one_module_and_keep_their_old_place():
    from shprobe.commands import _cluster
    from shprobe.commands import reference as reference_command

    assert reference_command.add_cluster_options is _cluster.add_cluster_options
    assert reference_command.cluster_client is _cluster.cluster_client
