"""Adaptive probe placement (shprobe.adaptive): the octree, its indirection, stitching and every stage on it."""

import json

import numpy as np
import pytest
import warp as wp

import shprobe
from shprobe import scenes
from shprobe.bake import BakeRuntime, BakeSettings
from shprobe.blend import BlendOptions
from shprobe.adaptive import (CORNER_OFFSETS, LEVEL_SLACK, AdaptiveGrid, PlacementOptions, grid_from_dict,
                              resolve_placement)
from shprobe.errors import InvalidArgumentError, VolumeFormatError
from shprobe.grid import ProbeGrid
from shprobe.kernels import interpolate as kint
from shprobe.query import irradiance, irradiance_f64, upload

DEVICES = ["cpu", pytest.param("cuda", marks=pytest.mark.skipif(not wp.is_cuda_available(), reason="no CUDA device"))]


@pytest.fixture(scope="module")
def two_rooms():
    return scenes.load("two_rooms")


@pytest.fixture(scope="module")
def grid(two_rooms):
    return AdaptiveGrid.fit(two_rooms)


@pytest.fixture(scope="module")
def volume(two_rooms, grid):
    return shprobe.bake(two_rooms, grid, BakeSettings(rays_per_probe=64, bounces=2, seed=3))


def _leaf_boxes(grid):
    """``(lo [B, 3], hi [B, 3])`` of every leaf in finest-lattice cells."""
    lo = grid.leaf_origin
    return lo, lo + grid.level_scale[grid.leaf_level]


def _touching(a_lo, a_hi, b_lo, b_hi):
    """Closed boxes that meet (faces, edges or corners) without overlapping."""
    return np.all((a_lo <= b_hi) & (b_lo <= a_hi))


# --------------------------------------------------------------------------- placement


@pytest.mark.parametrize("name", ["two_rooms", "cornell_box", "courtyard"])
def test_placement_is_a_balanced_tiling_within_budget(name):
    scene = scenes.load(name)
    opts = resolve_placement(scene)
    g = AdaptiveGrid.fit(scene)
    assert g.probe_count <= opts.probe_budget
    lo, hi = _leaf_boxes(g)
    # every finest cell covered exactly once (the constructor checks the volume sum; this checks the lookup)
    covered = np.zeros(int(np.prod(g.lattice)), np.int64)
    for b in range(g.leaf_count):
        z, y, x = np.meshgrid(*[np.arange(lo[b, a], hi[b, a]) for a in (2, 1, 0)], indexing="ij")
        covered[(x + g.lattice[0] * (y + g.lattice[1] * z)).reshape(-1)] += 1
    assert np.all(covered == 1)
    # 2:1 balance: leaves that touch differ by at most one level
    for b in range(g.leaf_count):
        touch = np.all((lo <= hi[b]) & (lo[b] <= hi), axis=1)
        assert np.all(np.abs(g.leaf_level[touch] - g.leaf_level[b]) <= 1)
    # each level halves its longest axes and none is finer than the minimum spacing
    assert np.all(g.level_spacing.max(axis=1) >= LEVEL_SLACK * opts.min_spacing)
    assert np.all(np.diff(g.level_spacing.max(axis=1)) < 0)
    # probes are exactly the leaves' corners, one each
    corners = lo[:, None, :] + CORNER_OFFSETS[None] * (hi - lo)[:, None, :]
    assert np.array_equal(np.unique(corners.reshape(-1, 3), axis=0), np.unique(g.probe_coords, axis=0))
    assert g.probe_coords.shape[0] == np.unique(g.probe_coords, axis=0).shape[0]


def test_refinement_follows_the_geometry(two_rooms, grid):
    """Leaves holding geometry are finer than those in open space; an empty box stays at its root level."""
    bounds = two_rooms.bounds
    empty = AdaptiveGrid.fit((tuple(bounds[0]), tuple(bounds[1])))
    assert np.all(empty.leaf_level == 0) and empty.hanging.size == 0
    assert grid.leaf_level.max() > grid.leaf_level.min()
    # the probe count grows with the budget and never passes it
    counts = [AdaptiveGrid.fit(two_rooms, PlacementOptions(probe_budget=b)).probe_count for b in (150, 300, 600)]
    assert counts[0] <= 150 and counts[1] <= 300 and counts[2] <= 600
    assert counts[0] < counts[1] < counts[2]


