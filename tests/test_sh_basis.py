"""The SH basis: conventions pinned, orthonormality, fast path = recurrence = scipy, Warp funcs in user kernels."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp
from scipy.special import sph_harm_y

from shprobe import conventions as cv
from shprobe import sh
from shprobe._arrays import resolve_device
from shprobe.errors import InvalidArgumentError
from shprobe.kernels import sh as ksh


def scipy_real_sh(dirs: np.ndarray, order: int) -> np.ndarray:
    """Float64 reference ``[N, (order+1)**2]`` from scipy's complex SH, mapped into our convention.

    scipy's ``sph_harm_y(l, m, theta, phi)`` has polar angle theta from +z, azimuth phi from
    +x towards +y, and includes the Condon-Shortley phase ``(-1)**m``. Our real basis has
    no such phase: ``Y_l0 = Re Y_l^0``, ``Y_lm = sqrt(2) (-1)**m Re Y_l^m`` and
    ``Y_l,-m = sqrt(2) (-1)**m Im Y_l^m`` for m > 0.
    """
    theta = np.arccos(np.clip(dirs[:, 2], -1.0, 1.0))
    phi = np.arctan2(dirs[:, 1], dirs[:, 0])
    out = np.zeros((dirs.shape[0], (order + 1) ** 2))
    for l in range(order + 1):
        out[:, cv.sh_index(l, 0)] = sph_harm_y(l, 0, theta, phi).real
        for m in range(1, l + 1):
            y = sph_harm_y(l, m, theta, phi) * (-1.0) ** m * np.sqrt(2.0)
            out[:, cv.sh_index(l, m)] = y.real
            out[:, cv.sh_index(l, -m)] = y.imag
    return out


def unit_dirs(rng, n=500):
    d = rng.normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def gauss_sphere(order: int):
    """Directions and weights integrating every polynomial of degree <= 2*order on the sphere exactly.

    Gauss-Legendre in z (order+1 nodes is enough for degree 2*order+1) times a uniform
    azimuth rule with 2*order+2 nodes (exact for trigonometric degree <= 2*order+1).
    """
    nz = order + 2
    nphi = 2 * order + 4
    z, wz = np.polynomial.legendre.leggauss(nz)
    phi = (np.arange(nphi) + 0.5) * 2 * np.pi / nphi
    zz, pp = np.meshgrid(z, phi, indexing="ij")
    r = np.sqrt(1 - zz**2)
    dirs = np.stack([r * np.cos(pp), r * np.sin(pp), zz], axis=-1).reshape(-1, 3)
    w = np.repeat(wz, nphi) * (2 * np.pi / nphi)
    return dirs, w


def test_conventions_pinned_low_bands(device):
    """The polynomials of shprobe.conventions, value by value (Sloan's table)."""
    x, y, z = 0.48, 0.6, 0.64  # a unit vector
    d = np.array([[x, y, z]])
    expected = {
        (0, 0): 0.282095,
        (1, -1): 0.488603 * y, (1, 0): 0.488603 * z, (1, 1): 0.488603 * x,
        (2, -2): 1.092548 * x * y, (2, -1): 1.092548 * y * z, (2, 0): 0.315392 * (3 * z * z - 1),
        (2, 1): 1.092548 * x * z, (2, 2): 0.546274 * (x * x - y * y),
        (3, -3): 0.590044 * y * (3 * x * x - y * y), (3, -2): 2.890611 * x * y * z,
        (3, -1): 0.457046 * y * (5 * z * z - 1), (3, 0): 0.373176 * z * (5 * z * z - 3),
        (3, 1): 0.457046 * x * (5 * z * z - 1), (3, 2): 1.445306 * z * (x * x - y * y),
        (3, 3): 0.590044 * x * (x * x - 3 * y * y),
    }
    for method in ("fast", "recurrence"):
        got = sh.eval_basis(d, 3, device=device, method=method)[0]
        for (l, m), want in expected.items():
            assert got[cv.sh_index(l, m)] == pytest.approx(want, abs=2e-6), (method, l, m)


@pytest.mark.parametrize("order", [0, 1, 2, 3, 4, 6, 8])
def test_basis_matches_scipy_reference(order, device, rng):
    d = unit_dirs(rng)
    ref = scipy_real_sh(d, order)
    got = sh.eval_basis(d, order, device=device)
    np.testing.assert_allclose(got, ref, atol=5e-6 * max(1.0, order))
    np.testing.assert_allclose(sh.eval_basis_f64(d, order), ref, atol=1e-12)


@pytest.mark.parametrize("order", [0, 1, 2, 3])
def test_fast_path_equals_recurrence(order, device, rng):
    d = unit_dirs(rng, 2000)
    fast = sh.eval_basis(d, order, device=device, method="fast")
    rec = sh.eval_basis(d, order, device=device, method="recurrence")
    np.testing.assert_allclose(fast, rec, atol=1e-6)


def test_recurrence_every_lm_to_order_8(device, rng):
    """Every (l, m) to order 8, including the poles and the equator, against scipy."""
    d = np.concatenate([unit_dirs(rng, 300), [[0, 0, 1], [0, 0, -1], [1, 0, 0], [0, 1, 0], [-1, 0, 0]]])
    rec = sh.eval_basis(d, 8, device=device, method="recurrence")
    ref = scipy_real_sh(d, 8)
    for k in range(81):
        np.testing.assert_allclose(rec[:, k], ref[:, k], atol=1e-5, err_msg=f"(l, m) = {cv.sh_lm(k)}")


def test_orthonormal_by_quadrature(device):
    order = 8
    dirs, w = gauss_sphere(order)
    y = sh.eval_basis(dirs, order, device=device).astype(np.float64)
    gram = (y * w[:, None]).T @ y
    np.testing.assert_allclose(gram, np.eye(81), atol=2e-6)


def test_one_bright_texel_points_the_l1_vector_at_it(device):
    h, w = 16, 32
    i, j = 24, 3
    img = np.zeros((h, w, 1), np.float32)
    img[j, i] = 1.0
    c = sh.project_latlong(img, 1, device=device)[:, 0]
    l1 = np.array([c[cv.sh_index(1, 1)], c[cv.sh_index(1, -1)], c[cv.sh_index(1, 0)]])  # (x, y, z)
    d = cv.latlong_texel_directions(h, w)[j, i]
    np.testing.assert_allclose(l1 / np.linalg.norm(l1), d, atol=1e-6)
    # and its size is Y_1 * solid angle: 0.488603 dOmega
    assert np.linalg.norm(l1) == pytest.approx(0.48860251 * cv.latlong_texel_solid_angles(h, w)[j], rel=1e-5)


def test_basis_func_inside_a_user_kernel_order_4(device):
    """sh_basis_func, sh_irradiance_func, sh_irradiance_rgb_func and sh_load_func called from another kernel."""
    order = 4
    basis = ksh.sh_basis_func(order)
    irr = ksh.sh_irradiance_func(order)
    irr_rgb = ksh.sh_irradiance_rgb_func(order)
    load = ksh.sh_load_func(order)
    count = (order + 1) ** 2

    @wp.kernel(module="unique", enable_backward=False)
    def user(dirs: wp.array(dtype=wp.vec3), coeffs: wp.array3d(dtype=wp.float32),
             y_out: wp.array2d(dtype=wp.float32), e_out: wp.array2d(dtype=wp.float32)):
        i = wp.tid()
        y = basis(dirs[i])
        for k in range(count):
            y_out[i, k] = y[k]
        r = load(coeffs, 0, 0)
        g = load(coeffs, 0, 1)
        b = load(coeffs, 0, 2)
        e = irr_rgb(r, g, b, dirs[i])
        e_out[i, 0] = e[0]
        e_out[i, 1] = e[1]
        e_out[i, 2] = e[2]
        e_out[i, 3] = irr(g, dirs[i])

    rng = np.random.default_rng(7)
    d = unit_dirs(rng, 64)
    c = rng.normal(size=(count, 3))
    dev = resolve_device(device)
    y_out = wp.zeros((64, count), dtype=wp.float32, device=dev)
    e_out = wp.zeros((64, 4), dtype=wp.float32, device=dev)
    wp.launch(user, dim=64, inputs=[wp.array(d.astype(np.float32), dtype=wp.vec3, device=dev),
                                    wp.array(c[None].astype(np.float32), dtype=wp.float32, device=dev)],
              outputs=[y_out, e_out], device=dev)
    np.testing.assert_allclose(y_out.numpy(), scipy_real_sh(d, order), atol=1e-5)
    e_ref = sh.irradiance_f64(c, d)
    np.testing.assert_allclose(e_out.numpy()[:, :3], e_ref, atol=2e-5 * np.abs(e_ref).max())
    np.testing.assert_allclose(e_out.numpy()[:, 3], e_ref[:, 1], atol=2e-5 * np.abs(e_ref).max())


def test_warp_array_in_warp_array_out(device, rng):
    dev = resolve_device(device)
    d = unit_dirs(rng, 50).astype(np.float32)
    out = sh.eval_basis(wp.array(d, dtype=wp.float32, device=dev), 2)
    assert isinstance(out, wp.array) and out.device == dev and out.shape == (50, 9)
    np.testing.assert_allclose(out.numpy(), sh.eval_basis(d, 2), atol=1e-7)


def test_eval_basis_rejects_bad_input():
    d = np.array([[0.0, 0.0, 1.0]])
    with pytest.raises(InvalidArgumentError, match="order"):
        sh.eval_basis(d, 9)
    with pytest.raises(InvalidArgumentError, match="order"):
        sh.eval_basis(d, -1)
    with pytest.raises(InvalidArgumentError, match="order"):
        sh.eval_basis(d, 2.0)
    with pytest.raises(InvalidArgumentError, match="dirs"):
        sh.eval_basis(np.zeros((3, 2)), 2)
    with pytest.raises(InvalidArgumentError, match="dirs"):
        sh.eval_basis(np.array([[np.nan, 0, 1]]), 2)
    with pytest.raises(InvalidArgumentError, match="dirs"):
        sh.eval_basis(np.zeros((1, 3)), 2)
    with pytest.raises(InvalidArgumentError, match="method"):
        sh.eval_basis(d, 4, method="fast")


def test_sh_names_are_the_split_modules_own():
    from shprobe.sh import filters as sh_filters, projection as sh_projection, rotation as sh_rotation

    assert sh.eval_basis is sh_projection.eval_basis and sh.project_latlong is sh_projection.project_latlong
    assert sh.irradiance is sh_filters.irradiance and sh.window is sh_filters.window
    assert sh.rotate is sh_rotation.rotate and sh.zonal_rotate is sh_rotation.zonal_rotate
    assert sh._check_order is sh_projection.check_order  # the old private name, for one release
    assert all(hasattr(sh, name) for name in sh.__all__)


def test_basis_method_is_a_closed_set():
    d = np.array([[0.0, 0.6, 0.8]])
    np.testing.assert_array_equal(sh.eval_basis(d, 4, method=sh.BasisMethod.RECURRENCE),
                                  sh.eval_basis(d, 4, method="recurrence"))
    with pytest.raises(InvalidArgumentError) as info:
        sh.eval_basis(d, 2, method="taylor")
    assert info.value.argument == "method"
