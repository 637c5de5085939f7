"""The Embree reference path tracer against closed forms, with z-scores from its own standard errors."""

from __future__ import annotations

import importlib

import numpy as np
import pytest
from scipy import special

from shprobe import InvalidArgumentError, reference
from shprobe.scene import EnvironmentLight, Material, Scene, Sun

#: |z| bound per compared number: with a few hundred comparisons per test, 4.5 sigma keeps the
#: family-wise false-alarm rate of an exact estimator below 0.2% (Bonferroni).
Z = 4.5


def assert_z(estimate: reference.Estimate, expected, bound: float = Z):
    """Every element within ``bound`` standard errors; zero-variance elements (exact estimators) to rounding."""
    expected = np.broadcast_to(np.asarray(expected, dtype=np.float64), estimate.mean.shape)
    assert np.all(np.isfinite(estimate.stderr))
    rounding = 1e-12 * max(1.0, float(np.abs(expected).max()))
    z = np.abs(estimate.mean - expected) / (estimate.stderr + rounding)
    assert z.max() < bound, f"max |z| = {z.max():.2f}: mean {estimate.mean.ravel()[:6]} expected {expected.ravel()[:6]}"
    assert np.mean(estimate.stderr > rounding) > 0.5, "mostly zero standard errors: not a statistical test"


def assert_same(a: reference.Estimate, b: reference.Estimate, bound: float = Z):
    z = np.abs(a.mean - b.mean) / np.sqrt(a.stderr**2 + b.stderr**2)
    assert z.max() < bound, f"max |z| = {z.max():.2f}"


def builtin(name: str):
    """A built-in scene of shprobe.scenes, or None where that module or scene does not exist."""
    try:
        scenes = importlib.import_module("shprobe.scenes")
        return scenes.load(name)
    except (ImportError, AttributeError, KeyError):
        return None


def make_scene(parts, materials, **lights) -> Scene:
    """A Scene of quads ``parts = [(corners [4, 3], material index), ...]``."""
    pos, idx, mids = [], [], []
    for corners, m in parts:
        base = 4 * len(pos)
        pos.append(np.asarray(corners, dtype=np.float64))
        idx.append(np.array([[0, 1, 2], [0, 2, 3]]) + base)
        mids += [m, m]
    return Scene(np.concatenate(pos), np.concatenate(idx), np.array(mids), materials, **lights)


def empty_scene(**lights) -> Scene:
    """A Scene without triangles (Scene itself insists on one, so drop it after construction)."""
    s = Scene(np.eye(3), np.array([[0, 1, 2]]), np.array([0]), [Material()], **lights)
    s.indices = s.indices[:0]
    s.material_ids = s.material_ids[:0]
    assert s.triangle_count == 0
    return s


def constant_sky(radiance, h=8, w=16) -> EnvironmentLight:
    return EnvironmentLight(image=np.broadcast_to(np.asarray(radiance, np.float32), (h, w, 3)).copy())


def unit_rows(rng, n):
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def polygon_irradiance(radiance, x, n, vertices) -> np.ndarray:
    """Lambert's formula: irradiance at ``x`` facing ``n`` from a uniform polygon wholly above the horizon.

    ``E = L / 2 |sum_i theta_i (n . gamma_i)|``, ``theta_i`` the angle subtended by edge i and
    ``gamma_i`` the unit normal of the plane through ``x`` and that edge (float64).
    """
    r = np.asarray(vertices, np.float64) - x
    r /= np.linalg.norm(r, axis=1, keepdims=True)
    total = 0.0
    for i in range(len(r)):
        a, b = r[i], r[(i + 1) % len(r)]
        g = np.cross(a, b)
        total += np.arccos(np.clip(a @ b, -1.0, 1.0)) * (n @ (g / np.linalg.norm(g)))
    return np.asarray(radiance, np.float64) * 0.5 * abs(total)


# ---------------------------------------------------------------------------------------


def closed_box(albedo, emission) -> Scene:
    s = 1.0
    c = np.array([[x, y, z] for x in (-s, s) for y in (-s, s) for z in (-s, s)], dtype=np.float64)
    faces = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    parts = [(c[list(f)], 0) for f in faces]
    return make_scene(parts, [Material(base_color=albedo, emission=emission)])


def test_furnace_radiance(rng):
    scene = builtin("furnace")
    if scene is None:
        scene = closed_box((0.5, 0.6, 0.7), (1.0, 2.0, 0.5))
    albedo = scene.materials[scene.material_ids[0]].diffuse_albedo
    emission = np.asarray(scene.materials[scene.material_ids[0]].emission)
    assert all(np.allclose(scene.materials[m].diffuse_albedo, albedo) for m in np.unique(scene.material_ids))
    lo, hi = scene.bounds
    centre, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    origins = centre + rng.uniform(-0.8, 0.8, (12, 3)) * half
    est = reference.radiance(scene, origins, unit_rows(rng, 12), spp=256, seed=3)
    assert_z(est, emission / (1.0 - albedo))
    # Irradiance in the furnace is pi times that, for any normal.
    est = reference.irradiance(scene, origins[:6], unit_rows(rng, 6), spp=256, seed=4)
    assert_z(est, np.pi * emission / (1.0 - albedo))


