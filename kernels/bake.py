"""The probe bake on a Warp device: path tracing from probes and per-probe SH accumulation.

Launched by :mod:`shprobe.bake`, one pass at a time over the *active* probes of a brick
(``slots[a]`` = brick-local index of active probe ``a``). Every 1-D kernel takes
``base: int`` first and uses ``base + wp.tid()`` (:func:`shprobe._arrays.launch_split`).

Per pass, probe ``p`` shoots ``ray_count`` rays along the spherical Fibonacci set turned by
a uniformly random rotation drawn from key ``(seed, p, pass, ROTATION_STREAM, 0)``; the
directions are generated in the volume's frame and turned to world by ``grid_rotation``.

:func:`trace_kernel` estimates ``L_lm = integral L(w) Y_lm(w) dw`` with two strategies
combined by the power heuristic (Veach 1997), as a bake of small bright lights needs:

* the ray itself (marginal density ``1 / (4 pi)``): light it sees directly (emitters,
  environment, sun) weighted against light sampling, plus the path traced on from its
  first hit (:func:`trace_from_hit`: two-sided Lambertian bounces, next-event estimation
  of every light type with MIS against cosine-weighted BSDF sampling, Russian roulette
  from bounce ``rr_start`` on, at most ``bounces`` reflections);
* one light sample per light type from the probe, with the complementary weight.

Vertex ``k`` of ray ``r`` draws its uniforms from key ``(seed, p, pass, r, k)``
(dimensions 0-2 emitter, 3-4 environment, 5-6 sun, 7-8 BSDF, 9 roulette; ``k = 0`` is the
probe), so results do not depend on launch split or thread count.

:func:`accumulate_kernel` then gives one thread per probe, which sums its rays **in ray
order**: the pass estimate ``(4 pi / N) sum_i L_i Y(w_i) + (1 / N) sum_ik V_ik Y(d_ik)``
(unbiased under the random rotation) is added to per-probe float64 sums of the estimates
and of their squares (the spread across passes gives the standard error), and likewise the
order-1 SH of hit distance and squared hit distance. :func:`visibility_map_kernel` filters
the same hit distances into each probe's octahedral map of distance moments (one thread per
eight texels). No float atomics, so the reductions are deterministic.

:func:`classify_kernel` and :func:`relocate_kernel` find probes inside geometry (more than
``backface_threshold`` of the first hits on back faces) and move them, DDGI's rule
(Majercik et al., "Scaling Probe-Based Real-Time Dynamic Global Illumination for
Production", JCGT 10(2), 2021): through the closest back face, by its distance plus a
clearance, if the total offset stays within ``max_offset`` of a cell on every axis.
"""

from __future__ import annotations

import functools

import warp as wp

from .random import random_key, random_uniform, random_uniform2, random_uniform3
from .sampling import INV_PI, cosine_hemisphere, spherical_fibonacci, to_world, uniform_rotation
from .scene import (
    LIGHT_ENVIRONMENT,
    LIGHT_SUN,
    RAY_FAR,
    LightSample,
    SceneData,
    add_escaped_light,
    emission_weight,
    no_light_sample,
    sample_distant_light,
    sample_emitter_light,
    surface_albedo_at,
    surface_emission,
)
from .lattice import vec8f
from .octahedral import octahedral_texel_direction
from .sh import sh_basis_func

wp.set_module_options({"enable_backward": False})

#: The ``ray`` field of the key that draws each probe's per-pass rotation.
ROTATION_STREAM = 2147483647
#: Pass indices at and above this draw the rays of the inside-geometry classification.
CLASSIFY_PASS_BASE = 1073741824
#: Coefficient count of the hit-distance moments (SH order 1).
VISIBILITY_COEFFS = 4


@wp.func
def probe_ray_direction(seed: int, probe: int, pass_index: int, ray: int, ray_count: int) -> wp.vec3:
    """Direction of ray ``ray`` of ``ray_count`` of probe ``probe`` in pass ``pass_index`` (volume frame)."""
    rot_key = random_key(seed, probe, pass_index, ROTATION_STREAM, 0)
    q = uniform_rotation(random_uniform3(rot_key, 0))
    return wp.quat_rotate(q, spherical_fibonacci(ray, ray_count))


