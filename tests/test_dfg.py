"""The DFG table kernel and the zonal GGX lobes of the glossy split sum."""

from __future__ import annotations

import numpy as np
import pytest

from shprobe import sh
from shprobe.errors import InvalidArgumentError
from shprobe.glossy import _table_memory as _dfg_memory
from shprobe.shade import (
    DFG_SAMPLES,
    DFG_SIZE,
    GlossyModel,
    dfg_table,
    dfg_table_f64,
    lobe_table,
    lobe_zonal_f64,
    prefilter,
    prefilter_f64,
)

# cells spread over the table, grazing and rough corners included; (0, 1) and (0, 2): grazing
# near-mirror cells, where float32 sampling would be 0.2% off
CELLS = [(0, 0), (0, 1), (0, 2), (0, 9), (0, 31), (2, 4), (5, 20), (10, 1), (14, 14), (19, 27), (25, 8), (31, 0), (31, 17), (31, 31)]


def _cells():
    i = np.array([c[0] for c in CELLS])
    j = np.array([c[1] for c in CELLS])
    return i, j, np.maximum(i / (DFG_SIZE - 1), 1e-4), j / (DFG_SIZE - 1)


def test_dfg_matches_float64_integration(device):
    table = dfg_table(device=device)
    assert table.shape == (DFG_SIZE, DFG_SIZE, 2) and table.dtype == np.float32
    i, j, nv, rough = _cells()
    ref = dfg_table_f64(nv, rough, resolution=1024)
    np.testing.assert_allclose(table[i, j], ref, rtol=0, atol=1e-3)


@pytest.mark.parametrize("cell", [(1, 31), (4, 20), (16, 24), (31, 16)])
def test_dfg_rough_cells_against_light_space_quadrature(cell):
    """Independent of the sampling variables: integrate D G2 F / (4 n.v) over the light hemisphere
    on a (theta, phi) midpoint grid (fine for these rough, unpeaked lobes)."""
    i, j = cell
    c, r = i / (DFG_SIZE - 1), j / (DFG_SIZE - 1)
    a2 = r**4
    v = np.array([np.sqrt(1 - c * c), 0.0, c])
    n = 600
    th = (np.arange(n) + 0.5) / n * np.pi / 2
    ph = (np.arange(2 * n) + 0.5) / (2 * n) * 2 * np.pi
    t, p = np.meshgrid(th, ph, indexing="ij")
    l = np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], axis=-1)
    h = l + v
    h /= np.linalg.norm(h, axis=-1, keepdims=True)
    d = a2 / (np.pi * (h[..., 2] ** 2 * (a2 - 1) + 1) ** 2)
    lam = lambda x: 0.5 * (np.sqrt(1 + a2 * (1 - x * x) / (x * x)) - 1)  # noqa: E731
    g2 = 1 / (1 + lam(c) + lam(l[..., 2]))
    fc = (1 - np.clip(h @ v, 0, 1)) ** 5
    f_cos = d * g2 / (4 * c) * np.sin(t) * (np.pi / 2 / n) * (np.pi / n)
    expected = [((1 - fc) * f_cos).sum(), (fc * f_cos).sum()]
    np.testing.assert_allclose(dfg_table()[i, j], expected, rtol=0, atol=1e-3)


def test_dfg_without_cosine_matches_float64_integration(device):
    """The table of f alone grows like 1/(n.v) at grazing views, and its integrand jumps at the horizon
    (f does not vanish there), so both integrations converge only like N^-1/2: compare to 1 %, from the
    second n.v node on (at the first, n.v = 1e-4, the float64 grid does not converge)."""
    table = dfg_table(model=GlossyModel.COSINE_PREFILTER, device=device)
    i, j, nv, rough = _cells()
    pick = np.nonzero(i > 0)[0][::2]
    ref = dfg_table_f64(nv[pick], rough[pick], model="cosine_prefilter", resolution=1536)
    np.testing.assert_allclose(table[i[pick], j[pick]], ref, rtol=1e-2, atol=1e-3)
    # dividing by n.l only adds: every entry at least the cosine table's
    assert np.all(table >= dfg_table(device=device) - 1e-6)