def test_no_geometry_constant_sky(rng):
    sky = np.array([0.5, 1.0, 2.0])
    scene = empty_scene(environment=constant_sky(sky))
    points = rng.normal(size=(10, 3))
    normals = unit_rows(rng, 10)
    for strategy in ("mis", "light", "bsdf"):
        est = reference.irradiance(scene, points, normals, spp=128, seed=1, paths=reference.PathOptions(strategy=strategy))
        if strategy == "bsdf":  # every cosine-weighted sample gives exactly pi L
            np.testing.assert_allclose(est.mean, np.pi * np.broadcast_to(sky, (10, 3)), rtol=1e-12)
            np.testing.assert_allclose(est.stderr, 0.0, atol=1e-12)
        else:
            assert_z(est, np.pi * sky)
    rad = reference.radiance(scene, points, normals, spp=4)
    np.testing.assert_allclose(rad.mean, np.broadcast_to(sky, (10, 3)), rtol=1e-6)


def light_quad_scene(emission=(2.0, 3.0, 4.0)) -> tuple[Scene, np.ndarray]:
    corners = np.array([[-0.5, 1.0, -0.5], [0.5, 1.0, -0.5], [0.5, 1.0, 0.5], [-0.5, 1.0, 0.5]])
    scene = make_scene([(corners, 0)], [Material(base_color=(0.0, 0.0, 0.0), emission=emission)])
    return scene, corners


def test_emissive_quad_matches_polygon_formula(rng):
    scene, corners = light_quad_scene()
    points = np.array([[0.0, 0.0, 0.0], [0.3, 0.2, -0.4], [-1.0, 0.5, 0.8], [0.1, 0.9, 0.1], [0.2, 1.6, -0.1]])
    normals = np.array([[0, 1, 0], [0.2, 1, 0.1], [0.6, 1, -0.3], [0, 1, 0], [0.1, -1, 0]], dtype=np.float64)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    for x, n in zip(points, normals):  # Lambert's formula needs the whole quad above the horizon
        assert np.all((corners - x) @ n > 0)
    expected = np.array([polygon_irradiance(scene.materials[0].emission, x, n, corners) for x, n in zip(points, normals)])
    est = reference.irradiance(scene, points, normals, spp=2048, seed=7)
    assert_z(est, expected)
    assert np.all(est.stderr < 0.02 * expected)  # the estimate is tight enough to mean something


def test_standard_error_is_calibrated():
    """Across independent seeds, (mean - exact) / stderr has unit variance: the error bars are honest."""
    from scipy import stats

    scene, corners = light_quad_scene()
    x = np.array([[0.2, 0.3, -0.1], [-0.6, 0.0, 0.4]])
    n = np.array([[0.0, 1.0, 0.0], [0.3, 1.0, 0.0]])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    exact = np.array([polygon_irradiance(scene.materials[0].emission, xi, ni, corners) for xi, ni in zip(x, n)])
    z = np.array([reference.irradiance(scene, x, n, spp=256, seed=s).zscore(exact)[:, 1] for s in range(60)])
    chi2 = float((z**2).sum())
    df = z.size
    assert stats.chi2.sf(chi2, df) > 1e-3 and stats.chi2.cdf(chi2, df) > 1e-3, f"sum z^2 = {chi2:.1f} for {df} samples"


def test_sun_with_occluder():
    sun = Sun(direction=(0.3, 1.0, 0.2), irradiance=(3.0, 2.0, 1.0))
    d = np.asarray(sun.direction)
    # A black occluder over x < 0 at height 1: points at x = -1 are in its shadow, x = +1 are lit.
    occluder = np.array([[-3.0, 1.0, -3.0], [0.0, 1.0, -3.0], [0.0, 1.0, 3.0], [-3.0, 1.0, 3.0]])
    scene = make_scene([(occluder, 0)], [Material(base_color=(0.0, 0.0, 0.0))], sun=sun)
    normals = np.array([[0, 1, 0], [0.5, 1, 0], [-0.4, 0.6, 0.3], [0.2, 0.1, 0.1]], dtype=np.float64)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    half = 0.5 * sun.angular_diameter
    assert np.all(normals @ d > np.sin(half))  # the whole disc above every horizon
    lit = np.array([[1.0, 0.0, 0.0]] * 4)
    shade = np.array([[-1.0, 0.0, 0.0]] * 4)
    est = reference.irradiance(scene, np.concatenate([lit, shade]), np.concatenate([normals, normals]), spp=64, seed=2)
    # Exact cone value: a uniform disc of radiance L and half-angle a gives L pi sin^2(a) (n . d).
    exact = np.outer(normals @ d, sun.radiance * np.pi * np.sin(half) ** 2)
    np.testing.assert_allclose(exact, np.outer(normals @ d, sun.irradiance), rtol=1e-12)
    assert_z(reference.Estimate(est.mean[:4], est.stderr[:4], est.spp), exact)
    np.testing.assert_array_equal(est.mean[4:], 0.0)


