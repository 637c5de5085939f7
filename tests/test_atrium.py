"""The built-in ``atrium``: size, bounds, determinism, closed solids, lights, where the sun reaches, the CLI."""

from __future__ import annotations

import time

import numpy as np
import pytest
import trimesh

import shprobe
from shprobe.scenes import atrium


@pytest.fixture(scope="module")
def scene():
    return shprobe.scenes.load("atrium")


@pytest.fixture(scope="module")
def embree(scene):
    from embreex import rtcore_scene as rtcs
    from embreex.mesh_construction import TriangleMesh

    es = rtcs.EmbreeScene()
    TriangleMesh(es, np.ascontiguousarray(scene.positions), np.ascontiguousarray(scene.indices))
    return es


def sphere_dirs(n, seed=0):
    d = np.random.default_rng(seed).normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def box_points(box, step, *, margin=0.05, floor_only=False):
    """A grid ``[N, 3]`` of points ``step`` apart inside ``box`` (``[lo, hi]``), ``margin`` in from its faces;
    with ``floor_only``, one layer 1 cm above its floor."""
    lo, hi = np.asarray(box, dtype=np.float64) + np.array([[margin], [-margin]])
    axes = [np.arange(lo[k], hi[k] + 1e-9, step) for k in range(3)]
    if floor_only:
        axes[1] = np.array([lo[1] - margin + 0.01])
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def sunlit(scene, embree, points) -> np.ndarray:
    """Whether each point ``[N, 3]`` sees the sun's centre (a shadow ray along its direction) ``[N]``."""
    d = np.broadcast_to(np.asarray(scene.sun.direction), points.shape)
    hit = embree.run(points.astype(np.float32), np.ascontiguousarray(d, dtype=np.float32), query="OCCLUDED")
    return np.asarray(hit) == -1


def test_builds_about_100k_triangles_quickly():
    start = time.perf_counter()
    scene = shprobe.scenes.load("atrium")
    assert time.perf_counter() - start < 5.0  # about 0.3 s on two cores
    assert 90_000 <= scene.triangle_count <= 130_000
    assert scene.metadata["degenerate_triangles_dropped"] == 0
    assert {m.name for m in scene.materials} == {"paving", "plaster", "ochre plaster", "stone", "terracotta"}
    assert all(0.2 <= c <= 0.8 for m in scene.materials for c in m.base_color)
    # detail scales the curved solids only
    assert shprobe.scenes.load("atrium", detail=0.5).triangle_count < 0.6 * scene.triangle_count


def test_bounds_as_documented(scene):
    lo, hi = scene.bounds
    np.testing.assert_allclose(lo, [-18.0, 0.0, -18.0], atol=1e-6)
    np.testing.assert_allclose(hi, [18.0, 8.6, 18.0], atol=1e-6)
    # the building is the 30 m square inside the ground
    building = scene.positions[np.abs(scene.positions[:, 0]) < 17.9]
    np.testing.assert_allclose(np.abs(building[:, [0, 2]]).max(), 15.0, atol=1e-6)


def test_deterministic(scene):
    again = shprobe.scenes.load("atrium")
    for key in ("positions", "indices", "material_ids"):
        assert np.array_equal(getattr(scene, key), getattr(again, key))
    assert again.fingerprint() == scene.fingerprint()


def test_every_solid_is_closed_with_faces_out():
    solids = atrium.solids()
    assert len(solids) > 300
    for s in solids:
        mesh = trimesh.Trimesh(s.positions, s.indices)
        assert mesh.is_watertight and mesh.is_winding_consistent, s.name
        assert mesh.volume > 0, s.name  # outward normals enclose a positive volume


@pytest.mark.parametrize("point", [
    [0.0, 1.5, 12.45],    # south_r2_ground
    [6.7, 5.5, 12.45],    # south_r3_upper
    [-12.45, 1.5, 12.45],  # south_corner_ground
    [0.0, 2.0, -8.6],     # the north gallery
    [3.0, 6.0, 3.0],      # above the court
])
def test_free_space_sees_only_front_faces(scene, embree, point):
    """From the rooms, galleries and court every ray that hits anything hits a front face (what the bake's
    inside-geometry test relies on); rooms are enclosed but for their openings."""
    dirs = sphere_dirs(4000)
    r = embree.run(np.tile(np.float32(point), (len(dirs), 1)), dirs.astype(np.float32), output=1)
    hit = r["geomID"] >= 0
    facing = np.einsum("ij,ij->i", scene.triangle_normals[r["primID"][hit]], dirs[hit])
    assert hit.mean() > 0.3
    assert np.all(facing < 0)