def test_placement_is_deterministic_and_serialises(two_rooms, grid):
    again = AdaptiveGrid.fit(two_rooms)
    assert again == grid
    d = json.loads(json.dumps(grid.to_dict()))
    back = grid_from_dict(d)
    assert isinstance(back, AdaptiveGrid) and back == grid
    assert np.array_equal(back.positions(), grid.positions())
    assert isinstance(grid_from_dict(ProbeGrid.fit(two_rooms, spacing=1.0).to_dict()), ProbeGrid)


def test_bad_placement_options_are_refused(two_rooms):
    for kwargs in ({"max_spacing": -1.0}, {"min_spacing": float("nan")}, {"probe_budget": 3},
                   {"probe_budget": 2.5}, {"max_spacing": 1.0, "min_spacing": 2.0}, {"margin": "wide"}):
        with pytest.raises(InvalidArgumentError):
            PlacementOptions(**kwargs)
    with pytest.raises(InvalidArgumentError, match="coarsest level"):
        AdaptiveGrid.fit(two_rooms, PlacementOptions(max_spacing=0.2, probe_budget=64))
    d = AdaptiveGrid.fit(two_rooms).to_dict()
    d["leaves"] = d["leaves"][:-4]  # a leaf missing: the lattice is no longer tiled
    with pytest.raises(InvalidArgumentError):
        AdaptiveGrid.from_dict(d)


# --------------------------------------------------------------------------- hanging probes


def test_hanging_probes_sit_on_coarser_faces_and_stitch_exactly(grid):
    assert grid.hanging.size > 0
    pos = grid.positions()
    w = grid.hanging_weights
    assert np.allclose(w.sum(axis=1), 1.0, atol=1e-12) and np.all(w >= 0.0)
    # the weights interpolate the hanging probe's own position from its sources
    assert np.allclose(np.einsum("hk,hkm->hm", w, pos[grid.hanging_sources]), pos[grid.hanging], atol=1e-9)
    # trilinear interpolation reproduces affine fields: stitching leaves one unchanged
    field = pos @ np.array([[0.3, -1.2], [2.0, 0.5], [-0.7, 0.1]]) + np.array([1.0, -2.0])
    assert np.allclose(grid.stitch(field), field, atol=1e-9)
    # ... and makes any field continuous: a hanging probe takes its coarser leaf's interpolation
    rng = np.random.default_rng(0)
    noise = rng.normal(size=(grid.probe_count, 3))
    stitched = grid.stitch(noise)
    free = np.setdiff1d(np.arange(grid.probe_count), grid.hanging)
    assert np.array_equal(stitched[free], noise[free])
    expect = np.einsum("hk,hkm->hm", w, stitched[grid.hanging_sources])
    assert np.allclose(stitched[grid.hanging], expect, atol=1e-12)
    se = grid.stitch(np.abs(noise), squared=True)
    assert np.allclose(se[grid.hanging], np.sqrt(np.einsum("hk,hkm->hm", w ** 2, noise[grid.hanging_sources] ** 2)))


# --------------------------------------------------------------------------- indirection


def _leaf_brute_force(grid, local):
    """Float64 reference: the leaf whose box holds each grid-frame point (points clamped into the box)."""
    box_hi = grid.lattice * grid.lattice_spacing
    p = np.clip(local, 0.0, np.nextafter(box_hi, 0.0))
    lo, hi = _leaf_boxes(grid)
    lo_m, hi_m = lo * grid.lattice_spacing, hi * grid.lattice_spacing
    inside = np.all((p[:, None, :] >= lo_m[None]) & (p[:, None, :] < hi_m[None]), axis=2)
    assert np.all(inside.sum(axis=1) == 1)
    return np.argmax(inside, axis=1)


