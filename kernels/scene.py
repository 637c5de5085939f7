"""The scene on a Warp device: one struct every bake kernel takes, and the light functions.

:func:`shprobe.scene.device.upload_scene` (or ``Scene.to_warp(device)``) fills a
:class:`SceneData` and keeps its arrays alive; kernels take ``warp_scene.data``. One kernel
handles every scene: the environment and the sun are present or not by a flag, and the
emitter list may be empty (``emitter_count == 0``).

``SceneData`` fields
--------------------
Geometry and materials:
    ``mesh`` (wp.uint64, for ``wp.mesh_query_ray``), ``positions`` (``[V]`` vec3),
    ``indices`` (``[3 T]`` int32, flat as ``wp.Mesh`` takes), ``triangle_count``,
    ``material_ids`` (``[T]`` int32), ``albedo`` and ``emission`` (``[M]`` vec3: transport
    albedo ``base_color * (1 - metallic)``, averaged over the texture if there is one, and
    emitted radiance; emitters are two-sided).
Textures (base colour, see :mod:`shprobe.scene` for the lookup rule):
    ``albedo_factor`` (``[M]`` vec3: ``base_color * (1 - metallic)``, which a texel
    multiplies), ``material_texture`` (``[M]`` int32 texture index, -1 untextured),
    ``texture_offset``, ``texture_width``, ``texture_height`` (``[K]`` int32: where each
    texture's rows start in ``texels`` and its size), ``texels`` (every texture's linear RGB,
    row-major, row 0 at the image top, one after another), ``uvs`` (``[3 T]`` vec2: each
    triangle's corners, as ``indices``). Untextured scenes: one-entry dummies.
Environment (lat-long, mapping of :mod:`shprobe.conventions`):
    ``env_present`` (int 0/1), ``env_image`` (``[H, W]`` array2d of vec3),
    ``env_width``, ``env_height``, ``env_intensity``, ``env_cos_rot``, ``env_sin_rot``
    (world d sees the map at ``R_y(-rotation) d``), ``env_marginal_cdf`` (``[H + 1]``),
    ``env_conditional_cdf`` (``[H, W + 1]``), ``env_pdf`` (``[H, W]`` solid-angle pdf of
    each texel), ``env_cos_edges`` (``[H + 1]`` cos(theta) at row edges).
    Absent: a 1x1 black image and valid one-texel tables.
Sun:
    ``sun_present``, ``sun_direction`` (towards the sun), ``sun_radiance`` (vec3),
    ``sun_cos_half`` (cos of the half-angle), ``sun_one_minus_cos`` (``1 - cos``, computed
    in float64: the real sun's is 1e-5, too close to 1 for float32), ``sun_pdf`` (``1 / solid angle``),
    ``sun_tangent``, ``sun_bitangent`` (the cone's frame).
Emitters (power-sampled light list):
    ``emitter_count``, ``emitter_triangles`` (``[E]`` scene triangle ids),
    ``emitter_cdf`` (``[E + 1]``, leading 0), ``emitter_pdf_area`` (``[E]``),
    ``triangle_pdf_area`` (``[T]``: area pdf by scene triangle, 0 for non-emitters),
    ``emitter_total_weight`` (``sum(area * luminance)``). Absent: one-entry dummies.

Functions (all ``@wp.func``, same uniforms-to-sample mapping as the numpy methods of
:mod:`shprobe.scene`)
----------------------------------------------------------------------------------
``env_radiance(scene, d) -> vec3`` bilinear, times intensity (zero when absent);
``env_sample(scene, u1, u2) -> DirectionSample`` (``direction``, ``pdf`` per sr);
``env_pdf(scene, d) -> float``;
``sun_sample(scene, u1, u2) -> DirectionSample``; ``sun_pdf(scene, d)``;
``in_sun_cone(scene, d) -> bool``; ``sun_radiance(scene, d) -> vec3`` (radiance if inside);
``emitter_sample(scene, u1, u2, u3) -> EmitterSample`` (``point``, ``normal`` (the
counter-clockwise front normal; emission is two-sided, so weigh by ``|cos|``),
``radiance``, ``pdf_area``, ``triangle``); ``emitter_pdf_area(scene, tri) -> float``;
``surface_albedo(scene, tri)`` (the material's albedo, averaged over its texture),
``surface_albedo_at(scene, tri, bary_u, bary_v)`` (the albedo at a hit, texture sampled at
its ``uv``; ``bary_u, bary_v`` are ``wp.mesh_query_ray``'s, the weights of corners 0 and 1),
``texture_sample(scene, texture, uv)`` (bilinear, REPEAT), ``surface_emission(scene, tri)``,
``triangle_normal(scene, tri)``; ``cdf_search(cdf, offset, n, u) -> int``,
``cdf_search_row`` and ``cdf_fraction`` for piecewise-constant tables (frames around a normal
are in :mod:`shprobe.kernels.sampling`). Light seen from a point (a probe or a path vertex),
each MIS weighted against the other strategy: ``sample_emitter_light`` and
``sample_distant_light`` (one :class:`LightSample` of the emitters, or of the environment or
sun), ``add_escaped_light`` (what a ray leaving the scene sees) and ``emission_weight`` (an
emitter hit by a ray).

Precision: tables are float32 here and float64 in numpy, so a uniform within ~1e-7 of a
CDF edge may pick the neighbouring bin; ``in_sun_cone`` compares float32 cosines, which
resolves the real sun's cone (``1 - cos = 1.07e-5``) to about 1 %.
"""

