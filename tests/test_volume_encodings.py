"""Probe volumes that store an irradiance encoding per probe: derivation, file format, the query's
Warp path against its float64 mirror and against each encoding's own decoder, and the validate study."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import numpy as np
import pytest

from shprobe import query, sh
from shprobe import conventions as cv
from shprobe.blend import BlendOptions
from shprobe.encodings import Encoding, EncodingKind, cap_irradiance_f64
from shprobe.errors import InvalidArgumentError, VolumeFormatError
from shprobe.grid import ProbeGrid
from shprobe.volume import ProbeVolume, VolumeEncodeOptions, encode_volume, encoding_min_order

from _query_volumes import random_volume, synthetic_volume

PLAIN = BlendOptions(validity=False, backface=False, visibility=False)
KINDS = [k.value for k in EncodingKind]


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=1, keepdims=True)


@pytest.fixture(scope="module")
def order4_volume():
    """A rotated order-4 random volume with octahedral maps and some invalid probes."""
    rng = np.random.default_rng(7)
    vol = random_volume(rng, order=4, rotation=sh.rotation_from_quaternion(rng.normal(size=4)), maps=True,
                        resolution=(3, 3, 4))
    coeffs = vol.coefficients.copy()
    coeffs[:, 1:] *= 0.3  # a plausible light: mostly positive radiance with some direction
    coeffs[:, 0] += 4.0
    return dataclasses.replace(vol, coefficients=coeffs)


@pytest.fixture(scope="module")
def encoded_volumes(order4_volume):
    return {k: encode_volume(order4_volume, k) for k in KINDS}


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("options", [BlendOptions(), PLAIN, BlendOptions(normal_bias=0.05, view_bias=0.1)], ids=["ddgi", "plain", "bias"])
def test_kernel_matches_float64_mirror(device, kind, options, encoded_volumes):
    vol = encoded_volumes[kind]
    rng = np.random.default_rng(3)
    n = 1500
    points = vol.grid.positions()[rng.integers(0, vol.probe_count, n)] + rng.normal(size=(n, 3)) * 0.3
    normals = rng.normal(size=(n, 3)) * 2.0
    view = rng.normal(size=(n, 3))
    got = query.irradiance(vol, points, normals, view_dirs=view, device=device, blend=options)
    ref = query.irradiance_f64(vol, points, normals, view_dirs=view, blend=options)
    assert got.shape == (n, 3) and got.dtype == np.float32
    np.testing.assert_allclose(got, ref, rtol=0, atol=2e-5 * np.abs(ref).max())


@pytest.mark.parametrize("kind", ["zh3-lum", "l2+caps", "l2-window"])
def test_at_a_probe_the_query_is_that_probes_own_decoder(device, kind, encoded_volumes):
    """With plain trilinear weights a point on a probe reads that probe alone: the result is the encoding's
    own float64 decoder at the normal turned into the volume's frame."""
    vol = encoded_volumes[kind]
    rng = np.random.default_rng(5)
    probes = rng.integers(0, vol.probe_count, 40)
    normals = _unit(rng.normal(size=(40, 3)))
    got = query.irradiance(vol, vol.grid.positions()[probes], normals, device=device, blend=PLAIN)  # lattice points
    local = vol.grid.directions_to_local(normals)
    want = np.stack([Encoding(vol.encoding, vol.encoded[p]).irradiance_f64(local[i:i + 1])[0]
                     for i, p in enumerate(probes)])
    np.testing.assert_allclose(got, want, rtol=0, atol=2e-5 * np.abs(want).max())


@pytest.mark.parametrize("kind", ["zh3", "l2+caps"])
def test_octree_volume_matches_float64_mirror(device, kind):
    """An adaptive (octree) volume: leaves found through the indirection grid, same per-corner decode."""
    from shprobe import scenes
    from shprobe.adaptive import AdaptiveGrid, PlacementOptions

    rng = np.random.default_rng(9)
    grid = AdaptiveGrid.fit(scenes.load("cornell_box"), PlacementOptions(probe_budget=300))
    vol = random_volume(rng, order=2, grid=grid, maps=True)
    vol = encode_volume(dataclasses.replace(vol, coefficients=vol.coefficients * np.float32(0.3) + np.float32(1.0)),
                        kind)
    points = grid.positions()[rng.integers(0, vol.probe_count, 1000)] + rng.normal(size=(1000, 3)) * 0.05
    normals = rng.normal(size=(1000, 3))
    got = query.irradiance(vol, points, normals, device=device)
    ref = query.irradiance_f64(vol, points, normals)
    np.testing.assert_allclose(got, ref, rtol=0, atol=2e-5 * np.abs(ref).max())