def mixed_scene() -> Scene:
    """A diffuse floor under an emissive quad, a wide sun and an uneven sky."""
    floor = np.array([[-3.0, 0.0, 3.0], [3.0, 0.0, 3.0], [3.0, 0.0, -3.0], [-3.0, 0.0, -3.0]])
    light = np.array([[-0.4, 1.5, -0.4], [-0.4, 1.5, 0.4], [0.4, 1.5, 0.4], [0.4, 1.5, -0.4]])
    wall = np.array([[1.0, 0.0, -1.0], [1.0, 0.0, 1.0], [1.0, 1.2, 1.0], [1.0, 1.2, -1.0]])
    img = np.full((16, 32, 3), 0.2, np.float32)
    img[2:5, 20:24] = (6.0, 5.0, 3.0)
    img[:, :, 2] += np.linspace(0.0, 0.5, 16, dtype=np.float32)[:, None]
    mats = [Material(base_color=(0.6, 0.5, 0.4)), Material(base_color=(0.3, 0.3, 0.3), emission=(5.0, 4.0, 3.0)),
            Material(base_color=(0.2, 0.7, 0.3))]
    sun = Sun(direction=(-0.5, 1.0, 0.3), irradiance=(1.0, 1.0, 0.8), angular_diameter=np.deg2rad(25.0))
    return make_scene([(floor, 0), (light, 1), (wall, 2)], mats, environment=EnvironmentLight(image=img), sun=sun)


def test_strategies_agree():
    scene = mixed_scene()
    points = np.array([[0.0, 0.0, 0.0], [0.5, 0.0, 0.6], [0.99, 0.6, 0.0], [0.0, 0.8, 0.0]])
    normals = np.array([[0, 1, 0], [0, 1, 0], [-1, 0, 0], [0.3, -1.0, 0.2]], dtype=np.float64)
    # independent seeds: assert_same's combined error assumes independent estimates
    est = {s: reference.irradiance(scene, points, normals, spp=8192, seed=11 + i, paths=reference.PathOptions(strategy=s, max_depth=3))
           for i, s in enumerate(("mis", "light", "bsdf"))}
    assert_same(est["mis"], est["light"])
    assert_same(est["mis"], est["bsdf"])
    assert_same(est["light"], est["bsdf"])
    # MIS is never much worse than the better of the two.
    assert np.all(est["mis"].stderr < 1.5 * np.minimum(est["light"].stderr, est["bsdf"].stderr))


def test_glossy_strategies_agree_and_constant_sky():
    scene = mixed_scene()
    points = np.array([[0.0, 0.0, 0.0], [0.5, 0.0, 0.6]])
    normals = np.array([[0, 1, 0], [0, 1, 0]], dtype=np.float64)
    view = np.array([[0.3, 1.0, 0.1], [-0.8, 0.4, 0.0]])
    kw = dict(roughness=0.5, f0=(0.9, 0.6, 0.3), spp=8192)
    est = {s: reference.glossy(scene, points, normals, view, paths=reference.PathOptions(strategy=s, max_depth=3), seed=5 + i, **kw)
           for i, s in enumerate(("mis", "light", "bsdf"))}
    assert_same(est["mis"], est["light"])
    assert_same(est["mis"], est["bsdf"])
    # Under a constant sky the reflected radiance is L times the directional albedo (quadrature).
    sky = np.array([1.0, 2.0, 0.5])
    from shprobe import sampling as smp

    theta = (np.arange(600) + 0.5) * (0.5 * np.pi / 600)
    phi = (np.arange(300) + 0.5) * (2 * np.pi / 300)
    tt, pp = np.meshgrid(theta, phi, indexing="ij")
    wi = np.stack([np.sin(tt) * np.cos(pp), np.sin(tt) * np.sin(pp), np.cos(tt)], -1).reshape(-1, 3)
    w = (np.sin(tt) * (0.5 * np.pi / 600) * (2 * np.pi / 300)).reshape(-1)
    for rough, wo_angle in ((0.3, 0.4), (0.8, 1.2)):
        wo = np.array([np.sin(wo_angle), 0.0, np.cos(wo_angle)])
        f0 = np.array([0.04, 0.5, 1.0])
        albedo = (smp.ggx_brdf_cos(np.broadcast_to(wo, wi.shape), wi, rough**2, f0) * w[:, None]).sum(0)
        # The same configuration in the world frame, +y up, viewed from +x.
        g = reference.glossy(empty_scene(environment=constant_sky(sky)), np.zeros((1, 3)), [[0.0, 1.0, 0.0]],
                             [[np.sin(wo_angle), np.cos(wo_angle), 0.0]], roughness=rough, f0=f0, spp=4096, seed=9)
        assert_z(g, sky * albedo)


