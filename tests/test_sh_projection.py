"""Projection from samples and from lat-long images, against float64 numpy; determinism; Monte Carlo."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from shprobe import conventions as cv
from shprobe import sh
from shprobe._arrays import resolve_device
from shprobe.errors import InvalidArgumentError
from shprobe.imageio import read_exr


def latlong_reference(image: np.ndarray, order: int) -> np.ndarray:
    """Float64 numpy projection of a lat-long image with the exact texel solid angles."""
    h, w, c = image.shape
    dirs = cv.latlong_texel_directions(h, w).reshape(-1, 3)
    sa = np.repeat(cv.latlong_texel_solid_angles(h, w), w)
    y = sh.eval_basis_f64(dirs, order)
    return y.T @ (image.reshape(-1, c).astype(np.float64) * sa[:, None])


def test_constant_radiance(device):
    """L = const: L_00 = sqrt(4 pi) L, every other coefficient 0.

    From exact (Gauss) quadrature samples the others vanish to float32 rounding; from a
    lat-long image L_00 is exact (texel solid angles sum to 4 pi) and the others are the
    texel-centre quadrature error, which the float64 reference on the same grid shares.
    """
    radiance = np.array([0.5, 2.0, 3.0])
    z, wz = np.polynomial.legendre.leggauss(10)
    phi = (np.arange(20) + 0.5) * 2 * np.pi / 20
    zz, pp = np.meshgrid(z, phi, indexing="ij")
    r = np.sqrt(1 - zz**2)
    d = np.stack([r * np.cos(pp), r * np.sin(pp), zz], axis=-1).reshape(-1, 3)
    w = np.repeat(wz, 20) * (2 * np.pi / 20)
    c = sh.project_samples(d, np.broadcast_to(radiance, (d.shape[0], 3)), w, 8, device=device)
    np.testing.assert_allclose(c[0], np.sqrt(4 * np.pi) * radiance, rtol=2e-6)
    assert np.abs(c[1:]).max() < 2e-6 * radiance.max()

    img = np.broadcast_to(radiance, (64, 128, 3)).astype(np.float32)
    for order in (2, 8):
        c = sh.project_latlong(img, order, device=device)
        np.testing.assert_allclose(c[0], np.sqrt(4 * np.pi) * radiance, rtol=2e-6)
        ref = latlong_reference(img, order)
        np.testing.assert_allclose(c[1:], ref[1:], atol=2e-6 * radiance.max())
        assert np.abs(c[1:]).max() < 1e-3 * c[0].max()


@pytest.mark.parametrize("order", [1, 2, 4, 8])
def test_latlong_matches_numpy_reference(order, device, rng):
    img = rng.gamma(1.0, size=(24, 48, 3)).astype(np.float32)
    got = sh.project_latlong(img, order, device=device)
    ref = latlong_reference(img, order)
    scale = np.abs(ref).max(axis=0)
    assert np.abs(got - ref).max(axis=0).max() <= 1e-5 * scale.max()


def test_real_hdri_matches_numpy_reference(hdri_path, device):
    img = read_exr(hdri_path("sunset"))
    order = 4
    got = sh.project_latlong(img, order, device=device)
    ref = latlong_reference(img, order)
    # relative to each channel's largest coefficient (coefficients near zero have no relative scale)
    rel = np.abs(got - ref) / np.abs(ref).max(axis=0)
    assert rel.max() < 1e-4
    # and the dominant coefficients each within 1e-4 of themselves
    big = np.abs(ref) > 0.05 * np.abs(ref).max(axis=0)
    assert (np.abs(got - ref)[big] / np.abs(ref)[big]).max() < 1e-4


def test_samples_match_numpy_reference(device, rng):
    n = 5000  # several blocks, the last one partial
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    v = rng.random((n, 3))
    w = rng.random(n)
    for order in (2, 5):
        got = sh.project_samples(d, v, w, order, device=device)
        ref = sh.eval_basis_f64(d, order).T @ (v * w[:, None])
        np.testing.assert_allclose(got, ref, atol=2e-5 * np.abs(ref).max())
    # one channel, 1-D in and out
    got1 = sh.project_samples(d, v[:, 0], w, 2, device=device)
    assert got1.shape == (9,)
    np.testing.assert_allclose(got1, sh.project_samples(d, v, w, 2, device=device)[:, 0], rtol=0, atol=0)


def test_projection_is_deterministic_and_split_independent(rng):
    """Same bits on repeated runs and for any CPU thread split (no float atomics)."""
    img = rng.gamma(1.0, size=(96, 192, 3)).astype(np.float32)
    runs = [sh.project_latlong(img, 3, threads=t) for t in (1, 2, 1, 2)]
    for r in runs[1:]:
        assert np.array_equal(r, runs[0])
    n = 80000  # more blocks than one reduction group: two levels of partial sums
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    v = rng.random((n, 2))
    w = np.full(n, 0.5)
    runs = [sh.project_samples(d, v, w, 2, threads=t) for t in (1, 2, 2)]
    for r in runs[1:]:
        assert np.array_equal(r, runs[0])
    ref = sh.eval_basis_f64(d, 2).T @ (v * w[:, None])
    np.testing.assert_allclose(runs[0], ref, atol=1e-5 * np.abs(ref).max())


def test_monte_carlo_projection_is_unbiased(device):
    """Uniform sphere samples with weights 4 pi / N estimate the exact projection of a known function.

    f(w) = 1 + 2 max(0, w . a)^3, projected exactly by Gauss quadrature; each MC coefficient
    lies within 4 standard errors (estimated from the samples themselves) of the truth.
    """
    rng = np.random.default_rng(2024)
    a = np.array([0.3, 0.5, -0.8])
    a /= np.linalg.norm(a)

    def f(d):
        return 1.0 + 2.0 * np.maximum(0.0, d @ a) ** 3

    order = 3
    # exact projection on a fine Gauss grid (f is only C^2, so use many nodes)
    z, wz = np.polynomial.legendre.leggauss(400)
    phi = (np.arange(800) + 0.5) * 2 * np.pi / 800
    zz, pp = np.meshgrid(z, phi, indexing="ij")
    r = np.sqrt(1 - zz**2)
    qd = np.stack([r * np.cos(pp), r * np.sin(pp), zz], axis=-1).reshape(-1, 3)
    qw = np.repeat(wz, 800) * (2 * np.pi / 800)
    exact = sh.eval_basis_f64(qd, order).T @ (f(qd) * qw)

    n = 200_000
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    vals = f(d)
    est = sh.project_samples(d, vals, np.full(n, 4 * np.pi / n), order, device=device)
    per_sample = 4 * np.pi * sh.eval_basis_f64(d, order) * vals[:, None]
    stderr = per_sample.std(axis=0, ddof=1) / np.sqrt(n)
    z_scores = (est - exact) / stderr
    assert np.all(np.abs(z_scores) < 4.0), z_scores


def test_warp_inputs_stay_on_device(device, rng):
    dev = resolve_device(device)
    img = rng.random((16, 32, 3)).astype(np.float32)
    out = sh.project_latlong(wp.array(img, dtype=wp.float32, device=dev), 2)
    assert isinstance(out, wp.array) and out.device == dev and out.shape == (9, 3)
    ref = sh.project_latlong(img, 2)
    # both float32 sums over 512 texels; the device's reduction order and FMA contraction differ,
    # so agreement is to a few ulps of the largest coefficient
    np.testing.assert_allclose(out.numpy(), ref, rtol=1e-6, atol=16 * np.finfo(np.float32).eps * np.abs(ref).max())


def test_projection_rejects_bad_input(rng):
    d = rng.normal(size=(10, 3))
    with pytest.raises(InvalidArgumentError, match="values"):
        sh.project_samples(d, np.ones((9, 3)), np.ones(10), 2)
    with pytest.raises(InvalidArgumentError, match="weights"):
        sh.project_samples(d, np.ones((10, 3)), np.ones(9), 2)
    with pytest.raises(InvalidArgumentError, match="weights"):
        sh.project_samples(d, np.ones((10, 3)), np.full(10, np.nan), 2)
    with pytest.raises(InvalidArgumentError, match="order"):
        sh.project_samples(d, np.ones((10, 3)), np.ones(10), 11)
    with pytest.raises(InvalidArgumentError, match="values"):
        sh.project_samples(d, np.ones((10, 17)), np.ones(10), 2)
    with pytest.raises(InvalidArgumentError, match="image"):
        sh.project_latlong(np.ones((4, 8, 3, 2)), 2)
    with pytest.raises(InvalidArgumentError, match="image"):
        sh.project_latlong(np.full((4, 8, 3), np.inf), 2)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["city", "courtyard", "forest", "interior", "night", "studio", "sunrise", "sunset"])
def test_every_hdri_at_order_8_matches_numpy_reference(name, hdri_path):
    img = read_exr(hdri_path(name))
    h, w, c = img.shape
    got = sh.project_latlong(img, 8)
    dirs = cv.latlong_texel_directions(h, w).reshape(-1, 3)
    weighted = img.reshape(-1, c).astype(np.float64) * np.repeat(cv.latlong_texel_solid_angles(h, w), w)[:, None]
    ref = np.zeros((81, c))
    for lo in range(0, dirs.shape[0], 65536):  # chunks keep the float64 basis small
        ref += sh.eval_basis_f64(dirs[lo:lo + 65536], 8).T @ weighted[lo:lo + 65536]
    assert (np.abs(got - ref) / np.abs(ref).max(axis=0)).max() < 1e-4


@pytest.mark.parametrize("half", [False, True])
@pytest.mark.parametrize("alpha", [False, True])
@pytest.mark.parametrize("compression", ["NO_COMPRESSION", "ZIP_COMPRESSION", "PIZ_COMPRESSION"])
def test_exr_round_trip_half_float_rgba_and_codecs(tmp_path, rng, half, alpha, compression):
    """read_exr gives back the RGB written, for half or float channels, with or without alpha,
    under lossless codecs (the file written by OpenEXR itself, not by shprobe)."""
    import OpenEXR

    rgb = rng.uniform(0.0, 40.0, size=(6, 10, 3)).astype(np.float16 if half else np.float32)
    channels = {c: np.ascontiguousarray(rgb[..., k]) for k, c in enumerate("RGB")}
    if alpha:
        channels["A"] = np.ones(rgb.shape[:2], rgb.dtype)
    header = {"compression": getattr(OpenEXR, compression), "type": OpenEXR.scanlineimage}
    path = tmp_path / "img.exr"
    with OpenEXR.File(header, channels) as f:
        f.write(str(path))
    back = read_exr(path)
    assert back.shape == (6, 10, 3) and back.dtype == np.float32
    np.testing.assert_array_equal(back, rgb.astype(np.float32))