@pytest.mark.parametrize("point", [
    [3.36, 1.5, 12.45],   # inside the 0.12 m partition between south_r2 and south_r3
    [-1.5, 1.5, 10.1],    # inside the court-side wall
    [0.0, 3.875, 12.45],  # inside the floor slab
    [0.0, 7.875, 12.45],  # inside the roof
])
def test_inside_a_wall_sees_back_faces(scene, embree, point):
    """Every ray from inside a wall hits something, nearly always a back face: the exceptions leave
    through a face the wall shares with a solid it touches (a wall top under a slab), where either
    solid's face may be reported. Far above the bake's inside threshold (a quarter)."""
    dirs = sphere_dirs(2000, seed=1)
    r = embree.run(np.tile(np.float32(point), (len(dirs), 1)), dirs.astype(np.float32), output=1)
    assert np.all(r["geomID"] >= 0)
    facing = np.einsum("ij,ij->i", scene.triangle_normals[r["primID"]], dirs)
    assert np.mean(facing > 0) > 0.9


def test_sky_and_sun(hdri_path):
    path = hdri_path("courtyard")
    scene = shprobe.scenes.load("atrium")
    assert scene.metadata["sky"] == "hdri courtyard.exr" and scene.environment.name == str(path)
    d = atrium.sun_direction(40.0, 30.0)
    np.testing.assert_allclose(scene.sun.direction, d, atol=1e-12)
    np.testing.assert_allclose(np.rad2deg(np.arcsin(scene.sun.direction[1])), 40.0)
    np.testing.assert_allclose(scene.sun.irradiance, [8.0, 7.6, 7.0])
    # the map is turned so that its own sun lies at the Sun's azimuth
    own = shprobe.scenes.skies.brightest_direction(scene.environment)
    np.testing.assert_allclose(np.arctan2(own[0], own[2]), np.arctan2(d[0], d[2]), atol=np.pi / 512)
    assert shprobe.scenes.load("atrium", sun=False).sun is None


def test_procedural_sky_fallback():
    scene = shprobe.scenes.load("atrium", hdri=None, sun_elevation=35.0, sun_azimuth=-20.0)
    assert scene.metadata["sky"] == "procedural"
    np.testing.assert_allclose(scene.sun.direction, atrium.sun_direction(35.0, -20.0), atol=1e-12)
    # the disc is the Sun, not also in the image
    assert scene.environment.radiance(np.asarray(scene.sun.direction)[None]).max() < 5.0


def test_sun_reaches_court_and_south_r2_not_south_r3(scene, embree):
    """Sun 40 degrees up over the south roof: it lights the north part of the court floor and, through the
    outer windows, the floor of south_r2 on both storeys; south_r3 next door, behind a 0.12 m partition,
    opens only away from the sun, so no point of its air sees the sun."""
    rooms = scene.metadata["rooms"]
    court = box_points(scene.metadata["court"], 0.5, floor_only=True)
    assert 0.15 < sunlit(scene, embree, court).mean() < 0.6
    for storey in ("ground", "upper"):
        lit = sunlit(scene, embree, box_points(rooms[f"south_r2_{storey}"], 0.25, floor_only=True))
        assert lit.mean() > 0.05, storey
        assert not sunlit(scene, embree, box_points(rooms[f"south_r3_{storey}"], 0.25)).any(), storey


def test_metadata(scene):
    meta = scene.metadata
    assert meta["suggested_spacing"] == 2.0
    rooms = {k: np.asarray(v) for k, v in meta["rooms"].items()}
    assert len(rooms) == 32  # 4 wings x 2 storeys x 4 rooms
    lo, hi = scene.bounds
    for name, (a, b) in rooms.items():
        assert np.all(a >= lo) and np.all(b <= hi) and np.all(b - a > 2.0), name
    for pair in meta["leak_pairs"]:
        lit, dark, wall = rooms[pair["lit"]], rooms[pair["dark"]], np.asarray(pair["wall"])
        thickness = wall[1] - wall[0]
        assert thickness.min() < meta["suggested_spacing"] / 10
        # the wall lies between the two rooms, touching both
        np.testing.assert_allclose([lit[1, 0], wall[1, 0]], [wall[0, 0], dark[0, 0]], atol=1e-6)
    assert max(meta["wall_thickness"].values()) <= 0.3


def test_cli_scene_info(scene, capsys):
    from shprobe.cli import main

    assert main(["scene", "info", "atrium"]) == 0
    out = capsys.readouterr().out
    assert "scene: atrium" in out and f"triangles: {scene.triangle_count}" in out
    assert "bounds: min [-18.0, 0.0, -18.0] max [18.0, 8.6, 18.0]" in out
    assert "emitters: none" in out and "environment: " in out and "sun: direction" in out
