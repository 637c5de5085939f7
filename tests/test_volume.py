"""ProbeVolume: the .npz format, its metadata, and every way a file can be unusable."""

from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest
import warp as wp

import shprobe
from shprobe import ProbeGrid, ProbeVolume, VolumeFormatError
from shprobe import conventions as cv
from shprobe.volume import FORMAT_NAME, FORMAT_VERSION, ProbeState


def make_volume(rng, order=2, resolution=(3, 2, 2), rotation=None, map_size=4) -> ProbeVolume:
    grid = ProbeGrid(origin=(0.0, 1.0, 2.0), spacing=(0.5, 0.5, 0.25), resolution=resolution, rotation=rotation)
    n, nc = grid.probe_count, cv.coeff_count(order)
    maps = cv.octahedral_add_border(rng.uniform(size=(n, map_size, map_size, 2))) if map_size else None
    return ProbeVolume(
        grid=grid,
        order=order,
        coefficients=rng.normal(size=(n, nc, 3)),
        standard_error=rng.uniform(size=(n, nc, 3)),
        sample_count=rng.integers(1, 1000, size=n),
        state=rng.integers(0, 3, size=n),
        offsets=rng.normal(size=(n, 3)) * 0.1,
        backface_fraction=rng.uniform(size=n),
        visibility=rng.uniform(size=(n, 4, 2)),
        visibility_max_distance=1.25,
        visibility_map=maps,
        settings={"rays_per_probe": 128, "seed": 3},
        scene_fingerprint="abc123",
        metadata={"note": "test"},
    )


def assert_same(a: ProbeVolume, b: ProbeVolume):
    assert a.grid == b.grid and a.order == b.order
    assert (a.visibility_map is None) == (b.visibility_map is None)
    for name in ("coefficients", "standard_error", "sample_count", "state", "offsets", "backface_fraction", "visibility",
                 *(("visibility_map",) if a.visibility_map is not None else ())):
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype, name
        np.testing.assert_array_equal(x, y, err_msg=name)
    assert a.visibility_max_distance == b.visibility_max_distance
    assert a.settings == b.settings and a.scene_fingerprint == b.scene_fingerprint and a.metadata == b.metadata


def test_round_trip(tmp_path, rng):
    v = make_volume(rng)
    path = v.save(tmp_path / "v.npz")
    w = ProbeVolume.load(path)
    assert_same(v, w)
    # no temporary files left behind
    assert sorted(p.name for p in tmp_path.iterdir()) == ["v.npz"]


def test_round_trip_without_maps(tmp_path, rng):
    v = make_volume(rng, map_size=0)
    w = ProbeVolume.load(v.save(tmp_path / "v.npz"))
    assert_same(v, w)
    assert w.visibility_map is None and w.visibility_map_size == 0


def test_format_version_1_files_still_load(saved, tmp_path):
    """Files written before the octahedral maps (version 1) load, with the SH moments as their visibility."""
    p = _rewrite(saved, tmp_path / "v1.npz", drop=("visibility_map",),
                 meta_edit=lambda m: (m.update(format_version=1), m["visibility"].pop("map_size")))
    v = ProbeVolume.load(p)
    assert v.visibility_map is None
    with np.load(saved) as z:
        np.testing.assert_array_equal(v.visibility, z["visibility"])


def test_round_trip_rotated_order4(tmp_path, rng):
    c, s = np.cos(0.4), np.sin(0.4)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    v = make_volume(rng, order=4, resolution=(1, 1, 5), rotation=rot)
    w = ProbeVolume.load(v.save(tmp_path / "r.npz"))
    assert_same(v, w)
    assert w.coeff_count == 25


def test_metadata_names_conventions_and_versions(tmp_path, rng):
    v = make_volume(rng)
    v.save(tmp_path / "v.npz")
    with np.load(tmp_path / "v.npz", allow_pickle=False) as z:
        meta = json.loads(str(z["metadata"][()]))
    assert meta["format"] == FORMAT_NAME and meta["format_version"] == FORMAT_VERSION
    assert meta["versions"]["shprobe"] == shprobe.__version__
    assert meta["versions"]["warp"] == wp.__version__
    assert "l*(l+1)+m" in meta["conventions"]["sh_index"]
    assert meta["visibility"]["max_distance"] == 1.25 and meta["visibility"]["order"] == 1
    assert meta["probe_states"] == {"valid": 0, "relocated": 1, "invalid": 2}