@wp.func
def max3(v: wp.vec3) -> float:
    return wp.max(v[0], wp.max(v[1], v[2]))


UNIFORM_SPHERE_PDF = wp.constant(0.07957747154594767)  # 1 / (4 pi)


@wp.func
def roulette_survival(throughput: wp.vec3, u: float) -> float:
    """Russian roulette: the probability the path survived with uniform ``u``, or 0 where it ends."""
    survive = wp.min(max3(throughput), 0.95)
    if u >= survive:
        return 0.0
    return survive


@wp.func
def trace_from_hit(
    scene: SceneData,
    x: wp.vec3,
    ng: wp.vec3,
    tri: int,
    bary_u: float,
    bary_v: float,
    wo: wp.vec3,
    seed: int,
    probe: int,
    pass_index: int,
    ray: int,
    bounces: int,
    rr_start: int,
    ray_epsilon: float,
) -> wp.vec4:
    """Radiance reflected towards ``wo`` at surface point ``x`` (geometric normal ``ng``, triangle ``tri``,
    barycentrics ``bary_u, bary_v`` as ``wp.mesh_query_ray`` gives them, for the texture lookup).

    The point's own emission is not included (the caller weights it). Returns ``(r, g, b,
    segments)`` with ``segments`` the rays traced (shadow and continuation).
    """
    radiance = wp.vec3(0.0)
    segments = int(0)
    throughput = wp.vec3(1.0)
    depth = int(1)
    while depth <= bounces:
        # two-sided Lambertian: reflect on the side the path arrived from
        n = ng
        if wp.dot(ng, wo) < 0.0:
            n = -ng
        albedo = surface_albedo_at(scene, tri, bary_u, bary_v)
        key = random_key(seed, probe, pass_index, ray, depth)
        p = x + n * ray_epsilon  # every new ray leaves on the n side: offset along the geometric normal
        f_scale = wp.cw_mul(throughput, albedo) * INV_PI  # throughput * f
        # next-event estimates against cosine sampling (density cos / pi)
        if scene.emitter_count > 0:
            ls = sample_emitter_light(scene, p, n, True, f_scale, INV_PI, random_uniform3(key, 0), ray_epsilon)
            radiance = radiance + ls.value
            segments += ls.segments
        if scene.env_present != 0:
            ls = sample_distant_light(scene, LIGHT_ENVIRONMENT, p, n, True, f_scale, INV_PI,
                                      random_uniform2(key, 3), True)
            radiance = radiance + ls.value
            segments += ls.segments
        if scene.sun_present != 0:
            ls = sample_distant_light(scene, LIGHT_SUN, p, n, True, f_scale, INV_PI, random_uniform2(key, 5), True)
            radiance = radiance + ls.value
            segments += ls.segments

        # continue by cosine sampling: f cos / pdf = albedo
        wi = wp.normalize(to_world(cosine_hemisphere(random_uniform2(key, 7)), n))
        pdf_bsdf = wp.max(wp.dot(n, wi), 0.0) * INV_PI
        throughput = wp.cw_mul(throughput, albedo)
        if depth >= rr_start:
            survive = roulette_survival(throughput, random_uniform(key, 9))
            if survive == 0.0:
                break
            throughput = throughput / survive
        if max3(throughput) <= 0.0:
            break

        segments += 1
        q = wp.mesh_query_ray(scene.mesh, p, wi, RAY_FAR)
        if not q.result:
            radiance = add_escaped_light(scene, radiance, throughput, wi, pdf_bsdf)
            break
        tri = q.face
        bary_u = q.u
        bary_v = q.v
        ng = q.normal
        x = p + wi * q.t
        le = surface_emission(scene, tri)
        if max3(le) > 0.0:
            radiance = radiance + wp.cw_mul(throughput, le) * emission_weight(scene, tri, ng, wi, q.t, pdf_bsdf)
        wo = -wi
        depth += 1
    return wp.vec4(radiance[0], radiance[1], radiance[2], float(segments))


@wp.func
def store_light_sample(sample: LightSample, to_local: wp.mat33, slot: int, directions: wp.array(dtype=wp.vec3),
                       values: wp.array(dtype=wp.vec3)) -> int:
    """Write ``sample`` (its direction turned to the volume frame) at ``slot`` of the light buffers; returns its
    shadow rays."""
    directions[slot] = to_local * sample.direction
    values[slot] = sample.value
    return sample.segments