def test_probe_sh_constant_sky_and_quad():
    sky = np.array([0.5, 1.0, 2.0])
    est = reference.probe_sh(empty_scene(environment=constant_sky(sky)), np.zeros((2, 3)), order=4, spp=512, seed=1)
    assert est.mean.shape == est.stderr.shape == (2, 25, 3)
    expected = np.zeros((2, 25, 3))
    expected[:, 0] = sky * 2.0 * np.sqrt(np.pi)  # integral of L Y00 = L 0.282095 4 pi
    # Coefficients with zero variance (none here) would be exact; all others get a z-test.
    assert_z(est, expected)
    # The band-0 and band-1 coefficients of a quad light are its solid angle and vector irradiance.
    scene, corners = light_quad_scene()
    x = np.array([[0.1, 0.2, -0.1]])
    est = reference.probe_sh(scene, x, order=1, spp=4096, seed=2)
    le = np.asarray(scene.materials[0].emission)
    # L_1m = sqrt(3/4pi) * (component of the vector irradiance / L) * L: the vector irradiance is
    # Lambert's formula without the absolute value along each axis.
    axes = {1: np.array([0, 1.0, 0]), 2: np.array([0, 0, 1.0]), 3: np.array([1.0, 0, 0])}
    exp1 = np.zeros((1, 4, 3))
    for k, ax in axes.items():
        r = corners - x[0]
        r /= np.linalg.norm(r, axis=1, keepdims=True)
        phi = sum(np.arccos(r[i] @ r[(i + 1) % 4]) * np.cross(r[i], r[(i + 1) % 4]) / np.linalg.norm(np.cross(r[i], r[(i + 1) % 4]))
                  for i in range(4)) * 0.5
        phi = phi * np.sign(phi[1])  # the light is above: the vector irradiance points up
        exp1[0, k] = np.sqrt(3.0 / (4.0 * np.pi)) * (phi @ ax) * le
    # Solid angle of the quad (Van Oosterom & Strackee, per triangle).
    def tri_solid_angle(a, b, c):
        num = a @ np.cross(b, c)
        den = 1 + a @ b + b @ c + c @ a
        return 2.0 * np.arctan2(abs(num), den)

    r = corners - x[0]
    r /= np.linalg.norm(r, axis=1, keepdims=True)
    omega = tri_solid_angle(r[0], r[1], r[2]) + tri_solid_angle(r[0], r[2], r[3])
    exp1[0, 0] = 0.5 / np.sqrt(np.pi) * omega * le
    assert_z(reference.Estimate(est.mean[:, :4], est.stderr[:, :4], est.spp), exp1)


def test_sh_basis_against_legendre_and_shprobe_sh(rng):
    dirs = unit_rows(rng, 500)
    ours = reference.sh_basis(dirs, reference.MAX_SH_ORDER)
    theta = np.arccos(dirs[:, 2])
    phi = np.arctan2(dirs[:, 1], dirs[:, 0])
    for l in range(reference.MAX_SH_ORDER + 1):
        for m in range(-l, l + 1):
            am = abs(m)
            k = np.sqrt((2 * l + 1) / (4 * np.pi) * special.factorial(l - am) / special.factorial(l + am))
            p = (-1.0) ** am * special.lpmv(am, l, np.cos(theta))  # undo scipy's Condon-Shortley phase
            if m == 0:
                y = k * p
            elif m > 0:
                y = np.sqrt(2.0) * k * np.cos(am * phi) * p
            else:
                y = np.sqrt(2.0) * k * np.sin(am * phi) * p
            np.testing.assert_allclose(ours[:, l * (l + 1) + m], y, atol=1e-12, err_msg=f"l={l} m={m}")
    from shprobe import sh

    np.testing.assert_allclose(sh.eval_basis_f64(dirs, reference.MAX_SH_ORDER), ours, atol=1e-12)
    np.testing.assert_allclose(np.asarray(sh.eval_basis(dirs.astype(np.float32), 4)), ours[:, :25], atol=1e-5)


def test_render_furnace_and_determinism():
    from shprobe import Camera

    scene = closed_box((0.5, 0.5, 0.5), (1.0, 1.0, 1.0))
    cam = Camera(eye=(0.0, 0.0, 0.5), target=(0.0, 0.0, -1.0), fov_y=60.0, width=6, height=4)
    img = reference.render(scene, cam, spp=64, seed=1)
    assert img.mean.shape == img.stderr.shape == (4, 6, 3)
    assert_z(img, 2.0)
    a = reference.render(scene, cam, spp=64, seed=1, threads=1, paths=reference.PathOptions(chunk_size=100))
    b = reference.render(scene, cam, spp=64, seed=1, threads=2, paths=reference.PathOptions(chunk_size=100))
    c = reference.render(scene, cam, spp=64, seed=1, threads=2, paths=reference.PathOptions(chunk_size=37))
    np.testing.assert_array_equal(a.mean, b.mean)
    np.testing.assert_array_equal(a.stderr, b.stderr)
    np.testing.assert_allclose(a.mean, c.mean, rtol=1e-12)
    np.testing.assert_allclose(a.mean, img.mean, rtol=1e-12)
    np.testing.assert_allclose(a.stderr, c.stderr, rtol=1e-9)
    d = reference.render(scene, cam, spp=64, seed=2)
    assert not np.array_equal(d.mean, a.mean)


def test_mixed_lights_are_deterministic_across_threads_and_chunks():
    """Emitters, sky and sun together (every light sampler, the merged shadow query): a seed gives
    bit-identical results on one or two threads, and equal to rounding for other chunk sizes."""
    scene = reference.prepare(mixed_scene())
    x = np.array([[0.0, 0.0, 0.0], [0.5, 0.0, 0.6], [0.99, 0.6, 0.0]])
    n = np.array([[0, 1, 0], [0, 1, 0], [-1, 0, 0]], dtype=np.float64)
    runs = [(1, 1000), (2, 1000), (2, 333)]
    irr = [reference.irradiance(scene, x, n, spp=600, seed=3, threads=t, paths=reference.PathOptions(chunk_size=c)) for t, c in runs]
    sh = [reference.probe_sh(scene, x + 0.3 * n, order=2, spp=300, seed=3, threads=t, paths=reference.PathOptions(chunk_size=c)) for t, c in runs]
    for est in (irr, sh):
        np.testing.assert_array_equal(est[0].mean, est[1].mean)
        np.testing.assert_array_equal(est[0].stderr, est[1].stderr)
        np.testing.assert_allclose(est[0].mean, est[2].mean, rtol=1e-12, atol=1e-15)
        assert est[0].rays == est[1].rays == est[2].rays > 0


