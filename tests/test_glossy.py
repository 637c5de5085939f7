"""The SH transfer of the GGX lobe, the Warp SH rotation, and every glossy model's constant-environment value."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from shprobe import BlendOptions, sh
from shprobe.glossy import (TRANSFER_SIZE, GlossyModel, _ggx_f64, dfg_table, dfg_table_f64, furnace_glossy_f64,
                            transfer_rows_f64, transfer_table)
from shprobe.grid import ProbeGrid
from shprobe.kernels import rotation as krot
from shprobe.kernels.sh import sh_vector_type
from shprobe.shade import shade, shade_f64, shading_frames_f64

from _query_volumes import synthetic_volume

Y00 = 0.5 / np.sqrt(np.pi)
# cells of the table with a resolvable lobe (roughness >= 0.25) and grazing to normal views
CELLS = [(2, 10), (3, 30), (8, 12), (16, 16), (20, 9), (27, 24), (31, 31), (31, 8)]


def _centres(cells):
    i = np.array([c[0] for c in cells])
    j = np.array([c[1] for c in cells])
    return i, j, i / (TRANSFER_SIZE - 1), j / (TRANSFER_SIZE - 1)


@pytest.mark.parametrize("order", [2, 4])
def test_transfer_table_against_direction_space_quadrature(device, order):
    """The kernel's half-vector lattice against float64 Gauss-Legendre x midpoint quadrature over ``l``."""
    table = transfer_table(order, device=device)
    i, j, nv, rough = _centres(CELLS)
    ref = transfer_rows_f64(order, nv, rough)
    got = table[i, j].astype(np.float64)
    # the lattice's quadrature error (its own convergence: test_transfer_sample_count_is_sufficient)
    np.testing.assert_allclose(got, ref, rtol=0, atol=2e-3 * np.abs(ref).max())


def test_transfer_sample_count_is_sufficient():
    """Four times the lattice samples change no entry by more than 1e-3 of the largest."""
    base = transfer_table(2, size=8)
    fine = transfer_table(2, size=8, samples=4 * 16384)
    assert np.abs(base - fine).max() <= 1e-3 * np.abs(fine).max()


@pytest.mark.cuda
def test_transfer_table_cpu_and_cuda_agree():
    from conftest import _cuda_available

    if not _cuda_available():
        pytest.skip("no CUDA device")
    # float64 sampling: only the final float32 rounding (and FMA contraction far below it) differs
    np.testing.assert_allclose(transfer_table(2, device="cuda"), transfer_table(2, device="cpu"),
                               rtol=1e-5, atol=1e-6)


def test_transfer_structure_and_dfg_consistency():
    """m < 0 rows vanish (the lobe is even in y); the DC row is the DFG table's (A, B) times Y_00."""
    table = transfer_table(2)
    negative = [k for l in range(3) for m in range(-l, l + 1) for k in [l * l + l + m] if m < 0]
    assert np.all(table[..., negative] == 0.0)
    np.testing.assert_allclose(table[..., 0] / Y00, dfg_table(), rtol=0, atol=2e-3)


def _lobe_world_f64(n, v, rough, order, count=400_000):
    """SH of ``f(v, l) max(0, n.l)`` projected in the world frame (Fibonacci quadrature), ``[2, K]``."""
    dirs = sh.fibonacci_sphere(count)
    frame = shading_frames_f64(n[None], v[None])[0]
    local = dirs @ frame  # coordinates in the shading frame
    up = local[:, 2] > 0
    f1, f2 = _ggx_f64(rough * rough, float(n @ v), local[up])
    basis = sh.eval_basis_f64(dirs[up], order)
    return np.stack([f1 @ basis, f2 @ basis]) * (4 * np.pi / count)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_rotated_rows_equal_the_projected_rotated_lobe(seed):
    """``rotation_matrix(frame) T_local`` is the SH of the lobe laid out in the world frame."""
    rng = np.random.default_rng(seed)
    n = rng.normal(size=3)
    n /= np.linalg.norm(n)
    v = n + rng.normal(size=3)
    v /= np.linalg.norm(v)
    rough = rng.uniform(0.45, 0.9)
    order = 4
    local = transfer_rows_f64(order, np.array([n @ v]), np.array([rough]))[0]
    frame = shading_frames_f64(n[None], v[None])[0]
    turned = local @ sh.rotation_matrix(frame, order).T
    world = _lobe_world_f64(n, v, rough, order)
    np.testing.assert_allclose(turned, world, rtol=0, atol=2e-3 * np.abs(world).max())


def _rotation_kernel(order):
    vec_t = sh_vector_type(order)
    rotate_pair = krot.rotate_pair_func(order)
    count = (order + 1) ** 2

    def rotate(rots: wp.array(dtype=wp.mat33), a: wp.array2d(dtype=float), b: wp.array2d(dtype=float),
               out_a: wp.array2d(dtype=float), out_b: wp.array2d(dtype=float)):
        i = wp.tid()
        va = vec_t()
        vb = vec_t()
        for k in range(count):
            va[k] = a[i, k]
            vb[k] = b[i, k]
        ra, rb = rotate_pair(rots[i], va, vb)
        for k in range(count):
            out_a[i, k] = ra[k]
            out_b[i, k] = rb[k]

    return wp.kernel(rotate, module="unique", name=f"test_rotate_pair_o{order}")


