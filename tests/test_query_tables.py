"""The irradiance query's per-volume tables (corner cells, lobe-scaled coefficients), its
kernel variants and the ``out=`` destination."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from shprobe import query, sh
from shprobe.blend import BlendOptions
from shprobe.errors import InvalidArgumentError
from shprobe.kernels import interpolate as kint

from _cuda_build import build_ptx
from _query_volumes import random_volume

PLAIN = BlendOptions(validity=False, backface=False, visibility=False)


def _inputs(rng, vol, n=3000):
    points = vol.grid.positions()[rng.integers(0, vol.probe_count, n)] + rng.normal(size=(n, 3)) * 0.4
    return points, rng.normal(size=(n, 3)), rng.normal(size=(n, 3))


@pytest.mark.parametrize("resolution", [(1, 3, 2), (2, 1, 1), (3, 2, 4)])
def test_degenerate_and_uneven_lattices_match_float64(rng, resolution):
    """One probe along an axis: one cell there, its two corners the same probe."""
    vol = random_volume(rng, resolution=resolution, rotation=sh.rotation_from_quaternion(rng.normal(size=4)))
    points, normals, view = _inputs(rng, vol)
    for options in (BlendOptions(), PLAIN, BlendOptions(backface=False, visibility=False)):
        got = query.irradiance(vol, points, normals, view_dirs=view, blend=options)
        ref = query.irradiance_f64(vol, points, normals, view_dirs=view, blend=options)
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-4 * np.abs(ref).max())


def test_cell_table_layout(rng):
    vol = random_volume(rng, invalid_fraction=0.4)
    vol.state[:8] = 2  # some cells with every corner invalid
    dv = query.upload(vol, "cpu")
    res = np.asarray(vol.grid.resolution)
    table = dv.cells().numpy().reshape(-1, kint.CELL_FIELDS, 8)
    assert table.shape[0] == np.prod(res - 1)
    local = dv.probe_local.numpy()
    valid = vol.state != 2
    for cell in range(table.shape[0]):
        cx, cy, cz = cell % (res[0] - 1), (cell // (res[0] - 1)) % (res[1] - 1), cell // ((res[0] - 1) * (res[1] - 1))
        idx = [(cx + (c & 1)) + res[0] * ((cy + ((c >> 1) & 1)) + res[1] * (cz + ((c >> 2) & 1))) for c in range(8)]
        np.testing.assert_array_equal(table[cell, 0:3], local[idx].T)
        expect = valid[idx].astype(np.float32) if valid[idx].any() else np.ones(8, np.float32)
        np.testing.assert_array_equal(table[cell, 3], expect)
        np.testing.assert_array_equal(table[cell, 4:8], vol.visibility[idx, :, 0].T)
        np.testing.assert_array_equal(table[cell, 8:12], vol.visibility[idx, :, 1].T)
    assert dv.cells() is dv.cells()  # built once
    lobe = np.repeat(sh.cosine_lobe_factors(vol.order), 2 * np.arange(vol.order + 1) + 1)
    rows = dv.irradiance_coefficients().numpy()
    assert rows.shape[1] % 8 == 0
    np.testing.assert_allclose(rows[:, :27].reshape(-1, 9, 3), vol.coefficients * lobe[None, :, None], rtol=1e-6)
    assert not rows[:, 27:].any()


def test_tables_follow_the_upload_not_later_edits(rng):
    """Like the other device arrays, the tables come from what was uploaded (in-place edits do not re-upload)."""
    vol = random_volume(rng)
    points, normals, view = _inputs(rng, vol, 500)
    dv = query.upload(vol, "cpu")
    expected = query.irradiance_f64(vol, points, normals, view_dirs=view)
    vol.coefficients *= 2.0  # in place: the cached upload (and its tables, built on first query) keep the old values
    vol.visibility *= 0.5
    got = query.irradiance(dv, points, normals, view_dirs=view)
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-4 * np.abs(expected).max())


def test_high_order_matches_float64(rng):
    vol = random_volume(rng, order=8, rotation=sh.rotation_from_quaternion(rng.normal(size=4)))
    points, normals, view = _inputs(rng, vol, 1000)
    got = query.irradiance(vol, points, normals, view_dirs=view)
    ref = query.irradiance_f64(vol, points, normals, view_dirs=view)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-4 * np.abs(ref).max())


def test_out_is_filled_and_returned(rng):
    vol = random_volume(rng)
    points, normals, view = _inputs(rng, vol, 5000)
    expected = query.irradiance(vol, points, normals, view_dirs=view)
    buf = np.full((5000, 3), np.nan, np.float32)
    assert query.irradiance(vol, points, normals, view_dirs=view, out=buf, chunk_size=777) is buf
    np.testing.assert_array_equal(buf, expected)
    pw = wp.array(points.astype(np.float32), dtype=wp.vec3)
    nw = wp.array(normals.astype(np.float32), dtype=wp.vec3)
    vw = wp.array(view.astype(np.float32), dtype=wp.vec3)
    fresh = query.irradiance(vol, pw, nw, view_dirs=vw)
    for out in (wp.empty(5000, dtype=wp.vec3), wp.zeros((5000, 3), dtype=wp.float32)):
        assert query.irradiance(vol, pw, nw, view_dirs=vw, out=out) is out
        np.testing.assert_array_equal(out.numpy().reshape(-1, 3), fresh.numpy())
    empty = np.zeros((0, 3), np.float32)
    assert query.irradiance(vol, np.zeros((0, 3)), np.zeros((0, 3)), out=empty) is empty


@pytest.mark.parametrize("out, warp_inputs", [
    (np.zeros((9, 3), np.float32), False),  # wrong row count
    (np.zeros((10, 3), np.float64), False),
    (np.zeros((10, 3), np.float32)[:, ::-1], False),  # not contiguous
    (np.zeros((10, 3), np.float32), True),  # numpy destination for Warp inputs
    ("wp-float64", True),
    ("wp-short", True),
])
def test_bad_out_names_the_argument(rng, out, warp_inputs):
    vol = random_volume(rng)
    points, normals = np.zeros((10, 3)), np.ones((10, 3))
    if warp_inputs:
        points = wp.array(points.astype(np.float32), dtype=wp.vec3)
        normals = wp.array(normals.astype(np.float32), dtype=wp.vec3)
    if isinstance(out, str) and out == "wp-float64":
        out = wp.zeros((10, 3), dtype=wp.float64)
    elif isinstance(out, str):
        out = wp.zeros(9, dtype=wp.vec3)
    with pytest.raises(InvalidArgumentError) as info:
        query.irradiance(vol, points, normals, out=out)
    assert info.value.argument == "out"


def test_row_loader_refuses_rows_it_cannot_read_as_quads():
    with pytest.raises(ValueError, match="multiple of 4"):
        kint.row_loader(wp.vec3)
    with pytest.raises(ValueError, match="float32"):
        kint.row_loader(wp.types.vector(length=8, dtype=wp.float64))
    assert kint.row_loader(kint.vec8f) is kint.row_loader(kint.vec8f)  # one overload per row type


@pytest.mark.parametrize("order", [0, 2, 4])
def test_tables_kernel_builds_for_cuda_with_vector_loads(cuda_compiler, tmp_path, order):
    """The CUDA side of :func:`kint.row_loader`, checked without a GPU: Warp's NVRTC builds the
    DDGI tables kernel for sm_90 and each corner row is read in 16-byte loads, a coefficient
    row only as far as its ``3 (order+1)^2`` floats."""
    text = build_ptx(kint.irradiance_kernel(order, True, True, True), tmp_path)
    quads = -(-3 * (order + 1) ** 2 // 4)
    # 12 vec8f cell rows of 2 quads each, then the eight corners' coefficient rows
    assert text.count("ld.global.nc.v4.f32") == kint.CELL_FIELDS * 2 + 8 * quads