@pytest.mark.parametrize("weights", [
    [1.0], [1.0, 1.0, 1.0, 1.0], [0.0, 3.0, 0.0, 1.0], [1e-9, 1.0, 1e6, 0.0, 2.0],
    list(np.random.default_rng(4).random(257) ** 6), [0.0] * 50 + [1.0],
])
def test_alias_table_reproduces_the_weights(weights):
    """The sky's and long emitter lists' alias tables draw index k with probability w_k / sum(w), exactly."""
    w = np.asarray(weights, dtype=np.float64)
    table = reference._Alias(w)
    assert np.all((table.prob >= 0.0) & (table.prob <= 1.0))
    p = np.zeros(w.size)
    np.add.at(p, np.arange(w.size), table.prob / w.size)
    np.add.at(p, table.alias, (1.0 - table.prob) / w.size)
    np.testing.assert_allclose(p, w / w.sum(), rtol=1e-12, atol=1e-15)
    k, r = table.sample(np.random.default_rng(5).random(20000))
    assert np.all(w[k] > 0.0)  # zero-weight items are never drawn
    assert np.all((r >= 0.0) & (r < 1.0))


def test_cornell_box_direct_plus_indirect():
    scene = builtin("cornell_box")
    if scene is None:
        pytest.skip("shprobe.scenes.load('cornell_box') is not available")
    em = scene.emitters
    lights = em.corners  # [E, 3, 3]
    lo, hi = scene.bounds
    centre = lights.reshape(-1, 3).mean(axis=0)
    up = np.array([[0.0, 1.0, 0.0]])
    # The floor under the light: direct light only, then everything; the difference is indirect.
    floor = np.array([[centre[0], lo[1], centre[2]]])
    direct = reference.irradiance(scene, floor, up, spp=4096, seed=1, paths=reference.PathOptions(max_depth=1))
    full = reference.irradiance(scene, floor, up, spp=4096, seed=2)
    indirect = full.mean - direct.mean
    assert np.all(indirect / np.sqrt(full.stderr**2 + direct.stderr**2) > 5.0)
    assert np.all(indirect < full.mean)
    # The tall block's top sees the whole light unoccluded: direct light is Lambert's formula there.
    p = scene.positions.astype(np.float64)[scene.indices]
    flat = np.ptp(p[:, :, 1], axis=1) == 0.0
    heights = p[:, 0, 1]
    tops = np.nonzero(flat & (heights > lo[1] + 1e-3) & (heights < hi[1] - 1e-3))[0]
    top = tops[heights[tops] == heights[tops].max()]
    x = p[top].reshape(-1, 3).mean(axis=0)
    exact = sum(polygon_irradiance(em.radiance[k], x, up[0], lights[k]) for k in range(len(em)))
    direct_top = reference.irradiance(scene, x[None], up, spp=8192, seed=3, paths=reference.PathOptions(max_depth=1))
    assert_z(direct_top, exact)
    assert np.all(direct_top.stderr < 0.01 * exact)


@pytest.mark.parametrize(
    "call,name",
    [
        (lambda s: reference.irradiance(s, np.zeros((2, 3)), [[0, 1, 0]] * 2, spp=0), "spp"),
        (lambda s: reference.irradiance(s, np.zeros((2, 3)), [[0, 1, 0]] * 3, spp=4), "normals"),
        (lambda s: reference.irradiance(s, [[0, np.nan, 0]], [[0, 1, 0]], spp=4), "points"),
        (lambda s: reference.irradiance(s, np.zeros((1, 3)), [[0, 0, 0]], spp=4), "normals"),
        (lambda s: reference.radiance(s, np.zeros((1, 3)), [[np.inf, 0, 0]], spp=4), "dirs"),
        (lambda s: reference.radiance(s, np.zeros((1, 2)), [[1, 0, 0]], spp=4), "origins"),
        (lambda s: reference.radiance(s, [[1e39, 0, 0]], [[1, 0, 0]], spp=4), "origins"),  # inf as a float32 ray
        (lambda s: reference.irradiance(s, np.zeros((1, 3)), [[0, 1, 0]], spp=4, threads="2"), "threads"),
        (lambda s: reference.radiance(s, np.zeros((1, 3)), [[1, 0, 0]], spp=4, paths=reference.PathOptions(strategy="nee")), "strategy"),
        (lambda s: reference.radiance(s, np.zeros((1, 3)), [[1, 0, 0]], spp=4, paths=reference.PathOptions(max_depth=0)), "max_depth"),
        (lambda s: reference.glossy(s, np.zeros((1, 3)), [[0, 1, 0]], [[0, 1, 0]], roughness=0.0, f0=0.04 * np.ones(3), spp=4), "roughness"),
        (lambda s: reference.glossy(s, np.zeros((1, 3)), [[0, 1, 0]], [[0, 1, 0]], roughness=0.5, f0=(0.1, 0.2), spp=4), "f0"),
        (lambda s: reference.probe_sh(s, np.zeros((1, 3)), order=9, spp=4), "order"),
        (lambda s: reference.render(s, "camera", spp=4), "camera"),
        (lambda s: reference.radiance("scene", np.zeros((1, 3)), [[1, 0, 0]], spp=4), "scene"),
    ],
)
def test_bad_input(call, name):
    scene, _ = light_quad_scene()
    with pytest.raises(InvalidArgumentError) as info:
        call(scene)
    assert info.value.argument == name


