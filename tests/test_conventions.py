"""The lat-long mapping and index conventions of shprobe.conventions, pinned."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from shprobe import conventions as cv
from shprobe._arrays import resolve_device
from shprobe.kernels import latlong as kl


def test_sh_index_round_trip():
    for l in range(9):
        for m in range(-l, l + 1):
            assert cv.sh_lm(cv.sh_index(l, m)) == (l, m)
    assert cv.coeff_count(2) == 9


@pytest.mark.parametrize(
    "u, v, expected",
    [
        (0.5, 0.5, (0.0, 0.0, -1.0)),  # image centre looks along -z
        (0.75, 0.5, (1.0, 0.0, 0.0)),  # three quarters across is +x
        (0.25, 0.5, (-1.0, 0.0, 0.0)),
        (0.0, 0.5, (0.0, 0.0, 1.0)),  # the seam is +z
        (0.3, 0.0, (0.0, 1.0, 0.0)),  # the top row is +y
        (0.3, 1.0, (0.0, -1.0, 0.0)),
    ],
)
def test_latlong_landmarks(u, v, expected):
    np.testing.assert_allclose(cv.latlong_to_direction(u, v), expected, atol=1e-12)


def test_latlong_round_trip(rng):
    d = rng.normal(size=(1000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    u, v = cv.direction_to_latlong(d)
    np.testing.assert_allclose(cv.latlong_to_direction(u, v), d, atol=1e-12)


def test_one_bright_texel_points_where_stated():
    """A single bright texel at column i, row j is seen from the direction of its centre."""
    h, w = 16, 32
    i, j = 24, 3  # u = 0.765625, upper part of the sky, near +x
    dirs = cv.latlong_texel_directions(h, w)
    d = dirs[j, i]
    assert d[0] > 0.5 and d[1] > 0.7  # towards +x and up
    uu, vv = cv.direction_to_latlong(d[None])
    assert int(uu[0] * w) == i and int(vv[0] * h) == j


def test_texel_solid_angles_sum_to_4pi():
    sa = cv.latlong_texel_solid_angles(64, 128)
    assert sa.sum() * 128 == pytest.approx(4 * np.pi, rel=1e-12)
    # rows at the equator are largest, symmetric about it
    np.testing.assert_allclose(sa, sa[::-1], rtol=1e-12)


def test_rotation_y_is_right_handed():
    # counter-clockwise seen from above: +x turns towards -z
    np.testing.assert_allclose(cv.rotation_y(np.pi / 2) @ [1.0, 0.0, 0.0], [0.0, 0.0, -1.0], atol=1e-12)


@wp.kernel
def _latlong_kernel(uv: wp.array(dtype=wp.vec2), dirs: wp.array(dtype=wp.vec3), uv_back: wp.array(dtype=wp.vec2)):
    i = wp.tid()
    d = kl.latlong_to_direction(uv[i][0], uv[i][1])
    dirs[i] = d
    uv_back[i] = kl.direction_to_latlong(d)


def test_warp_latlong_matches_numpy(device, rng):
    dev = resolve_device(device)
    uv = rng.uniform(0.01, 0.99, size=(500, 2))
    uv_w = wp.array(uv.astype(np.float32), dtype=wp.vec2, device=dev)
    d_w = wp.zeros(500, dtype=wp.vec3, device=dev)
    back = wp.zeros(500, dtype=wp.vec2, device=dev)
    wp.launch(_latlong_kernel, dim=500, inputs=[uv_w], outputs=[d_w, back], device=dev)
    np.testing.assert_allclose(d_w.numpy(), cv.latlong_to_direction(uv[:, 0], uv[:, 1]), atol=2e-6)
    np.testing.assert_allclose(back.numpy(), uv, atol=2e-6)
