"""Irradiance encodings (``shprobe.encodings``): each against float64 brute force and known answers.

The float64 references here are independent of the code under test: cap irradiance and cap
projections by numerical integration over the cap, ZH3 and its hallucinated variant written out
from the paper's formulas, maps whose exact irradiance is known in closed form (constant, zonal
about an axis, a single cap), and texel-by-texel cosine convolutions of real maps.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from shprobe import conventions as cv
from shprobe import encodings as enc
from shprobe import sh
from shprobe.envmap import box_downsample, brute_force_irradiance
from shprobe.errors import ShprobeError
from shprobe.imageio import read_exr

ASSETS = Path(__file__).resolve().parent / "assets"
KINDS = list(enc.EncodingKind)
HDRIS = ["city", "courtyard", "forest", "interior", "night", "studio", "sunrise", "sunset"]
NORMALS = sh.fibonacci_sphere(enc.ERROR_NORMALS)
#: Kinds whose irradiance is exact for a map that is zonal through band 2 about one axis.
ZONAL_EXACT = [k for k in KINDS if k not in (enc.EncodingKind.L1, enc.EncodingKind.ZH3_HALLUCINATE)]


def unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def cap_quadrature(half_angle: float, n_polar: int = 400, n_azimuth: int = 800):
    """Midpoint-rule directions ``[M, 3]`` and solid angles ``[M]`` covering the cap about +z."""
    t = (np.arange(n_polar) + 0.5) / n_polar * half_angle
    p = (np.arange(n_azimuth) + 0.5) / n_azimuth * 2.0 * np.pi
    tt, pp = np.meshgrid(t, p, indexing="ij")
    dirs = np.stack([np.sin(tt) * np.cos(pp), np.sin(tt) * np.sin(pp), np.cos(tt)], axis=-1).reshape(-1, 3)
    weights = (np.sin(tt) * (half_angle / n_polar) * (2.0 * np.pi / n_azimuth)).reshape(-1)
    return dirs, weights


def frame_to(axis) -> np.ndarray:
    """A rotation taking +z to ``axis``."""
    z = unit(axis)
    x = unit(np.cross([0.3, 0.9, 0.1], z))
    return np.stack([x, np.cross(z, x), z], axis=1)


def cap_map(height: int, width: int, axis, half_angle: float, radiance, background, supersample: int = 8):
    """A lat-long map of a uniform cap over a constant background, each texel's coverage supersampled."""
    off = (np.arange(supersample) + 0.5) / supersample
    u = (np.arange(width)[:, None] + off).reshape(-1) / width
    v = (np.arange(height)[:, None] + off).reshape(-1) / height
    uu, vv = np.meshgrid(u, v)
    inside = (cv.latlong_to_direction(uu, vv) @ unit(axis) >= math.cos(half_angle)).astype(np.float64)
    w = np.sin(np.pi * vv)  # solid-angle weight of each sub-sample
    shape = (height, supersample, width, supersample)
    cover = (inside * w).reshape(shape).sum(axis=(1, 3)) / w.reshape(shape).sum(axis=(1, 3))
    return np.asarray(background)[None, None, :] + cover[..., None] * np.asarray(radiance)[None, None, :]


def rel_max(e, e_ref) -> float:
    """Largest luminance difference over the reference's mean luminance."""
    return float(np.abs(cv.luminance(e) - cv.luminance(e_ref)).max() / cv.luminance(e_ref).mean())


# --------------------------------------------------------------------------- the cap light's closed forms


@pytest.mark.parametrize("half_deg", [0.3, 5.0, 30.0, 60.0])
def test_cap_irradiance_matches_numerical_integration(half_deg):
    """Snyder's closed form, the horizon-cut range included, against a float64 midpoint rule over the cap."""
    half = math.radians(half_deg)
    dirs, weights = cap_quadrature(half)
    theta = np.concatenate([np.linspace(0.0, np.pi, 37), np.pi / 2 + np.linspace(-half, half, 15)])
    normals = np.stack([np.sin(theta), np.zeros_like(theta), np.cos(theta)], axis=1)
    numeric = np.maximum(normals @ dirs.T, 0.0) @ weights
    closed = enc.cap_irradiance_f64(np.cos(theta), half)
    face_on = np.pi * math.sin(half) ** 2
    np.testing.assert_allclose(closed, numeric, rtol=0, atol=2e-5 * face_on)
    # the horizon-cut normals are really tested: there the naive pi sin^2(a) max(cos, 0) is off
    naive = face_on * np.maximum(np.cos(theta), 0.0)
    assert np.abs(numeric - naive).max() > 0.05 * face_on * math.sin(half)