@pytest.mark.parametrize("device", DEVICES)
def test_indirection_maps_every_point_to_its_leaf(grid, volume, device):
    rng = np.random.default_rng(1)
    lo = grid.origin - 0.1 * grid.lattice * grid.lattice_spacing
    hi = grid.origin + 1.1 * grid.lattice * grid.lattice_spacing
    points = lo + (hi - lo) * rng.random((20000, 3))
    local = grid.to_local(points)
    # keep points at least 1e-4 of a finest cell from every cell boundary, where float32 may round either way
    frac = np.abs(local / grid.lattice_spacing - np.rint(local / grid.lattice_spacing))
    points, local = points[np.all(frac > 1e-4, axis=1)], local[np.all(frac > 1e-4, axis=1)]
    expect = _leaf_brute_force(grid, local)
    assert np.array_equal(grid.locate(local)[0], expect)
    dv = upload(volume, device)
    out = wp.empty(points.shape[0], dtype=wp.int32, device=dv.device)
    wp.launch(kint.leaf_index_kernel, dim=points.shape[0],
              inputs=[0, dv.data(), wp.array(points.astype(np.float32), dtype=wp.vec3, device=dv.device)],
              outputs=[out], device=dv.device)
    assert np.array_equal(out.numpy(), expect)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("layout", ["tables", "probes"])
@pytest.mark.parametrize("weights", [{}, {"validity": False, "backface": False, "visibility": False},
                                     {"visibility": False}])
def test_query_matches_float64(volume, device, layout, weights):
    rng = np.random.default_rng(2)
    lo, hi = volume.grid.origin, volume.grid.origin + volume.grid.lattice * volume.grid.lattice_spacing
    p = lo + (hi - lo) * rng.random((3000, 3))
    n = rng.normal(size=(3000, 3))
    got = irradiance(volume, p, n, device=device, layout=layout, blend=BlendOptions(**weights))
    want = irradiance_f64(volume, p, n, blend=BlendOptions(**weights))
    assert np.abs(got - want).max() <= 2e-5 * np.abs(want).max()


# --------------------------------------------------------------------------- continuity


def _level_faces(grid, count, rng):
    """Points on faces between a leaf and a finer neighbour, and the unit normal of each face (grid frame)."""
    lo, hi = _leaf_boxes(grid)
    out_p, out_n = [], []
    for b in np.nonzero(grid.leaf_level < grid.leaf_level.max())[0]:
        for axis in range(3):
            for side in (0, 1):
                plane = hi[b, axis] if side else lo[b, axis]
                other = [a for a in range(3) if a != axis]
                nb = np.nonzero((lo[:, axis] if side else hi[:, axis]) == plane)[0]
                nb = nb[np.all((lo[nb][:, other] < hi[b, other]) & (hi[nb][:, other] > lo[b, other]), axis=1)]
                nb = nb[grid.leaf_level[nb] > grid.leaf_level[b]]
                for f in nb:  # the part of the face the finer neighbour covers
                    a0 = np.maximum(lo[b], lo[f]).astype(float)
                    a1 = np.minimum(hi[b], hi[f]).astype(float)
                    u = rng.random((4, 3))
                    pts = a0 + (a1 - a0) * u
                    pts[:, axis] = plane
                    out_p.append(pts * grid.lattice_spacing)
                    nrm = np.zeros((4, 3))
                    nrm[:, axis] = 1.0
                    out_n.append(nrm)
    p, n = np.concatenate(out_p), np.concatenate(out_n)
    pick = rng.choice(p.shape[0], size=min(count, p.shape[0]), replace=False)
    return p[pick], n[pick]