from __future__ import annotations

import warp as wp

from .latlong import direction_to_latlong
from .sampling import TWO_PI, power_heuristic

__all__ = [
    "SceneData",
    "DirectionSample",
    "EmitterSample",
    "env_radiance",
    "env_sample",
    "env_pdf",
    "sun_sample",
    "sun_pdf",
    "in_sun_cone",
    "sun_radiance",
    "emitter_sample",
    "emitter_pdf_area",
    "surface_albedo",
    "surface_albedo_at",
    "texture_sample",
    "surface_emission",
    "triangle_normal",
    "cdf_search",
    "cdf_search_row",
    "cdf_fraction",
    "LightSample",
    "sample_emitter_light",
    "sample_distant_light",
    "add_escaped_light",
    "emission_weight",
]


@wp.struct
class SceneData:
    mesh: wp.uint64
    positions: wp.array(dtype=wp.vec3)
    indices: wp.array(dtype=wp.int32)
    triangle_count: int
    material_ids: wp.array(dtype=wp.int32)
    albedo: wp.array(dtype=wp.vec3)
    emission: wp.array(dtype=wp.vec3)

    albedo_factor: wp.array(dtype=wp.vec3)
    material_texture: wp.array(dtype=wp.int32)
    texture_offset: wp.array(dtype=wp.int32)
    texture_width: wp.array(dtype=wp.int32)
    texture_height: wp.array(dtype=wp.int32)
    texels: wp.array(dtype=wp.vec3)
    uvs: wp.array(dtype=wp.vec2)

    env_present: int
    env_image: wp.array2d(dtype=wp.vec3)
    env_width: int
    env_height: int
    env_intensity: float
    env_cos_rot: float
    env_sin_rot: float
    env_marginal_cdf: wp.array(dtype=float)
    env_conditional_cdf: wp.array2d(dtype=float)
    env_pdf: wp.array2d(dtype=float)
    env_cos_edges: wp.array(dtype=float)

    sun_present: int
    sun_direction: wp.vec3
    sun_radiance: wp.vec3
    sun_cos_half: float
    sun_one_minus_cos: float
    sun_pdf: float
    sun_tangent: wp.vec3
    sun_bitangent: wp.vec3

    emitter_count: int
    emitter_triangles: wp.array(dtype=wp.int32)
    emitter_cdf: wp.array(dtype=float)
    emitter_pdf_area: wp.array(dtype=float)
    triangle_pdf_area: wp.array(dtype=float)
    emitter_total_weight: float


@wp.struct
class DirectionSample:
    direction: wp.vec3
    pdf: float


@wp.struct
class EmitterSample:
    point: wp.vec3
    normal: wp.vec3
    radiance: wp.vec3
    pdf_area: float
    triangle: int


ONE_BELOW_ONE = wp.constant(0.99999994)  # largest float32 below 1


@wp.func
def cdf_search(cdf: wp.array(dtype=float), offset: int, n: int, u: float) -> int:
    """Bin ``k`` in [0, n) with ``cdf[offset+k] <= u < cdf[offset+k+1]`` (numpy ``searchsorted(right) - 1``)."""
    lo = int(0)
    hi = n + 1
    while lo < hi:
        mid = (lo + hi) // 2
        if cdf[offset + mid] <= u:
            lo = mid + 1
        else:
            hi = mid
    return wp.clamp(lo - 1, 0, n - 1)


