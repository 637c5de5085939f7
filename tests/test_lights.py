"""Light sampling: the numpy samplers against their pdfs (chi-square), and the Warp samplers against numpy."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp
from scipy import stats

from shprobe import conventions as cv
from shprobe._arrays import resolve_device
from shprobe.envmap import procedural_sky
from shprobe.kernels import scene as ks
from shprobe.scene import EnvironmentLight, Material, Scene, Sun

SIGNIFICANCE = 0.01


def chi2_pvalue(observed: np.ndarray, expected: np.ndarray) -> float:
    """Pearson chi-square p-value with cells of expected count < 5 pooled into one (as Mitsuba's ChiSquareTest)."""
    observed = np.asarray(observed, dtype=np.float64).ravel()
    expected = np.asarray(expected, dtype=np.float64).ravel()
    small = expected < 5.0
    obs = list(observed[~small])
    exp = list(expected[~small])
    if small.any():
        obs.append(observed[small].sum())
        exp.append(expected[small].sum())
    obs, exp = np.asarray(obs), np.asarray(exp)
    keep = exp > 0
    assert observed[expected == 0].sum() == 0, "samples landed where the pdf is zero"
    stat = float(((obs[keep] - exp[keep]) ** 2 / exp[keep]).sum())
    return float(stats.chi2.sf(stat, keep.sum() - 1))


def sidak(alpha: float, tests: int) -> float:
    return 1.0 - (1.0 - alpha) ** (1.0 / tests)


def hot_sky(rotation: float = 0.0) -> EnvironmentLight:
    img = procedural_sky(16, 32).astype(np.float32)
    img[5, 20] = 40.0  # one hot texel
    img[12:, :4] = 0.0  # a black patch: zero probability except where bilinear bleeds
    return EnvironmentLight(img, intensity=1.5, rotation=rotation, name="test sky")


def env_subcell_histogram(env: EnvironmentLight, dirs: np.ndarray) -> np.ndarray:
    """Counts in each texel split 2 x 2 (halves of phi and of cos(theta)): ``[H, W, 2, 2]``."""
    d = env._to_map(dirs)
    u, v = cv.direction_to_latlong(d)
    h, w = env.height, env.width
    i = np.clip((u * w).astype(int), 0, w - 1)
    j = np.clip((v * h).astype(int), 0, h - 1)
    fu = np.clip(u * w - i, 0, 1)
    c0, c1 = env.cos_edges[j], env.cos_edges[j + 1]
    fc = (c0 - d[:, 1]) / (c0 - c1)
    a = (fu >= 0.5).astype(int)
    b = (fc >= 0.5).astype(int)
    hist = np.zeros((h, w, 2, 2))
    np.add.at(hist, (j, i, a, b), 1)
    return hist


@pytest.mark.parametrize("rotation", [0.0, 0.7])
def test_env_sampling_chi_square(rotation):
    env = hot_sky(rotation)
    rng = np.random.default_rng(1 if rotation == 0.0 else 11)
    n = 400_000
    dirs, pdf = env.sample(rng.random((n, 2)))
    np.testing.assert_allclose(np.linalg.norm(dirs, axis=1), 1.0, atol=1e-12)
    observed = env_subcell_histogram(env, dirs)
    solid = cv.latlong_texel_solid_angles(env.height, env.width)
    prob = env.pdf_table * solid[:, None]  # texel probabilities
    expected = np.repeat(np.repeat(prob[:, :, None, None], 2, axis=2), 2, axis=3) * n / 4
    assert chi2_pvalue(observed, expected) > sidak(SIGNIFICANCE, 2)


def test_env_pdf_integrates_to_one_and_matches_samples():
    env = hot_sky(0.3)
    solid = cv.latlong_texel_solid_angles(env.height, env.width)
    assert (env.pdf_table * solid[:, None]).sum() == pytest.approx(1.0, abs=1e-12)
    # Monte Carlo over the sphere: E[4 pi pdf(d)] = 1 for uniform d
    rng = np.random.default_rng(2)
    d = rng.normal(size=(200_000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    x = 4 * np.pi * env.pdf(d)
    assert abs(x.mean() - 1.0) < 4 * x.std(ddof=1) / np.sqrt(len(x))
    # the pdf a sample reports is the pdf of its direction
    dirs, pdf = env.sample(rng.random((50_000, 2)))
    same = np.isclose(env.pdf(dirs), pdf, rtol=1e-12)
    assert same.mean() > 0.999  # the rest lie on texel edges, within rounding of the neighbour
    # every texel the bilinear lookup lights can be sampled
    assert np.all(env.pdf(d)[env.radiance(d).max(axis=1) > 0] > 0)


def test_env_black_map_falls_back_to_uniform():
    env = EnvironmentLight(np.zeros((4, 8, 3), np.float32))
    np.testing.assert_allclose(env.pdf_table, 1 / (4 * np.pi), rtol=1e-12)


def test_env_radiance_bilinear_and_rotation():
    env = hot_sky(0.0)
    centres = cv.latlong_texel_directions(env.height, env.width).reshape(-1, 3)
    np.testing.assert_allclose(env.radiance(centres), env.image.reshape(-1, 3) * 1.5, rtol=1e-6, atol=1e-7)
    # halfway between two texel centres in a row: their mean
    u = (np.arange(env.width) + 1.0) / env.width
    v = np.full(env.width, (7 + 0.5) / env.height)
    mid = cv.latlong_to_direction(u, v)
    expected = 0.5 * (env.image[7] + np.roll(env.image[7], -1, axis=0)) * 1.5
    np.testing.assert_allclose(env.radiance(mid), expected, rtol=1e-6, atol=1e-7)
    # a rotated map seen along R_y(a) d is the unrotated map along d
    turned = hot_sky(0.9)
    rng = np.random.default_rng(3)
    d = rng.normal(size=(1000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    np.testing.assert_allclose(turned.radiance(d @ cv.rotation_y(0.9).T), env.radiance(d), rtol=1e-9, atol=1e-9)


def test_sun_cone_sampling_uniform():
    sun = Sun((0.3, 0.8, -0.5), (5.0, 4.0, 3.0), angular_diameter=np.deg2rad(10.0))
    rng = np.random.default_rng(4)
    n = 100_000
    d, pdf = sun.sample(rng.random((n, 2)))
    c = d @ np.asarray(sun.direction)
    assert np.all(c >= sun.cos_half_angle - 1e-12)
    assert np.all(sun.in_cone(d[c >= sun.cos_half_angle]))
    np.testing.assert_allclose(pdf, 1.0 / sun.solid_angle)
    # uniform in solid angle <=> uniform in cos(theta) and in phi about the axis
    bins = 20
    t, b, nrm = sun.frame
    phi = np.mod(np.arctan2(d @ b, d @ t), 2 * np.pi)
    hc, _ = np.histogram(c, bins=np.linspace(sun.cos_half_angle, 1.0, bins + 1))
    hp, _ = np.histogram(phi, bins=np.linspace(0, 2 * np.pi, bins + 1))
    alpha = sidak(SIGNIFICANCE, 2)
    assert chi2_pvalue(hc, np.full(bins, n / bins)) > alpha
    assert chi2_pvalue(hp, np.full(bins, n / bins)) > alpha
    # irradiance of the disc seen face on: E = L pi sin^2(half)
    np.testing.assert_allclose(sun.radiance * np.pi * np.sin(0.5 * sun.angular_diameter) ** 2, sun.irradiance)


def emitter_scene() -> Scene:
    pos = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 0, 0], [3, 0, 0], [2, 2, 0], [0, 0, 1], [0.2, 0, 1], [0, 0.1, 1]],
                   np.float32)
    idx = np.array([[0, 1, 2], [3, 4, 5], [6, 7, 8], [0, 2, 6]])
    mats = [Material(emission=(1.0, 2.0, 3.0)), Material(emission=(10.0, 0.0, 0.0)), Material()]
    return Scene(pos, idx, [0, 1, 0, 2], mats)


def test_emitter_sampling_matches_pdf():
    scene = emitter_scene()
    em = scene.emitters
    assert list(em.triangles) == [0, 1, 2]
    rng = np.random.default_rng(5)
    n = 200_000
    pts, nrm, tri, pdf_area = em.sample(rng.random((n, 3)))
    # selection proportional to area x luminance
    weight = em.area * cv.luminance(em.radiance)
    counts = np.bincount(np.searchsorted(em.triangles, tri), minlength=len(em))
    assert chi2_pvalue(counts, n * weight / weight.sum()) > sidak(SIGNIFICANCE, 2)
    # the area pdf is selection probability over area, and what pdf_area reports
    np.testing.assert_allclose(pdf_area, (weight / weight.sum() / em.area)[np.searchsorted(em.triangles, tri)])
    np.testing.assert_allclose(em.pdf_area(tri), pdf_area)
    assert em.pdf_area(np.array([3]))[0] == 0.0
    # points are uniform on their triangle: the barycentric coordinate of corner 0 has density 2 (1 - b0)
    sel = tri == 1
    c = em.corners[1]
    e1, e2 = c[1] - c[0], c[2] - c[0]
    q = pts[sel] - c[0]
    gram = np.array([[e1 @ e1, e1 @ e2], [e1 @ e2, e2 @ e2]])
    b12 = np.linalg.solve(gram, np.stack([q @ e1, q @ e2]))
    b0 = 1.0 - b12.sum(axis=0)
    assert np.all(b12 > -1e-9) and np.all(b0 > -1e-9)
    edges = np.linspace(0, 1, 11)
    expected = sel.sum() * ((1 - edges[:-1]) ** 2 - (1 - edges[1:]) ** 2)
    hist, _ = np.histogram(b0, bins=edges)
    assert chi2_pvalue(hist, expected) > sidak(SIGNIFICANCE, 2)
    np.testing.assert_allclose(np.abs(nrm[sel] @ np.array([0, 0, 1.0])), 1.0)


@wp.kernel
def _sample_kernel(
    scene: ks.SceneData,
    u: wp.array2d(dtype=float),
    dirs: wp.array2d(dtype=wp.vec3),
    pdfs: wp.array2d(dtype=float),
    env_rad: wp.array(dtype=wp.vec3),
    env_pdf_at: wp.array(dtype=float),
    points: wp.array(dtype=wp.vec3),
    normals: wp.array(dtype=wp.vec3),
    tris: wp.array(dtype=int),
    tri_pdf: wp.array(dtype=float),
    in_cone: wp.array(dtype=int),
):
    t = wp.tid()
    e = ks.env_sample(scene, u[t, 0], u[t, 1])
    dirs[t, 0] = e.direction
    pdfs[t, 0] = e.pdf
    env_rad[t] = ks.env_radiance(scene, e.direction)
    env_pdf_at[t] = ks.env_pdf(scene, e.direction)
    s = ks.sun_sample(scene, u[t, 0], u[t, 1])
    dirs[t, 1] = s.direction
    pdfs[t, 1] = s.pdf
    in_cone[t] = wp.where(ks.in_sun_cone(scene, s.direction), 1, 0)
    m = ks.emitter_sample(scene, u[t, 0], u[t, 1], u[t, 2])
    points[t] = m.point
    normals[t] = m.normal
    tris[t] = m.triangle
    pdfs[t, 2] = m.pdf_area
    tri_pdf[t] = ks.emitter_pdf_area(scene, m.triangle)


def test_warp_samplers_agree_with_numpy(device):
    base = emitter_scene()
    env = hot_sky(0.4)
    sun = Sun((-0.2, 0.9, 0.3), (3.0, 3.0, 3.0), angular_diameter=np.deg2rad(2.0))
    scene = Scene(base.positions, base.indices, base.material_ids, base.materials, environment=env, sun=sun)
    ws = scene.to_warp(device)
    dev = resolve_device(device)
    n = 20_000
    u = np.random.default_rng(6).random((n, 3)).astype(np.float32)
    outs = [
        wp.zeros((n, 3), dtype=wp.vec3, device=dev), wp.zeros((n, 3), dtype=float, device=dev),
        wp.zeros(n, dtype=wp.vec3, device=dev), wp.zeros(n, dtype=float, device=dev),
        wp.zeros(n, dtype=wp.vec3, device=dev), wp.zeros(n, dtype=wp.vec3, device=dev),
        wp.zeros(n, dtype=int, device=dev), wp.zeros(n, dtype=float, device=dev), wp.zeros(n, dtype=int, device=dev),
    ]
    wp.launch(_sample_kernel, dim=n, inputs=[ws.data, wp.array(u, dtype=float, device=dev)], outputs=outs, device=dev)
    dirs, pdfs, env_rad, env_pdf_at, points, normals, tris, tri_pdf, in_cone = [o.numpy() for o in outs]
    u64 = u.astype(np.float64)

    # environment: the same texel unless u lies within float32 rounding of a CDF edge
    d_np, p_np = env.sample(u64[:, :2])
    near_edge = np.min(np.abs(env.marginal_cdf[None, :] - u64[:, :1]), axis=1) < 1e-6
    for row in range(env.height):
        sel = (np.abs(env.marginal_cdf[row] - u64[:, 0]) < 1e-5) | (np.abs(env.marginal_cdf[row + 1] - u64[:, 0]) < 1e-5)
        near_edge |= sel & (np.min(np.abs(env.conditional_cdf[row][None, :] - u64[:, 1:2]), axis=1) < 1e-6)
    cond_edge = np.array([np.min(np.abs(env.conditional_cdf[r] - x)) < 1e-6 for r, x in
                          zip(np.clip(np.searchsorted(env.marginal_cdf, u64[:, 0], side="right") - 1, 0, env.height - 1),
                              u64[:, 1])])
    ok = ~(near_edge | cond_edge)
    assert ok.mean() > 0.99
    np.testing.assert_allclose(dirs[ok, 0], d_np[ok], atol=2e-5)
    np.testing.assert_allclose(pdfs[ok, 0], p_np[ok], rtol=2e-6)
    # float32 lat-long coordinates are off by ~1e-5 texel at most, so the bilinear values by that times the
    # largest jump between neighbouring texels
    img = env.image.astype(np.float64) * env.intensity
    jump = max(np.abs(np.diff(img, axis=0)).max(), np.abs(img - np.roll(img, 1, axis=1)).max())
    np.testing.assert_allclose(env_rad, env.radiance(dirs[:, 0].astype(np.float64)), rtol=1e-5, atol=1e-5 * jump)
    np.testing.assert_allclose(env_pdf_at[ok], env.pdf(dirs[ok, 0].astype(np.float64)), rtol=2e-6)

    # sun
    s_np, sp_np = sun.sample(u64[:, :2])
    np.testing.assert_allclose(dirs[:, 1], s_np, atol=2e-6)
    np.testing.assert_allclose(pdfs[:, 1], sp_np, rtol=2e-6)
    assert np.all(in_cone[s_np @ np.asarray(sun.direction) >= sun.cos_half_angle + 1e-6] == 1)

    # emitters
    pts_np, nrm_np, tri_np, pa_np = scene.emitters.sample(u64)
    edge = np.min(np.abs(scene.emitters.cdf[None, :] - u64[:, :1]), axis=1) < 1e-6
    assert np.array_equal(tris[~edge], tri_np[~edge])
    np.testing.assert_allclose(points[~edge], pts_np[~edge], atol=2e-6)
    np.testing.assert_allclose(normals[~edge], nrm_np[~edge], atol=2e-6)
    np.testing.assert_allclose(pdfs[~edge, 2], pa_np[~edge], rtol=2e-6)
    np.testing.assert_allclose(tri_pdf, scene.emitters.pdf_area(tris), rtol=2e-6)


@wp.kernel
def _absent_kernel(scene: ks.SceneData, out: wp.array(dtype=float)):
    d = wp.vec3(0.0, 1.0, 0.0)
    out[0] = ks.env_sample(scene, 0.3, 0.6).pdf + ks.env_pdf(scene, d) + wp.length(ks.env_radiance(scene, d))
    out[1] = ks.sun_sample(scene, 0.3, 0.6).pdf + ks.sun_pdf(scene, d) + wp.length(ks.sun_radiance(scene, d))
    m = ks.emitter_sample(scene, 0.3, 0.6, 0.2)
    out[2] = m.pdf_area + float(m.triangle + 1) + ks.emitter_pdf_area(scene, 0)


def test_absent_lights_are_zero(device):
    scene = Scene(np.eye(3, dtype=np.float32), [[0, 1, 2]], [0], [Material()])
    ws = scene.to_warp(device)
    out = wp.zeros(3, dtype=float, device=resolve_device(device))
    wp.launch(_absent_kernel, dim=1, inputs=[ws.data], outputs=[out], device=out.device)
    np.testing.assert_array_equal(out.numpy(), 0.0)


UNIFORM_SPHERE_PDF = 1.0 / (4.0 * np.pi)
COSINE_PDF_OVER_COS = 1.0 / np.pi


@wp.kernel
def _estimate_kernel(
    scene: ks.SceneData,
    u: wp.array(dtype=wp.vec2),
    normal: wp.vec3,
    f_scale: wp.vec3,
    sampled: wp.array2d(dtype=wp.vec3),
    pdfs: wp.array2d(dtype=float),
    values: wp.array2d(dtype=wp.vec3),
):
    t = wp.tid()
    p = wp.vec3(0.0, 0.0, 0.0)
    e = ks.env_sample(scene, u[t][0], u[t][1])
    sampled[t, 0] = e.direction
    sampled[t, 1] = ks.env_radiance(scene, e.direction)
    pdfs[t, 0] = e.pdf
    pdfs[t, 1] = ks.env_pdf(scene, e.direction)
    at_surface = ks.sample_distant_light(scene, ks.LIGHT_ENVIRONMENT, p, normal, True, f_scale, COSINE_PDF_OVER_COS,
                                         u[t], False)
    at_probe = ks.sample_distant_light(scene, ks.LIGHT_ENVIRONMENT, p, wp.vec3(0.0), False, wp.vec3(1.0),
                                       UNIFORM_SPHERE_PDF, u[t], False)
    values[t, 0] = at_surface.value
    values[t, 1] = at_probe.value
    values[t, 2] = ks.add_escaped_light(scene, wp.vec3(0.0), wp.vec3(1.0), e.direction, UNIFORM_SPHERE_PDF)


def test_distant_light_estimates_weigh_by_the_power_heuristic(device):
    """A light sample seen from a surface (cosine-sampling density) and from a probe (uniform density), and the
    light an escaping ray finds, are ``f L cos w / pdf`` with the power heuristic's ``w``."""
    scene = Scene(np.eye(3, dtype=np.float32), [[0, 1, 2]], [0], [Material()], environment=hot_sky(0.4))
    ws = scene.to_warp(device)
    dev = resolve_device(device)
    n = 4096
    u = np.random.default_rng(11).random((n, 2)).astype(np.float32)
    normal, f_scale = np.array([0.0, 0.6, 0.8]), np.array([0.2, 0.5, 0.9])
    outs = [wp.zeros((n, 2), dtype=wp.vec3, device=dev), wp.zeros((n, 2), dtype=float, device=dev),
            wp.zeros((n, 3), dtype=wp.vec3, device=dev)]
    wp.launch(_estimate_kernel, dim=n, inputs=[ws.data, wp.array(u, dtype=wp.vec2, device=dev), wp.vec3(*normal),
                                               wp.vec3(*f_scale)], outputs=outs, device=dev)
    sampled, pdfs, values = [o.numpy().astype(np.float64) for o in outs]
    d, radiance, pdf, pdf_at = sampled[:, 0], sampled[:, 1], pdfs[:, 0], pdfs[:, 1]

    def power(a, b):
        return a * a / (a * a + b * b)

    cos = d @ normal
    lit = cos > 0.0
    surface = np.where(lit[:, None], f_scale * radiance * (cos * power(pdf, cos / np.pi) / pdf)[:, None], 0.0)
    np.testing.assert_allclose(values[:, 0], surface, rtol=2e-5, atol=1e-7)
    np.testing.assert_allclose(values[:, 1], radiance * (power(pdf, UNIFORM_SPHERE_PDF) / pdf)[:, None], rtol=2e-5)
    np.testing.assert_allclose(values[:, 2], radiance * power(UNIFORM_SPHERE_PDF, pdf_at)[:, None], rtol=2e-5)
    assert lit.any() and (~lit).any() and np.all(values[~lit, 0] == 0.0)