@wp.func
def probe_light_samples(scene: SceneData, origin: wp.vec3, key: wp.uint32, to_local: wp.mat33, ray_epsilon: float,
                        has_geometry: bool, slot: int, directions: wp.array(dtype=wp.vec3),
                        values: wp.array(dtype=wp.vec3)) -> int:
    """One sample of each light type seen from the probe (vertex 0), MIS against the ray directions, stored at
    ``slot .. slot + 2`` (emitters, environment, sun); returns the shadow rays traced."""
    one = wp.vec3(1.0)
    no_normal = wp.vec3(0.0)
    emitter = no_light_sample()
    if has_geometry and scene.emitter_count > 0:
        emitter = sample_emitter_light(scene, origin, no_normal, False, one, UNIFORM_SPHERE_PDF,
                                       random_uniform3(key, 0), ray_epsilon)
    environment = no_light_sample()
    if scene.env_present != 0:
        environment = sample_distant_light(scene, LIGHT_ENVIRONMENT, origin, no_normal, False, one,
                                           UNIFORM_SPHERE_PDF, random_uniform2(key, 3), has_geometry)
    sun = no_light_sample()
    if scene.sun_present != 0:
        sun = sample_distant_light(scene, LIGHT_SUN, origin, no_normal, False, one, UNIFORM_SPHERE_PDF,
                                   random_uniform2(key, 5), has_geometry)
    segments = store_light_sample(emitter, to_local, slot, directions, values)
    segments += store_light_sample(environment, to_local, slot + 1, directions, values)
    return segments + store_light_sample(sun, to_local, slot + 2, directions, values)


@wp.struct
class ProbeRay:
    """What one probe ray found: radiance along it, hit distance (clamped), back-face flag, segments traced."""

    radiance: wp.vec3
    distance: float
    backface: int
    segments: int


@wp.func
def trace_probe_ray(scene: SceneData, origin: wp.vec3, w: wp.vec3, max_distance: float, seed: int, probe: int,
                    pass_index: int, ray: int, bounces: int, rr_start: int, ray_epsilon: float) -> ProbeRay:
    """Probe ray ``w``: emission at its first hit and the path traced on from there (:func:`trace_from_hit`), or
    the sky it escapes to, each MIS weighted against light sampling."""
    out = sky_probe_ray(scene, w, max_distance)
    hit = wp.mesh_query_ray(scene.mesh, origin, w, RAY_FAR)
    if not hit.result:
        return out
    out.distance = wp.min(hit.t, max_distance)
    if hit.sign < 0.0:
        out.backface = 1
    le = wp.vec3(0.0)
    emitted = surface_emission(scene, hit.face)
    if max3(emitted) > 0.0:
        le = emitted * emission_weight(scene, hit.face, hit.normal, w, hit.t, UNIFORM_SPHERE_PDF)
    result = trace_from_hit(scene, origin + w * hit.t, hit.normal, hit.face, hit.u, hit.v, -w, seed, probe,
                            pass_index, ray, bounces, rr_start, ray_epsilon)
    out.radiance = le + wp.vec3(result[0], result[1], result[2])
    out.segments = 1 + int(result[3])
    return out


@wp.func
def sky_probe_ray(scene: SceneData, w: wp.vec3, max_distance: float) -> ProbeRay:
    """Probe ray ``w`` that meets no geometry: the environment and sun along it, MIS weighted."""
    out = ProbeRay()
    out.radiance = add_escaped_light(scene, wp.vec3(0.0), wp.vec3(1.0), w, UNIFORM_SPHERE_PDF)
    out.distance = max_distance
    out.backface = 0
    out.segments = 1
    return out