@wp.func
def cdf_search_row(cdf: wp.array2d(dtype=float), row: int, n: int, u: float) -> int:
    """:func:`cdf_search` in row ``row`` of a ``[rows, n + 1]`` table of CDFs."""
    lo = int(0)
    hi = n + 1
    while lo < hi:
        mid = (lo + hi) // 2
        if cdf[row, mid] <= u:
            lo = mid + 1
        else:
            hi = mid
    return wp.clamp(lo - 1, 0, n - 1)


@wp.func
def cdf_fraction(lo: float, hi: float, u: float) -> float:
    """Position of ``u`` in the bin ``[lo, hi)``, in [0, 1)."""
    t = float(0.0)
    if hi > lo:
        t = (u - lo) / (hi - lo)
    return wp.clamp(t, 0.0, ONE_BELOW_ONE)


@wp.func
def _env_to_map(scene: SceneData, d: wp.vec3) -> wp.vec3:
    # R_y(-rotation) d
    c = scene.env_cos_rot
    s = scene.env_sin_rot
    return wp.vec3(c * d[0] - s * d[2], d[1], s * d[0] + c * d[2])


@wp.func
def _env_to_world(scene: SceneData, d: wp.vec3) -> wp.vec3:
    # R_y(rotation) d
    c = scene.env_cos_rot
    s = scene.env_sin_rot
    return wp.vec3(c * d[0] + s * d[2], d[1], -s * d[0] + c * d[2])


@wp.func
def env_radiance(scene: SceneData, d: wp.vec3) -> wp.vec3:
    """Bilinear environment radiance along world unit direction ``d`` (zero when absent)."""
    if scene.env_present == 0:
        return wp.vec3(0.0)
    uv = direction_to_latlong(_env_to_map(scene, d))
    w = scene.env_width
    h = scene.env_height
    x = uv[0] * float(w) - 0.5
    y = uv[1] * float(h) - 0.5
    xf = wp.floor(x)
    yf = wp.floor(y)
    fx = x - xf
    fy = y - yf
    x0 = int(xf)
    y0 = int(yf)
    i0 = ((x0 % w) + w) % w
    i1 = (i0 + 1) % w
    j0 = wp.clamp(y0, 0, h - 1)
    j1 = wp.clamp(y0 + 1, 0, h - 1)
    img = scene.env_image
    top = img[j0, i0] * (1.0 - fx) + img[j0, i1] * fx
    bottom = img[j1, i0] * (1.0 - fx) + img[j1, i1] * fx
    return (top * (1.0 - fy) + bottom * fy) * scene.env_intensity


@wp.func
def env_sample(scene: SceneData, u1: float, u2: float) -> DirectionSample:
    """Importance-sample the environment: direction and solid-angle pdf (pdf 0 when absent)."""
    out = DirectionSample()
    if scene.env_present == 0:
        out.direction = wp.vec3(0.0, 1.0, 0.0)
        out.pdf = 0.0
        return out
    h = scene.env_height
    w = scene.env_width
    j = cdf_search(scene.env_marginal_cdf, 0, h, u1)
    fv = cdf_fraction(scene.env_marginal_cdf[j], scene.env_marginal_cdf[j + 1], u1)
    cond = scene.env_conditional_cdf
    i = cdf_search_row(cond, j, w, u2)
    fu = cdf_fraction(cond[j, i], cond[j, i + 1], u2)
    c0 = scene.env_cos_edges[j]
    c1 = scene.env_cos_edges[j + 1]
    cos_t = c0 + fv * (c1 - c0)
    sin_t = wp.sqrt(wp.max(0.0, 1.0 - cos_t * cos_t))
    phi = TWO_PI * ((float(i) + fu) / float(w) - 0.5)
    d = wp.vec3(sin_t * wp.sin(phi), cos_t, -sin_t * wp.cos(phi))
    out.direction = _env_to_world(scene, d)
    out.pdf = scene.env_pdf[j, i]
    return out


@wp.func
def env_pdf(scene: SceneData, d: wp.vec3) -> float:
    """Solid-angle pdf of :func:`env_sample` along world unit direction ``d`` (0 when absent)."""
    if scene.env_present == 0:
        return 0.0
    uv = direction_to_latlong(_env_to_map(scene, d))
    i = wp.clamp(int(uv[0] * float(scene.env_width)), 0, scene.env_width - 1)
    j = wp.clamp(int(uv[1] * float(scene.env_height)), 0, scene.env_height - 1)
    return scene.env_pdf[j, i]


