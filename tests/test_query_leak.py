"""Light leaks through a wall: the visibility weight against the same query without it and the reference."""

from __future__ import annotations

import numpy as np
import pytest

import shprobe
from shprobe import conventions as cv
from shprobe import query, reference, scenes
from shprobe.blend import BlendOptions
from shprobe.grid import ProbeGrid


@pytest.fixture(scope="module")
def two_rooms():
    scene = scenes.load("two_rooms")
    grid = ProbeGrid.fit(scene, spacing=0.6)  # coarse: the wall falls inside a cell, probes on both sides
    # room B is lit only through the doorway, by light that has bounced several times
    volume = shprobe.bake(scene, grid, shprobe.BakeSettings(rays_per_probe=1024, bounces=16, seed=1))
    return scene, volume


def _dark_room_points(kind: str, rng, n: int = 24):
    """Points in room B (x > 4.1) beside the shared wall, away from the doorway (centred in z)."""
    z = np.concatenate([rng.uniform(0.3, 1.2, n // 2), rng.uniform(2.8, 3.7, n // 2)])
    if kind == "floor":
        pts = np.stack([rng.uniform(4.15, 4.6, n), np.full(n, 1e-3), z], axis=1)
        normal, view = [0.0, 1.0, 0.0], [0.0, 0.6, 0.8]
    else:  # the shared wall's face in room B
        pts = np.stack([np.full(n, 4.1 + 1e-3), rng.uniform(0.3, 2.2, n), z], axis=1)
        normal, view = [1.0, 0.0, 0.0], [0.8, 0.0, 0.6]
    return pts, np.tile(normal, (n, 1)), np.tile(view, (n, 1))


@pytest.mark.parametrize("kind", ["floor", "wall"])
def test_visibility_weight_reduces_the_leak(two_rooms, kind):
    scene, volume = two_rooms
    rng = np.random.default_rng(7)
    points, normals, view = _dark_room_points(kind, rng)
    with_vis = cv.luminance(query.irradiance(volume, points, normals, view_dirs=view))
    without = cv.luminance(query.irradiance(volume, points, normals, view_dirs=view, blend=BlendOptions(visibility=False)))
    ref = reference.irradiance(scene, points, normals, spp=512, seed=0)
    ref_mean = float(cv.luminance(ref.mean).mean())
    ref_se = float(np.sqrt((cv.luminance(ref.stderr) ** 2).sum()) / len(points))
    # on average visibility removes light (a point can also brighten when an occluded probe was darker)
    assert with_vis.mean() < without.mean()
    # without it the probes of the lit room leak: far above the reference, many standard errors
    leak = float(without.mean()) - ref_mean
    assert leak > 8 * ref_se
    # with it the result is closer to the reference, by many of the reference's standard errors
    remaining = abs(float(with_vis.mean()) - ref_mean)
    assert leak - remaining > 8 * ref_se