@functools.lru_cache(maxsize=None)
def trace_kernel(has_geometry: bool):
    """Kernel: one thread per (pass, active probe, ray) of one or more consecutive passes.

    Inputs: ``base``, ``scene``, ``positions [brick]`` (world, offsets applied),
    ``slots [active]``, ``brick_start`` (global index of brick probe 0), ``grid_rotation``,
    ``seed``, ``first_pass``, ``ray_count``, ``bounces``, ``rr_start``, ``ray_epsilon``,
    ``max_distance``. Thread ``t`` traces ray ``t % ray_count`` of slot
    ``(t // ray_count) % active`` in pass ``first_pass + t // (active * ray_count)``; a ray's
    result depends only on (seed, probe, pass, ray), so launching passes together or one by
    one gives the same bits. Outputs ``[passes * active * ray_count]``: ``directions`` (volume frame),
    ``radiance`` (along the ray, light seen directly weighted by MIS), ``distance`` (hit
    distance clamped to ``max_distance``; misses ``max_distance``), ``backface`` (1 for a
    first hit on a back face), ``segments``; and ``[active * ray_count * 3]``
    ``light_directions`` (volume frame) and ``light_values``: one sample of each light type
    (emitters, environment, sun) seen from the probe, as ``L_e w / pdf`` with ``w`` its MIS
    weight against the uniform marginal density ``1 / (4 pi)`` of the ray directions (zero
    where occluded or absent).
    Without geometry (a sky-only bake) nothing is occluded and the mesh is never queried.
    """
    HAS_GEOMETRY = bool(has_geometry)

    def trace(
        base: int,
        scene: SceneData,
        positions: wp.array(dtype=wp.vec3),
        slots: wp.array(dtype=wp.int32),
        brick_start: int,
        grid_rotation: wp.mat33,
        seed: int,
        first_pass: int,
        ray_count: int,
        bounces: int,
        rr_start: int,
        ray_epsilon: float,
        max_distance: float,
        directions: wp.array(dtype=wp.vec3),
        radiance: wp.array(dtype=wp.vec3),
        distance: wp.array(dtype=float),
        backface: wp.array(dtype=wp.int32),
        segments: wp.array(dtype=wp.int32),
        light_directions: wp.array(dtype=wp.vec3),
        light_values: wp.array(dtype=wp.vec3),
    ):
        tid = base + wp.tid()
        per_pass = slots.shape[0] * ray_count
        pass_offset = tid // per_pass
        pass_index = first_pass + pass_offset
        within = tid - pass_offset * per_pass
        slot = within // ray_count
        ray = within - slot * ray_count
        local_probe = slots[slot]
        probe = brick_start + local_probe
        origin = positions[local_probe]
        to_local = wp.transpose(grid_rotation)
        d_local = probe_ray_direction(seed, probe, pass_index, ray, ray_count)
        w = wp.normalize(grid_rotation * d_local)
        directions[tid] = d_local
        key = random_key(seed, probe, pass_index, ray, 0)
        light_segments = probe_light_samples(scene, origin, key, to_local, ray_epsilon, HAS_GEOMETRY, 3 * tid,
                                             light_directions, light_values)
        if wp.static(HAS_GEOMETRY):
            found = trace_probe_ray(scene, origin, w, max_distance, seed, probe, pass_index, ray, bounces, rr_start,
                                    ray_epsilon)
        else:
            found = sky_probe_ray(scene, w, max_distance)
        radiance[tid] = found.radiance
        distance[tid] = found.distance
        backface[tid] = found.backface
        segments[tid] = light_segments + found.segments

    name = "bake_trace_geometry" if HAS_GEOMETRY else "bake_trace_sky"
    return wp.kernel(trace, module="unique", enable_backward=False, name=name)