@wp.func
def sun_sample(scene: SceneData, u1: float, u2: float) -> DirectionSample:
    """Uniform direction in the sun's cone: ``cos = 1 - u1 (1 - cos_half)``, ``phi = 2 pi u2`` (pdf 0 when absent)."""
    out = DirectionSample()
    if scene.sun_present == 0:
        out.direction = wp.vec3(0.0, 1.0, 0.0)
        out.pdf = 0.0
        return out
    # 1 - cos(theta) kept apart from 1: the real sun's 1 - cos(half) is 1e-5, below float32's resolution near 1
    x = u1 * scene.sun_one_minus_cos
    cos_t = 1.0 - x
    sin_t = wp.sqrt(wp.max(0.0, x * (2.0 - x)))
    phi = TWO_PI * u2
    out.direction = (
        scene.sun_tangent * (sin_t * wp.cos(phi)) + scene.sun_bitangent * (sin_t * wp.sin(phi)) + scene.sun_direction * cos_t
    )
    out.pdf = scene.sun_pdf
    return out


@wp.func
def in_sun_cone(scene: SceneData, d: wp.vec3) -> bool:
    """Whether world unit direction ``d`` sees the sun disc (False when absent)."""
    if scene.sun_present == 0:
        return False
    return wp.dot(d, scene.sun_direction) >= scene.sun_cos_half


@wp.func
def sun_pdf(scene: SceneData, d: wp.vec3) -> float:
    if in_sun_cone(scene, d):
        return scene.sun_pdf
    return 0.0


@wp.func
def sun_radiance(scene: SceneData, d: wp.vec3) -> wp.vec3:
    """The sun's radiance along ``d`` (zero outside the disc or when absent)."""
    if in_sun_cone(scene, d):
        return scene.sun_radiance
    return wp.vec3(0.0)


@wp.func
def triangle_normal(scene: SceneData, tri: int) -> wp.vec3:
    """Unit geometric normal of scene triangle ``tri`` (counter-clockwise front)."""
    p0 = scene.positions[scene.indices[3 * tri + 0]]
    p1 = scene.positions[scene.indices[3 * tri + 1]]
    p2 = scene.positions[scene.indices[3 * tri + 2]]
    return wp.normalize(wp.cross(p1 - p0, p2 - p0))


@wp.func
def surface_albedo(scene: SceneData, tri: int) -> wp.vec3:
    """Transport albedo of triangle ``tri``'s material (averaged over its texture, if any)."""
    return scene.albedo[scene.material_ids[tri]]


@wp.func
def _texel(scene: SceneData, texture: int, i: int, j: int) -> wp.vec3:
    return scene.texels[scene.texture_offset[texture] + j * scene.texture_width[texture] + i]


@wp.func
def texture_sample(scene: SceneData, texture: int, uv: wp.vec2) -> wp.vec3:
    """Bilinear texel lookup of texture ``texture`` at ``uv`` with REPEAT wrapping (origin top-left)."""
    w = scene.texture_width[texture]
    h = scene.texture_height[texture]
    x = (uv[0] - wp.floor(uv[0])) * float(w) - 0.5
    y = (uv[1] - wp.floor(uv[1])) * float(h) - 0.5
    xf = wp.floor(x)
    yf = wp.floor(y)
    fx = x - xf
    fy = y - yf
    i0 = ((int(xf) % w) + w) % w
    j0 = ((int(yf) % h) + h) % h
    i1 = (i0 + 1) % w
    j1 = (j0 + 1) % h
    top = _texel(scene, texture, i0, j0) * (1.0 - fx) + _texel(scene, texture, i1, j0) * fx
    bottom = _texel(scene, texture, i0, j1) * (1.0 - fx) + _texel(scene, texture, i1, j1) * fx
    return top * (1.0 - fy) + bottom * fy


@wp.func
def texture_at(scene: SceneData, tri: int, bary_u: float, bary_v: float) -> wp.vec3:
    """The base-colour texture of triangle ``tri``'s material at a point (barycentrics as
    :func:`surface_albedo_at`), or ``(1, 1, 1)`` when it has none: the factor the material's base colour is
    multiplied by there."""
    m = scene.material_ids[tri]
    texture = scene.material_texture[m]
    if texture < 0:
        return wp.vec3(1.0)
    uv = scene.uvs[3 * tri] * bary_u + scene.uvs[3 * tri + 1] * bary_v + scene.uvs[3 * tri + 2] * (1.0 - bary_u - bary_v)
    return texture_sample(scene, texture, uv)