@pytest.mark.parametrize("kind, order", [("l2", 2), ("l4", 4), ("l1", 1)])
def test_linear_encodings_equal_blending_the_coefficients(device, kind, order, order4_volume, encoded_volumes):
    """For SH encodings blending each corner's irradiance is blending the coefficients."""
    k = cv.coeff_count(order)
    cut = dataclasses.replace(order4_volume, order=order, coefficients=order4_volume.coefficients[:, :k].copy(),
                              standard_error=order4_volume.standard_error[:, :k].copy())
    rng = np.random.default_rng(11)
    points = cut.grid.positions()[rng.integers(0, cut.probe_count, 800)] + rng.normal(size=(800, 3)) * 0.3
    normals = rng.normal(size=(800, 3))
    want = query.irradiance(cut, points, normals, device=device)
    got = query.irradiance(encoded_volumes[kind], points, normals, device=device)
    np.testing.assert_allclose(got, want, rtol=0, atol=2e-5 * np.abs(want).max())


def test_without_an_encoding_nothing_changes(order4_volume, encoded_volumes):
    assert order4_volume.encoding is None and order4_volume.encoded is None
    rng = np.random.default_rng(2)
    points = order4_volume.grid.positions()[rng.integers(0, 36, 50)] + rng.normal(size=(50, 3)) * 0.2
    normals = rng.normal(size=(50, 3))
    before = query.irradiance(order4_volume, points, normals)
    encode_volume(order4_volume, "zh3")  # a copy: the volume itself is left alone
    assert order4_volume.encoding is None
    np.testing.assert_array_equal(query.irradiance(order4_volume, points, normals), before)
    zh3 = encoded_volumes["zh3"]
    np.testing.assert_array_equal(zh3.coefficients, order4_volume.coefficients)


def test_file_round_trip(tmp_path, encoded_volumes, order4_volume):
    vol = encoded_volumes["l2+caps"]
    path = vol.save(tmp_path / "v.npz")
    back = ProbeVolume.load(path)
    assert back.encoding is EncodingKind.L2_CAPS and back.encoded.shape == (vol.probe_count, 33)
    np.testing.assert_array_equal(back.encoded, vol.encoded)
    assert back.metadata["encoding"]["kind"] == "l2+caps"
    plain = ProbeVolume.load(order4_volume.save(tmp_path / "plain.npz"))
    assert plain.encoding is None and plain.encoded is None
    rng = np.random.default_rng(1)
    pts, nrm = vol.grid.positions()[:30] + 0.05, rng.normal(size=(30, 3))
    np.testing.assert_array_equal(query.irradiance(back, pts, nrm), query.irradiance(vol, pts, nrm))


def test_bad_encoded_arrays(tmp_path, encoded_volumes):
    vol = encoded_volumes["zh3"]
    with pytest.raises(InvalidArgumentError, match="encoded"):
        dataclasses.replace(vol, encoded=None)
    with pytest.raises(InvalidArgumentError, match="15"):
        dataclasses.replace(vol, encoded=np.zeros((vol.probe_count, 14), np.float32))
    # a file whose rows do not fit the kind it names
    bad = dataclasses.replace(vol, encoding="l1", encoded=np.zeros((vol.probe_count, 12), np.float32))
    with np.load(bad.save(tmp_path / "bad.npz")) as z:
        members = {k: z[k] for k in z.files}
    members["encoded"] = np.zeros((vol.probe_count, 14), np.float32)
    members["metadata"] = np.array(str(members["metadata"]).replace('"floats": 12', '"floats": 14'))
    np.savez(tmp_path / "bad.npz", **members)
    with pytest.raises(VolumeFormatError, match="bad.npz"):
        ProbeVolume.load(tmp_path / "bad.npz")


def test_encode_volume_refuses_what_the_order_cannot_give(rng):
    vol = random_volume(rng, order=2, resolution=(2, 2, 2))
    assert encoding_min_order("l4") == 4 and encoding_min_order("l1") == 1
    with pytest.raises(InvalidArgumentError, match="order 4"):
        encode_volume(vol, "l4")
    with pytest.raises(InvalidArgumentError, match="kind"):
        encode_volume(vol, "l9")
    with pytest.raises(InvalidArgumentError, match="options"):
        encode_volume(vol, "l2", options="fast")
    with pytest.raises(InvalidArgumentError, match="radiance_samples"):
        VolumeEncodeOptions(radiance_samples=8)
    l1 = random_volume(rng, order=1, resolution=(2, 2, 2))
    with pytest.raises(InvalidArgumentError, match="order 2"):
        encode_volume(l1, "l2+caps")


