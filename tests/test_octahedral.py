"""Octahedral visibility maps: the mapping and its fold border (shprobe.conventions), the Warp
mirror (kernels.octahedral), the bake's filtering kernel against float64 numpy, and baked maps
against the analytic hit distances of a closed box."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from shprobe import ProbeGrid, conventions as cv, scenes
from shprobe._arrays import resolve_device
from shprobe.bake import VISIBILITY_LOBE_CUTOFF, BakeSettings, bake
from shprobe.kernels import bake as kb
from shprobe.kernels import octahedral as ko


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


# -- the mapping ------------------------------------------------------------------------------


@pytest.mark.parametrize("d, o", [
    ((0, 0, 1), (0, 0)),  # +z is the centre
    ((1, 0, 0), (1, 0)),
    ((0, -1, 0), (0, -1)),
    ((0, 0, -1), (1, 1)),  # -z is every corner; sign(0) = +1 picks (1, 1)
    ((1, 1, 0), (0.5, 0.5)),
])
def test_octahedral_landmarks(d, o):
    np.testing.assert_allclose(cv.octahedral_encode(np.array([d], float)), [o], atol=1e-12)


def test_octahedral_round_trip(rng):
    d = _unit(rng.normal(size=(20000, 3)))
    np.testing.assert_allclose(cv.octahedral_decode(cv.octahedral_encode(d)), d, atol=1e-12)
    o = cv.octahedral_encode(d)
    assert np.all(np.abs(o) <= 1.0)


def test_texel_centres_lie_in_their_texels():
    size = 8
    dirs = cv.octahedral_texel_directions(size)
    o = cv.octahedral_encode(dirs.reshape(-1, 3))
    col = np.floor((o[:, 0] + 1) * size / 2).astype(int)
    row = np.floor((o[:, 1] + 1) * size / 2).astype(int)
    jj, ii = np.meshgrid(np.arange(size), np.arange(size), indexing="ij")
    np.testing.assert_array_equal(col, ii.ravel())
    np.testing.assert_array_equal(row, jj.ravel())


def _smooth(v):
    return np.stack([2 * v[..., 0] + v[..., 1] ** 2 + np.sin(3 * v[..., 2]), np.cos(v[..., 0] - v[..., 2])], -1)


def test_lookup_reproduces_texel_centres_and_converges(rng):
    d = _unit(rng.normal(size=(50000, 3)))
    medians = []
    for size in (8, 16, 32):
        centres = cv.octahedral_texel_directions(size)
        maps = cv.octahedral_add_border(_smooth(centres)[None])
        at_centres = cv.octahedral_sample(maps, np.zeros(size * size, int), centres.reshape(-1, 3))
        np.testing.assert_allclose(at_centres, _smooth(centres).reshape(-1, 2), atol=1e-12)
        medians.append(np.median(np.abs(cv.octahedral_sample(maps, np.zeros(len(d), int), d) - _smooth(d))))
    # bilinear: the typical error falls 4x per halving of the texel
    assert medians[1] < medians[0] / 3 and medians[2] < medians[1] / 3


def test_border_makes_the_lookup_continuous_across_the_folds(rng):
    """Directions on either side of a fold of the map (the square's edges, where z < 0) are
    neighbours on the sphere: the lookup must agree there as the function does."""
    size = 8
    maps = cv.octahedral_add_border(_smooth(cv.octahedral_texel_directions(size))[None])
    v = rng.uniform(-0.95, 0.95, size=500)
    eps = 1e-9
    for edge in ([1.0 - eps, 0.0], [-(1.0 - eps), 0.0], [0.0, 1.0 - eps], [0.0, -(1.0 - eps)]):
        a = np.tile(edge, (v.size, 1))
        b = a.copy()
        free = 1 if edge[1] == 0.0 else 0
        a[:, free], b[:, free] = v, -v  # (1, v) and (1, -v) are the same direction
        da, db = cv.octahedral_decode(a), cv.octahedral_decode(b)
        np.testing.assert_allclose(da, db, atol=1e-6)
        sa = cv.octahedral_sample(maps, np.zeros(v.size, int), da)
        sb = cv.octahedral_sample(maps, np.zeros(v.size, int), db)
        np.testing.assert_allclose(sa, sb, atol=1e-6)
    # and the corners (all of them -z)
    corners = np.array([[0.0, 0.0, -1.0], [1e-7, 1e-7, -1.0], [-1e-7, 1e-7, -1.0], [1e-7, -1e-7, -1.0]])
    s = cv.octahedral_sample(maps, np.zeros(4, int), _unit(corners))
    np.testing.assert_allclose(s, s[:1].repeat(4, 0), atol=1e-5)


# -- the Warp mirror ----------------------------------------------------------------------------


@wp.kernel
def _lookup_kernel(maps: wp.array(dtype=wp.vec2), probes: wp.array(dtype=int), dirs: wp.array(dtype=wp.vec3),
                   size: int, enc: wp.array(dtype=wp.vec2), dec: wp.array(dtype=wp.vec3), out: wp.array(dtype=wp.vec2)):
    i = wp.tid()
    enc[i] = ko.octahedral_encode(dirs[i])
    dec[i] = ko.octahedral_decode(enc[i])
    out[i] = ko.octahedral_lookup(maps, probes[i], size, dirs[i])


def test_warp_octahedral_matches_float64(device, rng):
    dev = resolve_device(device)
    size, probes, n = 6, 5, 4000
    maps = rng.uniform(0.1, 2.0, size=(probes, size, size, 2))
    bordered = cv.octahedral_add_border(maps)
    d = rng.normal(size=(n, 3)) * rng.uniform(0.1, 10.0, size=(n, 1))  # not unit: encode needs none
    d[:8] = [[0, 0, 1], [0, 0, -1], [1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [1, 1, -1e-9], [-1, 1e-9, -1]]
    p = rng.integers(0, probes, n)
    args = [wp.array(bordered.astype(np.float32).reshape(-1, 2), dtype=wp.vec2, device=dev),
            wp.array(p.astype(np.int32), dtype=int, device=dev), wp.array(d.astype(np.float32), dtype=wp.vec3, device=dev),
            size]
    outs = [wp.empty(n, dtype=wp.vec2, device=dev), wp.empty(n, dtype=wp.vec3, device=dev),
            wp.empty(n, dtype=wp.vec2, device=dev)]
    wp.launch(_lookup_kernel, dim=n, inputs=args, outputs=outs, device=dev)
    enc, dec, got = (o.numpy() for o in outs)
    np.testing.assert_allclose(enc, cv.octahedral_encode(d), atol=2e-6)
    np.testing.assert_allclose(dec, _unit(d), atol=2e-6)
    np.testing.assert_allclose(got, cv.octahedral_sample(bordered, p, d), rtol=0, atol=1e-4 * bordered.max())


def _map_sums_f64(dirs, dist, slots, ray_count, ray_base, size, sharpness, min_cosine, brick):
    centres = cv.octahedral_texel_directions(size).reshape(-1, 3)
    out = np.zeros((brick, size * size, 3))
    for slot, p in enumerate(slots):
        rays = slice(ray_base + slot * ray_count, ray_base + (slot + 1) * ray_count)
        c = centres @ dirs[rays].T.astype(np.float64)  # [T, rays]
        w = np.where(c > min_cosine, np.abs(c) ** sharpness, 0.0)
        t = dist[rays].astype(np.float64)
        out[p] = np.stack([w.sum(1), w @ t, w @ (t * t)], axis=-1)
    return out


def test_visibility_map_kernel_matches_float64(device, rng):
    dev = resolve_device(device)
    size, rays, brick, sharpness = 6, 96, 7, 20.0
    slots = np.array([4, 0, 6, 2], np.int32)
    total = 2 * len(slots) * rays  # two passes in the buffers: the second is filtered
    dirs = _unit(rng.normal(size=(total, 3)))
    dist = rng.uniform(0.05, 3.0, size=total)
    ray_base = len(slots) * rays
    min_cosine = VISIBILITY_LOBE_CUTOFF ** (1.0 / sharpness)
    sums = wp.zeros((brick, size * size, 3), dtype=wp.float64, device=dev)
    wp.launch(kb.visibility_map_kernel, dim=len(slots) * -(-size * size // kb.MAP_LANES),
              inputs=[0, wp.array(slots, dtype=wp.int32, device=dev), rays, ray_base, size, sharpness, min_cosine,
                      wp.array(dirs.astype(np.float32), dtype=wp.vec3, device=dev),
                      wp.array(dist.astype(np.float32), dtype=float, device=dev)],
              outputs=[sums], device=dev)
    ref = _map_sums_f64(dirs.astype(np.float32), dist.astype(np.float32), slots, rays, ray_base, size, sharpness,
                        min_cosine, brick)
    got = sums.numpy()
    np.testing.assert_allclose(got, ref, rtol=2e-4, atol=1e-6 * ref.max())
    assert np.all(got[[1, 3, 5]] == 0.0)  # probes not in the slots are untouched


# -- baked maps ---------------------------------------------------------------------------------


def _box_distances(points, dirs, half, max_distance):
    """Hit distance ``[P, M]`` from ``points [P, 3]`` inside the box ``[-half, half]`` along ``dirs [M, 3]``."""
    wall = np.where(dirs[None] > 0, half, -half)  # [1, M, 3]
    with np.errstate(divide="ignore"):
        t = (wall - points[:, None, :]) / dirs[None]
    t = np.where(np.abs(dirs[None]) > 1e-12, t, np.inf)
    return np.minimum(t.min(axis=2), max_distance)


def test_baked_maps_match_the_box_distances(rng):
    """In the furnace (a closed 2 m box) every texel's filtered mean distance and mean square
    distance agree with the analytic lobe averages, within z < 4.5 of the estimator's own
    standard error (a ratio estimate over the lobe's effective ray count)."""
    half = np.array([1.0, 0.8, 1.2])
    scene = scenes.load("furnace", albedo=0.5, emission=1.0, size=tuple(2 * half))
    grid = ProbeGrid.fit(scene, resolution=(2, 2, 2), margin=-0.3)
    size, sharpness, ray_count = 8, 30.0, 8192
    vol = bake(scene, grid, BakeSettings(rays_per_probe=ray_count, rays_per_pass=512, bounces=0, order=0,
                                         visibility_map_size=size, visibility_sharpness=sharpness))
    assert vol.visibility_map.shape == (8, size + 2, size + 2, 2)
    quad = _unit(np.random.default_rng(5).normal(size=(400000, 3)))  # quadrature directions
    centres = cv.octahedral_texel_directions(size).reshape(-1, 3)
    d = _box_distances(vol.positions(), quad, half, vol.visibility_max_distance)  # [P, M]
    c = centres @ quad.T
    w = np.where(c > 0, np.abs(c) ** sharpness, 0.0)  # [T, M]
    wsum = w.sum(1)
    mean = (d @ w.T) / wsum  # [P, T]
    mean2 = ((d * d) @ w.T) / wsum
    var = mean2 - mean**2
    var4 = ((d**4) @ w.T) / wsum - mean2**2
    # effective rays in a lobe: N (int w)^2 / (4 pi int w^2), with the integrals as quadrature means
    n_eff = ray_count * (w.mean(1) ** 2) / (w**2).mean(1)
    baked = vol.visibility_map[:, 1:-1, 1:-1].reshape(8, -1, 2).astype(np.float64)
    z1 = np.abs(baked[..., 0] - mean) / np.sqrt(var / n_eff + 1e-12)
    z2 = np.abs(baked[..., 1] - mean2) / np.sqrt(var4 / n_eff + 1e-12)
    print(z1.max(), z2.max(), np.median(z1))
    assert z1.max() < 4.5 and z2.max() < 4.5, (z1.max(), z2.max())
    # the test has teeth: the distances vary over the map by far more than the tolerance
    assert np.ptp(mean) > 20 * np.sqrt(var / n_eff).max()
