"""The reference on the built-in scenes: sampling strategies agree, deep paths converge (slow ones marked)."""

from __future__ import annotations

import numpy as np
import pytest

from shprobe import reference
from shprobe.scene import Scene

from test_reference import Z, assert_same, assert_z, closed_box

scenes = pytest.importorskip("shprobe.scenes")


def test_prepared_scene_gives_the_same_numbers():
    scene = scenes.load("cornell_box")
    prepared = reference.prepare(scene)
    assert reference.prepare(prepared) is prepared
    x = np.array([[0.2, 0.0, 0.2], [0.4, 0.3, 0.1]])
    n = np.array([[0.0, 1.0, 0.0], [0.0, -1.0, 0.0]])
    a = reference.irradiance(scene, x, n, spp=32, seed=4)
    b = reference.irradiance(prepared, x, n, spp=32, seed=4)
    np.testing.assert_array_equal(a.mean, b.mean)
    assert a.rays == b.rays > 0


def test_progress_bar_runs(capsys):
    scene = scenes.load("furnace")
    est = reference.radiance(scene, np.zeros((3, 3)), np.eye(3), spp=8, progress=True, paths=reference.PathOptions(chunk_size=8))
    assert est.mean.shape == (3, 3)
    assert "radiance" in capsys.readouterr().err


def test_radiance_off_a_wall_is_albedo_over_pi_times_irradiance():
    """A camera ray that lands on a Lambertian floor sees (albedo / pi) E there: radiance and irradiance agree."""
    scene = scenes.load("cornell_box")
    # Open floor, away from both blocks; each ray starts a few centimetres above its target.
    targets = np.array([[0.45, 0.0, 0.1], [0.1, 0.0, 0.45], [0.52, 0.0, 0.5]])
    origins = targets + np.array([0.02, 0.05, -0.03])
    rad = reference.radiance(scene, origins, targets - origins, spp=8192, seed=1)
    irr = reference.irradiance(scene, targets, np.tile([0.0, 1.0, 0.0], (3, 1)), spp=8192, seed=2)
    p = scene.positions.astype(np.float64)[scene.indices]
    floor = np.nonzero((np.ptp(p[:, :, 1], axis=1) == 0.0) & (p[:, 0, 1] == 0.0))[0][0]
    albedo = scene.materials[scene.material_ids[floor]].diffuse_albedo
    expected = albedo / np.pi * irr.mean
    z = np.abs(rad.mean - expected) / np.sqrt(rad.stderr**2 + (albedo / np.pi * irr.stderr) ** 2)
    assert z.max() < Z, f"max |z| = {z.max():.2f}"


@pytest.mark.slow
def test_deep_furnace_converges():
    """Albedo 0.9: paths average ten bounces, so Russian roulette and the depth limit carry the result."""
    scene = closed_box((0.9, 0.8, 0.5), (1.0, 1.0, 1.0))
    rng = np.random.default_rng(8)
    x = rng.uniform(-0.9, 0.9, (8, 3))
    d = rng.normal(size=(8, 3))
    est = reference.radiance(scene, x, d, spp=32768, seed=5)
    assert_z(est, 1.0 / (1.0 - np.array([0.9, 0.8, 0.5])))
    assert np.all(est.stderr < 0.02 * est.mean)  # tight enough for the z-test to have power


@pytest.mark.slow
def test_two_rooms_strategies_agree():
    scene = scenes.load("two_rooms")
    lo, hi = scene.bounds
    x = np.array([[2.0, lo[1], 2.0], [6.0, lo[1], 2.0], [7.0, 1.2, 3.9]])
    n = np.array([[0.0, 1.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]])
    est = {s: reference.irradiance(scene, x, n, spp=65536, seed=12, paths=reference.PathOptions(strategy=s)) for s in ("mis", "light", "bsdf")}
    assert_same(est["mis"], est["light"])
    assert_same(est["mis"], est["bsdf"])
    # Direct plus indirect: every point gets some indirect light; the far room mostly so.
    direct = reference.irradiance(scene, x, n, spp=65536, seed=13, paths=reference.PathOptions(max_depth=1))
    assert np.all(est["mis"].mean - direct.mean > Z * np.sqrt(est["mis"].stderr ** 2 + direct.stderr ** 2))


@pytest.mark.slow
def test_courtyard_sky_and_sun_strategies_agree():
    """An HDRI sky and a 0.53 degree sun: MIS against light sampling (BSDF sampling cannot find the sun)."""
    try:
        scene = scenes.load("courtyard")
    except Exception as exc:  # its HDRI lives in shared/, which may be absent
        pytest.skip(f"courtyard scene unavailable: {exc}")
    # Two ground points (in the walls' shade at this low sun), one on a wall, one above everything.
    x = np.array([[0.0, 0.0, 0.0], [5.0, 0.0, -3.0], [0.0, 2.0, 0.0], [0.0, 5.0, 0.0]])
    n = np.array([[0.0, 1.0, 0.0], [0.0, 1.0, 0.0], [0.6, 0.0, 0.8], [0.0, 1.0, 0.0]])
    assert scene.bounds[1][1] < 5.0
    mis = reference.irradiance(scene, x, n, spp=32768, seed=1, paths=reference.PathOptions(max_depth=4))
    light = reference.irradiance(scene, x, n, spp=32768, seed=2, paths=reference.PathOptions(max_depth=4, strategy="light"))
    assert_same(mis, light)
    # Without the sun, BSDF sampling joins in.
    no_sun = Scene(scene.positions, scene.indices, scene.material_ids, scene.materials, environment=scene.environment)
    est = {s: reference.irradiance(no_sun, x, n, spp=32768, seed=3, paths=reference.PathOptions(max_depth=4, strategy=s)) for s in ("mis", "bsdf")}
    assert_same(est["mis"], est["bsdf"])
    # Above the walls nothing blocks the sun: its direct light is exactly E_sun (n . d) there.
    sun_only = Scene(scene.positions, scene.indices, scene.material_ids, scene.materials, sun=scene.sun)
    direct = reference.irradiance(sun_only, x[3:], n[3:], spp=256, seed=4, paths=reference.PathOptions(max_depth=1))
    d = np.asarray(scene.sun.direction)
    assert_z(direct, np.outer(n[3:] @ d, scene.sun.irradiance))
