"""The bake's building blocks against float64 numpy: RNG, sampling math, ray directions,
SH accumulation and the relocation rule (kernels/random.py, sampling.py, bake.py)."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp
from scipy import stats

from shprobe import sh
from shprobe._arrays import launch_split, resolve_device
from shprobe.kernels import bake as kb
from shprobe.kernels import random as kr
from shprobe.kernels import sampling as ks

U32 = np.uint32
F32_EPS = np.finfo(np.float32).eps


# -- numpy twins ---------------------------------------------------------------------------


def pcg_hash(x):
    x = np.asarray(x, dtype=np.uint64) & 0xFFFFFFFF
    state = (x * 747796405 + 2891336453) & 0xFFFFFFFF
    word = (((state >> ((state >> 28) + 4)) ^ state) * 277803737) & 0xFFFFFFFF
    return ((word >> 22) ^ word) & 0xFFFFFFFF


def random_key(seed, probe, pass_index, ray, bounce):
    h = pcg_hash(seed)
    for v in (probe, pass_index, ray, bounce):
        h = pcg_hash(h ^ (np.asarray(v, dtype=np.uint64) & 0xFFFFFFFF))
    return h


def random_uniform(key, dim):
    bits = pcg_hash((np.asarray(key, np.uint64) + np.uint64(dim) * 2654435769) & 0xFFFFFFFF)
    return (bits >> 8).astype(np.float64) * 2.0**-24


def fibonacci(count):
    i = np.arange(count, dtype=np.uint64)
    z = 1.0 - (2.0 * i + 1.0) / count
    frac = ((i * 2654435769) & 0xFFFFFFFF).astype(np.float64) * 2.0**-32
    phi = 2.0 * np.pi * frac
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def quat_matrix(q):
    x, y, z, w = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def uniform_rotation(u):
    a, b = np.sqrt(1.0 - u[0]), np.sqrt(u[0])
    t1, t2 = 2 * np.pi * u[1], 2 * np.pi * u[2]
    return quat_matrix((a * np.sin(t1), a * np.cos(t1), b * np.sin(t2), b * np.cos(t2)))


def probe_ray_directions(seed, probe, pass_index, count):
    key = random_key(seed, probe, pass_index, kb.ROTATION_STREAM, 0)
    r = uniform_rotation([random_uniform(key, d) for d in range(3)])
    return fibonacci(count) @ r.T


# -- RNG -----------------------------------------------------------------------------------


def test_rng_matches_numpy_bit_for_bit():
    dev = resolve_device("cpu")
    out = wp.zeros((64, 12), dtype=float, device=dev)
    wp.launch(kr.random_uniforms_kernel, dim=(64, 12), inputs=[12345, 7, 3, 12], outputs=[out], device=dev)
    i = np.arange(64)[:, None]
    key = random_key(12345, i // 4, 7, i % 4, 3)
    expected = np.stack([random_uniform(key[:, 0], d) for d in range(12)], axis=1)
    np.testing.assert_array_equal(out.numpy().astype(np.float64), expected)


def test_rng_is_uniform_and_decorrelated():
    # numpy twin (bit-identical, above) over many keys: uniformity and pairwise independence
    n = 200_000
    probe = np.arange(n)
    key = random_key(0, probe, 0, 5, 1)
    u0, u1 = random_uniform(key, 0), random_uniform(key, 1)
    counts, _ = np.histogram(u0, bins=64, range=(0, 1))
    assert stats.chisquare(counts).pvalue > 1e-3
    # neighbouring probes and neighbouring dimensions are uncorrelated: |r| < 4 / sqrt(n)
    assert abs(np.corrcoef(u0, u1)[0, 1]) < 4 / np.sqrt(n)
    assert abs(np.corrcoef(u0[:-1], u0[1:])[0, 1]) < 4 / np.sqrt(n)
    # 2-D uniformity of (dim 0, dim 1)
    h2, _, _ = np.histogram2d(u0, u1, bins=16, range=[[0, 1], [0, 1]])
    assert stats.chisquare(h2.reshape(-1)).pvalue > 1e-3
    assert u0.min() >= 0.0 and u0.max() < 1.0


# -- sampling math -------------------------------------------------------------------------


def test_sampling_functions_match_numpy(rng):
    dev = resolve_device("cpu")
    n = 512
    u = rng.uniform(size=(n, 3)).astype(np.float32)
    normals = rng.normal(size=(n, 3))
    normals[:8] = [[0, 0, 1], [0, 0, -1], [1, 0, 0], [0, 1, 0], [0, 0, -0.99999], [0, -1, 0], [-1, 0, 0], [0.6, 0, -0.8]]
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    cos_max = 0.9
    outs = [wp.zeros(n, dtype=wp.vec3, device=dev) for _ in range(7)]
    wp.launch(ks.sampling_test_kernel, dim=n,
              inputs=[n, wp.array(u, dtype=wp.vec3, device=dev), wp.array(normals.astype(np.float32), dtype=wp.vec3, device=dev), cos_max],
              outputs=outs, device=dev)
    fib, rotated, cosine, sphere, cone, ft, fb = (o.numpy().astype(np.float64) for o in outs)
    u = u.astype(np.float64)
    tol = dict(atol=2e-6, rtol=0)
    np.testing.assert_allclose(fib, fibonacci(n), **tol)
    rot_ref = np.stack([uniform_rotation(u[i]) @ [1.0, 2.0, 3.0] for i in range(n)])
    np.testing.assert_allclose(rotated, rot_ref, atol=1e-5)
    r = np.sqrt(u[:, 0])
    phi = 2 * np.pi * u[:, 1]
    np.testing.assert_allclose(cosine, np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(1 - u[:, 0])], 1), **tol)
    z = 1 - 2 * u[:, 0]
    s = np.sqrt(1 - z * z)
    np.testing.assert_allclose(sphere, np.stack([s * np.cos(phi), s * np.sin(phi), z], 1), **tol)
    zc = 1 - u[:, 0] * (1 - cos_max)
    sc = np.sqrt(1 - zc * zc)
    np.testing.assert_allclose(cone, np.stack([sc * np.cos(phi), sc * np.sin(phi), zc], 1), **tol)
    # frames: orthonormal, right-handed, equal to Duff et al. in float64
    sign = np.where(normals[:, 2] >= 0, 1.0, -1.0)
    a = -1 / (sign + normals[:, 2])
    b = normals[:, 0] * normals[:, 1] * a
    t_ref = np.stack([1 + sign * normals[:, 0] ** 2 * a, sign * b, -sign * normals[:, 0]], 1)
    b_ref = np.stack([b, sign + normals[:, 1] ** 2 * a, -normals[:, 1]], 1)
    np.testing.assert_allclose(ft, t_ref, atol=1e-4)
    np.testing.assert_allclose(fb, b_ref, atol=1e-4)
    np.testing.assert_allclose(np.cross(ft, fb), normals, atol=1e-4)


def test_fibonacci_set_is_a_good_quadrature():
    # (4 pi / N) sum Y_lm Y_l'm' over the set ~ identity: the estimator's stratification
    n = 1024
    y = sh.eval_basis_f64(fibonacci(n), 4)
    gram = 4 * np.pi / n * y.T @ y
    assert np.abs(gram - np.eye(25)).max() < 0.02


# -- ray directions of a pass --------------------------------------------------------------


def test_probe_ray_directions_are_rotated_fibonacci_sets():
    from shprobe.scene.device import upload_scene
    from shprobe.bake import sky_scene
    from shprobe.scenes.skies import constant_sky

    dev = resolve_device("cpu")
    ws = upload_scene(sky_scene(constant_sky()), dev)
    probes, rays = 3, 48
    slots = wp.array(np.arange(probes, dtype=np.int32), dtype=wp.int32, device=dev)
    positions = wp.zeros(probes, dtype=wp.vec3, device=dev)
    ident = wp.mat33(1, 0, 0, 0, 1, 0, 0, 0, 1)
    outs = [wp.zeros(probes * rays, dtype=t, device=dev) for t in (wp.vec3, wp.vec3, float, wp.int32, wp.int32)]
    outs += [wp.zeros(3 * probes * rays, dtype=wp.vec3, device=dev) for _ in range(2)]
    seen = []
    for pass_index in (0, 1):
        launch_split(kb.trace_kernel(False), probes * rays,
                     [ws.data, positions, slots, 10, ident, 5, pass_index, rays, 2, 3, 1e-4, 7.0], outs, device=dev)
        d = outs[0].numpy().reshape(probes, rays, 3).astype(np.float64)
        for p in range(probes):
            np.testing.assert_allclose(d[p], probe_ray_directions(5, 10 + p, pass_index, rays), atol=1e-5)
        seen.append(d)
        # constant unit sky: MIS weight of the ray against the environment sampler (uniform
        # for a constant map) is 1/2, and the light sample carries the other half
        np.testing.assert_allclose(outs[1].numpy(), 0.5, rtol=1e-6)
        vals = outs[6].numpy().reshape(probes * rays, 3, 3)
        np.testing.assert_allclose(vals[:, 1], 0.5 * 4 * np.pi, rtol=1e-5)
        np.testing.assert_array_equal(vals[:, [0, 2]], 0.0)  # no emitters, no sun
        np.testing.assert_array_equal(outs[2].numpy(), 7.0)  # misses record the max distance
    assert np.abs(seen[0] - seen[1]).max() > 0.1  # a new rotation each pass
    # both passes in one launch: pass 1 follows pass 0 in the buffers, bit for bit
    both = [wp.zeros(2 * o.shape[0], dtype=o.dtype, device=dev) for o in outs]
    launch_split(kb.trace_kernel(False), 2 * probes * rays,
                 [ws.data, positions, slots, 10, ident, 5, 0, rays, 2, 3, 1e-4, 7.0], both, device=dev)
    d2 = both[0].numpy().reshape(2, probes, rays, 3)
    np.testing.assert_array_equal(d2[0], seen[0].astype(np.float32))
    np.testing.assert_array_equal(d2[1], seen[1].astype(np.float32))
    np.testing.assert_array_equal(both[6].numpy()[3 * probes * rays:], outs[6].numpy())  # pass 1's light samples


def test_stored_hit_distances_are_the_projected_embree_distances():
    """A bake's visibility moments are the order-1 SH projections of the first-hit distance
    (clamped to ``visibility_max_distance``) and its square along the bake's own ray directions,
    averaged over passes: recomputed here with embreex hits and float64 numpy."""
    from shprobe import ProbeGrid, scenes
    from shprobe.bake import BakeSettings, bake
    from shprobe.reference import prepare
    from shprobe.volume import ProbeState

    scene = scenes.load("cornell_box")
    grid = ProbeGrid.fit(scene, resolution=(3, 3, 3))
    seed, rays, passes = 5, 64, 4
    vol = bake(scene, grid,
               BakeSettings(rays_per_probe=rays * passes, rays_per_pass=rays, bounces=0, order=1, seed=seed))
    es = prepare(scene).embree
    picks = np.nonzero(vol.state == ProbeState.VALID)[0][:8]
    assert picks.size >= 6
    for p in picks:
        expected = np.zeros((4, 2))
        for k in range(passes):
            d = probe_ray_directions(seed, int(p), k, rays)
            o = np.repeat(vol.positions()[p][None].astype(np.float32), rays, axis=0)
            r = es.run(o, d.astype(np.float32), output=1)
            t = np.where(np.asarray(r["geomID"]) < 0, np.inf, np.asarray(r["tfar"], dtype=np.float64))
            t = np.minimum(t, vol.visibility_max_distance)
            y = sh.eval_basis_f64(d, 1)
            expected += 4 * np.pi / rays * np.stack([y.T @ t, y.T @ (t * t)], axis=1) / passes
        # float32 hit distances and sums: a few ulps of the largest moment
        np.testing.assert_allclose(vol.visibility[p], expected, rtol=0, atol=2e-5 * np.abs(expected).max())


# -- accumulation --------------------------------------------------------------------------


@pytest.mark.parametrize("order", [1, 2, 4])
def test_accumulate_matches_numpy_float64(order, rng, device):
    dev = resolve_device(device)
    brick, rays = 7, 40
    active = np.array([0, 2, 3, 6], dtype=np.int32)
    a = active.size
    nc = (order + 1) ** 2
    kernel = kb.accumulate_kernel(order)
    sums = [wp.zeros((brick, nc, 3), dtype=wp.float64, device=dev) for _ in range(2)]
    vis = wp.zeros((brick, 4, 2), dtype=wp.float64, device=dev)
    counts = [wp.zeros(brick, dtype=wp.int32, device=dev) for _ in range(2)]
    segs = wp.zeros(brick, dtype=wp.int64, device=dev)
    ref_sum = np.zeros((brick, nc, 3))
    ref_sq = np.zeros((brick, nc, 3))
    ref_vis = np.zeros((brick, 4, 2))
    ref_back = np.zeros(brick, np.int64)
    ref_seg = np.zeros(brick, np.int64)
    bound = np.zeros((brick, nc, 3))
    w = 4 * np.pi / rays
    for p in range(3):  # three passes
        d = rng.normal(size=(a * rays, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        d = d.astype(np.float32)
        le = rng.exponential(size=(a * rays, 3)).astype(np.float32)
        dist = rng.uniform(0, 3, size=a * rays).astype(np.float32)
        back = rng.integers(0, 2, size=a * rays).astype(np.int32)
        seg = rng.integers(1, 9, size=a * rays).astype(np.int32)
        ld = rng.normal(size=(3 * a * rays, 3))
        ld /= np.linalg.norm(ld, axis=1, keepdims=True)
        ld = ld.astype(np.float32)
        lv = (rng.exponential(size=(3 * a * rays, 3)) * (rng.uniform(size=(3 * a * rays, 1)) < 0.5)).astype(np.float32)
        # pass p's rays sit after p passes of other rays, as when passes share one trace launch
        ray_base = p * a * rays

        bufs = [wp.array(np.concatenate([np.full((ray_base * (x.shape[0] // (a * rays)),) + x.shape[1:], 99, x.dtype), x]),
                         dtype=t, device=dev)
                for x, t in ((d, wp.vec3), (le, wp.vec3), (dist, float), (back, wp.int32), (seg, wp.int32), (ld, wp.vec3),
                             (lv, wp.vec3))]
        launch_split(kernel, a, [wp.array(active, dtype=wp.int32, device=dev), rays, ray_base, float(w), 1.0 / rays,
                                 *bufs],
                     [sums[0], sums[1], vis, counts[0], counts[1], segs], device=dev, min_chunk=1)
        y = sh.eval_basis_f64(d.astype(np.float64), order).reshape(a, rays, nc)
        l64 = le.astype(np.float64).reshape(a, rays, 3)
        yl = sh.eval_basis_f64(ld.astype(np.float64), order).reshape(a, 3 * rays, nc)
        lv64 = lv.astype(np.float64).reshape(a, 3 * rays, 3)
        est = w * np.einsum("arc,ark->ack", y, l64) + np.einsum("arc,ark->ack", yl, lv64) / rays
        ref_sum[active] += est
        ref_sq[active] += est**2
        bound[active] += w * np.einsum("arc,ark->ack", np.abs(y), l64) + np.einsum("arc,ark->ack", np.abs(yl), lv64) / rays
        t = dist.astype(np.float64).reshape(a, rays)
        y1 = y[:, :, :4]
        ref_vis[active, :, 0] += w * np.einsum("arc,ar->ac", y1, t)
        ref_vis[active, :, 1] += w * np.einsum("arc,ar->ac", y1, t * t)
        ref_back[active] += back.reshape(a, rays).sum(1)
        ref_seg[active] += seg.reshape(a, rays).sum(1)
    # float32 summation of `rays` terms: error below rays * eps * sum |terms|
    tol = 4 * rays * F32_EPS * bound + 1e-12
    assert np.all(np.abs(sums[0].numpy() - ref_sum) <= tol)
    assert np.all(np.abs(sums[1].numpy() - ref_sq) <= 2.2 * tol * (np.abs(ref_sum) + tol) + 1e-12)
    np.testing.assert_allclose(vis.numpy(), ref_vis, rtol=1e-4, atol=1e-4)
    np.testing.assert_array_equal(counts[0].numpy(), ref_back)
    np.testing.assert_array_equal(counts[1].numpy(), np.where(np.isin(np.arange(brick), active), 3, 0))
    np.testing.assert_array_equal(segs.numpy(), ref_seg)
    untouched = np.setdiff1d(np.arange(brick), active)
    assert not sums[0].numpy()[untouched].any()


# -- relocation rule -----------------------------------------------------------------------


@pytest.mark.parametrize("front", [0.0, 0.3])
def test_relocate_kernel_matches_numpy_rule(rng, front):
    dev = resolve_device("cpu")
    brick, rays = 6, 32
    active = np.array([0, 1, 3, 4, 5], dtype=np.int32)
    a = active.size
    d = rng.normal(size=(a * rays, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    dist = rng.uniform(0.01, 0.5, size=a * rays)
    back = np.zeros((a, rays), np.int32)
    back[0, :4] = 1          # 12.5%: outside
    back[1, :16] = 1         # 50%: inside, movable
    back[2, :] = 1           # inside, closest back face far: move rejected
    back[3, 3] = 1
    back[3, 5] = 1
    back[4, :9] = 1          # 28%: inside
    dist = dist.reshape(a, rays)
    dist[2] = 5.0
    # probe 0 (outside): a front face 2 cm away along +x, its farthest front face 0.3 m away along -x
    d = d.reshape(a, rays, 3)
    dist[0, 4:] = np.minimum(dist[0, 4:], 0.25)
    d[0, 4], dist[0, 4] = [1.0, 0.0, 0.0], 0.02
    d[0, 5], dist[0, 5] = [-1.0, 0.0, 0.0], 0.3
    d = d.reshape(-1, 3)
    dist = dist.reshape(-1).astype(np.float32)
    d = d.astype(np.float32)
    start_offsets = rng.normal(size=(brick, 3)).astype(np.float32) * 0.01
    offsets = wp.array(start_offsets, dtype=wp.vec3, device=dev)
    inside = wp.zeros(brick, dtype=wp.int32, device=dev)
    frac = wp.zeros(brick, dtype=float, device=dev)
    c, s = np.cos(0.3), np.sin(0.3)
    rot = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    max_off = np.array([0.2, 0.3, 0.25])
    clearance = 0.02
    wp.launch(kb.relocate_kernel, dim=a,
              inputs=[0, wp.array(active, dtype=wp.int32, device=dev), rays, wp.array(d, dtype=wp.vec3, device=dev),
                      wp.array(dist, dtype=float, device=dev), wp.array(back.reshape(-1), dtype=wp.int32, device=dev),
                      0.25, clearance, front, wp.vec3(*max_off), wp.mat33(*rot.reshape(-1))],
              outputs=[offsets, inside, frac], device=dev)
    exp_off = start_offsets.astype(np.float64).copy()
    exp_inside = np.zeros(brick, np.int32)
    exp_frac = np.zeros(brick)
    dd, tt = d.reshape(a, rays, 3).astype(np.float64), dist.reshape(a, rays).astype(np.float64)
    for slot, p in enumerate(active):
        b = back[slot].astype(bool)
        exp_frac[p] = b.mean()
        proposed = None
        if b.mean() > 0.25:
            exp_inside[p] = 1
            j = np.nonzero(b)[0][np.argmin(tt[slot][b])]
            proposed = exp_off[p] + dd[slot, j] * (tt[slot, j] + clearance)
        elif (~b).any() and tt[slot][~b].min() < front:  # RTXGI: away from a close front face
            near = np.nonzero(~b)[0][np.argmin(tt[slot][~b])]
            far = np.nonzero(~b)[0][np.argmax(tt[slot][~b])]
            if dd[slot, near] @ dd[slot, far] <= 0.0:
                proposed = exp_off[p] + dd[slot, far] * min(front - tt[slot, near], 0.5 * tt[slot, far])
        if proposed is not None and np.all(np.abs(rot.T @ proposed) <= max_off):
            exp_off[p] = proposed
    np.testing.assert_array_equal(inside.numpy(), exp_inside)
    np.testing.assert_allclose(frac.numpy(), exp_frac, atol=1e-7)
    np.testing.assert_allclose(offsets.numpy(), exp_off, atol=1e-6)
    assert list(exp_inside[active]) == [0, 1, 1, 0, 1]
    if front > 0.0:  # the outside probe near a front face moved 0.15 m (half the way to its farthest face) along -x
        np.testing.assert_allclose(exp_off[0] - start_offsets[0], [-0.15, 0.0, 0.0], atol=1e-6)
    assert not np.allclose(exp_off[1], start_offsets[1])  # moved
    np.testing.assert_allclose(exp_off[3], start_offsets[3])  # rejected: too far


# -- textures at hit points ------------------------------------------------------------------


def test_bake_samples_textures_as_the_reference_does(tmp_path):
    """Probes just above the checkers of a textured quad in a constant sky: the bake's SH agree with the
    Embree reference's, and the texture matters (the mean colour's reference disagrees)."""
    import dataclasses

    from conftest import z_limit
    from _textured import checker_texels, write_obj_quad

    from shprobe import ProbeGrid, reference
    from shprobe.bake import BakeSettings, bake
    from shprobe.scene import load_scene

    write_obj_quad(tmp_path, checker_texels([(230, 40, 20), (20, 90, 240)]), kd=(0.9, 0.9, 0.9))
    (tmp_path / "s.toml").write_text('[[mesh]]\npath = "quad.obj"\n[environment]\ncolor = [1.0, 1.5, 0.5]\n')
    scene = load_scene(tmp_path / "s.toml")
    grid = ProbeGrid(origin=(-0.5, 0.15, -0.5), spacing=(1.0, 1.0, 1.0), resolution=(2, 1, 2))  # one per checker
    vol = bake(scene, grid, BakeSettings(rays_per_probe=4096, rays_per_pass=32, bounces=2, order=1, seed=9))
    ref = reference.probe_sh(scene, vol.positions(), order=1, spp=8192, seed=4,
                             paths=reference.PathOptions(max_depth=3))
    combined = np.sqrt(vol.standard_error.astype(np.float64) ** 2 + ref.stderr**2)
    z = (vol.coefficients - ref.mean) / combined
    assert np.all(np.abs(z) < z_limit(z.size)), f"max |z| = {np.abs(z).max():.2f} of {z.size}"
    assert 0.3 < np.mean(z**2) < 2.0
    (mat,) = scene.materials
    flat = dataclasses.replace(scene, materials=[dataclasses.replace(mat, base_color=tuple(mat.mean_base_color),
                                                                    texture=None)], uvs=None)
    mean_ref = reference.probe_sh(flat, vol.positions(), order=1, spp=8192, seed=4,
                                  paths=reference.PathOptions(max_depth=3))
    assert np.abs((vol.coefficients - mean_ref.mean) / combined).max() > 10


def test_upload_moved_out_of_the_kernel_package():
    """The host upload lives in shprobe.scene.device; its former names in shprobe.kernels.scene still work,
    with a warning, and the kernel module itself imports no host module."""
    import ast
    import inspect

    from shprobe.scene import device as device_scene
    from shprobe.kernels import scene as kscene

    with pytest.warns(DeprecationWarning, match="shprobe.scene.device"):
        assert kscene.upload_scene is device_scene.upload_scene
    with pytest.warns(DeprecationWarning):
        assert kscene.WarpScene is device_scene.WarpScene
    for node in ast.walk(ast.parse(inspect.getsource(kscene))):  # only Warp and sibling kernel modules
        if isinstance(node, ast.Import):
            assert [a.name for a in node.names] == ["warp"]
        elif isinstance(node, ast.ImportFrom):
            assert node.level == 1 or node.module in ("__future__", "warp"), node.module