@functools.lru_cache(maxsize=None)
def accumulate_kernel(order: int):
    """Kernel: one thread per active probe; adds this pass's SH estimates to the brick's sums.

    Inputs: ``base``, ``slots [active]``, ``ray_count``, ``ray_base`` (the pass's first ray in
    the buffers: ``pass_offset * active * ray_count``), ``weight`` (``4 pi / ray_count``),
    ``light_weight`` (``1 / ray_count``), and the ray buffers of :func:`trace_kernel`: the
    estimate is ``weight sum_i L_i Y(w_i) + light_weight sum_i sum_k V_ik Y(d_ik)``. In-out, indexed by
    brick-local probe: ``coeff_sum``/``coeff_sum_sq`` ``[brick, coeff_count, 3]`` float64
    (sums over passes of the pass estimates and their squares), ``visibility_sum``
    ``[brick, 4, 2]`` float64 (pass estimates of the order-1 SH of d and d^2),
    ``backface_count`` and ``pass_count`` ``[brick]`` int32, ``segment_count`` ``[brick]`` int64.
    """
    ORDER = int(order)
    COUNT = (ORDER + 1) ** 2
    basis = sh_basis_func(ORDER)
    vis_basis = sh_basis_func(1)
    vec_t = wp.types.vector(length=COUNT, dtype=wp.float32)

    def accumulate(
        base: int,
        slots: wp.array(dtype=wp.int32),
        ray_count: int,
        ray_base: int,
        weight: float,
        light_weight: float,
        directions: wp.array(dtype=wp.vec3),
        radiance: wp.array(dtype=wp.vec3),
        distance: wp.array(dtype=float),
        backface: wp.array(dtype=wp.int32),
        segments: wp.array(dtype=wp.int32),
        light_directions: wp.array(dtype=wp.vec3),
        light_values: wp.array(dtype=wp.vec3),
        coeff_sum: wp.array3d(dtype=wp.float64),
        coeff_sum_sq: wp.array3d(dtype=wp.float64),
        visibility_sum: wp.array3d(dtype=wp.float64),
        backface_count: wp.array(dtype=wp.int32),
        pass_count: wp.array(dtype=wp.int32),
        segment_count: wp.array(dtype=wp.int64),
    ):
        slot = base + wp.tid()
        p = slots[slot]
        acc_r = vec_t()
        acc_g = vec_t()
        acc_b = vec_t()
        acc_d = wp.vec4()
        acc_d2 = wp.vec4()
        backs = int(0)
        segs = wp.int64(0)
        start = ray_base + slot * ray_count
        for j in range(ray_count):
            i = start + j
            d = directions[i]
            y = basis(d)
            le = radiance[i]
            acc_r = acc_r + y * le[0]
            acc_g = acc_g + y * le[1]
            acc_b = acc_b + y * le[2]
            y1 = vis_basis(d)
            t = distance[i]
            y1v = wp.vec4(y1[0], y1[1], y1[2], y1[3])
            acc_d = acc_d + y1v * t
            acc_d2 = acc_d2 + y1v * (t * t)
            backs += backface[i]
            segs += wp.int64(segments[i])
        lacc_r = vec_t()
        lacc_g = vec_t()
        lacc_b = vec_t()
        for j in range(3 * ray_count):
            i = 3 * start + j
            v = light_values[i]
            if v[0] != 0.0 or v[1] != 0.0 or v[2] != 0.0:
                y = basis(light_directions[i])
                lacc_r = lacc_r + y * v[0]
                lacc_g = lacc_g + y * v[1]
                lacc_b = lacc_b + y * v[2]
        for k in range(COUNT):
            er = wp.float64(acc_r[k] * weight + lacc_r[k] * light_weight)
            eg = wp.float64(acc_g[k] * weight + lacc_g[k] * light_weight)
            eb = wp.float64(acc_b[k] * weight + lacc_b[k] * light_weight)
            coeff_sum[p, k, 0] = coeff_sum[p, k, 0] + er
            coeff_sum[p, k, 1] = coeff_sum[p, k, 1] + eg
            coeff_sum[p, k, 2] = coeff_sum[p, k, 2] + eb
            coeff_sum_sq[p, k, 0] = coeff_sum_sq[p, k, 0] + er * er
            coeff_sum_sq[p, k, 1] = coeff_sum_sq[p, k, 1] + eg * eg
            coeff_sum_sq[p, k, 2] = coeff_sum_sq[p, k, 2] + eb * eb
        for k in range(4):
            visibility_sum[p, k, 0] = visibility_sum[p, k, 0] + wp.float64(acc_d[k] * weight)
            visibility_sum[p, k, 1] = visibility_sum[p, k, 1] + wp.float64(acc_d2[k] * weight)
        backface_count[p] = backface_count[p] + backs
        pass_count[p] = pass_count[p] + 1
        segment_count[p] = segment_count[p] + segs

    return wp.kernel(accumulate, module="unique", enable_backward=False, name=f"bake_accumulate_o{ORDER}")


#: Texels of one probe's visibility map that one thread of :func:`visibility_map_kernel` filters (SIMD lanes).
MAP_LANES = 8