def test_cap_coefficients_match_numerical_projection():
    """The closed-form zonal projection of a cap, turned to an axis, against a midpoint rule."""
    axis = unit([0.2, -0.7, 0.4])
    for half_deg in (1.0, 20.0, 70.0):
        dirs, weights = cap_quadrature(math.radians(half_deg))
        numeric = sh.eval_basis_f64(dirs @ frame_to(axis).T, 2).T @ weights
        np.testing.assert_allclose(enc.cap_coefficients(axis, math.radians(half_deg)), numeric,
                                   rtol=0, atol=1e-5 * numeric[0])


def test_cap_kernel_matches_numerical_integration(device):
    """The Warp decoder of four caps (no L2 part) against float64 integration over each cap."""
    axes = np.array([unit(a) for a in ([0.1, 0.9, 0.2], [-0.8, 0.1, 0.5], [0.3, -0.2, -0.9], [0.6, 0.6, -0.1])])
    halves = np.radians([0.5, 4.0, 15.0, 40.0])
    radiance = np.array([[9000.0, 8000.0, 7000.0], [40.0, 50.0, 60.0], [3.0, 2.0, 1.0], [0.5, 0.6, 0.7]])
    params = np.zeros(enc.param_count("l2+caps"))
    for i in range(4):
        params[27 + 6 * i:27 + 6 * i + 6] = [*cv.octahedral_encode(axes[i]), halves[i], *radiance[i]]
    encoding = enc.Encoding.from_array("l2+caps", params)
    stored_axes = cv.octahedral_decode(encoding.params[27:].reshape(4, 6)[:, :2].astype(np.float64))
    expected = np.zeros((NORMALS.shape[0], 3))
    for i in range(4):
        dirs, weights = cap_quadrature(halves[i], 150, 300)
        cos = np.maximum(NORMALS @ (dirs @ frame_to(stored_axes[i]).T).T, 0.0)
        expected += (cos @ weights)[:, None] * radiance[i][None, :]
    got = encoding.irradiance(NORMALS, device=device)
    assert got.dtype == np.float32 and got.shape == (NORMALS.shape[0], 3)
    np.testing.assert_allclose(got, expected, rtol=2e-4, atol=1e-4 * expected.max())
    np.testing.assert_allclose(encoding.irradiance_f64(NORMALS), expected, rtol=2e-5, atol=2e-6 * expected.max())


# --------------------------------------------------------------------------- maps with known answers


@pytest.mark.parametrize("kind", KINDS, ids=lambda k: k.value)
def test_constant_map_is_exact(kind, device):
    """A constant sky of radiance L gives E = pi L on every normal, whatever the encoding (to the texel
    quadrature of the projection, which falls as 1 / rows^2: 1e-5 at 256 rows)."""
    radiance = np.array([0.7, 1.3, 2.1])
    img = np.broadcast_to(radiance, (256, 512, 3)).copy()
    encoding = enc.encode(kind, img, device=device)
    expected = np.broadcast_to(np.pi * radiance, (NORMALS.shape[0], 3))
    np.testing.assert_allclose(encoding.irradiance(NORMALS, device=device), expected, rtol=2e-5)
    np.testing.assert_allclose(encoding.irradiance_f64(NORMALS), expected, rtol=2e-5)
    assert encoding.caps()[0].shape == (0, 3)  # nothing stands out of a constant sky