def test_blend_is_continuous_across_level_boundaries(two_rooms, grid, volume):
    """Plain trilinear blending across every coarse-fine face: no jump beyond float rounding; without the
    stitching the same volume jumps by the coarse level's interpolation error."""
    rng = np.random.default_rng(4)
    local, axis_n = _level_faces(grid, 400, rng)
    assert local.shape[0] >= 50
    eps = 1e-4 * float(grid.lattice_spacing.min())
    world = lambda x: grid.origin + x @ grid.rotation.T  # noqa: E731
    normals = rng.normal(size=local.shape)
    off = dict(blend=BlendOptions(validity=False, backface=False, visibility=False))

    def jump(vol):
        a = irradiance_f64(vol, world(local - eps * axis_n), normals, **off)
        b = irradiance_f64(vol, world(local + eps * axis_n), normals, **off)
        scale = np.abs(irradiance_f64(vol, world(local), normals, **off)).max()
        return np.abs(a - b).max() / scale

    assert jump(volume) < 1e-3  # the step eps itself moves a smooth blend by about eps / spacing
    import dataclasses

    perturbed = volume.coefficients.copy()  # hanging probes with light of their own, as if not stitched
    perturbed[grid.hanging] *= 1.0 + 0.5 * np.random.default_rng(5).random((grid.hanging.size, 1, 1))
    assert jump(dataclasses.replace(volume, coefficients=perturbed)) > 10 * jump(volume)


def test_stitching_shrinks_the_weighted_blends_level_seams(two_rooms, grid, volume):
    """With the DDGI weights on, each corner's back-face and visibility factors differ between the coarse face's
    probes and the fine face's, so even a stitched volume jumps a little at a level boundary (docs/accuracy.md
    measures it); stitching still makes the typical jump several times smaller than the probes' own light does."""
    from shprobe.query import default_biases

    loose = AdaptiveGrid.fit(two_rooms, PlacementOptions(seamless=False))
    unstitched = shprobe.bake(two_rooms, loose, BakeSettings(rays_per_probe=64, bounces=2, seed=3))
    rng = np.random.default_rng(9)
    local, axis_n = _level_faces(grid, 400, rng)
    normals = rng.normal(size=local.shape)
    unit = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    nb, _ = default_biases(volume, None, None, visibility=True, has_view=False)
    eps = 1e-4 * float(grid.lattice_spacing.min())
    world = lambda x: grid.origin + x @ grid.rotation.T  # noqa: E731
    face = local - nb * unit  # the biased points sit on the faces

    def median_jump(vol):
        a = irradiance_f64(vol, world(face - eps * axis_n), normals)
        b = irradiance_f64(vol, world(face + eps * axis_n), normals)
        return float(np.median(np.abs(a - b).sum(axis=1) / np.maximum(np.abs(a + b).sum(axis=1), 1e-12)))

    assert median_jump(volume) < 0.5 * median_jump(unstitched)


# --------------------------------------------------------------------------- stages


def test_volume_file_round_trip_and_old_versions(volume, tmp_path):
    path = volume.save(tmp_path / "a.npz")
    back = shprobe.ProbeVolume.load(path)
    assert back.grid == volume.grid
    assert np.array_equal(back.coefficients, volume.coefficients)
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(str(arrays["metadata"][()]))
    assert meta["format_version"] == 3 and meta["grid"]["layout"] == "octree"
    meta["format_version"] = 2  # an octree cannot come from a version-2 writer
    arrays["metadata"] = np.array(json.dumps(meta))
    np.savez(tmp_path / "b.npz", **arrays)
    with pytest.raises(VolumeFormatError, match="adaptive grid"):
        shprobe.ProbeVolume.load(tmp_path / "b.npz")