def test_positional_spp_and_seed():
    """The documented call shapes: ``irradiance(scene, points, normals, spp, seed)`` and the rest."""
    scene, _ = light_quad_scene()
    x, n = np.zeros((2, 3)), [[0.0, 1.0, 0.0]] * 2
    by_position = reference.irradiance(scene, x, n, 16, 3)
    by_keyword = reference.irradiance(scene, x, n, spp=16, seed=3)
    np.testing.assert_array_equal(by_position.mean, by_keyword.mean)
    np.testing.assert_array_equal(reference.radiance(scene, x, n, 8, 1).mean,
                                  reference.radiance(scene, x, n, spp=8, seed=1).mean)
    v = [[0.3, 1.0, 0.0]] * 2
    np.testing.assert_array_equal(reference.glossy(scene, x, n, v, 0.5, (0.1, 0.2, 0.3), 8, 2).mean,
                                  reference.glossy(scene, x, n, v, roughness=0.5, f0=(0.1, 0.2, 0.3), spp=8, seed=2).mean)
    np.testing.assert_array_equal(reference.probe_sh(scene, x, 1, 8, 4).mean,
                                  reference.probe_sh(scene, x, order=1, spp=8, seed=4).mean)


def test_huge_finite_directions_are_normalised_not_zeroed():
    """A direction whose squared length overflows float64 is still a direction (scaled before its norm)."""
    scene, _ = light_quad_scene()
    x = np.zeros((1, 3))
    huge = reference.radiance(scene, x, [[1e300, 1e300, 0.0]], 8, 1)
    unit = reference.radiance(scene, x, [[1.0, 1.0, 0.0]], 8, 1)
    np.testing.assert_array_equal(huge.mean, unit.mean)


@pytest.mark.parametrize("roughness, n_dot_v", [(0.3, 0.9), (0.6, 0.5), (0.9, 0.2)])
def test_glossy_under_a_constant_sky_equals_the_shading_dfg(roughness, n_dot_v):
    """Two implementations of the same GGX / Smith / Schlick BRDF that share no code: the reference's
    glossy estimate under a constant sky L is L (F0 A + B), with (A, B) from the shading side's float64
    integration of its DFG table. The allowance for that quadrature is its change from 512^2 to 1024^2."""
    from shprobe.shade import dfg_table_f64

    sky = np.array([1.0, 2.0, 0.5])
    f0 = np.array([0.04, 0.5, 1.0])
    fine = dfg_table_f64([n_dot_v], [roughness], resolution=1024)[0]
    coarse = dfg_table_f64([n_dot_v], [roughness], resolution=512)[0]
    expected = sky * (f0 * fine[0] + fine[1])
    quadrature = sky * (f0 * abs(fine[0] - coarse[0]) + abs(fine[1] - coarse[1]))
    view = [[np.sqrt(1.0 - n_dot_v**2), n_dot_v, 0.0]]
    g = reference.glossy(empty_scene(environment=constant_sky(sky)), np.zeros((1, 3)), [[0.0, 1.0, 0.0]], view,
                         roughness=roughness, f0=f0, spp=1 << 15, seed=21)
    err = np.abs(g.mean[0] - expected)
    assert np.all(err <= Z * g.stderr[0] + quadrature), f"z = {(err - quadrature) / g.stderr[0]}"


class _FiniteRaysOnly:
    """Stands in front of an EmbreeScene and refuses any ray with a non-finite origin, direction or length."""

    def __init__(self, embree):
        self.embree, self.calls = embree, 0

    def run(self, origins, directions, dists=None, **kwargs):
        self.calls += 1
        for name, a in (("origins", origins), ("directions", directions), ("dists", dists)):
            if a is not None:
                assert np.all(np.isfinite(a)), f"a non-finite {name} reached Embree"
        assert np.all(np.abs(directions).max(axis=1) > 0), "a zero direction reached Embree"
        if dists is None:
            return self.embree.run(origins, directions, **kwargs)
        return self.embree.run(origins, directions, dists=dists, **kwargs)