@pytest.mark.parametrize("kind", ZONAL_EXACT, ids=lambda k: k.value)
def test_map_zonal_about_its_axis_is_exact(kind, device):
    """``L = a + b P1(u.w) + c P2(u.w)``: by Funk-Hecke ``E = pi a + (2 pi/3) b P1(u.n) + (pi/4) c P2(u.n)``.
    L2 and above hold it; so does ZH3, whose zonal axis is the L1 direction u."""
    u = unit([0.3, -0.5, 0.8])
    a, b, c = np.array([1.0, 0.8, 0.6]), np.array([0.5, 0.3, 0.2]), np.array([0.3, 0.25, 0.1])
    t = (cv.latlong_texel_directions(64, 128) @ u)[..., None]
    img = a + b * t + c * 0.5 * (3.0 * t * t - 1.0)
    tn = (NORMALS @ u)[:, None]
    expected = np.pi * a + (2.0 * np.pi / 3.0) * b * tn + (np.pi / 4.0) * c * 0.5 * (3.0 * tn * tn - 1.0)
    encoding = enc.encode(kind, img, device=device)
    assert rel_max(encoding.irradiance(NORMALS, device=device), expected) < 3e-4  # the map's texel quadrature
    assert rel_max(encoding.irradiance_f64(NORMALS), expected) < 3e-4


def test_l1_encodings_hold_a_linear_map(device):
    """``L = a + b (u.w)`` is band-limited to L1: L1 and ZH3 are exact (ZH3's zonal coefficient comes out 0)."""
    u = unit([-0.6, 0.2, 0.4])
    a, b = np.array([1.0, 0.8, 0.6]), np.array([0.5, 0.3, 0.2])
    img = a + b * (cv.latlong_texel_directions(64, 128) @ u)[..., None]
    expected = np.pi * a + (2.0 * np.pi / 3.0) * b * (NORMALS @ u)[:, None]
    for kind in ("l1", "zh3", "zh3-lum"):
        encoding = enc.encode(kind, img, device=device)
        assert rel_max(encoding.irradiance(NORMALS, device=device), expected) < 3e-4, kind
    zonal = enc.encode("zh3", img).params[12:]
    assert np.all(np.abs(zonal) < 1e-3 * a)  # zero but for the texel quadrature of the projection


def test_single_cap_map_is_exact():
    """A map that is one cap light over a dim sky: l2+caps gives the map's exact irradiance, and with one
    slot it finds the cap itself (axis, power, half-angle)."""
    axis, half = unit([0.3, 0.6, -0.74]), math.radians(10.0)
    radiance, background = np.array([5.0, 4.0, 3.0]), np.array([0.02, 0.025, 0.03])
    img = cap_map(256, 512, axis, half, radiance, background)
    exact = np.pi * background + enc.cap_irradiance_f64(NORMALS @ axis, half)[:, None] * radiance
    assert rel_max(brute_force_irradiance(img, NORMALS), exact) < 5e-4  # the map is the cap, to its texels
    light = enc.Radiance.from_latlong(img)
    assert rel_max(enc.encode("l2", light).irradiance_f64(NORMALS), exact) > 0.03  # what L2 alone misses
    four = enc.error_summary(enc.encode("l2+caps", light).irradiance_f64(NORMALS), exact)
    assert four["mean"] < 5e-4 and four["max"] < 3e-3  # the cap cut into four slots' worth
    one = enc.encode("l2+caps", light, options=enc.EncodeOptions(caps=enc.CapOptions(max_caps=1)))
    (found_axis,), (found_half,), (found_radiance,) = one.caps()
    assert math.degrees(math.acos(min(1.0, found_axis @ axis))) < 0.05
    assert found_half == pytest.approx(half, rel=0.02)
    solid = 2.0 * np.pi * (1.0 - math.cos(half))
    power = found_radiance * 2.0 * np.pi * (1.0 - math.cos(found_half))
    np.testing.assert_allclose(power, radiance * solid, rtol=0.01)
    assert rel_max(one.irradiance_f64(NORMALS), exact) < 1e-3