@wp.func
def surface_albedo_at(scene: SceneData, tri: int, bary_u: float, bary_v: float) -> wp.vec3:
    """Transport albedo at a point of triangle ``tri``: its texture (if any) sampled at the point's ``uv``.

    ``bary_u, bary_v`` are ``wp.mesh_query_ray``'s barycentrics: the point is
    ``bary_u p0 + bary_v p1 + (1 - bary_u - bary_v) p2``. Untextured: :func:`surface_albedo`.
    """
    m = scene.material_ids[tri]
    if scene.material_texture[m] < 0:
        return scene.albedo[m]
    return wp.cw_mul(scene.albedo_factor[m], texture_at(scene, tri, bary_u, bary_v))


@wp.func
def surface_emission(scene: SceneData, tri: int) -> wp.vec3:
    """Emitted radiance of triangle ``tri``, either side (emitters are two-sided)."""
    return scene.emission[scene.material_ids[tri]]


@wp.func
def emitter_sample(scene: SceneData, u1: float, u2: float, u3: float) -> EmitterSample:
    """A point on the emitter list: ``u1`` picks the triangle by power, ``(u2, u3)`` the point.

    Barycentrics ``(1 - sqrt(u2), u3 sqrt(u2), rest)``; ``pdf_area`` per m^2 of the whole
    list (0 and triangle -1 when the scene has no emitters).
    """
    out = EmitterSample()
    if scene.emitter_count == 0:
        out.pdf_area = 0.0
        out.triangle = -1
        return out
    k = cdf_search(scene.emitter_cdf, 0, scene.emitter_count, u1)
    tri = scene.emitter_triangles[k]
    p0 = scene.positions[scene.indices[3 * tri + 0]]
    p1 = scene.positions[scene.indices[3 * tri + 1]]
    p2 = scene.positions[scene.indices[3 * tri + 2]]
    su = wp.sqrt(u2)
    b0 = 1.0 - su
    b1 = u3 * su
    b2 = 1.0 - b0 - b1
    out.point = p0 * b0 + p1 * b1 + p2 * b2
    out.normal = wp.normalize(wp.cross(p1 - p0, p2 - p0))
    out.radiance = surface_emission(scene, tri)
    out.pdf_area = scene.emitter_pdf_area[k]
    out.triangle = tri
    return out


@wp.func
def emitter_pdf_area(scene: SceneData, tri: int) -> float:
    """Area pdf of :func:`emitter_sample` at a point on scene triangle ``tri`` (0 for non-emitters)."""
    if tri < 0 or tri >= scene.triangle_count:
        return 0.0
    return scene.triangle_pdf_area[tri]


# --------------------------------------------------------------------------------------
# light seen from a point: one sample per light type, and what a ray that leaves the scene
# sees, each weighted by the power heuristic against the other strategy's direction density

#: Which distant light :func:`sample_distant_light` samples.
LIGHT_ENVIRONMENT = wp.constant(0)
LIGHT_SUN = wp.constant(1)
#: Farther than any scene: ``max_t`` of rays that may escape.
RAY_FAR = wp.constant(1.0e30)


@wp.struct
class LightSample:
    """A light sample seen from a point: world direction, ``f L_e cos w / pdf`` (zero where occluded), shadow rays."""

    direction: wp.vec3
    value: wp.vec3
    segments: int


@wp.func
def no_light_sample() -> LightSample:
    """The sample of an absent light: zero along +z, no shadow ray."""
    out = LightSample()
    out.direction = wp.vec3(0.0, 0.0, 1.0)
    out.value = wp.vec3(0.0)
    out.segments = 0
    return out


@wp.func
def receiver_cosine(n: wp.vec3, at_surface: bool, d: wp.vec3) -> float:
    """``cos`` between the normal and ``d`` at a surface; 1 at a probe, which sees every way."""
    if at_surface:
        return wp.dot(n, d)
    return 1.0