@wp.func
def _texel_centre(texel: int, map_size: int) -> wp.vec3:
    """Centre direction of texel ``texel`` (row-major) of a ``map_size`` map; texels past the map give +z."""
    if texel >= map_size * map_size:
        return wp.vec3(0.0, 0.0, 1.0)
    row = texel // map_size
    return octahedral_texel_direction(texel - row * map_size, row, map_size)


@wp.kernel
def visibility_map_kernel(
    base: int,
    slots: wp.array(dtype=wp.int32),
    ray_count: int,
    ray_base: int,
    map_size: int,
    sharpness: float,
    min_cosine: float,
    directions: wp.array(dtype=wp.vec3),
    distance: wp.array(dtype=float),
    map_sum: wp.array3d(dtype=wp.float64),
):
    """Kernel: one thread per (active probe, group of :data:`MAP_LANES` texels of its octahedral map).

    Adds one pass's rays to each texel's float64 sums ``map_sum[probe, texel]`` of
    ``(w, w d, w d^2)``, ``w = cos^sharpness`` of the angle between the ray and the texel's
    centre (DDGI's distance filter), for rays with ``cos > min_cosine``. The group's texels
    are the lanes of ``vec8f`` values, so the cosines of one ray against eight centres are one
    vector operation; each texel still sums its rays in ray order, so the sums are
    deterministic. ``directions`` and ``distance`` are :func:`trace_kernel`'s buffers (volume
    frame), the pass starting at ``ray_base``. Launch ``active * ceil(map_size^2 / MAP_LANES)``.
    """
    tid = base + wp.tid()
    texels = map_size * map_size
    groups = (texels + MAP_LANES - 1) // MAP_LANES
    slot = tid // groups
    first = (tid - slot * groups) * MAP_LANES
    p = slots[slot]
    cx = vec8f()
    cy = vec8f()
    cz = vec8f()
    for k in range(MAP_LANES):
        c = _texel_centre(first + k, map_size)
        cx[k] = c[0]
        cy[k] = c[1]
        cz[k] = c[2]
    sw = vec8f()
    sd = vec8f()
    sd2 = vec8f()
    start = ray_base + slot * ray_count
    for j in range(ray_count):
        d = directions[start + j]
        cosines = cx * d[0] + cy * d[1] + cz * d[2]
        near = int(0)
        for k in range(MAP_LANES):
            near = near | int(cosines[k] > min_cosine)
        if near != 0:  # most rays are far from all eight centres
            t = distance[start + j]
            for k in range(MAP_LANES):
                if cosines[k] > min_cosine:
                    w = wp.pow(cosines[k], sharpness)
                    sw[k] = sw[k] + w
                    sd[k] = sd[k] + w * t
                    sd2[k] = sd2[k] + w * t * t
    for k in range(MAP_LANES):
        texel = first + k
        if texel < texels:
            map_sum[p, texel, 0] = map_sum[p, texel, 0] + wp.float64(sw[k])
            map_sum[p, texel, 1] = map_sum[p, texel, 1] + wp.float64(sd[k])
            map_sum[p, texel, 2] = map_sum[p, texel, 2] + wp.float64(sd2[k])


@wp.kernel
def classify_kernel(
    base: int,
    scene: SceneData,
    positions: wp.array(dtype=wp.vec3),
    slots: wp.array(dtype=wp.int32),
    brick_start: int,
    seed: int,
    pass_index: int,
    ray_count: int,
    grid_rotation: wp.mat33,
    directions: wp.array(dtype=wp.vec3),
    distance: wp.array(dtype=float),
    backface: wp.array(dtype=wp.int32),
):
    """First hits only, one thread per (active probe, ray): world ``directions``, ``distance``
    (``RAY_FAR`` for misses) and ``backface`` (1 on a back face), for the inside test. The
    directions are drawn in the volume's frame and turned to world, as the bake's probe rays
    are, so a turned scene with its turned grid relocates its probes alike."""
    tid = base + wp.tid()
    slot = tid // ray_count
    ray = tid - slot * ray_count
    local_probe = slots[slot]
    probe = brick_start + local_probe
    w = wp.normalize(grid_rotation * probe_ray_direction(seed, probe, pass_index, ray, ray_count))
    directions[tid] = w
    hit = wp.mesh_query_ray(scene.mesh, positions[local_probe], w, RAY_FAR)
    t = RAY_FAR
    back = int(0)
    if hit.result:
        t = hit.t
        if hit.sign < 0.0:
            back = 1
    distance[tid] = t
    backface[tid] = back