def test_reference_places_a_sun_where_a_box_copy_does_not():
    """A small bright disc off the centre of its 128x64 cell: the cell-moment reference keeps the full map's
    irradiance but for normals near the disc's horizon (a point light there, the disc's own size); the
    box-downsampled copy moves the disc to the cell's centre and misses everywhere, 30 times more on average."""
    axis = cv.latlong_to_direction(0.3 + 0.3 / 128, 0.35 + 0.3 / 64)  # 0.3 cell from a cell centre
    img = cap_map(256, 512, axis, math.radians(0.6), np.array([4000.0, 3800.0, 3500.0]), np.array([0.2, 0.25, 0.3]))
    full = brute_force_irradiance(img, NORMALS)
    moment = enc.error_summary(enc.reference_irradiance(img, NORMALS), full)
    small = box_downsample(img, enc.REFERENCE_HEIGHT, enc.REFERENCE_WIDTH)
    box = enc.error_summary(brute_force_irradiance(small, NORMALS), full)
    assert moment["mean"] < 3e-4 and moment["max"] < 5e-3
    assert box["mean"] > 3e-3 and box["max"] > 1e-2


# --------------------------------------------------------------------------- invariances


@pytest.mark.parametrize("kind", KINDS, ids=lambda k: k.value)
def test_rotation_invariance(kind):
    """Rolling the map by 37 columns turns it exactly about +y; the encoding turns with it."""
    img = read_exr(ASSETS / "studio_128x64.exr")
    turn = cv.rotation_y(-2.0 * np.pi * 37 / 128)  # the direction of column i + 37 is turn @ that of column i
    rolled = np.roll(img, 37, axis=1)
    e = enc.encode(kind, img).irradiance_f64(NORMALS)
    e_turned = enc.encode(kind, rolled).irradiance_f64(NORMALS @ turn.T)
    # the caps are fitted on fixed normals, so they match only to the fit's own tolerance
    assert rel_max(e_turned, e) < (1e-3 if kind is enc.EncodingKind.L2_CAPS else 1e-5)


@pytest.mark.parametrize("kind", ["l2", "zh3-lum", "l2+caps"])
def test_samples_and_latlong_agree(kind):
    """The texels of a map given as radiance samples encode as the map does; turned by any rotation, the
    encoding turns with them."""
    img = read_exr(ASSETS / "sunset_128x64.exr").astype(np.float64)
    dirs = cv.latlong_texel_directions(64, 128).reshape(-1, 3)
    weights = np.repeat(cv.latlong_texel_solid_angles(64, 128), 128)
    e = enc.encode(kind, img).irradiance_f64(NORMALS)
    same = enc.encode(kind, enc.Radiance.from_samples(dirs, img.reshape(-1, 3), weights))
    assert rel_max(same.irradiance_f64(NORMALS), e) < 1e-5
    turn = sh.rotation_from_quaternion([0.8, -0.3, 0.4, 0.2])
    turned = enc.encode(kind, enc.Radiance.from_samples(dirs @ turn.T, img.reshape(-1, 3), weights))
    # the turned samples fall into other reference cells, so the caps are fitted to a (slightly) other target
    assert rel_max(turned.irradiance_f64(NORMALS @ turn.T), e) < (1e-2 if kind == "l2+caps" else 1e-5)


@pytest.mark.parametrize("name", ["studio", "sunset"])
def test_extraction_conserves_power(name):
    """Caps plus residual hold the map's power: ``sum L_cap Omega_cap + sqrt(4 pi) L_00`` = ``sum L dOmega``."""
    img = read_exr(ASSETS / f"{name}_128x64.exr").astype(np.float64)
    total = np.einsum("hwc,h->c", img, cv.latlong_texel_solid_angles(64, 128))
    encoding = enc.encode("l2+caps", img)
    _, halves, radiance = encoding.caps()
    assert halves.size == enc.MAX_CAPS
    caps = (radiance * (2.0 * np.pi * (1.0 - np.cos(halves)))[:, None]).sum(axis=0)
    residual = math.sqrt(4.0 * math.pi) * encoding.sh_coefficients()[0]
    np.testing.assert_allclose(caps + residual, total, rtol=1e-4)
    assert np.all(caps > 0.05 * total)  # the caps carry a real share of it


# --------------------------------------------------------------------------- ZH3 written out


