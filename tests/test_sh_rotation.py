"""SH rotation: Ivanic-Ruedenberg matrices against projecting the rotated function, and the Warp kernel."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp
from scipy.spatial.transform import Rotation

from shprobe import conventions as cv
from shprobe import sh
from shprobe._arrays import resolve_device
from shprobe.errors import InvalidArgumentError

ORDER = 8


def gauss_sphere(degree: int):
    """Directions and weights exact for polynomials of degree <= ``degree`` on the sphere."""
    nz = degree // 2 + 2
    nphi = degree + 2
    z, wz = np.polynomial.legendre.leggauss(nz)
    phi = (np.arange(nphi) + 0.5) * 2 * np.pi / nphi
    zz, pp = np.meshgrid(z, phi, indexing="ij")
    r = np.sqrt(1 - zz**2)
    dirs = np.stack([r * np.cos(pp), r * np.sin(pp), zz], axis=-1).reshape(-1, 3)
    return dirs, np.repeat(wz, nphi) * (2 * np.pi / nphi)


def random_rotations(count: int, seed: int) -> np.ndarray:
    return Rotation.random(count, random_state=seed).as_matrix()


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_rotating_coefficients_equals_projecting_the_rotated_function(seed):
    """For f = sum c Y (all bands to 8) and g(w) = f(R^T w), project g exactly and compare, band by band."""
    rng = np.random.default_rng(seed)
    c = rng.normal(size=cv.coeff_count(ORDER))
    dirs, w = gauss_sphere(2 * ORDER)
    for R in random_rotations(3, seed):
        g = sh.eval_basis_f64(dirs @ R, ORDER) @ c  # row w: R^T w is (w @ R)
        projected = sh.eval_basis_f64(dirs, ORDER).T @ (g * w)
        rotated = sh.rotation_matrix(R, ORDER) @ c
        for l in range(ORDER + 1):
            band = slice(l * l, (l + 1) ** 2)
            np.testing.assert_allclose(rotated[band], projected[band], atol=1e-11, err_msg=f"band {l}")


def test_rotation_matrix_is_block_diagonal_orthogonal_and_composes():
    r1, r2 = random_rotations(2, 11)
    m1, m2 = sh.rotation_matrix(r1, ORDER), sh.rotation_matrix(r2, ORDER)
    n = cv.coeff_count(ORDER)
    np.testing.assert_allclose(m1 @ m1.T, np.eye(n), atol=1e-12)
    np.testing.assert_allclose(sh.rotation_matrix(r1 @ r2, ORDER), m1 @ m2, atol=1e-12)
    np.testing.assert_allclose(sh.rotation_matrix(r1.T, ORDER), m1.T, atol=1e-12)
    mask = np.zeros((n, n), bool)
    for l in range(ORDER + 1):
        mask[l * l:(l + 1) ** 2, l * l:(l + 1) ** 2] = True
    assert np.all(m1[~mask] == 0.0)


def test_band_energy_preserved_and_z_symmetric_unchanged(rng):
    c = rng.normal(size=cv.coeff_count(ORDER))
    R = random_rotations(1, 5)[0]
    out = sh.rotate(c, R)
    for l in range(ORDER + 1):
        band = slice(l * l, (l + 1) ** 2)
        assert np.sum(out[band] ** 2) == pytest.approx(np.sum(c[band] ** 2), rel=2e-6)
    # a zonal (z-symmetric) function turned about z is itself
    zonal = np.zeros(cv.coeff_count(ORDER))
    for l in range(ORDER + 1):
        zonal[cv.sh_index(l, 0)] = rng.normal()
    Rz = Rotation.from_rotvec([0.0, 0.0, 1.234]).as_matrix()
    np.testing.assert_allclose(sh.rotation_matrix(Rz, ORDER) @ zonal, zonal, atol=1e-13)


def test_rotating_a_directional_light_moves_it():
    d = np.array([0.0, 0.0, 1.0])
    R = Rotation.from_rotvec([0.4, -1.1, 0.7]).as_matrix()
    c = sh.eval_basis_f64(d[None], 4)[0]  # a delta at d
    np.testing.assert_allclose(sh.rotation_matrix(R, 4) @ c, sh.eval_basis_f64((R @ d)[None], 4)[0], atol=1e-12)


def test_quaternion_equals_matrix():
    rot = Rotation.from_rotvec([0.3, 0.2, -0.9])
    x, y, z, w = rot.as_quat()  # scipy is scalar-last; shprobe is scalar-first
    np.testing.assert_allclose(sh.rotation_matrix([w, x, y, z], 3), sh.rotation_matrix(rot.as_matrix(), 3), atol=1e-12)
    np.testing.assert_allclose(sh.rotation_matrix(2.0 * np.array([w, x, y, z]), 3),
                               sh.rotation_matrix(rot.as_matrix(), 3), atol=1e-12)


def test_rotate_kernel_many_sets(device, rng):
    dev = resolve_device(device)
    sets = rng.normal(size=(37, cv.coeff_count(ORDER), 3))
    R = random_rotations(1, 9)[0]
    ref = np.einsum("kj,sjc->skc", sh.rotation_matrix(R, ORDER), sets)
    out = sh.rotate(sets, R, device=device, threads=2)
    assert out.shape == sets.shape
    np.testing.assert_allclose(out, ref, atol=5e-6 * np.abs(ref).max())
    # Warp in, Warp out, same device
    w_in = wp.array(sets.astype(np.float32), dtype=wp.float32, device=dev)
    w_out = sh.rotate(w_in, R)
    assert isinstance(w_out, wp.array) and w_out.device == dev
    np.testing.assert_allclose(w_out.numpy(), out, rtol=0, atol=0)
    # 1-D and 2-D coefficient shapes
    np.testing.assert_allclose(sh.rotate(sets[0, :, 0], R), ref[0, :, 0], atol=5e-6 * np.abs(ref).max())
    np.testing.assert_allclose(sh.rotate(sets[0], R), ref[0], atol=5e-6 * np.abs(ref).max())


def test_rotation_rejects_bad_input():
    with pytest.raises(InvalidArgumentError, match="R"):
        sh.rotation_matrix(np.diag([1.0, 1.0, -1.0]), 2)  # reflection
    with pytest.raises(InvalidArgumentError, match="R"):
        sh.rotation_matrix(np.diag([1.0, 2.0, 1.0]), 2)  # not orthonormal
    with pytest.raises(InvalidArgumentError, match="R"):
        sh.rotation_matrix(np.eye(4), 2)
    with pytest.raises(InvalidArgumentError, match="R"):
        sh.rotation_matrix(np.full((3, 3), np.nan), 2)
    with pytest.raises(InvalidArgumentError, match="q"):
        sh.rotation_matrix(np.zeros(4), 2)
    with pytest.raises(InvalidArgumentError, match="order"):
        sh.rotation_matrix(np.eye(3), 9)
    with pytest.raises(InvalidArgumentError, match="coeffs"):
        sh.rotate(np.zeros(10), np.eye(3))
