"""Primary-ray renders from a probe volume, checked pixel by pixel against numpy."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pytest

import shprobe
from shprobe import scenes
from shprobe.bake import bake
from shprobe.camera import Camera
from shprobe.envmap import procedural_sky
from shprobe.errors import InvalidArgumentError, VolumeFormatError
from shprobe.grid import ProbeGrid
from shprobe.imageio import read_exr
from shprobe.render import add_volume_arguments, render, run_volume_render
from shprobe.scene import EnvironmentLight, Material, Scene
from shprobe.shade import shade_f64

from _query_volumes import random_volume, synthetic_volume

HALF = 2.0  # the ground quad spans [-HALF, HALF]^2 at y = 0


def ground_scene(emission=(0.0, 0.0, 0.0)) -> Scene:
    positions = np.array([[-HALF, 0, -HALF], [HALF, 0, -HALF], [HALF, 0, HALF], [-HALF, 0, HALF]], np.float32)
    # two triangles, counter-clockwise seen from above (+y)
    indices = np.array([[0, 2, 1], [0, 3, 2]], np.int32)
    mats = [Material(base_color=(0.6, 0.5, 0.3), roughness=0.4, metallic=0.3, emission=emission)]
    env = EnvironmentLight(procedural_sky(16, 32))
    return Scene(positions=positions, indices=indices, material_ids=np.zeros(2, np.int32), materials=mats,
                 environment=env, name="ground")


CAMERA = Camera(eye=(0.3, 1.5, 2.5), target=(0.0, 0.0, 0.0), fov_y=70.0, width=24, height=18)


def _ground_hits(camera):
    o, d = camera.generate_rays()
    t = np.where(d[:, 1] < 0, -o[:, 1] / np.where(d[:, 1] < 0, d[:, 1], -1.0), np.inf)
    p = o + d * t[:, None]
    hit = np.isfinite(t) & (np.abs(p[:, 0]) < HALF) & (np.abs(p[:, 2]) < HALF)
    return o, d, p, hit


def _ground_volume(rng):
    vol = random_volume(rng, resolution=(3, 2, 3), spacing=(1.5, 0.6, 1.5), origin=(-1.5, 0.2, -1.5),
                        invalid_fraction=0.2)
    return vol


@pytest.mark.parametrize("mode", ["full", "diffuse", "glossy", "irradiance"])
def test_render_matches_numpy_shading(device, rng, mode):
    scene = ground_scene(emission=(0.2, 0.1, 0.05))
    vol = _ground_volume(rng)
    img = render(scene, vol, CAMERA, mode=mode, device=device)
    assert img.shape == (CAMERA.height, CAMERA.width, 3) and img.dtype == np.float32
    o, d, p, hit = _ground_hits(CAMERA)
    # keep clear of the quad's edges and the triangles' shared diagonal (float32 ray hits)
    inner = hit & (np.abs(p[:, 0]) < HALF - 0.05) & (np.abs(p[:, 2]) < HALF - 0.05)
    assert inner.sum() > 100 and (~hit).sum() > 20
    m = scene.materials[0]
    n = np.tile([0.0, 1.0, 0.0], (inner.sum(), 1))
    expected = shade_f64(vol, p[inner], n, -d[inner], m.base_color, m.roughness, m.metallic, mode=mode)
    if mode != "irradiance":
        expected = expected + np.asarray(m.emission)
    got = img.reshape(-1, 3)[inner]
    np.testing.assert_allclose(got, expected, rtol=0, atol=5e-4 * np.abs(expected).max())
    # rays that leave the scene see the environment
    sky = scene.environment.radiance(d[~hit])
    np.testing.assert_allclose(img.reshape(-1, 3)[~hit], sky, rtol=2e-3, atol=1e-5)


def test_emission_shows_through_a_dark_volume(rng):
    scene = ground_scene(emission=(3.0, 2.0, 1.0))
    vol = _ground_volume(rng)
    vol.coefficients = np.zeros_like(vol.coefficients)
    img = render(scene, vol, CAMERA)
    _, _, _, hit = _ground_hits(CAMERA)
    np.testing.assert_allclose(img.reshape(-1, 3)[hit], np.tile([3.0, 2.0, 1.0], (hit.sum(), 1)), rtol=1e-6)


def test_validity_mode_colours_by_probe_state(rng):
    scene = ground_scene()
    vol = _ground_volume(rng)
    vol.state[:] = 0
    img = render(scene, vol, CAMERA, mode="validity")
    _, d, _, hit = _ground_hits(CAMERA)
    rgb = img.reshape(-1, 3)[hit]
    np.testing.assert_allclose(rgb[:, 1] / rgb[:, 0], 8.0, rtol=1e-4)  # all green (0.1, 0.8, 0.1)
    shading = 0.25 + 0.75 * np.abs(d[hit, 1])
    np.testing.assert_allclose(rgb[:, 1], 0.8 * shading, rtol=1e-4)
    vol.state[:] = 2
    vol.coefficients = vol.coefficients.copy()  # new arrays: a fresh upload
    rgb = render(scene, vol, CAMERA, mode="validity").reshape(-1, 3)[hit]
    np.testing.assert_allclose(rgb[:, 0] / rgb[:, 1], 9.0, rtol=1e-4)  # all red (0.9, 0.1, 0.1)


def test_probes_mode_draws_each_probe_with_its_own_sh(rng):
    scene = ground_scene()
    grid = ProbeGrid(origin=(0.0, 0.5, 0.0), spacing=1.0, resolution=(1, 1, 1))
    coeffs = rng.normal(size=(1, 9, 3))
    coeffs[0, 0] += 8.0
    vol = synthetic_volume(grid, coeffs)
    cam = Camera(eye=(0.0, 0.5, 2.0), target=(0.0, 0.5, 0.0), fov_y=20.0, width=9, height=9)
    img = render(scene, vol, cam, mode="probes", probe_radius=0.2)
    # the centre pixel looks straight at the sphere: its normal there faces the camera (+z)
    from _query_volumes import probe_irradiance_f64

    expected = probe_irradiance_f64(coeffs, [[0.0, 0.0, 1.0]])[0] / np.pi
    np.testing.assert_allclose(img[4, 4], expected, rtol=1e-4)  # float32 shading of an exact normal
    # a corner pixel misses the sphere and shows the full render of the ground or sky
    full = render(scene, vol, cam, mode="full")
    np.testing.assert_array_equal(img[0, 0], full[0, 0])


def test_supersampling_averages_stratified_rays(rng):
    scene = ground_scene()
    vol = _ground_volume(rng)
    one = render(scene, vol, CAMERA, mode="irradiance")
    four = render(scene, vol, CAMERA, mode="irradiance", supersample=2)
    assert four.shape == one.shape
    # the sub-pixel rays are really traced (the image changes), and a smooth field's mean barely moves
    assert not np.array_equal(four, one)
    assert abs(float(four.mean()) - float(one.mean())) < 0.05 * float(one.mean())
    with pytest.raises(InvalidArgumentError, match="supersample"):
        render(scene, vol, CAMERA, supersample=0)
    with pytest.raises(InvalidArgumentError, match="mode"):
        render(scene, vol, CAMERA, mode="wireframe")
    with pytest.raises(InvalidArgumentError, match="camera"):
        render(scene, vol, "camera")


def _parser():
    """A parser with the options ``shprobe render`` already has, plus the volume ones."""
    p = argparse.ArgumentParser()
    p.add_argument("scene")
    p.add_argument("--camera", type=float, nargs=7, required=True)
    p.add_argument("--up", type=float, nargs=3, default=(0.0, 1.0, 0.0))
    p.add_argument("--size", type=int, nargs=2, required=True)
    p.add_argument("-o", "--output", required=True)
    p.add_argument("--png")
    p.add_argument("--exposure", type=float, default=0.0)
    group = p.add_mutually_exclusive_group(required=True)
    group.add_argument("--reference", action="store_true")
    add_volume_arguments(p, group)
    return p


def test_volume_render_command(tmp_path, rng):
    vol = random_volume(rng, resolution=(3, 3, 3), spacing=0.2, origin=(0.08, 0.08, 0.08), invalid_fraction=0.0)
    path = vol.save(tmp_path / "vol.npz")
    out, png = tmp_path / "out.exr", tmp_path / "out.png"
    args = _parser().parse_args([
        "cornell_box", str(path), "--mode", "irradiance", "--camera", "0.278", "0.273", "-0.8", "0.278", "0.273",
        "0.28", "39.3", "--size", "16", "12", "-o", str(out), "--png", str(png), "--tonemap", "reinhard",
    ])
    assert run_volume_render(args) == 0
    img = read_exr(out)
    assert img.shape == (12, 16, 3) and np.all(np.isfinite(img))
    cam = Camera(eye=(0.278, 0.273, -0.8), target=(0.278, 0.273, 0.28), fov_y=39.3, width=16, height=12)
    np.testing.assert_allclose(img, render(scenes.load("cornell_box"), vol, cam, mode="irradiance"), rtol=1e-6)
    assert png.stat().st_size > 0
    # a truncated volume: one-line error naming the file, nothing written
    bad = tmp_path / "bad.npz"
    bad.write_bytes(path.read_bytes()[:100])
    args.volume, args.output, args.png = str(bad), str(tmp_path / "x.exr"), str(tmp_path / "x.png")
    with pytest.raises(VolumeFormatError, match="bad.npz"):
        run_volume_render(args)
    assert not (tmp_path / "x.exr").exists() and not (tmp_path / "x.png").exists()
    args.volume = None
    with pytest.raises(InvalidArgumentError, match="VOLUME"):
        run_volume_render(args)


def test_probe_lattice_walk_matches_testing_every_probe(rng):
    """The cell walk finds the same first sphere as the brute-force loop (offsets, rotation, outside views)."""
    from shprobe import sh

    scene = ground_scene()
    R = sh.rotation_from_quaternion(rng.normal(size=4))
    grid = ProbeGrid(origin=(-0.9, 0.3, -0.8), spacing=(0.6, 0.45, 0.7), resolution=(4, 3, 3), rotation=R)
    n = grid.probe_count
    coeffs = rng.normal(size=(n, 9, 3))
    coeffs[:, 0] += 6.0
    offsets = rng.uniform(-0.4, 0.4, size=(n, 3)) * grid.spacing.min()
    vol = synthetic_volume(grid, coeffs, offsets=offsets)
    pos = vol.positions()
    inside = pos.mean(axis=0) + 0.05
    views = [((0.3, 1.5, 2.5), pos.mean(axis=0)), ((-2.5, 0.9, -2.0), pos.mean(axis=0)),
             (tuple(inside), tuple(pos[0]))]  # outside the lattice, and inside it
    for eye, target in views:
        cam = Camera(eye=tuple(eye), target=tuple(target), fov_y=80.0, width=40, height=30)
        walk = render(scene, vol, cam, mode="probes", probe_radius=0.1, probe_walk=True)
        brute = render(scene, vol, cam, mode="probes", probe_radius=0.1, probe_walk=False)
        np.testing.assert_array_equal(walk, brute)
        assert not np.array_equal(brute, render(scene, vol, cam, mode="full"))  # spheres are in view


def test_render_through_the_cli_for_every_mode(tmp_path, rng, capsys):
    """``shprobe render SCENE VOLUME --mode M`` end to end (the installed CLI's own parser), each mode."""
    from PIL import Image

    from shprobe import cli
    from shprobe.imageio import tonemap

    vol = random_volume(rng, resolution=(3, 3, 3), spacing=0.2, origin=(0.08, 0.08, 0.08), invalid_fraction=0.2)
    path = vol.save(tmp_path / "vol.npz")
    camera = ["--camera", "0.278", "0.273", "-0.8", "0.278", "0.273", "0.28", "39.3", "--size", "16", "12"]
    cam = Camera(eye=(0.278, 0.273, -0.8), target=(0.278, 0.273, 0.28), fov_y=39.3, width=16, height=12)
    for mode in ("diffuse", "glossy", "full", "irradiance", "validity", "probes"):
        out, png = tmp_path / f"{mode}.exr", tmp_path / f"{mode}.png"
        rc = cli.main(["render", "cornell_box", str(path), "--mode", mode, *camera, "-o", str(out), "--png", str(png)])
        assert rc == 0, capsys.readouterr().err
        image = read_exr(out)
        np.testing.assert_allclose(image, render(scenes.load("cornell_box"), vol, cam, mode=mode), rtol=1e-6, atol=1e-7)
        expected = np.round(tonemap(image) * 255.0).astype(np.uint8)  # the default operator and exposure
        np.testing.assert_array_equal(np.asarray(Image.open(png).convert("RGB")), expected)
    capsys.readouterr()
    with pytest.raises(SystemExit) as info:  # argparse's refusal, one line (see shprobe.cli._Parser)
        cli.main(["render", "cornell_box", str(path), "--mode", "sepia", *camera, "-o", str(tmp_path / "x.exr")])
    err = capsys.readouterr().err
    assert info.value.code == 2 and "--mode" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x.exr").exists()


def test_render_samples_base_colour_textures(tmp_path):
    """A textured quad under a sky: each checker renders as its texel colour times the blended irradiance."""
    import sys

    sys.path.insert(0, str(Path(__file__).parent))
    from _textured import checker_texels, quad_point, srgb_to_linear, write_obj_quad

    from shprobe.scene import load_scene

    colours = [(200, 60, 30), (40, 120, 220)]
    name = write_obj_quad(tmp_path, checker_texels(colours)).name
    (tmp_path / "s.toml").write_text(f'[[mesh]]\npath = "{name}"\n[environment]\ncolor = [1.0, 1.0, 1.0]\n')
    scene = load_scene(tmp_path / "s.toml")
    grid = ProbeGrid.fit(scene, resolution=(2, 2, 2), margin=0.5)
    volume = bake(scene, grid, shprobe.BakeSettings(rays_per_probe=64, bounces=1))
    camera = Camera(eye=(0.0, 3.0, 0.001), target=(0.0, 0.0, 0.0), fov_y=30.0, width=64, height=64)
    img = render(scene, volume, camera, mode="diffuse")
    # the checker centres (OBJ: v up the image), projected to pixels by ray casting the camera's own rays
    origins, dirs = camera.generate_rays()
    hit = origins + dirs * (-origins[:, 1:2] / dirs[:, 1:2])  # where each pixel's ray meets y = 0
    for r in range(2):
        for c in range(2):
            p = quad_point((c + 0.5) / 2, 1.0 - (r + 0.5) / 2)
            pixel = int(np.argmin(np.linalg.norm(hit - p, axis=1)))
            albedo = srgb_to_linear(np.asarray(colours[(r + c) % 2]) / 255.0)
            e = shprobe.irradiance(volume, hit[pixel][None] + [0.0, 1e-3, 0.0], np.array([[0.0, 1.0, 0.0]]))[0]
            got = img.reshape(-1, 3)[pixel]
            assert np.allclose(got, albedo * e / np.pi, rtol=0.05), (r, c, got, albedo * e / np.pi)