def test_dfg_energy_bounds():
    t = dfg_table().astype(np.float64)
    assert np.all(t >= 0.0)
    # A + B is the directional albedo of a white (F0 = 1) GGX surface: at most 1 (float32 rounding of A and B)
    assert np.all(t.sum(axis=-1) <= 1.0 + 2.5e-7)
    # smooth surfaces reflect nearly everything; at normal incidence rougher ones lose more to masking
    assert t[-1, 0].sum() > 0.999
    assert np.all(np.diff(t[-1, :].sum(axis=-1)) < 0)
    # B (the Fresnel-weighted part) is largest at grazing views
    assert np.all(np.argmax(t[..., 1], axis=0) == 0)


def test_dfg_memory_and_disk_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("SHPROBE_CACHE_DIR", str(tmp_path))
    monkeypatch.delenv("SHPROBE_DISK_CACHE", raising=False)
    a = dfg_table(size=8, samples=256)
    assert not list(tmp_path.iterdir())  # no disk cache unless asked for
    assert dfg_table(size=8, samples=256) is a  # in memory
    b = dfg_table(size=8, samples=256, disk_cache=True)  # memory hit: nothing written yet
    assert b is a
    _dfg_memory.clear()
    c = dfg_table(size=8, samples=256, disk_cache=True)
    files = list(tmp_path.glob("dfg-cos-8x8-256-v*.npy"))
    assert len(files) == 1 and not list(tmp_path.glob(".*"))  # written atomically
    np.testing.assert_array_equal(c, a)
    # a second process would read the file: make it recognisably different and reload
    marked = np.load(files[0])
    marked[0, 0] = [0.25, 0.5]
    np.save(files[0], marked)
    _dfg_memory.clear()
    d = dfg_table(size=8, samples=256, disk_cache=True)
    np.testing.assert_array_equal(d[0, 0], [0.25, 0.5])
    # a corrupt cache file is recomputed and replaced
    files[0].write_bytes(b"not a numpy file")
    _dfg_memory.clear()
    e = dfg_table(size=8, samples=256, disk_cache=True)
    np.testing.assert_array_equal(e, a)
    np.testing.assert_array_equal(np.load(files[0]), a)
    # the environment variable turns the disk cache on
    files[0].unlink()
    _dfg_memory.clear()
    monkeypatch.setenv("SHPROBE_DISK_CACHE", "1")
    dfg_table(size=8, samples=256)
    assert files[0].is_file()
    _dfg_memory.clear()


def test_dfg_bad_arguments():
    with pytest.raises(InvalidArgumentError, match="size"):
        dfg_table(size=1)
    with pytest.raises(InvalidArgumentError, match="samples"):
        dfg_table(samples=0)
    with pytest.raises(InvalidArgumentError, match="model"):
        dfg_table(model="phong")


def _ggx_d(alpha, cos_h):
    a2 = alpha * alpha
    t = cos_h * cos_h * (a2 - 1) + 1
    return a2 / (np.pi * t * t)


@pytest.mark.parametrize("roughness", [0.2, 0.45, 0.8])
def test_lobe_factors_against_direction_space_quadrature(roughness):
    """Lambda_l = 2 pi integral K(theta) P_l(cos theta) sin(theta) dtheta with K = D(cos(theta/2)) / 4,
    integrated over the angle from r directly (not the sampling variable the library uses)."""
    alpha = roughness**2
    theta = np.linspace(0.0, np.pi, 400001)
    k = _ggx_d(alpha, np.cos(theta / 2)) / 4
    c = np.cos(theta)
    order = 6
    p = [np.ones_like(c), c]
    for l in range(2, order + 1):
        p.append(((2 * l - 1) * c * p[-1] - (l - 1) * p[-2]) / l)
    for model, weight in ((GlossyModel.SPLIT_SUM, 1.0), (GlossyModel.COSINE_PREFILTER, np.maximum(c, 0))):
        integrand = 2 * np.pi * k * weight * np.sin(theta) * np.stack(p)
        expected = np.trapezoid(integrand, theta, axis=1)
        got = lobe_zonal_f64([roughness], order, model=model)[0]
        np.testing.assert_allclose(got, expected, rtol=0, atol=2e-6)


