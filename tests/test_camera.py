"""The pinhole camera's ray generation."""

from __future__ import annotations

import numpy as np
import pytest

from shprobe import Camera, InvalidArgumentError


def test_centre_ray_hits_target_and_frame_is_orthonormal():
    cam = Camera(eye=(1.0, 2.0, 3.0), target=(0.0, 1.0, -2.0), fov_y=40.0, width=5, height=3)
    o, d = cam.generate_rays(np.array([1 * 5 + 2]))  # middle row, middle column
    fwd = np.array(cam.target) - np.array(cam.eye)
    np.testing.assert_allclose(d[0], fwd / np.linalg.norm(fwd), atol=1e-12)
    np.testing.assert_allclose(o[0], cam.eye)
    f, r, u = cam.basis()
    m = np.stack([f, r, u])
    np.testing.assert_allclose(m @ m.T, np.eye(3), atol=1e-12)


def test_field_of_view_and_orientation():
    cam = Camera(eye=(0.0, 0.0, 0.0), target=(0.0, 0.0, -1.0), fov_y=60.0, width=8, height=4)
    # The top and bottom edges of the image at the centre column: vertical angle = fov_y.
    px = np.array([0 * 8 + 4, 3 * 8 + 4])
    _, d = cam.generate_rays(px, np.array([[0.0, 0.0], [0.0, 1.0]]))
    assert np.degrees(np.arccos(np.clip(d[0] @ d[1], -1, 1))) == pytest.approx(60.0, abs=1e-9)
    assert d[0, 1] > 0 > d[1, 1]  # row 0 is at the top (+y)
    # Left and right edges: horizontal fov from the aspect ratio.
    _, d = cam.generate_rays(np.array([2 * 8 + 0, 2 * 8 + 7]), np.array([[0.0, 0.0], [1.0, 0.0]]))
    half_h = np.degrees(np.arctan(np.tan(np.radians(30.0)) * 2.0))
    assert np.degrees(np.arccos(np.clip(d[0] @ d[1], -1, 1))) == pytest.approx(2 * half_h, abs=1e-9)
    assert d[0, 0] < 0 < d[1, 0]  # column 0 is on the left (-x when looking down -z with +y up)


def test_all_pixels_unit_and_row_major():
    cam = Camera(eye=(0, 1, 5), target=(0, 1, 0), width=6, height=4)
    o, d = cam.generate_rays()
    assert o.shape == d.shape == (24, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-12)
    y = d[:, 1].reshape(4, 6)
    assert np.all(np.diff(y[:, 0]) < 0)  # going down the rows
    x = d[:, 0].reshape(4, 6)
    assert np.all(np.diff(x[0]) > 0)  # going right along a row


@pytest.mark.parametrize(
    "kwargs,name",
    [
        (dict(width=0), "width"),
        (dict(height=2.5), "height"),
        (dict(fov_y=180.0), "fov_y"),
        (dict(fov_y=float("nan")), "fov_y"),
        (dict(target=(0, 0, 0)), "target"),
        (dict(up=(0, 0, 1)), "up"),
        (dict(eye=(0, float("nan"), 0)), "eye"),
    ],
)
def test_bad_camera(kwargs, name):
    base = dict(eye=(0, 0, 0), target=(0, 0, -1), up=(0, 1, 0), fov_y=45.0, width=4, height=4)
    base.update(kwargs)
    if name == "up":
        base["target"] = (0, 0, -1)
    with pytest.raises(InvalidArgumentError) as info:
        Camera(**base)
    assert info.value.argument == name
