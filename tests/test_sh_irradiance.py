"""Irradiance: cosine-lobe factors, the directional light, the RH matrix, zonal harmonics."""

from __future__ import annotations

import math

import numpy as np
import pytest
import warp as wp

from shprobe import conventions as cv
from shprobe import sh
from shprobe._arrays import resolve_device
from shprobe.errors import InvalidArgumentError


def unit(v):
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def clamped_cosine_zonal_by_quadrature(order: int) -> np.ndarray:
    """z_l = 2 pi int_0^1 t Y_l0(t) dt by Gauss-Legendre on [0, 1] (exact: polynomial integrand)."""
    t, w = np.polynomial.legendre.leggauss(order + 2)
    t, w = 0.5 * (t + 1.0), 0.5 * w
    out = []
    for l in range(order + 1):
        pl = np.polynomial.legendre.Legendre.basis(l)(t)
        y_l0 = math.sqrt((2 * l + 1) / (4 * math.pi)) * pl
        out.append(2 * math.pi * np.sum(w * t * y_l0))
    return np.array(out)


def test_cosine_lobe_factors():
    a = sh.cosine_lobe_factors(10)
    np.testing.assert_allclose(a[:3], [math.pi, 2 * math.pi / 3, math.pi / 4], rtol=1e-15)
    assert np.all(a[3::2] == 0.0)
    # closed form for even l, and A_4 = -pi/24, A_6 = pi/64
    np.testing.assert_allclose(a[4], -math.pi / 24, rtol=1e-14)
    np.testing.assert_allclose(a[6], math.pi / 64, rtol=1e-14)
    # independent: A_l = sqrt(4 pi / (2l+1)) z_l with z_l the clamped cosine's zonal coefficients
    z = clamped_cosine_zonal_by_quadrature(10)
    l = np.arange(11)
    np.testing.assert_allclose(a, np.sqrt(4 * np.pi / (2 * l + 1)) * z, atol=1e-13)
    np.testing.assert_allclose(sh.clamped_cosine_zonal(10), z, atol=1e-13)


def test_constant_radiance_gives_pi_l_everywhere(device, rng):
    radiance = np.array([0.25, 1.0, 4.0])
    c = np.zeros((9, 3))
    c[0] = np.sqrt(4 * np.pi) * radiance
    n = rng.normal(size=(100, 3))
    e = sh.irradiance(c, n, device=device)
    np.testing.assert_allclose(e, np.broadcast_to(np.pi * radiance, (100, 3)), rtol=1e-6)


def test_directional_light_order_2(device):
    """A unit directional light at d has L_lm = Y_lm(d) (a delta of integral 1).

    By the addition theorem sum_m Y_lm(d) Y_lm(n) = (2l+1)/(4 pi) P_l(cos g), so
    E(n) = sum_l A_l (2l+1)/(4 pi) P_l(cos g) = 1/4 P_0 + 1/2 P_1 + 5/16 P_2:
    facing the light (cos g = 1)   1/4 + 1/2 + 5/16          = 1.0625  (exact: 1);
    at 90 degrees (cos g = 0)      1/4 + 0   + 5/16 (-1/2)   = 0.09375 (exact: 0);
    facing away (cos g = -1)       1/4 - 1/2 + 5/16          = 0.0625  (exact: 0).
    The order-2 expansion rings: it overshoots and lights the back side.
    """
    d = unit([0.3, -0.5, 0.8])
    c = sh.eval_basis_f64(d[None], 2)[0]
    perp = unit(np.cross(d, [1.0, 0.0, 0.0]))
    normals = np.stack([d, perp, -d])
    e = sh.irradiance(c, normals, device=device)
    np.testing.assert_allclose(e, [1.0625, 0.09375, 0.0625], atol=1e-6)
    np.testing.assert_allclose(sh.irradiance_f64(c, normals), [1.0625, 0.09375, 0.0625], atol=1e-14)