def test_lobe_limits():
    lam = lobe_zonal_f64(np.linspace(0, 1, 11), 8)
    np.testing.assert_allclose(lam[:, 0], 1.0, atol=1e-12)  # the lobe integrates to one
    np.testing.assert_allclose(lam[0], 1.0, atol=1e-12)  # a mirror keeps every band
    np.testing.assert_allclose(lam[-1, 1:], 0.0, atol=1e-9)  # alpha = 1: D uniform, K = 1/(4 pi)
    assert np.all(np.diff(lam[:, 1:], axis=0) <= 1e-12)  # rougher blurs more
    table = lobe_table(3)
    assert table.shape == (256, 4) and not table.flags.writeable


@pytest.mark.parametrize("model", list(GlossyModel))
def test_constant_environment_prefilters_to_itself(device, model):
    """A constant radiance c: the normalised lobe returns c at every roughness; the cosine-weighted one
    c <r.l>_K (its band-0 factor)."""
    c = np.array([0.7, 1.3, 2.1])
    coeffs = np.zeros((9, 3))
    coeffs[0] = c * np.sqrt(4 * np.pi)
    rough = np.linspace(0, 1, 41)
    dirs = sh.fibonacci_sphere(41)
    got = prefilter(coeffs, dirs, rough, model=model, device=device)
    scale = lobe_zonal_f64(rough, 0, model=model)[:, :1]
    if model is GlossyModel.SPLIT_SUM:
        np.testing.assert_allclose(scale, 1.0, atol=1e-12)
        np.testing.assert_allclose(got, np.broadcast_to(c, got.shape), rtol=2e-6)
    else:  # between the table's rows its band-0 factor is interpolated linearly
        np.testing.assert_allclose(got, scale * c, rtol=1e-4)


def test_prefilter_equals_the_convolution_integral(device, rng):
    """For band-limited radiance, the SH prefilter is exactly the lobe integral: check against brute force."""
    order = 3
    coeffs = rng.normal(size=(16, 3))
    coeffs[0] += 6.0
    n_dirs = 400000
    ls = sh.fibonacci_sphere(n_dirs)
    radiance = sh.eval_basis_f64(ls, order) @ coeffs  # [M, 3]
    rs = sh.fibonacci_sphere(7) @ sh.rotation_from_quaternion([0.3, 0.1, -0.5, 0.8]).T
    rough = np.array([0.35, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0])
    expected = np.empty((7, 3))
    for k, (r, s) in enumerate(zip(rs, rough)):
        cos_rl = np.clip(ls @ r, -1, 1)
        kern = _ggx_d(s * s, np.sqrt((1 + cos_rl) / 2)) / 4
        expected[k] = (kern[:, None] * radiance).sum(axis=0) * (4 * np.pi / n_dirs)
    got = prefilter(coeffs, rs, rough, device=device)
    np.testing.assert_allclose(got, expected, rtol=0, atol=2e-3 * np.abs(expected).max())
    np.testing.assert_allclose(prefilter_f64(coeffs, rs, rough), expected, rtol=0, atol=2e-3 * np.abs(expected).max())
    # the tabulated kernel path agrees with the exact float64 factors far more tightly
    np.testing.assert_allclose(got, prefilter_f64(coeffs, rs, rough), rtol=0, atol=1e-4 * np.abs(expected).max())


def test_dfg_sample_count_is_sufficient():
    """Halving the kernel's samples changes the table by far less than the 1e-3 target."""
    full = dfg_table()
    half = dfg_table(samples=DFG_SAMPLES // 2)
    assert np.abs(full - half).max() < 2e-4


@pytest.mark.cuda
def test_dfg_cpu_and_cuda_agree():
    from conftest import _cuda_available

    if not _cuda_available():
        pytest.skip("no CUDA device")
    # float64 sampling: only the final float32 rounding (and FMA contraction far below it) differs
    for model in (GlossyModel.SPLIT_SUM, GlossyModel.COSINE_PREFILTER):
        np.testing.assert_allclose(dfg_table(model=model, device="cuda"), dfg_table(model=model, device="cpu"),
                                   rtol=1e-5, atol=1e-6)