def _zh3_reference(coeffs: np.ndarray, normals: np.ndarray, axis_of: str) -> np.ndarray:
    """ZH3 irradiance from the paper's formulas, float64: L1 irradiance plus ``A_2 z Y_20(a . n)``."""
    out = np.zeros((normals.shape[0], 3))
    l1 = coeffs[[3, 1, 2]].T  # [channel, (x, y, z)]
    for c in range(3):
        vec = cv.LUMINANCE_WEIGHTS @ l1 if axis_of != "channel" else l1[c]
        a = unit(vec)
        if axis_of == "hallucinate":
            r = abs(l1[c] @ a) / coeffs[0, c]
            z = coeffs[0, c] * r * (0.08 + 0.6 * r)
        else:
            y2 = sh.eval_basis_f64(a[None], 2)[0, 4:9]
            z = math.sqrt(4.0 * math.pi / 5.0) * (y2 @ coeffs[4:9, c])
        t = normals @ a
        out[:, c] = (np.pi * 0.28209479177387814 * coeffs[0, c] + (2.0 * np.pi / 3.0) * 0.4886025119029199
                     * (normals @ l1[c]) + (np.pi / 4.0) * z * 0.31539156525252005 * (3.0 * t * t - 1.0))
    return out


@pytest.mark.parametrize("kind, axis_of", [("zh3", "channel"), ("zh3-lum", "luminance"),
                                           ("zh3-hallucinate", "hallucinate")])
def test_zh3_matches_the_paper(kind, axis_of, device):
    img = read_exr(ASSETS / "sunset_128x64.exr")
    coeffs = sh.project_latlong(img, 2)
    encoding = enc.encode(kind, img, device=device)
    expected = _zh3_reference(coeffs, NORMALS, axis_of)
    np.testing.assert_allclose(encoding.irradiance(NORMALS, device=device), expected, rtol=1e-4,
                               atol=1e-5 * np.abs(expected).max())
    np.testing.assert_allclose(encoding.irradiance_f64(NORMALS), expected, rtol=1e-5,
                               atol=1e-6 * np.abs(expected).max())


def test_zh3_coefficient_is_the_least_squares_fit_of_band_2(rng):
    """The stored zonal coefficient minimises ``|L_2 - z c(a)|`` over the band-2 coefficients, with
    ``c(a)`` those of a unit zonal lobe about the axis."""
    coeffs = np.zeros((25, 3))
    coeffs[:9] = rng.normal(size=(9, 3))
    coeffs[0] = 5.0
    radiance = enc.Radiance(coeffs, np.zeros((1, 3, 3)), np.ones(3), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0))
    params = enc.encode("zh3", radiance).params
    for c in range(3):
        a = unit(coeffs[[3, 1, 2], c])
        lobe = sh.zonal_rotate(np.array([0.0, 0.0, 1.0]), a)[4:9]
        best, *_ = np.linalg.lstsq(lobe[:, None], coeffs[4:9, c], rcond=None)
        assert params[12 + c] == pytest.approx(best[0], rel=1e-5)


# --------------------------------------------------------------------------- storage and bad input


@pytest.mark.parametrize("kind, floats", [("l1", 12), ("zh3-hallucinate", 12), ("zh3", 15), ("zh3-lum", 15),
                                          ("l2", 27), ("l2-window", 27), ("l3", 48), ("l4", 75), ("l2+caps", 51)])
def test_floats_and_round_trip(kind, floats):
    img = read_exr(ASSETS / "studio_128x64.exr")
    encoding = enc.encode(kind, img)
    assert encoding.floats == floats == enc.param_count(kind) and encoding.floats_per_channel == floats / 3
    back = enc.Encoding.from_array(kind, encoding.to_array())
    np.testing.assert_array_equal(back.irradiance_f64(NORMALS), encoding.irradiance_f64(NORMALS))


def test_fewer_cap_slots_store_fewer_floats():
    img = read_exr(ASSETS / "studio_128x64.exr")
    for k in range(enc.MAX_CAPS + 1):
        encoding = enc.encode("l2+caps", img, options=enc.EncodeOptions(caps=enc.CapOptions(max_caps=k)))
        assert encoding.floats == 27 + 6 * k == enc.param_count("l2+caps", k) and encoding.cap_count == k
        assert enc.Encoding.from_array("l2+caps", encoding.params).cap_count == k