def test_bake_resumes_bitwise_and_dilates_on_the_octree(two_rooms, grid, volume, tmp_path):
    from shprobe.bake import BakeInterrupted, dilate

    ck = tmp_path / "ck"
    with pytest.raises(BakeInterrupted):
        shprobe.bake(two_rooms, grid,
                     BakeSettings(rays_per_probe=64, bounces=2, seed=3),
                     runtime=BakeRuntime(brick_size=50, checkpoint=ck, stop_after_bricks=2))
    resumed = shprobe.bake(two_rooms, grid,
                           BakeSettings(rays_per_probe=64, bounces=2, seed=3),
                           runtime=BakeRuntime(brick_size=70, checkpoint=ck, resume=True))
    assert np.array_equal(resumed.coefficients, volume.coefficients)
    # dilation fills from the probes sharing a leaf, ring by ring (a plain loop as the reference)
    filled = np.ones(grid.probe_count, bool)
    filled[np.unique(grid.leaf_probes[:3])] = False
    values = np.random.default_rng(7).normal(size=(grid.probe_count, 2))
    table = grid.neighbour_table()
    want, have = values.copy(), filled.copy()
    while not have.all():
        ring = [p for p in np.nonzero(~have)[0] if any(have[q] for q in table[p] if q >= 0)]
        for p in ring:
            want[p] = np.mean([want[q] for q in table[p] if q >= 0 and have[q]], axis=0)
        have[ring] = True
    got = {"v": values.copy()}
    assert dilate(grid, filled, got).all()
    assert np.allclose(got["v"], want, atol=1e-12)


def test_fit_keeps_hanging_probes_stitched(two_rooms, volume):
    from shprobe.fit import expand_hanging

    grid = volume.grid
    rng = np.random.default_rng(6)
    idx = grid.leaf_probes[rng.integers(0, grid.leaf_count, 500)]
    w = rng.random((500, 8))
    x_idx, x_w, real = expand_hanging(volume, idx, w)
    assert not np.isin(x_idx[real], grid.hanging).any()
    # each probe once a row, ascending: a probe's pieces are summed before min_corner_weight applies to it
    for r in range(0, 500, 25):
        row = x_idx[r][real[r]]
        assert np.all(np.diff(row) > 0)
    assert np.all(x_w[~real] == 0.0)
    c = volume.coefficients.astype(np.float64)
    direct = np.einsum("rc,rckm->rkm", w, c[idx])
    expanded = np.einsum("rc,rckm->rkm", x_w, c[x_idx])
    assert np.allclose(direct, expanded, rtol=1e-5, atol=1e-6 * np.abs(c).max())


def test_bake_cli_places_adaptively_by_default(tmp_path, capsys):
    from shprobe.cli import main

    out = tmp_path / "v.npz"
    assert main(["bake", "two_rooms", "-o", str(out), "--rays", "16", "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "grid: adaptive:" in text
    assert "placement: max spacing 2.03 m (from the scene)" in text and "probe budget 192 (from the scene)" in text
    assert isinstance(shprobe.ProbeVolume.load(out).grid, AdaptiveGrid)
    assert main(["bake", "two_rooms", "-o", str(out), "--rays", "16", "--no-progress", "--layout", "walls"]) == 0
    assert isinstance(shprobe.ProbeVolume.load(out).grid, ProbeGrid)
    assert main(["bake", "two_rooms", "-o", str(out), "--spacing", "1", "--probe-budget", "100"]) != 0
    assert "--probe-budget" in capsys.readouterr().err


def test_a_flat_scene_gets_probes_on_both_sides():
    from types import SimpleNamespace

    quad = SimpleNamespace(positions=np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [10.0, 0.0, 4.0], [0.0, 0.0, 4.0]]),
                           indices=np.array([[0, 1, 2], [0, 2, 3]]), metadata={})
    g = AdaptiveGrid.fit(quad)
    y = g.positions()[:, 1]
    assert y.min() < 0.0 < y.max()
    assert np.isclose(y.max() - y.min(), 10.0 / 8.0 - 2 * 0.15 * g.spacing[1], rtol=0.2)
    with pytest.raises(InvalidArgumentError, match="empty box"):
        AdaptiveGrid.fit(SimpleNamespace(positions=np.zeros((3, 3)), indices=np.array([[0, 1, 2]]), metadata={}))