@wp.func
def sample_emitter_light(scene: SceneData, p: wp.vec3, n: wp.vec3, at_surface: bool, f_scale: wp.vec3,
                         other_pdf: float, u: wp.vec3, ray_epsilon: float) -> LightSample:
    """One emitter sample seen from ``p`` (uniforms ``u``), MIS against direction density ``other_pdf``
    (times ``cos`` at a surface of normal ``n``); ``f_scale``: throughput times BSDF (1 at a probe)."""
    out = no_light_sample()
    es = emitter_sample(scene, u[0], u[1], u[2])
    to_light = es.point - p
    dist2 = wp.dot(to_light, to_light)
    if es.pdf_area > 0.0 and dist2 > 4.0 * ray_epsilon * ray_epsilon:
        dist = wp.sqrt(dist2)
        wl = to_light / dist
        cos_x = receiver_cosine(n, at_surface, wl)
        cos_l = wp.abs(wp.dot(es.normal, wl))
        if cos_x > 0.0 and cos_l > 0.0:
            out.direction = wl
            out.segments = 1
            if not wp.mesh_query_ray_anyhit(scene.mesh, p, wl, dist - 2.0 * ray_epsilon):
                pdf_light = es.pdf_area * dist2 / cos_l
                pdf_other = other_pdf
                if at_surface:
                    pdf_other = cos_x * other_pdf
                mis = power_heuristic(pdf_light, pdf_other)
                out.value = wp.cw_mul(f_scale, es.radiance) * (cos_x * mis / pdf_light)
    return out


@wp.func
def distant_light_direction(scene: SceneData, light: int, u: wp.vec2) -> DirectionSample:
    """:func:`env_sample` or :func:`sun_sample`, by ``light``."""
    if light == LIGHT_ENVIRONMENT:
        return env_sample(scene, u[0], u[1])
    return sun_sample(scene, u[0], u[1])


@wp.func
def sample_distant_light(scene: SceneData, light: int, p: wp.vec3, n: wp.vec3, at_surface: bool, f_scale: wp.vec3,
                         other_pdf: float, u: wp.vec2, occluders: bool) -> LightSample:
    """One sample of the environment or the sun (``light``) seen from ``p``, as :func:`sample_emitter_light`;
    ``occluders``: test the mesh (False: a sky-only scene)."""
    out = no_light_sample()
    ds = distant_light_direction(scene, light, u)
    cos_x = receiver_cosine(n, at_surface, ds.direction)
    if cos_x > 0.0 and ds.pdf > 0.0:
        out.direction = ds.direction
        visible = True
        if occluders:
            out.segments = 1
            visible = not wp.mesh_query_ray_anyhit(scene.mesh, p, ds.direction, RAY_FAR)
        if visible:
            pdf_other = other_pdf
            if at_surface:
                pdf_other = cos_x * other_pdf
            mis = power_heuristic(ds.pdf, pdf_other)
            le = scene.sun_radiance
            if light == LIGHT_ENVIRONMENT:
                le = env_radiance(scene, ds.direction)
            out.value = wp.cw_mul(f_scale, le) * (cos_x * mis / ds.pdf)
    return out


@wp.func
def add_escaped_light(scene: SceneData, radiance: wp.vec3, throughput: wp.vec3, d: wp.vec3,
                      pdf_dir: float) -> wp.vec3:
    """``radiance`` plus ``throughput`` times the environment and sun seen along ``d`` by a ray that left the
    scene, drawn with solid-angle density ``pdf_dir``, MIS weighted against light sampling."""
    out = radiance
    if scene.env_present != 0:
        out = out + wp.cw_mul(throughput, env_radiance(scene, d)) * power_heuristic(pdf_dir, env_pdf(scene, d))
    if in_sun_cone(scene, d):
        out = out + wp.cw_mul(throughput, scene.sun_radiance) * power_heuristic(pdf_dir, scene.sun_pdf)
    return out


@wp.func
def emission_weight(scene: SceneData, tri: int, ng: wp.vec3, d: wp.vec3, t: float, pdf_dir: float) -> float:
    """MIS weight of the emission a ray along ``d`` of solid-angle density ``pdf_dir`` finds at distance ``t`` on
    triangle ``tri`` (normal ``ng``), against emitter sampling."""
    cos_l = wp.abs(wp.dot(ng, d))
    mis = float(1.0)
    if cos_l > 0.0:
        pdf_light = emitter_pdf_area(scene, tri) * t * t / cos_l
        mis = power_heuristic(pdf_dir, pdf_light)
    return mis
