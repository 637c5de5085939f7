"""Sampling and microfacet math of shprobe.sampling: normalisation by quadrature, samplers by chi-square."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from shprobe import sampling as smp


def _hemisphere_grid(n_theta=400, n_phi=400):
    """Midpoint quadrature over the upper hemisphere: local directions [n_theta * n_phi, 3] and weights."""
    theta = (np.arange(n_theta) + 0.5) * (0.5 * np.pi / n_theta)
    phi = (np.arange(n_phi) + 0.5) * (2.0 * np.pi / n_phi)
    tt, pp = np.meshgrid(theta, phi, indexing="ij")
    d = np.stack([np.sin(tt) * np.cos(pp), np.sin(tt) * np.sin(pp), np.cos(tt)], axis=-1).reshape(-1, 3)
    w = (np.sin(tt) * (0.5 * np.pi / n_theta) * (2.0 * np.pi / n_phi)).reshape(-1)
    return d, w


def _chi_square_p(samples_local, pdf_fn, n_cos=8, n_phi=8, quad=24):
    """p-value of a chi-square test of local directions against a solid-angle pdf, on (cos theta, phi) bins."""
    n = samples_local.shape[0]
    cos_t = np.clip(samples_local[:, 2], 0.0, 1.0)
    phi = np.mod(np.arctan2(samples_local[:, 1], samples_local[:, 0]), 2.0 * np.pi)
    ci = np.minimum((cos_t * n_cos).astype(int), n_cos - 1)
    pi_ = np.minimum((phi / (2.0 * np.pi) * n_phi).astype(int), n_phi - 1)
    observed = np.bincount(ci * n_phi + pi_, minlength=n_cos * n_phi).astype(float)
    # Expected counts: the pdf integrated over each bin (solid angle = d(cos) d(phi)) by midpoint rule.
    expected = np.zeros(n_cos * n_phi)
    sub = (np.arange(quad) + 0.5) / quad
    for a in range(n_cos):
        c = (a + sub) / n_cos
        for b in range(n_phi):
            p = (b + sub) * (2.0 * np.pi / n_phi)
            cc, pp = np.meshgrid(c, p, indexing="ij")
            s = np.sqrt(1.0 - cc**2)
            d = np.stack([s * np.cos(pp), s * np.sin(pp), cc], axis=-1).reshape(-1, 3)
            expected[a * n_phi + b] = pdf_fn(d).mean() * (1.0 / n_cos) * (2.0 * np.pi / n_phi) * n
    keep = expected > 5.0
    assert keep.sum() >= 16, "too few populated bins for a meaningful test"
    # Fold sparse bins together so every term of the statistic is well behaved.
    obs = np.append(observed[keep], observed[~keep].sum())
    exp = np.append(expected[keep], expected[~keep].sum())
    if exp[-1] < 5.0:
        obs, exp = obs[:-1], exp[:-1]
    exp *= obs.sum() / exp.sum()
    chi2 = ((obs - exp) ** 2 / exp).sum()
    return stats.chi2.sf(chi2, df=len(obs) - 1)


def test_orthonormal_basis(rng):
    n = rng.normal(size=(1000, 3))
    n[:5] = [[0, 0, 1], [0, 0, -1], [1, 0, 0], [0, 1, 0], [0, -1e-9, -1]]
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    t, b = smp.orthonormal_basis(n)
    for u, v in [(t, b), (t, n), (b, n)]:
        np.testing.assert_allclose(np.einsum("ij,ij->i", u, v), 0.0, atol=1e-12)
    for u in (t, b):
        np.testing.assert_allclose(np.linalg.norm(u, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.cross(t, b), n, atol=1e-12)  # right-handed
    v = rng.normal(size=(1000, 3))
    np.testing.assert_allclose(smp.to_world(smp.to_local(v, t, b, n), t, b, n), v, atol=1e-12)


def test_cosine_hemisphere_pdf_and_histogram(rng):
    d, w = _hemisphere_grid()
    assert abs((smp.cosine_hemisphere_pdf(d[:, 2]) * w).sum() - 1.0) < 1e-4
    dirs, pdf = smp.sample_cosine_hemisphere(rng.random((200_000, 2)))
    np.testing.assert_allclose(np.linalg.norm(dirs, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(pdf, smp.cosine_hemisphere_pdf(dirs[:, 2]), rtol=1e-12)
    assert _chi_square_p(dirs, lambda x: smp.cosine_hemisphere_pdf(x[:, 2])) > 1e-3


def test_uniform_sphere_histogram(rng):
    dirs, pdf = smp.sample_uniform_sphere(rng.random((200_000, 2)))
    assert np.all(pdf == smp.UNIFORM_SPHERE_PDF)
    np.testing.assert_allclose(np.linalg.norm(dirs, axis=1), 1.0, atol=1e-12)
    # z is uniform in [-1, 1] and phi uniform: chi-square on a 10 x 10 grid of equal-probability cells.
    zi = np.minimum(((dirs[:, 2] + 1.0) * 5).astype(int), 9)
    phi = np.mod(np.arctan2(dirs[:, 1], dirs[:, 0]), 2 * np.pi)
    pi_ = np.minimum((phi / (2 * np.pi) * 10).astype(int), 9)
    counts = np.bincount(zi * 10 + pi_, minlength=100)
    assert stats.chisquare(counts).pvalue > 1e-3


@pytest.mark.parametrize("alpha", [0.05, 0.3, 1.0])
def test_ggx_d_normalised(alpha):
    d, w = _hemisphere_grid(2000, 8)
    # integral D(h) (n.h) dh = 1
    assert abs((smp.ggx_d(d[:, 2], alpha) * d[:, 2] * w).sum() - 1.0) < 2e-3


@pytest.mark.parametrize("alpha", [0.1, 0.5, 1.0])
@pytest.mark.parametrize("theta_o", [0.0, 0.7, 1.4])
def test_ggx_vndf_pdf_integrates_to_one(alpha, theta_o):
    wo = np.array([[np.sin(theta_o), 0.0, np.cos(theta_o)]])
    d, w = _hemisphere_grid(1500, 200)
    pdf = smp.ggx_vndf_pdf(np.repeat(wo, len(d), 0), d, alpha)
    assert abs((pdf * w).sum() - 1.0) < 3e-3
    # The same statement is Smith's visible-area identity: integral D max(0, wo.h) dh = cos(theta_o) / G1(wo).
    g1 = smp.smith_g1(np.array([wo[0, 2]]), alpha)[0]
    visible = (smp.ggx_d(d[:, 2], alpha) * np.maximum(0.0, d @ wo[0]) * w).sum()
    assert abs(visible * g1 / wo[0, 2] - 1.0) < 3e-3


@pytest.mark.parametrize("alpha,theta_o", [(0.2, 0.3), (0.6, 1.1), (1.0, 0.0)])
def test_ggx_vndf_histogram(rng, alpha, theta_o):
    n = 200_000
    wo = np.tile([np.sin(theta_o), 0.0, np.cos(theta_o)], (n, 1))
    h = smp.sample_ggx_vndf(wo, alpha, rng.random((n, 2)))
    np.testing.assert_allclose(np.linalg.norm(h, axis=1), 1.0, atol=1e-12)
    assert np.all(np.einsum("ij,ij->i", h, wo) >= -1e-12)  # only visible normals
    p = _chi_square_p(h, lambda x: smp.ggx_vndf_pdf(np.broadcast_to(wo[:1], x.shape), x, alpha))
    assert p > 1e-3


@pytest.mark.parametrize("alpha,theta_o", [(0.3, 0.5), (0.8, 1.2)])
def test_ggx_reflection_pdf_matches_samples(rng, alpha, theta_o):
    """The reflected-direction pdf (the 1/(4 wo.h) Jacobian) against sampled directions."""
    n = 200_000
    wo = np.tile([np.sin(theta_o), 0.0, np.cos(theta_o)], (n, 1))
    wi = smp.reflect(wo, smp.sample_ggx_vndf(wo, alpha, rng.random((n, 2))))
    up = wi[:, 2] > 0.0
    # Mass of the pdf over the upper hemisphere = fraction of samples reflected above the horizon.
    d, w = _hemisphere_grid(1500, 400)
    mass = (smp.ggx_reflection_pdf(np.broadcast_to(wo[:1], d.shape), d, alpha) * w).sum()
    frac = up.mean()
    assert abs(mass - frac) < 4.0 * np.sqrt(frac * (1 - frac) / n) + 2e-3
    p = _chi_square_p(wi[up], lambda x: smp.ggx_reflection_pdf(np.broadcast_to(wo[:1], x.shape), x, alpha) / mass)
    assert p > 1e-3


def test_ggx_brdf_reciprocity_and_energy(rng):
    n = 2000
    wo = rng.normal(size=(n, 3))
    wi = rng.normal(size=(n, 3))
    wo[:, 2] = np.abs(wo[:, 2])
    wi[:, 2] = np.abs(wi[:, 2])
    wo /= np.linalg.norm(wo, axis=1, keepdims=True)
    wi /= np.linalg.norm(wi, axis=1, keepdims=True)
    f0 = np.array([0.04, 0.5, 1.0])
    f_oi = smp.ggx_brdf_cos(wo, wi, 0.4, f0) / wi[:, 2:3]
    f_io = smp.ggx_brdf_cos(wi, wo, 0.4, f0) / wo[:, 2:3]
    np.testing.assert_allclose(f_oi, f_io, rtol=1e-10)
    # Directional albedo (f0 = 1) by quadrature against the visible-normal estimator's mean weight,
    # which must agree if the BRDF, the sampler and its pdf are consistent; single scattering
    # loses energy as alpha grows, and never gains it.
    d, w = _hemisphere_grid(800, 400)
    previous = 1.0
    for alpha in (0.1, 0.5, 1.0):
        v = np.array([np.sin(1.0), 0.0, np.cos(1.0)])
        albedo = (smp.ggx_brdf_cos(np.broadcast_to(v, d.shape), d, alpha, np.ones(3))[:, 0] * w).sum()
        m = 100_000
        vo = np.tile(v, (m, 1))
        wi = smp.reflect(vo, smp.sample_ggx_vndf(vo, alpha, rng.random((m, 2))))
        pdf = smp.ggx_reflection_pdf(vo, wi, alpha)
        weight = np.where(pdf > 0, smp.ggx_brdf_cos(vo, wi, alpha, np.ones(3))[:, 0] / np.where(pdf > 0, pdf, 1), 0)
        assert abs(weight.mean() - albedo) < 4.0 * weight.std() / np.sqrt(m) + 2e-3
        assert albedo < previous <= 1.0
        previous = albedo


def test_power_heuristic():
    a = np.array([0.0, 1.0, 2.0, 0.0, 1e4])
    b = np.array([0.0, 1.0, 1.0, 3.0, 0.3])
    w = smp.power_heuristic(a, b) + smp.power_heuristic(b, a)
    np.testing.assert_allclose(w[1:], 1.0)
    assert w[0] == 0.0
    assert smp.power_heuristic(a, b)[2] == pytest.approx(0.8)


# --------------------------------------------------------------------------- points in a scene


def test_sample_points_in_the_cornell_box():
    import shprobe
    from shprobe.points import SamplePoints, query_points as validate_points

    scene = shprobe.scenes.load("cornell_box")
    pts = shprobe.sample_points(scene, 120, seed=4, free_fraction=0.25)
    assert isinstance(pts, SamplePoints) and len(pts) == pts.count == 120
    assert pts.points.shape == (120, 3) and pts.normals.shape == (120, 3) and pts.on_surface.dtype == bool
    np.testing.assert_allclose(np.linalg.norm(pts.normals, axis=1), 1.0, rtol=1e-12)
    assert int(pts.on_surface.sum()) == 90  # round(0.25 * 120) in free space
    lo, hi = scene.bounds
    assert np.all(pts.points >= lo - 1e-3) and np.all(pts.points <= hi + 1e-3)
    diag = float(np.linalg.norm(hi - lo))
    # free points keep clear of surfaces; surface points sit the offset off theirs
    assert np.all(pts.surface_distance[~pts.on_surface] > 1e-3 * diag)
    np.testing.assert_allclose(pts.surface_distance[pts.on_surface], 1e-3 * diag)
    # the points validate measures at, by name too, and seeded
    q = validate_points(scene, 120, seed=4, free_fraction=0.25)
    np.testing.assert_array_equal(pts.points, q.points)
    np.testing.assert_array_equal(shprobe.sample_points("cornell_box", 120, seed=4).normals, pts.normals)
    assert not np.array_equal(shprobe.sample_points(scene, 120, seed=5).points, pts.points)


def test_sample_points_keep_clear_of_the_probes():
    import shprobe

    scene = shprobe.scenes.load("cornell_box")
    grid = shprobe.ProbeGrid.fit(scene, spacing=0.14)
    from _query_volumes import synthetic_volume

    vol = synthetic_volume(grid, np.zeros((grid.probe_count, 9, 3)))
    clearance = 0.3 * float(np.min(grid.spacing))

    def nearest_probe(points):
        return np.linalg.norm(points[:, None, :] - vol.positions()[None, :, :], axis=2).min(axis=1)

    assert nearest_probe(shprobe.sample_points(scene, 200, seed=1).points).min() < clearance  # without the volume
    pts = shprobe.sample_points(scene, 200, seed=1, volume=vol, probe_clearance=0.3)
    assert nearest_probe(pts.points).min() >= clearance * (1 - 1e-9)


@pytest.mark.parametrize("kwargs, argument", [
    ({"count": 0}, "count"), ({"count": 2.5}, "count"), ({"seed": -1}, "seed"),
    ({"free_fraction": 1.5}, "free_fraction"),
    ({"free_fraction": float("nan")}, "free_fraction"), ({"surface_offset": -0.1}, "surface_offset"),
    ({"volume": "v.npz"}, "volume"), ({"scene": 3}, "scene"),
])
def test_sample_points_refuses_bad_arguments(kwargs, argument):
    import shprobe
    from shprobe.errors import InvalidArgumentError

    args = {"scene": "cornell_box", "count": 10, **kwargs}
    scene, count = args.pop("scene"), args.pop("count")
    with pytest.raises(InvalidArgumentError) as info:
        shprobe.sample_points(scene, count, **args)
    assert info.value.argument == argument