def test_seams_option_keeps_hanging_probes_own_light(two_rooms, grid):
    loose = AdaptiveGrid.fit(two_rooms, PlacementOptions(seamless=False))
    assert loose.hanging.size == 0 and not loose.seamless and loose != grid
    assert np.array_equal(loose.probe_coords, grid.probe_coords)
    assert grid_from_dict(json.loads(json.dumps(loose.to_dict()))) == loose
    values = np.random.default_rng(8).normal(size=(loose.probe_count, 2))
    assert np.array_equal(loose.stitch(values), values)


def _rotated_octree(rng):
    from types import SimpleNamespace

    rot = shprobe.sh.rotation_from_quaternion(rng.normal(size=4))
    tri = rng.uniform(-1.0, 1.0, size=(12, 3))
    shape = SimpleNamespace(positions=np.concatenate([tri, [[-1.5, -1.0, -1.2], [1.4, 1.1, 1.3]]]),
                            indices=np.arange(12).reshape(4, 3), metadata={})
    return AdaptiveGrid.fit(shape, PlacementOptions(max_spacing=0.8, min_spacing=0.2, probe_budget=400), rotation=rot)


@pytest.mark.parametrize("device", DEVICES)
def test_shade_on_a_rotated_octree_matches_float64(device):
    from _query_volumes import random_volume

    from shprobe.shade import dfg_table, shade, shade_f64

    rng = np.random.default_rng(10)
    grid = _rotated_octree(rng)
    assert grid.is_rotated and grid.leaf_level.max() > grid.leaf_level.min() and grid.hanging.size > 0
    vol = random_volume(rng, grid=grid, maps=True)
    n = 2000
    points = grid.positions()[rng.integers(0, vol.probe_count, n)] + rng.normal(size=(n, 3)) * 0.2
    normals = rng.normal(size=(n, 3))
    view = rng.normal(size=(n, 3))
    view = np.where((np.sum(view * normals, axis=1) < 0)[:, None], -view, view)
    args = (points, normals, view, rng.uniform(size=(n, 3)), rng.uniform(size=n), rng.uniform(size=n))
    got = shade(vol, *args, device=device)
    ref = shade_f64(vol, *args, dfg=dfg_table(device=device))
    np.testing.assert_allclose(got, ref, rtol=0, atol=2e-4 * np.abs(ref).max())
    e = irradiance(vol, points, normals, view_dirs=view, device=device)
    np.testing.assert_allclose(e, irradiance_f64(vol, points, normals, view_dirs=view), rtol=0,
                               atol=2e-5 * np.abs(e).max())


def test_render_draws_an_octree_volume(two_rooms, volume):
    from shprobe.camera import Camera
    from shprobe.render import render

    camera = Camera(eye=(6.0, 1.3, 2.0), target=(2.0, 1.2, 2.0), fov_y=60.0, width=48, height=32)
    images = {mode: render(two_rooms, volume, camera, mode=mode) for mode in ("irradiance", "full", "probes")}
    for img in images.values():
        assert img.shape == (32, 48, 3) and np.all(np.isfinite(img)) and np.all(img >= 0.0)
    assert images["irradiance"].mean() > 0.0
    # the probe spheres (found by testing every probe: an octree has no lattice to walk) cover some pixels
    assert np.any(np.abs(images["probes"] - images["irradiance"]).sum(axis=2) > 1e-3)


def test_format_version_2_files_of_uniform_grids_still_load(two_rooms, tmp_path):
    grid = ProbeGrid.fit(two_rooms, resolution=(3, 2, 2))
    vol = shprobe.bake(two_rooms, grid, BakeSettings(rays_per_probe=16, bounces=1))
    path = vol.save(tmp_path / "u.npz")
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(str(arrays["metadata"][()]))
    assert meta["format_version"] == 3 and "layout" not in meta["grid"]
    meta["format_version"] = 2
    arrays["metadata"] = np.array(json.dumps(meta))
    np.savez(tmp_path / "v2.npz", **arrays)
    back = shprobe.ProbeVolume.load(tmp_path / "v2.npz")
    assert back.grid == grid and np.array_equal(back.visibility_map, vol.visibility_map)


