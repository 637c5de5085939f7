"""Probe-volume queries: interpolation, weights, oriented volumes, the environment, bad input."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from shprobe import conventions as cv
from shprobe import query, sh
from shprobe.blend import BlendOptions
from shprobe.envmap import ProceduralSky
from shprobe.errors import InvalidArgumentError, ShprobeError, VolumeFormatError
from shprobe.grid import ProbeGrid

from _query_volumes import probe_irradiance_f64, random_volume, synthetic_volume

PLAIN = BlendOptions(validity=False, backface=False, visibility=False)


def _unit(v):
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def test_probe_centres_return_the_probe(device, rng):
    vol = random_volume(rng, invalid_fraction=0.0)
    pos = vol.grid.positions()
    normals = _unit(rng.normal(size=(pos.shape[0], 3)))
    expected = probe_irradiance_f64(vol.coefficients, vol.grid.directions_to_local(normals))
    for options in (PLAIN, BlendOptions(validity=True, backface=False, visibility=False)):
        got = query.irradiance(vol, pos, normals, device=device, blend=options)
        np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-5 * np.abs(expected).max())
    # with the back-face weight on, the other seven probes keep only the trilinear floor
    # (1e-4 each, times their back-face weight), so the probe's own value dominates
    got = query.irradiance(vol, pos, normals, device=device, blend=BlendOptions(visibility=False))
    np.testing.assert_allclose(got, expected, rtol=0, atol=2e-3 * np.abs(expected).max())


def test_linear_field_is_reproduced_exactly(device, rng):
    """Coefficients linear in position interpolate to the same linear function (trilinear is exact on it)."""
    R = sh.rotation_from_quaternion(rng.normal(size=4))
    grid = ProbeGrid(origin=(0.3, -0.2, 0.5), spacing=(0.7, 0.5, 0.9), resolution=(3, 4, 2), rotation=R)
    a = rng.normal(size=(9, 3))
    b = rng.normal(size=(3, 9, 3))
    coeffs_at = lambda x: a[None] + np.einsum("ni,ikm->nkm", x, b)  # noqa: E731
    vol = synthetic_volume(grid, coeffs_at(grid.positions()))
    g = rng.uniform(0, 1, size=(2000, 3)) * (np.asarray(grid.resolution) - 1)
    points = grid.origin + (g * grid.spacing) @ grid.rotation.T
    normals = _unit(rng.normal(size=(2000, 3)))
    expected = probe_irradiance_f64(coeffs_at(points), grid.directions_to_local(normals))
    got = query.irradiance(vol, points, normals, device=device, blend=PLAIN)
    np.testing.assert_allclose(got, expected, rtol=0, atol=2e-5 * np.abs(expected).max())


def test_points_outside_clamp_to_the_border(device, rng):
    vol = random_volume(rng, invalid_fraction=0.0)
    grid = vol.grid
    res = np.asarray(grid.resolution)
    g = rng.uniform(-3, res + 2, size=(3000, 3))
    inside = np.clip(g, 0, res - 1)
    to_world = lambda gg: grid.origin + (gg * grid.spacing) @ grid.rotation.T  # noqa: E731
    normals = _unit(rng.normal(size=(3000, 3)))
    outside = query.irradiance(vol, to_world(g), normals, device=device, blend=PLAIN)
    clamped = query.irradiance(vol, to_world(inside), normals, device=device, blend=PLAIN)
    np.testing.assert_allclose(outside, clamped, rtol=0, atol=1e-5 * np.abs(clamped).max())
    assert (np.abs(g - inside) > 0.5).any()


@pytest.mark.parametrize("options", [
    BlendOptions(), PLAIN, BlendOptions(visibility=False), BlendOptions(backface=False), BlendOptions(validity=False),
    BlendOptions(normal_bias=0.07, view_bias=0.11),
])
@pytest.mark.parametrize("layout", ["tables", "probes"])  # the CPU's and CUDA's default kernels, on either device
@pytest.mark.parametrize("maps", [True, False], ids=["octahedral", "sh-moments"])
def test_kernel_matches_float64_reference(device, rng, options, layout, maps):
    vol = random_volume(rng, rotation=sh.rotation_from_quaternion(rng.normal(size=4)), maps=maps)
    n = 4000
    points = vol.grid.positions()[rng.integers(0, vol.probe_count, n)] + rng.normal(size=(n, 3)) * 0.4
    normals = rng.normal(size=(n, 3)) * 3.0  # not unit: the query normalises
    view = rng.normal(size=(n, 3))
    got = query.irradiance(vol, points, normals, view_dirs=view, device=device, blend=options, layout=layout)
    ref = query.irradiance_f64(vol, points, normals, view_dirs=view, blend=options)
    assert got.shape == (n, 3) and got.dtype == np.float32
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-4 * np.abs(ref).max())


@pytest.mark.parametrize("order", [0, 1, 3, 4])  # coefficient rows of 8, 16, 48 and 80 floats, partly read
@pytest.mark.parametrize("layout", ["tables", "probes"])
def test_other_orders_match_float64_reference(device, rng, order, layout):
    vol = random_volume(rng, order=order, rotation=sh.rotation_from_quaternion(rng.normal(size=4)), maps=True)
    points = vol.grid.positions()[rng.integers(0, vol.probe_count, 2000)] + rng.normal(size=(2000, 3)) * 0.4
    normals = rng.normal(size=(2000, 3))
    got = query.irradiance(vol, points, normals, device=device, layout=layout)
    ref = query.irradiance_f64(vol, points, normals)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-4 * np.abs(ref).max())


def test_weights_sum_to_one_and_respect_validity(rng):
    vol = random_volume(rng, invalid_fraction=0.3)
    points = vol.grid.positions()[rng.integers(0, vol.probe_count, 500)] + rng.normal(size=(500, 3)) * 0.3
    normals = rng.normal(size=(500, 3))
    idx, w = query.blend_weights_f64(vol, points, normals)
    np.testing.assert_allclose(w.sum(axis=1), 1.0, atol=1e-12)
    valid = vol.valid[idx]
    some_valid = valid.any(axis=1)
    assert some_valid.any() and np.all(w[some_valid][~valid[some_valid]] == 0.0)
    # all eight invalid: they are used anyway
    vol.state[:] = 2
    idx, w = query.blend_weights_f64(vol, points, normals)
    np.testing.assert_allclose(w.sum(axis=1), 1.0, atol=1e-12)


def test_backface_weight_prefers_probes_in_front(rng):
    """Two probes along x; a surface facing +x between them takes more from the +x probe."""
    grid = ProbeGrid(origin=(0, 0, 0), spacing=1.0, resolution=(2, 1, 1))
    coeffs = np.zeros((2, 9, 3))
    coeffs[0, 0] = 1.0
    coeffs[1, 0] = 3.0
    vol = synthetic_volume(grid, coeffs)
    p = np.array([[0.5, 0.0, 0.0]])
    plain = query.irradiance(vol, p, [[1.0, 0, 0]], blend=PLAIN)
    front = query.irradiance(vol, p, [[1.0, 0, 0]], blend=BlendOptions(validity=False, visibility=False))
    back = query.irradiance(vol, p, [[-1.0, 0, 0]], blend=BlendOptions(validity=False, visibility=False))
    assert back[0, 0] < plain[0, 0] < front[0, 0]
    # the exact DDGI weights: wrap^2 + 0.2 = 1.2 in front, 0.2 behind (crushed to 0.2)
    np.testing.assert_allclose(front[0, 0] / np.pi / sh.eval_basis_f64([[1, 0, 0]], 0)[0, 0],
                               (1.2 * 3.0 + 0.2 * 1.0) / 1.4, rtol=1e-5)


def test_visibility_weight_rejects_an_occluded_probe():
    """A probe whose hit distances say a wall is between it and the point is down-weighted."""
    grid = ProbeGrid(origin=(0, 0, 0), spacing=1.0, resolution=(2, 1, 1))
    coeffs = np.zeros((2, 9, 3))
    coeffs[0, 0] = 1.0
    coeffs[1, 0] = 5.0
    vis = np.zeros((2, 4, 2), np.float32)
    y0 = 0.28209479177387814
    vis[0, 0] = [2.0 / y0, 4.0 / y0]  # open: mean 2 m, no variance
    vis[1, 0] = [0.1 / y0, 0.0101 / y0]  # a wall 10 cm away in every direction
    vol = synthetic_volume(grid, coeffs, visibility=vis)
    p, n = np.array([[0.5, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]])
    open_only = query.irradiance(vol, p, n, blend=BlendOptions(validity=False, backface=False, normal_bias=0.0))
    blind = query.irradiance(vol, p, n, blend=PLAIN)
    alone = np.pi * 0.28209479177387814 * 1.0  # the open probe's irradiance
    assert blind[0, 0] > 2.5 * alone and alone < open_only[0, 0] < 1.02 * alone
    ref = query.irradiance_f64(vol, p, n, blend=BlendOptions(validity=False, backface=False, normal_bias=0.0))
    np.testing.assert_allclose(open_only, ref, rtol=1e-5)


def test_octahedral_visibility_resolves_a_wall_the_sh_moments_blur():
    """A probe with a wall on one side only: its map rejects a point beyond the wall and keeps one
    in front of it; its order-1 SH moments (what old files hold) blur the wall and keep both."""
    grid = ProbeGrid(origin=(0, 0, 0), spacing=1.0, resolution=(2, 1, 1))
    size = 8
    dirs = cv.octahedral_texel_directions(size)
    # probe 1 at x = 1: a wall 0.2 m away towards -x (any direction with x < -0.3), open (2 m) elsewhere
    mean1 = np.where(dirs[..., 0] < -0.3, 0.2 / np.maximum(-dirs[..., 0], 0.3), 2.0)
    maps = np.zeros((2, size, size, 2))
    maps[0] = np.stack([np.full((size, size), 2.0), np.full((size, size), 4.0)], axis=-1)
    maps[1] = np.stack([mean1, mean1**2 + 1e-4], axis=-1)
    maps = cv.octahedral_add_border(maps).astype(np.float32)
    y1 = sh.eval_basis_f64(dirs.reshape(-1, 3), 1) * (4 * np.pi / dirs[..., 0].size)  # order-1 projection of the same map
    vis = np.einsum("tk,ptm->pkm", y1, maps[:, 1:-1, 1:-1].reshape(2, -1, 2).astype(np.float64))
    coeffs = np.zeros((2, 9, 3))
    coeffs[0, 0] = 1.0
    coeffs[1, 0] = 5.0
    with_map = synthetic_volume(grid, coeffs, visibility=vis.astype(np.float32), visibility_map=maps)
    sh_only = synthetic_volume(grid, coeffs, visibility=vis.astype(np.float32))
    behind = np.array([[0.5, 0.0, 0.0]])  # 0.5 m from probe 1 towards -x: behind its wall
    n = np.array([[0.0, 1.0, 0.0]])
    options = dict(blend=BlendOptions(validity=False, backface=False, visibility=True, normal_bias=0.0))
    alone = np.pi * 0.28209479177387814 * 1.0  # probe 0 alone
    e_map = query.irradiance(with_map, behind, n, **options)[0, 0]
    e_sh = query.irradiance(sh_only, behind, n, **options)[0, 0]
    assert e_map < 1.02 * alone < e_sh
    np.testing.assert_allclose(query.irradiance_f64(with_map, behind, n, **options)[0, 0], e_map, rtol=1e-5)
    # nearer than the wall (0.15 m from probe 1, the wall at 0.2 m) it is seen again
    idx, w = query.blend_weights_f64(with_map, np.array([[0.85, 0.0, 0.0]]), n, **options)
    assert w[0][idx[0] == 1].sum() > 0.8


def test_rotated_volume_matches_unrotated(device, rng):
    """A scene and its volume turned by R give at (R p, R n) what the originals give at (p, n)."""
    R = sh.rotation_from_quaternion(rng.normal(size=4))
    base = random_volume(rng)
    g0 = base.grid
    turned = ProbeGrid(origin=R @ g0.origin, spacing=g0.spacing, resolution=g0.resolution, rotation=R)
    # radiance f_i(w) in world frame for the first; g_i(w) = f_i(R^T w) for the turned one, whose
    # coefficients in ITS frame are f_i's, so the stored arrays are the same
    rotated = synthetic_volume(turned, base.coefficients, state=base.state, offsets=base.offsets @ R.T,
                               visibility=base.visibility)
    n = 3000
    points = g0.positions()[rng.integers(0, base.probe_count, n)] + rng.normal(size=(n, 3)) * 0.4
    normals = _unit(rng.normal(size=(n, 3)))
    view = _unit(rng.normal(size=(n, 3)))
    a = query.irradiance(base, points, normals, view_dirs=view, device=device)
    b = query.irradiance(rotated, points @ R.T, normals @ R.T, view_dirs=view @ R.T, device=device)
    np.testing.assert_allclose(b, a, rtol=0, atol=2e-4 * np.abs(a).max())
    # and against world-frame coefficients evaluated directly: rotate every probe's SH by R
    world = sh.rotation_matrix(R, 2) @ base.coefficients.astype(np.float64)  # [9, 9] @ [P, 9, 3]
    lattice = rotated.grid.positions()
    n_world = np.repeat(normals[:1] @ R.T, rotated.probe_count, axis=0)
    at_probes = query.irradiance(synthetic_volume(turned, base.coefficients), lattice, n_world, device=device,
                                 blend=PLAIN)
    expected = probe_irradiance_f64(world, n_world)
    np.testing.assert_allclose(at_probes, expected, rtol=0, atol=1e-4 * np.abs(expected).max())


def test_sky_rotation_at_run_time_equals_reprojecting_the_rotated_map():
    """rotate_environment(project(sky), a) == project(sky turned by a), exactly for a whole-texel turn
    (the lat-long rows are unchanged, columns shift) and to quadrature accuracy for any angle."""
    h, w = 64, 128
    sky = ProceduralSky()
    image = sky.to_latlong(h, w)
    coeffs = sh.project_latlong(image, 4)
    shift = 11
    angle = 2 * np.pi * shift / w
    # turning the environment by R_y(a) means the texel seen along d holds the old texel at R^T d,
    # which for a whole-texel turn is a column roll
    d = cv.latlong_texel_directions(h, w)
    u, _ = cv.direction_to_latlong(d @ cv.rotation_y(angle))  # rows of d @ R are R^T d
    cols = np.floor(u * w).astype(int) % w
    rolled = image[np.arange(h)[:, None], cols]
    expected = sh.project_latlong(rolled, 4)
    got = query.rotate_environment(coeffs, angle)
    np.testing.assert_allclose(got, expected, rtol=0, atol=2e-5 * np.abs(expected).max())
    # the same convention as the scene's EnvironmentLight(rotation=a): its lookups at the texel
    # centres land on (rolled) texel centres, so bilinear filtering returns the texels themselves
    from shprobe.scene import EnvironmentLight

    seen = EnvironmentLight(image, rotation=angle).radiance(d.reshape(-1, 3)).reshape(h, w, 3)
    np.testing.assert_allclose(seen, rolled, rtol=1e-4, atol=1e-6)
    # arbitrary angle: the analytic sky (no sun) evaluated at R^T d
    angle = 0.7317
    smooth = sky.radiance(d).astype(np.float32)
    turned = sky.radiance(d @ cv.rotation_y(angle)).astype(np.float32)
    got = query.rotate_environment(sh.project_latlong(smooth, 4), angle)
    expected = sh.project_latlong(turned, 4)
    np.testing.assert_allclose(got, expected, rtol=0, atol=2e-3 * np.abs(expected).max())
    with pytest.raises(InvalidArgumentError, match="angle"):
        query.rotate_environment(coeffs, float("nan"))


def test_chunking_and_threads_do_not_change_results(rng):
    vol = random_volume(rng)
    points = vol.grid.positions()[rng.integers(0, vol.probe_count, 5000)] + rng.normal(size=(5000, 3)) * 0.3
    normals = rng.normal(size=(5000, 3))
    a = query.irradiance(vol, points, normals)
    b = query.irradiance(vol, points, normals, chunk_size=777, threads=1)
    np.testing.assert_array_equal(a, b)


def test_warp_arrays_pass_through(device, rng):
    vol = random_volume(rng)
    points = (vol.grid.positions()[rng.integers(0, vol.probe_count, 1000)] + rng.normal(size=(1000, 3)) * 0.3)
    normals = _unit(rng.normal(size=(1000, 3)))
    pw = wp.array(points.astype(np.float32), dtype=wp.vec3, device=device)
    nw = wp.array(normals.astype(np.float32), dtype=wp.float32, device=device)  # [N, 3] float32 view
    out = query.irradiance(vol, pw, nw)
    assert isinstance(out, wp.array) and out.device == pw.device and out.dtype == wp.vec3
    np.testing.assert_allclose(out.numpy(), query.irradiance(vol, points, normals, device=device), rtol=1e-6, atol=1e-6)
    dv = query.upload(vol, device)
    assert query.upload(vol, device) is dv  # cached per device
    np.testing.assert_allclose(query.irradiance(dv, pw, nw).numpy(), out.numpy())


@pytest.mark.parametrize("name, bad, message", [
    ("points", [np.nan, 0.0, 0.0], "NaN or infinite"),
    ("points", [np.inf, 0.0, 0.0], "NaN or infinite"),
    ("normals", [0.0, 0.0, 0.0], "zero-length"),
    ("normals", [0.0, np.nan, 1.0], "NaN or infinite"),
    ("view_dirs", [0.0, 0.0, 0.0], "zero-length"),
])
def test_warp_inputs_are_checked_where_they_lie(device, rng, name, bad, message):
    """Device arrays are not copied to the host, but a bad row still gives one clear error."""
    vol = random_volume(rng)
    arrays = {"points": vol.grid.positions()[:50] + 0.1, "normals": _unit(rng.normal(size=(50, 3))),
              "view_dirs": _unit(rng.normal(size=(50, 3)))}
    arrays[name][17] = bad
    w = {k: wp.array(v.astype(np.float32), dtype=wp.vec3, device=device) for k, v in arrays.items()}
    with pytest.raises(InvalidArgumentError, match=message) as info:
        query.irradiance(vol, w["points"], w["normals"], view_dirs=w["view_dirs"])
    assert info.value.argument == name


def test_volume_file_round_trip_query(tmp_path, rng):
    vol = random_volume(rng)
    path = vol.save(tmp_path / "v.npz")
    points = vol.grid.positions()[:10] + 0.1
    normals = np.tile([0.0, 1.0, 0.0], (10, 1))
    np.testing.assert_allclose(query.irradiance(path, points, normals), query.irradiance(vol, points, normals))


@pytest.mark.parametrize("kwargs, name", [
    (dict(points=np.zeros((4, 2))), "points"),
    (dict(points=np.zeros((4, 3, 1))), "points"),
    (dict(points=np.array([["a", "b", "c"]] * 4)), "points"),
    (dict(points=np.zeros((4, 3), complex)), "points"),
    (dict(points=np.array([[np.nan, 0, 0]] * 4)), "points"),
    (dict(points=np.zeros((4, 3), bool)), "points"),
    (dict(points=np.full((4, 3), 1e39)), "points"),  # finite in float64, infinite in the float32 kernel
    (dict(normals=np.tile([1e30, 0.0, 0.0], (4, 1))), "normals"),  # its square overflows float32
    (dict(threads=1.5), "threads"),
    (dict(normals=np.zeros((4, 3))), "normals"),
    (dict(normals=np.ones((5, 3))), "normals"),
    (dict(normals=np.full((4, 3), np.inf)), "normals"),
    (dict(view_dirs=np.zeros((4, 3))), "view_dirs"),
    (dict(chunk_size=0), "chunk_size"),
    (dict(volume=42), "volume"),
])
def test_bad_input_names_the_argument(rng, kwargs, name):
    args = dict(volume=random_volume(rng), points=np.zeros((4, 3)), normals=np.ones((4, 3)))
    args.update(kwargs)
    volume, points, normals = args.pop("volume"), args.pop("points"), args.pop("normals")
    with pytest.raises(InvalidArgumentError) as info:
        query.irradiance(volume, points, normals, **args)
    assert info.value.argument == name


def test_bad_blend_options_name_the_field(rng):
    """The options are checked where they are made; the deprecated keyword is checked as well."""
    with pytest.raises(InvalidArgumentError) as info:
        BlendOptions(normal_bias=float("nan"))
    assert info.value.argument == "normal_bias"
    vol = random_volume(rng)
    with pytest.raises(InvalidArgumentError) as info, pytest.warns(DeprecationWarning, match="normal_bias"):
        query.irradiance(vol, np.zeros((4, 3)), np.ones((4, 3)), normal_bias=float("nan"))
    assert info.value.argument == "normal_bias"


def test_bad_volume_files(tmp_path, rng):
    vol = random_volume(rng)
    good = vol.save(tmp_path / "good.npz")
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(VolumeFormatError, match="truncated.npz"):
        query.irradiance(truncated, np.zeros((1, 3)), [[0, 1, 0]])
    # another format version
    import json

    with np.load(good) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(str(arrays["metadata"][()]))
    meta["format_version"] = 99
    arrays["metadata"] = np.array(json.dumps(meta))
    other = tmp_path / "v99.npz"
    np.savez(other, **arrays)
    with pytest.raises(VolumeFormatError, match="v99.npz.*version"):
        query.irradiance(other, np.zeros((1, 3)), [[0, 1, 0]])
    with pytest.raises(ShprobeError, match="missing.npz"):
        query.irradiance(tmp_path / "missing.npz", np.zeros((1, 3)), [[0, 1, 0]])


def test_empty_query(rng):
    out = query.irradiance(random_volume(rng), np.zeros((0, 3)), np.zeros((0, 3)))
    assert out.shape == (0, 3)


def _cuda_or_skip():
    from conftest import _cuda_available

    if not _cuda_available():
        pytest.skip("no CUDA device")


@pytest.mark.cuda
def test_cpu_and_cuda_agree(rng):
    _cuda_or_skip()
    vol = random_volume(rng, rotation=sh.rotation_from_quaternion(rng.normal(size=4)))
    n = 20000
    points = vol.grid.positions()[rng.integers(0, vol.probe_count, n)] + rng.normal(size=(n, 3)) * 0.4
    normals = rng.normal(size=(n, 3))
    view = rng.normal(size=(n, 3))
    cpu = query.irradiance(vol, points, normals, view_dirs=view, device="cpu")
    gpu = query.irradiance(vol, points, normals, view_dirs=view, device="cuda")
    # same kernel, float32 on both: differences are fused multiply-add and libm rounding
    np.testing.assert_allclose(gpu, cpu, rtol=0, atol=2e-5 * np.abs(cpu).max())


def test_uploads_die_with_their_volume(rng):
    """The per-device upload cache does not keep a volume (or its device arrays) alive."""
    import gc
    import weakref

    vol = random_volume(rng)
    first = query.upload(vol, "cpu")
    assert query.upload(vol, "cpu") is first  # cached
    vol.coefficients = vol.coefficients.copy()  # a new array: uploaded again
    assert query.upload(vol, "cpu") is not first
    # a queried volume still pickles and copies; the copies upload afresh
    import copy
    import pickle

    for other in (pickle.loads(pickle.dumps(vol)), copy.deepcopy(vol), copy.copy(vol)):
        np.testing.assert_array_equal(other.coefficients, vol.coefficients)
        assert query.upload(other, "cpu") is not query.upload(vol, "cpu")
    alive = weakref.ref(vol)
    del vol, first
    gc.collect()
    assert alive() is None