def test_irradiance_matrix_matches_irradiance(rng):
    c = rng.normal(size=(9, 3))
    m = sh.irradiance_matrix(c)
    assert m.shape == (3, 4, 4)
    np.testing.assert_allclose(m, np.transpose(m, (0, 2, 1)))
    n = rng.normal(size=(50, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    nh = np.concatenate([n, np.ones((50, 1))], axis=1)
    e_m = np.einsum("ni,cij,nj->nc", nh, m, nh)
    np.testing.assert_allclose(e_m, sh.irradiance_f64(c, n), atol=1e-12)
    # RH's published constants (their table rounds to six digits: c3 = 3 c5 = 0.7431239 prints as 0.743125)
    one = np.zeros(9)
    one[8] = 1.0
    assert sh.irradiance_matrix(one)[0, 0] == pytest.approx(0.429043, abs=1e-6)
    one[:] = 0.0
    one[3] = 1.0
    assert sh.irradiance_matrix(one)[0, 3] == pytest.approx(0.511664, abs=1e-6)
    one[:] = 0.0
    one[6] = 1.0
    assert sh.irradiance_matrix(one)[2, 2] == pytest.approx(0.743125, abs=2e-6)
    assert sh.irradiance_matrix(one)[3, 3] == pytest.approx(-0.247708, abs=1e-6)
    one[:] = 0.0
    one[0] = 1.0
    assert sh.irradiance_matrix(one)[3, 3] == pytest.approx(0.886227, abs=1e-6)
    with pytest.raises(InvalidArgumentError, match="order 2"):
        sh.irradiance_matrix(np.zeros(16))


def test_irradiance_kernel_matches_float64(device, rng):
    for order in (2, 3, 4, 8):
        c = rng.normal(size=((order + 1) ** 2, 3))
        n = rng.normal(size=(3000, 3))
        e = sh.irradiance(c, n, device=device, threads=2)
        ref = sh.irradiance_f64(c, n)
        np.testing.assert_allclose(e, ref, atol=3e-6 * np.abs(ref).max() * (order + 1))


def test_irradiance_equals_brute_force_convolution_of_band_limited_radiance(device, rng):
    """For radiance band-limited to order 2 the order-2 irradiance is exact: compare to a brute-force sum."""
    c = rng.normal(size=(9, 1))
    c[0] = 6.0
    h, w = 180, 360
    dirs = cv.latlong_texel_directions(h, w).reshape(-1, 3)
    sa = np.repeat(cv.latlong_texel_solid_angles(h, w), w)
    radiance = sh.eval_basis_f64(dirs, 2) @ c[:, 0]
    n = sh.fibonacci_sphere(60)
    brute = np.maximum(n @ dirs.T, 0.0) @ (radiance * sa)
    e = sh.irradiance(c, n, device=device)[:, 0]
    # the brute force has the clamped-cosine kink inside texels: error ~ texel size^2
    np.testing.assert_allclose(e, brute, atol=2e-3 * np.abs(brute).max())


def test_zonal_rotate_and_convolve(rng):
    z = sh.clamped_cosine_zonal(4)
    n = unit([0.2, 0.9, -0.3])
    c = sh.zonal_rotate(z, n)
    # the rotated clamped cosine max(0, w . n), projected by dense quadrature
    zz, wz = np.polynomial.legendre.leggauss(200)
    phi = (np.arange(400) + 0.5) * 2 * np.pi / 400
    Z, P = np.meshgrid(zz, phi, indexing="ij")
    r = np.sqrt(1 - Z**2)
    d = np.stack([r * np.cos(P), r * np.sin(P), Z], axis=-1).reshape(-1, 3)
    qw = np.repeat(wz, 400) * (2 * np.pi / 400)
    ref = sh.eval_basis_f64(d, 4).T @ (np.maximum(d @ n, 0.0) * qw)
    np.testing.assert_allclose(c, ref, atol=2e-5)
    # convolving with the clamped cosine is the irradiance transfer A_l
    f = rng.normal(size=(25, 2))
    conv = sh.zonal_convolve(f, z)
    np.testing.assert_allclose(conv, f * np.repeat(sh.cosine_lobe_factors(4), 2 * np.arange(5) + 1)[:, None], atol=1e-14)
    # and convolving a delta at n with h gives h rotated to n
    delta = sh.eval_basis_f64(n[None], 4)[0]
    h = rng.normal(size=5)
    np.testing.assert_allclose(sh.zonal_convolve(delta, h), sh.zonal_rotate(h, n), atol=1e-14)


def test_irradiance_warp_arrays_and_bad_input(device, rng):
    dev = resolve_device(device)
    c = rng.normal(size=(9, 3)).astype(np.float32)
    n = rng.normal(size=(20, 3))
    n = (n / np.linalg.norm(n, axis=1, keepdims=True)).astype(np.float32)  # device arrays are used unchecked
    out = sh.irradiance(wp.array(c, dtype=wp.float32, device=dev), wp.array(n, dtype=wp.float32, device=dev))
    assert isinstance(out, wp.array) and out.device == dev
    ref = sh.irradiance(c, n)
    # float32 on either side; CUDA contracts multiply-adds (FMA), so a value near cancellation differs
    # by a few ulps of the largest term rather than of itself
    np.testing.assert_allclose(out.numpy(), ref, rtol=1e-6, atol=8 * np.finfo(np.float32).eps * np.abs(ref).max())
    with pytest.raises(InvalidArgumentError, match="normals"):
        sh.irradiance(c, np.zeros((2, 3)))
    with pytest.raises(InvalidArgumentError, match="normals"):
        sh.irradiance(c, np.array([[np.nan, 1, 0]]))
    with pytest.raises(InvalidArgumentError, match="coeffs"):
        sh.irradiance(np.zeros((8, 3)), n)
    with pytest.raises(InvalidArgumentError, match="coeffs"):
        sh.irradiance(np.zeros((100, 3)), n)