@pytest.mark.parametrize("name", ["cornell_box", "courtyard", "two_rooms"])
def test_embree_never_sees_a_non_finite_ray(name):
    """Edge inputs (points on vertices and edges, grazing normals and views, rough and near-mirror GGX,
    a wide camera): every ray the reference hands to Embree is finite, and so is every estimate."""
    from shprobe.camera import Camera

    scene = builtin(name)
    if scene is None:
        pytest.skip(f"no built-in scene {name}")
    prepared = reference.prepare(scene)
    guard = _FiniteRaysOnly(prepared.embree)
    prepared.embree = guard
    rng = np.random.default_rng(4)
    tri = scene.positions.astype(np.float64)[scene.indices]
    vertices = tri[:8, 0]
    edges = 0.5 * (tri[:8, 0] + tri[:8, 1])
    points = np.concatenate([vertices, edges, rng.uniform(*scene.bounds, size=(8, 3))])
    normals = np.concatenate([scene.triangle_normals[:8], scene.triangle_normals[:8], rng.normal(size=(8, 3))])
    grazing = np.cross(normals, [0.0, 0.0, 1.0]) + np.cross(normals, [1.0, 0.0, 0.0])
    grazing += 1e-7 * normals  # a hair above the surface
    for est in (reference.irradiance(prepared, points, normals, 16, 1),
                reference.irradiance(prepared, points, grazing, 16, 2),
                reference.glossy(prepared, points, normals, grazing, 1e-3, (0.9, 0.9, 0.9), 16, 3),
                reference.glossy(prepared, points, normals, normals, 1.0, (0.04, 0.04, 0.04), 16, 4),
                reference.probe_sh(prepared, points, 2, 16, 5)):
        assert np.all(np.isfinite(est.mean)) and np.all(np.isfinite(est.stderr))
    lo, hi = scene.bounds
    cam = Camera(eye=tuple(0.5 * (lo + hi)), target=tuple(hi), fov_y=170.0, width=12, height=8)
    img = reference.render(prepared, cam, 4, 6)
    assert np.all(np.isfinite(img.mean)) and guard.calls > 0


# -- textures ---------------------------------------------------------------------------------

from _textured import (QUAD, bilinear_repeat_reference, checker_texels, quad_point, srgb_to_linear,  # noqa: E402
                       write_gltf_quad, write_glb_quad_trimesh, write_obj_quad)

#: Two checker colours (8-bit sRGB), the first at the image's top-left, and the factor (Kd / baseColorFactor).
CHECKER = [(200, 60, 30), (40, 120, 220)]
FACTOR = (0.9, 0.8, 1.0)
SKY = np.array([1.0, 2.0, 0.5])


def _textured_quad_in_sky(tmp_path, fmt: str) -> tuple[Scene, bool]:
    """The checker quad under a constant sky, through a manifest; and whether the file's v runs down the image (glTF)."""
    from shprobe.scene import load_scene

    texels = checker_texels(CHECKER)
    if fmt == "obj":
        name = write_obj_quad(tmp_path, texels, kd=FACTOR).name
    elif fmt == "gltf":
        name = write_gltf_quad(tmp_path, texels, factor=FACTOR + (1.0,)).name
    else:  # trimesh's GLB writer, from uvs in OBJ's convention
        name = write_glb_quad_trimesh(tmp_path / "quad.glb", texels, factor=FACTOR + (1.0,)).name
    (tmp_path / "s.toml").write_text(f'[[mesh]]\npath = "{name}"\n[environment]\ncolor = {SKY.tolist()}\n')
    return load_scene(tmp_path / "s.toml"), fmt == "gltf"


def _checker_centres(v_down: bool) -> tuple[np.ndarray, np.ndarray]:
    """World points at the centre of each checker ``[4, 3]`` and the linear albedo there ``[4, 3]``."""
    points, albedo = [], []
    for r in range(2):  # image row of the checker, 0 at the top
        for c in range(2):
            u, v_image = (c + 0.5) / 2, (r + 0.5) / 2
            points.append(quad_point(u, v_image if v_down else 1.0 - v_image))
            albedo.append(np.asarray(FACTOR) * srgb_to_linear(np.asarray(CHECKER[(r + c) % 2]) / 255.0))
    return np.array(points), np.array(albedo)


@pytest.mark.parametrize("fmt", ["obj", "gltf", "glb"])
def test_textured_quad_radiance_is_albedo_times_sky(tmp_path, fmt):
    """Both faces of a lone quad see the whole sky, so it sends back exactly albedo(uv) x L, checker by checker."""
    scene, v_down = _textured_quad_in_sky(tmp_path, fmt)
    points, albedo = _checker_centres(v_down)
    origins = points + [0.0, 0.5, 0.0]
    est = reference.radiance(scene, origins, np.tile([0.0, -1.0, 0.0], (4, 1)), spp=256, seed=21)
    assert_z(est, albedo * SKY)
    # the test can tell the checkers apart: their colours differ by many standard errors
    assert np.all(np.abs(albedo[0] - albedo[1]) * SKY > 20 * est.stderr.max(axis=0))


def _irradiance_facing_down(point, height, albedo_at, n=600) -> np.ndarray:
    """float64 midpoint quadrature: irradiance at ``point + height y`` facing -y over the quad in a sky of ``SKY``.

    ``E = pi L - L integral (1 - a(x)) h^2 / r^4 dA``: the sky everywhere, less what the quad absorbs
    of the part it hides (it sends back ``a L``).
    """
    t = (np.arange(n) + 0.5) / n
    u, v = np.meshgrid(t, t, indexing="ij")
    x = QUAD[0] + u[..., None] * (QUAD[1] - QUAD[0]) + v[..., None] * (QUAD[3] - QUAD[0])
    area = np.linalg.norm(np.cross(QUAD[1] - QUAD[0], QUAD[3] - QUAD[0])) / n**2
    r2 = np.sum((x - (point + [0.0, height, 0.0])) ** 2, axis=-1)
    hidden = ((1.0 - albedo_at(u, v)) * (height**2 / r2**2)[..., None] * area).sum(axis=(0, 1))
    return SKY * (np.pi - hidden)