@wp.kernel
def relocate_kernel(
    base: int,
    slots: wp.array(dtype=wp.int32),
    ray_count: int,
    directions: wp.array(dtype=wp.vec3),
    distance: wp.array(dtype=float),
    backface: wp.array(dtype=wp.int32),
    backface_threshold: float,
    clearance: float,
    frontface_clearance: float,
    max_offset: wp.vec3,
    grid_rotation: wp.mat33,
    offsets: wp.array(dtype=wp.vec3),
    inside: wp.array(dtype=wp.int32),
    backface_fraction: wp.array(dtype=float),
):
    """One thread per active probe: the inside test and DDGI's moves (RTXGI's probe relocation).

    Inside (back-face fraction over ``backface_threshold``): through the closest back face, ``clearance``
    past it. Outside, with a front face closer than ``frontface_clearance`` (0: never): towards the
    farthest front face (or miss), by what the closest one lacks of the clearance and at most half the
    way there, unless the farthest lies on the closest one's side. ``offsets`` (world, per brick-local
    probe) is updated in place when the move keeps ``|rotation^T offset| <= max_offset`` per axis;
    ``inside`` and ``backface_fraction`` are written for the probe.
    """
    slot = base + wp.tid()
    p = slots[slot]
    backs = int(0)
    closest_back = RAY_FAR
    closest_dir = wp.vec3(0.0)
    closest_front = RAY_FAR
    closest_front_dir = wp.vec3(0.0)
    farthest = float(-1.0)
    farthest_dir = wp.vec3(0.0)
    start = slot * ray_count
    for j in range(ray_count):
        i = start + j
        if backface[i] != 0:
            backs += 1
            if distance[i] < closest_back:
                closest_back = distance[i]
                closest_dir = directions[i]
        else:
            if distance[i] < closest_front:
                closest_front = distance[i]
                closest_front_dir = directions[i]
            if distance[i] > farthest:
                farthest = distance[i]
                farthest_dir = directions[i]
    fraction = float(backs) / float(ray_count)
    backface_fraction[p] = fraction
    is_inside = int(0)
    proposed = offsets[p]
    if fraction > backface_threshold and backs > 0:
        is_inside = 1
        proposed = offsets[p] + closest_dir * (closest_back + clearance)
    elif closest_front < frontface_clearance and farthest > 0.0:
        if wp.dot(closest_front_dir, farthest_dir) <= 0.0:
            step = wp.min(frontface_clearance - closest_front, 0.5 * farthest)
            proposed = offsets[p] + farthest_dir * step
    local = wp.transpose(grid_rotation) * proposed
    if wp.abs(local[0]) <= max_offset[0] and wp.abs(local[1]) <= max_offset[1] and wp.abs(local[2]) <= max_offset[2]:
        offsets[p] = proposed
    inside[p] = is_inside


@wp.kernel
def cast_rays_kernel(
    base: int,
    mesh: wp.uint64,
    origins: wp.array(dtype=wp.vec3),
    directions: wp.array(dtype=wp.vec3),
    t_out: wp.array(dtype=float),
    face_out: wp.array(dtype=wp.int32),
):
    """Bare closest-hit queries (``t = inf``-like ``RAY_FAR`` and face -1 on a miss), for benchmarks."""
    i = base + wp.tid()
    hit = wp.mesh_query_ray(mesh, origins[i], directions[i], RAY_FAR)
    if hit.result:
        t_out[i] = hit.t
        face_out[i] = hit.face
    else:
        t_out[i] = RAY_FAR
        face_out[i] = -1


@wp.kernel
def cast_shadow_rays_kernel(
    base: int,
    mesh: wp.uint64,
    origins: wp.array(dtype=wp.vec3),
    directions: wp.array(dtype=wp.vec3),
    max_t: float,
    occluded: wp.array(dtype=wp.int32),
):
    """Bare any-hit queries up to ``max_t`` (1 where occluded), for benchmarks."""
    i = base + wp.tid()
    occluded[i] = 0
    if wp.mesh_query_ray_anyhit(mesh, origins[i], directions[i], max_t):
        occluded[i] = 1