def _check_rotation(device, order, rng):
    count, sets = (order + 1) ** 2, 16
    rots = np.stack([sh.rotation_from_quaternion(q) for q in rng.normal(size=(sets, 4))])
    a, b = rng.normal(size=(2, sets, count))
    out = [wp.zeros((sets, count), dtype=float, device=device) for _ in range(2)]
    wp.launch(_rotation_kernel(order), sets, inputs=[wp.array(rots.astype(np.float32), dtype=wp.mat33, device=device),
                                                     wp.array(a.astype(np.float32), device=device),
                                                     wp.array(b.astype(np.float32), device=device)] + out,
              device=device)
    mats = [sh.rotation_matrix(r, order) for r in rots]
    for got, x in zip(out, (a, b)):
        ref = np.stack([m @ y for m, y in zip(mats, x)])
        np.testing.assert_allclose(got.numpy(), ref, rtol=0, atol=2e-6 * (order + 1))


@pytest.mark.parametrize("order", [0, 1, 2, 3, 4])
def test_warp_rotation_matches_the_float64_recurrence(device, order, rng):
    _check_rotation(device, order, rng)


@pytest.mark.slow
@pytest.mark.parametrize("order", [6, 8])
def test_warp_rotation_matches_the_float64_recurrence_high_orders(device, order, rng):
    _check_rotation(device, order, rng)


def _constant_volume(c, order=2):
    grid = ProbeGrid(origin=(0, 0, 0), spacing=1.0, resolution=(2, 2, 2))
    coeffs = np.zeros((8, (order + 1) ** 2, 3))
    coeffs[:, 0] = np.asarray(c) / Y00
    return synthetic_volume(grid, coeffs)


@pytest.mark.parametrize("model", list(GlossyModel))
def test_constant_environment_gives_the_derived_value(device, model, rng):
    """A white furnace: each model returns its derived constant-environment value (docs/accuracy.md).

    With ``F0 = 1`` the exact models return the directional albedo ``integral f cos``. The tables of
    ``integral f`` (SEED, COSINE_PREFILTER) grow like ``1 / n.v`` at grazing views, where their float64
    integration converges like ``N^-1/2``: those two are compared from ``n.v = 0.1`` on.
    """
    c = np.array([0.5, 1.0, 2.0])
    vol = _constant_volume(c)
    count = 300
    normals = rng.normal(size=(count, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    view = normals + 0.9 * rng.normal(size=(count, 3))
    view /= np.linalg.norm(view, axis=1, keepdims=True)
    nv = np.sum(normals * view, axis=1)
    keep = nv > (0.1 if model in (GlossyModel.SEED, GlossyModel.COSINE_PREFILTER) else 0.05)
    normals, view, nv = normals[keep], view[keep], nv[keep]
    rough = rng.uniform(0.05, 1.0, size=nv.size)
    points = rng.uniform(0, 1, size=(nv.size, 3))
    got = shade(vol, points, normals, view, np.ones(3), rough, 1.0, mode="glossy", glossy_model=model, device=device)
    want = c * furnace_glossy_f64(model, nv, rough, np.ones(3), resolution=256)
    # within the tables' bilinear interpolation over (n.v, roughness); 1% as the issue asks
    np.testing.assert_allclose(got, want, rtol=1e-2)
    if model in (GlossyModel.SPLIT_SUM, GlossyModel.SH_TRANSFER, GlossyModel.SPLIT_SUM_DOMINANT):
        albedo = dfg_table_f64(nv, rough, resolution=256).sum(axis=1)
        np.testing.assert_allclose(got, c * albedo[:, None], rtol=1e-2)


def test_sh_transfer_equals_the_shading_integral(device, rng):
    """``L_o`` of SH_TRANSFER against ``integral L_sh(l) f(v, l) max(0, n.l) dl`` by world-frame quadrature."""
    order = 4
    count = (order + 1) ** 2
    grid = ProbeGrid(origin=(0, 0, 0), spacing=1.0, resolution=(2, 2, 2))
    lighting = rng.normal(size=(count, 3)) * 0.2
    lighting[0] = 2.0
    vol = synthetic_volume(grid, np.broadcast_to(lighting, (8, count, 3)).copy())
    points = np.full((4, 3), 0.5)
    normals = rng.normal(size=(4, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    view = normals + 0.7 * rng.normal(size=(4, 3))
    view /= np.linalg.norm(view, axis=1, keepdims=True)
    rough = np.array([0.5, 0.6, 0.75, 0.95])
    f0 = np.array([0.9, 0.6, 0.3])
    got = shade(vol, points, normals, view, f0, rough, 1.0, mode="glossy", glossy_model="sh_transfer", device=device,
                blend=BlendOptions.trilinear())
    for k in range(4):
        rows = _lobe_world_f64(normals[k], view[k], rough[k], order)  # [2, K]
        want = f0 * (rows[0] @ lighting) + rows[1] @ lighting
        np.testing.assert_allclose(got[k], want, rtol=1.5e-2)


def test_shade_f64_transfer_uses_the_given_table(rng):
    """shade_f64 reads the table it is given (so the kernel and mirror can share one)."""
    vol = _constant_volume([1.0, 1.0, 1.0])
    args = (np.full((2, 3), 0.5), np.array([[0, 0, 1.0]] * 2), np.array([[0.6, 0, 0.8]] * 2), np.ones(3), 0.5, 1.0)
    table = transfer_table(2).copy()
    base = shade_f64(vol, *args, mode="glossy", glossy_model="sh_transfer", transfer=table)
    table[..., 0] *= 2.0
    doubled = shade_f64(vol, *args, mode="glossy", glossy_model="sh_transfer", transfer=table)
    np.testing.assert_allclose(doubled, 2.0 * base, rtol=1e-12)