@pytest.mark.parametrize("fmt", ["obj", "gltf"])
def test_textured_quad_irradiance_matches_quadrature(tmp_path, fmt):
    scene, v_down = _textured_quad_in_sky(tmp_path, fmt)
    points, _ = _checker_centres(v_down)
    height = 0.2
    image = srgb_to_linear(checker_texels(CHECKER) / 255.0)

    def albedo_at(u, v):  # raw file uvs to the image's
        return np.asarray(FACTOR) * bilinear_repeat_reference(image, u, v if v_down else 1.0 - v)

    expected = np.array([_irradiance_facing_down(p, height, albedo_at) for p in points])
    est = reference.irradiance(scene, points + [0.0, height, 0.0], np.tile([0.0, -1.0, 0.0], (4, 1)), spp=512, seed=22)
    assert_z(est, expected)
    # the mean colour would not do: the checkers' irradiance differs by many standard errors
    assert np.all(np.abs(expected[0] - expected[1]) > 10 * est.stderr.max(axis=0))


# --------------------------------------------------------------------------------------
# Options and the names kept from before the package


def test_path_options_refuse_bad_values_with_one_error_type():
    for field, value in [("max_depth", 0), ("rr_depth", 1.5), ("chunk_size", True), ("strategy", "nee")]:
        with pytest.raises(InvalidArgumentError) as info:
            reference.PathOptions(**{field: value})
        assert info.value.argument == field
    assert reference.PathOptions(strategy="LIGHT").strategy is reference.Strategy.LIGHT
    scene, _ = light_quad_scene()
    with pytest.raises(InvalidArgumentError, match="paths"):
        reference.irradiance(scene, np.zeros((1, 3)), [[0, 1, 0]], spp=4, paths={"max_depth": 2})


def test_deprecated_path_keywords_warn_and_give_the_same_bits():
    scene, _ = light_quad_scene()
    x, n = np.zeros((3, 3)), [[0.0, 1.0, 0.0]] * 3
    new = reference.irradiance(scene, x, n, spp=16, seed=2, paths=reference.PathOptions(max_depth=2, chunk_size=7))
    with pytest.warns(DeprecationWarning, match="chunk_size, max_depth"):
        old = reference.irradiance(scene, x, n, spp=16, seed=2, max_depth=2, chunk_size=7)
    assert old.mean.tobytes() == new.mean.tobytes() and old.stderr.tobytes() == new.stderr.tobytes()
    with pytest.raises(InvalidArgumentError) as info:
        reference.irradiance(scene, x, n, spp=4, paths=reference.PathOptions(), max_depth=2)
    assert info.value.argument == "max_depth"
    with pytest.raises(TypeError, match="max_dept"):
        reference.irradiance(scene, x, n, spp=4, max_dept=2)


def test_ray_log_collects_every_embree_query_and_the_old_global_still_works():
    scene, _ = light_quad_scene()
    x, n = np.zeros((2, 3)), [[0.0, 1.0, 0.0]] * 2
    with reference.ray_log() as log:
        est = reference.irradiance(scene, x, n, spp=8, seed=1)
    assert est.rays == sum(entry[1].shape[0] for entry in log) > 0
    assert {entry[0] for entry in log} <= {"intersect", "occluded"}
    with pytest.warns(DeprecationWarning, match="ray_log"):
        reference._ray_log = []
    try:
        est = reference.irradiance(scene, x, n, spp=8, seed=1)
        assert est.rays == sum(entry[1].shape[0] for entry in reference._ray_log)
    finally:
        with pytest.warns(DeprecationWarning):
            reference._ray_log = None
    assert reference._ray_log is None


def test_names_of_the_former_module_stay_importable():
    from shprobe.reference import (DEFAULT_CHUNK_SIZE, DEFAULT_MAX_DEPTH, MAX_SH_ORDER, OFFSET_SCALE, Estimate,
                                   PreparedScene, Strategy, _chunks_on_worker, prepare)
    from shprobe.reference.estimator import _chunks_on_worker as task

    assert _chunks_on_worker is task  # the cluster task, pickled by its module's name
    assert (DEFAULT_CHUNK_SIZE, DEFAULT_MAX_DEPTH, MAX_SH_ORDER, OFFSET_SCALE) == (1 << 17, 64, 8, 1e-4)
    assert all(callable(f) for f in (Estimate, PreparedScene, Strategy, prepare))


def test_a_prepared_scene_hashes_its_scene_once(monkeypatch):
    """What a cluster call keys the scene by: the scene's fingerprint, taken once per prepared scene."""
    scene = builtin("cornell_box")
    if scene is None:
        pytest.skip("no built-in scene cornell_box")
    prepared = reference.prepare(scene)
    expected = scene.fingerprint()
    assert prepared.fingerprint() == expected
    monkeypatch.setattr(Scene, "fingerprint", lambda self: pytest.fail("the scene was hashed again"))
    assert prepared.fingerprint() == expected