def test_far_points_take_the_border_leaf(volume):
    """Points far outside the box (cell indices past int32) clamp to the nearest border leaf, as float64 does."""
    grid = volume.grid
    centre = grid.origin + 0.5 * (grid.lattice * grid.lattice_spacing) @ grid.rotation.T
    # the finite coordinates kept off cell boundaries (float32 cannot hold the far ones' neighbours exactly)
    points = centre + np.array([[1e9, 0.31, -0.23], [-1e9, 3.13, 0.17], [0.29, 1e12, -1e10], [2e8, -2e8, 2e8]])
    dv = upload(volume, "cpu")
    out = wp.empty(points.shape[0], dtype=wp.int32, device=dv.device)
    wp.launch(kint.leaf_index_kernel, dim=points.shape[0],
              inputs=[0, dv.data(), wp.array(points.astype(np.float32), dtype=wp.vec3, device=dv.device)],
              outputs=[out], device=dv.device)
    assert np.array_equal(out.numpy(), grid.locate(grid.to_local(points))[0])


def test_stored_grids_that_break_the_layout_are_refused():
    # two root cells: one a level-0 leaf, the other split straight to level 2 beside it
    leaves = [[0, 0, 0, 0]] + [[2, 4 + i, j, k] for i in range(4) for j in range(4) for k in range(4)]
    unbalanced = dict(lattice=[8, 4, 4], level_scale=[[4, 4, 4], [2, 2, 2], [1, 1, 1]], origin=[0, 0, 0],
                      lattice_spacing=[1, 1, 1], leaves=np.array(leaves).reshape(-1).tolist())
    with pytest.raises(InvalidArgumentError, match="2:1"):
        AdaptiveGrid.from_dict(unbalanced)
    with pytest.raises(InvalidArgumentError, match="nest"):
        AdaptiveGrid.from_dict(dict(unbalanced, level_scale=[[3, 3, 3], [2, 2, 2], [1, 1, 1]], lattice=[6, 3, 3],
                                    leaves=[0, 0, 0, 0]))
    with pytest.raises(InvalidArgumentError, match="exceeds"):
        AdaptiveGrid.from_dict(dict(unbalanced, level_scale=[[100000] * 3, [1, 1, 1]], lattice=[100000] * 3,
                                    leaves=[0, 0, 0, 0]))


def test_a_probe_density_sets_the_budget_from_the_surface(two_rooms):
    from shprobe.adaptive import surface_area

    tri = two_rooms.positions.astype(np.float64)[two_rooms.indices]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum()
    assert surface_area(two_rooms) == pytest.approx(area)
    opts = resolve_placement(two_rooms, PlacementOptions(probe_density=3.0))
    assert opts.probe_budget == int(np.ceil(3.0 * area)) and opts.probe_density is None
    g = AdaptiveGrid.fit(two_rooms, PlacementOptions(probe_density=3.0))
    assert g.probe_count <= opts.probe_budget and g.probe_count > 0.8 * opts.probe_budget
    tiny = AdaptiveGrid.fit(two_rooms, PlacementOptions(probe_density=1e-6))  # at least the coarsest level
    assert np.all(tiny.leaf_level == 0)
    with pytest.raises(InvalidArgumentError, match="not both"):
        PlacementOptions(probe_budget=100, probe_density=1.0)
    with pytest.raises(InvalidArgumentError):
        PlacementOptions(probe_density=-1.0)


def test_octree_names_stay_importable_from_shprobe_adaptive():
    from shprobe import adaptive, adaptive_octree

    for name in ("CORNER_OFFSETS", "LEVEL_SLACK", "HALVE_FRACTION", "MAX_LEVELS", "MAX_SKIPPED", "MAX_SURFACE_SAMPLES",
                 "surface_area", "split_priority"):
        assert getattr(adaptive, name) is getattr(adaptive_octree, name)
    assert all(hasattr(adaptive, name) for name in adaptive.__all__)