def test_many_sets_in_one_launch(device, rng):
    """``irradiance`` over ``[S, P]`` rows: each normal decodes its own row, as one-row calls do."""
    imgs = [read_exr(ASSETS / f"{n}_128x64.exr") for n in ("studio", "sunset")]
    params = np.stack([enc.encode("l2+caps", img).params for img in imgs])
    sets = rng.integers(0, 2, NORMALS.shape[0])
    got = enc.irradiance("l2+caps", params, NORMALS, sets=sets, device=device)
    for s in range(2):
        one = enc.irradiance("l2+caps", params[s], NORMALS[sets == s], device=device)
        np.testing.assert_array_equal(got[sets == s], one)


@pytest.mark.parametrize("call, fragment", [
    (lambda: enc.encode("l5", np.ones((8, 16, 3))), "kind"),
    (lambda: enc.encode("l2", np.ones((8, 16))), "image"),
    (lambda: enc.encode("l2", -np.ones((8, 16, 3))), "non-negative"),
    (lambda: enc.encode("l2", np.zeros((8, 16, 3))), "black"),
    (lambda: enc.Encoding.from_array("l2+caps", np.zeros(30)), "27 or 33"),
    (lambda: enc.Encoding.from_array("zh3", np.zeros(12)), "15"),
    (lambda: enc.CapOptions(max_caps=5), "max_caps"),
    (lambda: enc.CapOptions(threshold=1.0), "threshold"),
    (lambda: enc.CapOptions(max_half_angle=2.0), "half_angle"),
    (lambda: enc.CapOptions(fit_normals=10), "fit_normals"),
    (lambda: enc.irradiance("l2", np.zeros((2, 27)), NORMALS[:3], sets=[0, 1, 2]), "sets"),
    (lambda: enc.Radiance.from_samples(NORMALS, np.ones((1000, 3)), -np.ones(1000)), "weights"),
])
def test_bad_input_raises_one_clear_error(call, fragment):
    with pytest.raises(ShprobeError, match=fragment):
        call()


# --------------------------------------------------------------------------- the real maps


@pytest.mark.parametrize("name", ["studio", "sunset"])
def test_bundled_maps_meet_the_target(name):
    """The 128x64 copies of studio (compact lights) and sunset: l2+caps within 1% mean, 5% max."""
    img = read_exr(ASSETS / f"{name}_128x64.exr")
    err = enc.error_summary(enc.encode("l2+caps", img).irradiance(NORMALS), enc.reference_irradiance(img, NORMALS))
    assert err["mean"] <= 0.01 and err["max"] <= 0.05
    l2 = enc.error_summary(enc.encode("l2", img).irradiance(NORMALS), enc.reference_irradiance(img, NORMALS))
    assert err["mean"] < 0.5 * l2["mean"]


@pytest.mark.slow
@pytest.mark.parametrize("name", HDRIS)
def test_hdris_meet_the_target(name, hdri_path):
    """The acceptance target on the full-size HDRIs, against the cell-moment reference and, independently,
    against the texel-by-texel convolution of the whole 1024x512 map."""
    img = read_exr(hdri_path(name)).astype(np.float64)
    light = enc.Radiance.from_latlong(img)
    e = enc.encode("l2+caps", light).irradiance(NORMALS)
    err = enc.error_summary(e, enc.reference_irradiance(light, NORMALS))
    assert err["mean"] <= 0.01 and err["max"] <= 0.05
    h, w = img.shape[:2]
    dirs = cv.latlong_texel_directions(h, w).reshape(-1, 3)
    power = img.reshape(-1, 3) * np.repeat(cv.latlong_texel_solid_angles(h, w), w)[:, None]
    e_full = np.zeros((NORMALS.shape[0], 3))
    for s in range(0, dirs.shape[0], 65536):  # brute_force_irradiance's sum, a slice of texels at a time
        e_full += np.maximum(NORMALS @ dirs[s:s + 65536].T, 0.0) @ power[s:s + 65536]
    full = enc.error_summary(e, e_full)
    assert full["mean"] <= 0.01 and full["max"] <= 0.05