def test_one_cap_light_holds_a_sun_that_l2_blurs():
    """Probes lit by a sky and a small bright cap (their SH the cap's exact order-8 projection): the volume's
    ``L2 + 1 light`` is nearer the exact irradiance than L2 and no worse than the order-8 SH itself."""
    order, half = 8, np.radians(6.0)
    axis = _unit(np.array([[0.3, 0.9, -0.3]]))[0]
    sky, sun = np.array([0.2, 0.3, 0.5]), np.array([200.0, 180.0, 150.0])
    zonal = np.zeros(order + 1)
    t, w = np.polynomial.legendre.leggauss(200)  # integral_{cos a}^1 P_l(t) dt by Gauss-Legendre
    mu = 0.5 * (1.0 - np.cos(half)) * t + 0.5 * (1.0 + np.cos(half))
    for l in range(order + 1):
        p_l = np.polynomial.legendre.Legendre.basis(l)(mu)
        zonal[l] = 2 * np.pi * np.sqrt((2 * l + 1) / (4 * np.pi)) * 0.5 * (1.0 - np.cos(half)) * (w @ p_l)
    coeffs = sh.zonal_rotate(zonal, axis)[:, None] * sun[None, :]
    coeffs[0] += np.sqrt(4 * np.pi) * sky
    grid = ProbeGrid(origin=(0, 0, 0), spacing=(1, 1, 1), resolution=(2, 2, 2))
    vol = synthetic_volume(grid, np.repeat(coeffs[None], grid.probe_count, axis=0))
    normals = sh.fibonacci_sphere(2000)
    exact = np.pi * sky[None, :] + cap_irradiance_f64(normals @ axis, half)[:, None] * sun[None, :]
    at = np.repeat(grid.positions()[:1], len(normals), axis=0)

    def error(v) -> float:
        e = query.irradiance_f64(v, at, normals, blend=PLAIN)
        return float(np.mean(np.abs(cv.luminance(e) - cv.luminance(exact))) / np.mean(cv.luminance(exact)))

    l2, caps, full = error(encode_volume(vol, "l2")), error(encode_volume(vol, "l2+caps")), error(vol)
    assert caps < 0.5 * l2, (caps, l2)
    assert caps < full + 0.01, (caps, full)


def test_bake_cli_stores_the_encoding(tmp_path):
    out = tmp_path / "v.npz"
    cmd = [sys.executable, "-m", "shprobe", "bake", "cornell_box", "-o", str(out), "--resolution", "3", "3", "3",
           "--rays", "64", "--bounces", "2", "--order", "2", "--encoding", "zh3", "--no-progress"]
    run = subprocess.run(cmd, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    assert "encoded: zh3, 15 floats per probe" in run.stdout
    vol = ProbeVolume.load(out)
    assert vol.encoding is EncodingKind.ZH3 and vol.encoded.shape == (27, 15)
    rng = np.random.default_rng(4)
    np.save(tmp_path / "p.npy", vol.grid.positions()[rng.integers(0, 27, 20)] + rng.normal(size=(20, 3)) * 0.05)
    np.save(tmp_path / "n.npy", rng.normal(size=(20, 3)))
    for extra, volume in (([], vol), (["--sh"], dataclasses.replace(vol, encoding=None, encoded=None))):
        q = subprocess.run([sys.executable, "-m", "shprobe", "query", str(out), "--points", str(tmp_path / "p.npy"),
                            "--normals", str(tmp_path / "n.npy"), "-o", str(tmp_path / "e.npy"), *extra],
                           capture_output=True, text=True)
        assert q.returncode == 0, q.stderr
        assert ("from its zh3 encoding" in q.stdout) == (not extra)
        want = query.irradiance(volume, np.load(tmp_path / "p.npy"), np.load(tmp_path / "n.npy"))
        np.testing.assert_array_equal(np.load(tmp_path / "e.npy"), want)
    bad = subprocess.run(cmd[:-2] + ["l4", "--no-progress"], capture_output=True, text=True)
    assert bad.returncode != 0 and "Traceback" not in bad.stderr
    assert bad.stderr.strip().splitlines()[-1].endswith("--encoding: l4 needs --order 4 or more, got 2")


def test_validate_storage_study(tmp_path):
    from shprobe.validation import ValidateSettings, validate

    s = ValidateSettings.quick(points=120, glossy=False, convergence=False, attribution=False, images=False,
                               encodings=False, compare_uniform=False, storage=True, order=4, rays=64)
    result = validate("cornell_box", settings=s, report=str(tmp_path / "report"))
    rows = result.storage
    assert [r["name"] for r in rows] == ["L1", "ZH3", "L2", "L2 + 1 light", "L4"]
    assert [r["floats"] for r in rows] == [12, 15, 27, 33, 75]
    assert all(0.0 <= r["stats"].median <= r["stats"].p95 < 10.0 for r in rows)
    # L2 and L4 from one order-4 bake: L4 is the volume's own irradiance
    assert rows[4]["stats"].mean == pytest.approx(result.irradiance.luminance.mean, rel=1e-4)
    text = (tmp_path / "report" / "report.md").read_text()
    assert "## Encodings at their storage" in text and "| L2 + 1 light | 33 |" in text
    assert ValidateSettings.quick().storage is False


def test_fitted_coefficients_carry_a_fresh_encoding(rng):
    """Fitting replaces the coefficients; a stored encoding is derived again from them, not kept stale."""
    from shprobe.fit import _with_coefficients
    from shprobe.volume import encode_volume

    vol = encode_volume(random_volume(rng, order=2), "zh3")
    changed = vol.coefficients * 1.5
    fitted = _with_coefficients(vol, changed, {"probes": 1})
    assert fitted.encoding == vol.encoding
    expected = encode_volume(dataclasses.replace(vol, coefficients=changed, encoding=None, encoded=None), "zh3")
    np.testing.assert_array_equal(fitted.encoded, expected.encoded)