def test_reconstruction_helpers(rng):
    v = make_volume(rng, order=2)
    dirs = rng.normal(size=(7, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    y = shprobe.sh.eval_basis_f64(dirs, 2)
    np.testing.assert_allclose(v.radiance(3, dirs), y @ v.coefficients[3].astype(np.float64), rtol=1e-12)
    y1 = y[:, :4]
    maps = v.visibility_map.astype(np.float64)
    local = v.grid.directions_to_local(dirs)
    np.testing.assert_allclose(v.mean_distance(2, dirs), cv.octahedral_sample(maps, [2] * 7, local)[:, 0], rtol=1e-12)
    np.testing.assert_allclose(v.mean_square_distance(2, dirs), cv.octahedral_sample(maps, [2] * 7, local)[:, 1],
                               rtol=1e-12)
    v.visibility_map = None  # without maps: the order-1 SH moments
    np.testing.assert_allclose(v.mean_distance(2, dirs), y1 @ v.visibility[2, :, 0].astype(np.float64), rtol=1e-12)
    np.testing.assert_allclose(v.mean_square_distance(2, dirs), y1 @ v.visibility[2, :, 1].astype(np.float64), rtol=1e-12)
    assert list(v.valid) == list(v.state != ProbeState.INVALID)
    np.testing.assert_allclose(v.positions(), v.grid.positions() + v.offsets.astype(np.float64))


def test_constructor_checks_shapes(rng):
    v = make_volume(rng)
    with pytest.raises(shprobe.InvalidArgumentError) as e:
        ProbeVolume(**{**v.__dict__, "coefficients": v.coefficients[:, :4]})
    assert e.value.argument == "coefficients"


# -- corrupt files ---------------------------------------------------------------------


def _rewrite(src, dst, *, drop=(), replace=None, meta_edit=None):
    with np.load(src, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files if k not in drop}
    if replace:
        arrays.update(replace)
    if meta_edit is not None and "metadata" in arrays:
        meta = json.loads(str(arrays["metadata"][()]))
        meta_edit(meta)
        arrays["metadata"] = np.array(json.dumps(meta))
    with open(dst, "wb") as f:
        np.savez(f, **arrays)
    return dst


@pytest.fixture
def saved(tmp_path, rng):
    return make_volume(rng).save(tmp_path / "good.npz")


def _expect_error(path, fragment):
    with pytest.raises(VolumeFormatError) as e:
        ProbeVolume.load(path)
    assert str(path) in str(e.value)
    assert fragment in str(e.value), str(e.value)


def test_missing_file(tmp_path):
    _expect_error(tmp_path / "nope.npz", "no such file")


def test_not_npz(tmp_path):
    p = tmp_path / "text.npz"
    p.write_text("hello, I am not a zip file\n")
    _expect_error(p, "not a readable .npz")


def test_truncated(saved, tmp_path):
    data = saved.read_bytes()
    for cut in (10, len(data) // 2, len(data) - 30):
        p = tmp_path / f"cut{cut}.npz"
        p.write_bytes(data[:cut])
        with pytest.raises(VolumeFormatError):
            ProbeVolume.load(p)


def test_zip_with_garbage_member(tmp_path):
    p = tmp_path / "zip.npz"
    with zipfile.ZipFile(p, "w") as z:
        z.writestr("coefficients.npy", b"not an npy payload")
    _expect_error(p, "not a readable .npz")


def test_corrupt_compressed_member(saved, tmp_path):
    """A damaged deflate stream (zlib's "invalid block type") is a format error, not a zlib traceback."""
    import struct

    data = bytearray(saved.read_bytes())
    with zipfile.ZipFile(saved) as z:
        info = next(i for i in z.infolist() if i.compress_type == zipfile.ZIP_DEFLATED)
    name_len, extra_len = struct.unpack("<HH", data[info.header_offset + 26:info.header_offset + 30])
    start = info.header_offset + 30 + name_len + extra_len
    data[start] = 0xFF  # first deflate block header: BTYPE 3, which is reserved
    p = tmp_path / "corrupt.npz"
    p.write_bytes(bytes(data))
    _expect_error(p, "corrupt")


def test_npz_without_metadata(saved, tmp_path):
    _expect_error(_rewrite(saved, tmp_path / "nometa.npz", drop=("metadata",)), "no 'metadata'")


def test_foreign_npz(tmp_path):
    p = tmp_path / "foreign.npz"
    with open(p, "wb") as f:
        np.savez(f, x=np.arange(3))
    _expect_error(p, "no 'metadata'")


def test_metadata_not_json(saved, tmp_path):
    _expect_error(_rewrite(saved, tmp_path / "badjson.npz", replace={"metadata": np.array("{not json")}), "not JSON")


def test_wrong_format_name(saved, tmp_path):
    p = _rewrite(saved, tmp_path / "other.npz", meta_edit=lambda m: m.update(format="something.else"))
    _expect_error(p, "is not a shprobe.probe_volume file")


def test_wrong_format_version(saved, tmp_path):
    p = _rewrite(saved, tmp_path / "v99.npz", meta_edit=lambda m: m.update(format_version=99))
    _expect_error(p, "format version 99")


def test_missing_grid_metadata(saved, tmp_path):
    p = _rewrite(saved, tmp_path / "nogrid.npz", meta_edit=lambda m: m.pop("grid"))
    _expect_error(p, "metadata incomplete")


@pytest.mark.parametrize(
    "name, bad",
    [
        ("coefficients", np.zeros((12, 4, 3), np.float32)),
        ("standard_error", np.zeros((11, 9, 3), np.float32)),
        ("offsets", np.zeros((12, 2), np.float32)),
        ("visibility", np.zeros((12, 9, 2), np.float32)),
        ("visibility_map", np.zeros((12, 5, 6, 2), np.float32)),
        ("sample_count", np.zeros((12, 1), np.int64)),
    ],
)
def test_wrong_shapes(saved, tmp_path, name, bad):
    _expect_error(_rewrite(saved, tmp_path / f"shape_{name}.npz", replace={name: bad}), f"array {name!r} has shape")


def test_grid_disagrees_with_arrays(saved, tmp_path):
    p = _rewrite(saved, tmp_path / "grid.npz", meta_edit=lambda m: m["grid"].update(resolution=[2, 2, 2]))
    with pytest.raises(VolumeFormatError):
        ProbeVolume.load(p)


def test_missing_array(saved, tmp_path):
    _expect_error(_rewrite(saved, tmp_path / "noarr.npz", drop=("visibility",)), "missing array 'visibility'")
    _expect_error(_rewrite(saved, tmp_path / "nomap.npz", drop=("visibility_map",)), "missing array 'visibility_map'")


def test_bad_map_size(saved, tmp_path):
    _expect_error(_rewrite(saved, tmp_path / "m1.npz", meta_edit=lambda m: m["visibility"].update(map_size=1)),
                  "map_size 1")
    _expect_error(_rewrite(saved, tmp_path / "m5.npz", meta_edit=lambda m: m["visibility"].update(map_size=5)),
                  "array 'visibility_map' has shape")


@pytest.mark.parametrize("name", ["coefficients", "standard_error", "offsets", "visibility", "backface_fraction",
                                  "visibility_map"])
def test_nan_values(saved, tmp_path, name):
    with np.load(saved) as z:
        a = z[name].copy()
    a.reshape(-1)[1] = np.nan
    _expect_error(_rewrite(saved, tmp_path / f"nan_{name}.npz", replace={name: a}), "NaN")


def test_wrong_dtype_and_state(saved, tmp_path):
    _expect_error(
        _rewrite(saved, tmp_path / "dtype.npz", replace={"coefficients": np.zeros((12, 9, 3), np.int32)}), "dtype"
    )
    _expect_error(_rewrite(saved, tmp_path / "state.npz", replace={"state": np.full(12, 7, np.uint8)}), "unknown probe states")


def test_the_former_irradiance_method_warns_and_gives_the_query(rng):
    volume = make_volume(rng)
    points = rng.uniform([0.1, 1.1, 2.1], [0.9, 1.4, 2.2], (5, 3))
    normals = rng.normal(size=(5, 3))
    with pytest.deprecated_call(match="shprobe.irradiance"):
        old = volume.irradiance(points, normals)
    np.testing.assert_array_equal(old, shprobe.irradiance(volume, points, normals))
