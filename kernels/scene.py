"""The scene on a Warp device: one struct every bake kernel takes, and the light functions.

``Scene.to_warp(device)`` (or :func:`upload_scene`) returns a :class:`WarpScene` that keeps
the ``wp.Mesh`` and every array alive; pass ``warp_scene.data`` (a :class:`SceneData`) to
kernels. One kernel handles every scene: the environment and the sun are present or not by
a flag, and the emitter list may be empty (``emitter_count == 0``).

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
are in :mod:`shprobe.kernels.sampling`). :mod:`shprobe.kernels.lights` re-exports the light ones.

Precision: tables are float32 here and float64 in numpy, so a uniform within ~1e-7 of a
CDF edge may pick the neighbouring bin; ``in_sun_cone`` compares float32 cosines, which
resolves the real sun's cone (``1 - cos = 1.07e-5``) to about 1 %.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from .latlong import TWO_PI, direction_to_latlong

__all__ = [
    "SceneData",
    "DirectionSample",
    "EmitterSample",
    "WarpScene",
    "upload_scene",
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


class WarpScene:
    """A scene on a Warp device: keeps the ``wp.Mesh`` and arrays alive.

    ``.data`` is the :class:`SceneData` to pass to kernels, ``.mesh`` the ``wp.Mesh``,
    ``.device`` the device, ``.scene`` the host :class:`shprobe.scene.Scene`.
    """

    def __init__(self, scene, device, *, bvh_constructor: str = "sah", leaf_size: int | None = None):
        from shprobe._arrays import resolve_device
        from shprobe.errors import InvalidArgumentError

        device = resolve_device(device)
        if scene.triangle_count < 1:  # a zero-triangle wp.Mesh corrupts Warp's CUDA allocator
            raise InvalidArgumentError("scene", "has no triangles; refusing to build an empty wp.Mesh")
        if bvh_constructor not in ("sah", "median", "lbvh"):
            raise InvalidArgumentError("bvh_constructor", f"must be sah, median or lbvh, got {bvh_constructor!r}")
        if leaf_size is not None and int(leaf_size) < 1:
            raise InvalidArgumentError("leaf_size", f"must be at least 1, got {leaf_size}")
        if bvh_constructor == "lbvh" and device.is_cpu:
            bvh_constructor = "sah"  # Warp has no CPU LBVH builder and would warn
        self.scene = scene
        self.device = device
        self.bvh_constructor = bvh_constructor
        self.leaf_size = leaf_size

        def arr(a, dtype):
            return wp.array(np.ascontiguousarray(a), dtype=dtype, device=device)

        f32 = np.float32
        self.positions = arr(scene.positions.astype(f32), wp.vec3)
        self.indices = arr(scene.indices.astype(np.int32).reshape(-1), wp.int32)
        self.mesh = wp.Mesh(
            points=self.positions,
            indices=self.indices,
            bvh_constructor=bvh_constructor,
            bvh_leaf_size=None if leaf_size is None else int(leaf_size),
        )
        self.material_ids = arr(scene.material_ids.astype(np.int32), wp.int32)
        self.albedo = arr(np.array([m.diffuse_albedo for m in scene.materials], dtype=f32), wp.vec3)
        self.emission = arr(np.array([m.emission for m in scene.materials], dtype=f32), wp.vec3)
        self._upload_textures(scene, arr)

        d = SceneData()
        d.mesh = self.mesh.id
        d.positions = self.positions
        d.indices = self.indices
        d.triangle_count = scene.triangle_count
        d.material_ids = self.material_ids
        d.albedo = self.albedo
        d.emission = self.emission
        d.albedo_factor = self.albedo_factor
        d.material_texture = self.material_texture
        d.texture_offset = self.texture_offset
        d.texture_width = self.texture_width
        d.texture_height = self.texture_height
        d.texels = self.texels
        d.uvs = self.uvs

        env = scene.environment
        if env is not None:
            d.env_present = 1
            image = env.image.astype(f32)
            marginal, conditional, pdf, cos_edges = env.marginal_cdf, env.conditional_cdf, env.pdf_table, env.cos_edges
            d.env_intensity = float(env.intensity)
            d.env_cos_rot = float(np.cos(env.rotation))
            d.env_sin_rot = float(np.sin(env.rotation))
        else:
            d.env_present = 0
            image = np.zeros((1, 1, 3), f32)
            marginal = np.array([0.0, 1.0])
            conditional = np.array([[0.0, 1.0]])
            pdf = np.full((1, 1), 1.0 / (4.0 * np.pi))
            cos_edges = np.array([1.0, -1.0])
            d.env_intensity = 0.0
            d.env_cos_rot = 1.0
            d.env_sin_rot = 0.0
        self.env_image = arr(image, wp.vec3)
        self.env_marginal_cdf = arr(marginal.astype(f32), float)
        self.env_conditional_cdf = arr(conditional.astype(f32), float)
        self.env_pdf = arr(pdf.astype(f32), float)
        self.env_cos_edges = arr(cos_edges.astype(f32), float)
        d.env_image = self.env_image
        d.env_width = int(image.shape[1])
        d.env_height = int(image.shape[0])
        d.env_marginal_cdf = self.env_marginal_cdf
        d.env_conditional_cdf = self.env_conditional_cdf
        d.env_pdf = self.env_pdf
        d.env_cos_edges = self.env_cos_edges

        sun = scene.sun
        if sun is not None:
            t, b, n = sun.frame
            d.sun_present = 1
            d.sun_direction = wp.vec3(*n.astype(f32))
            d.sun_radiance = wp.vec3(*sun.radiance.astype(f32))
            d.sun_cos_half = float(sun.cos_half_angle)
            d.sun_one_minus_cos = float(sun.one_minus_cos_half_angle)
            d.sun_pdf = float(1.0 / sun.solid_angle)
            d.sun_tangent = wp.vec3(*t.astype(f32))
            d.sun_bitangent = wp.vec3(*b.astype(f32))
        else:
            d.sun_present = 0
            d.sun_direction = wp.vec3(0.0, 1.0, 0.0)
            d.sun_radiance = wp.vec3(0.0)
            d.sun_cos_half = 2.0  # no direction is inside
            d.sun_one_minus_cos = 0.0
            d.sun_pdf = 0.0
            d.sun_tangent = wp.vec3(1.0, 0.0, 0.0)
            d.sun_bitangent = wp.vec3(0.0, 0.0, -1.0)

        em = scene.emitters
        d.emitter_count = len(em)
        if len(em):
            tris, cdf, pdf_area = em.triangles, em.cdf_with_zero, em.pdf_area_of_emitter
        else:
            tris, cdf, pdf_area = np.zeros(1, np.int32), np.array([0.0, 1.0]), np.zeros(1)
        self.emitter_triangles = arr(tris.astype(np.int32), wp.int32)
        self.emitter_cdf = arr(cdf.astype(f32), float)
        self.emitter_pdf_area = arr(pdf_area.astype(f32), float)
        self.triangle_pdf_area = arr(em.pdf_area_by_triangle.astype(f32), float)
        d.emitter_triangles = self.emitter_triangles
        d.emitter_cdf = self.emitter_cdf
        d.emitter_pdf_area = self.emitter_pdf_area
        d.triangle_pdf_area = self.triangle_pdf_area
        d.emitter_total_weight = float(em.total_weight)
        self.data = d

    def _upload_textures(self, scene, arr) -> None:
        """The texture arrays of :class:`SceneData` (one-entry dummies when no material is textured)."""
        textures = scene.textures
        index = {id(t): k for k, t in enumerate(textures)}
        mats = scene.materials
        self.albedo_factor = arr(np.array([m.albedo_factor for m in mats], dtype=np.float32), wp.vec3)
        self.material_texture = arr(np.array([index.get(id(m.texture), -1) for m in mats], np.int32), wp.int32)
        if textures:
            sizes = np.array([t.width * t.height for t in textures], np.int64)
            offsets = np.concatenate([[0], np.cumsum(sizes)[:-1]])
            if int(sizes.sum()) >= 2**31:
                from shprobe.errors import InvalidArgumentError

                raise InvalidArgumentError("scene", "its textures hold 2**31 texels or more; too many to upload")
            texels = np.concatenate([t.image.reshape(-1, 3) for t in textures])
            widths = [t.width for t in textures]
            heights = [t.height for t in textures]
            uvs = scene.uvs.reshape(-1, 2)
        else:
            offsets, widths, heights = [0], [1], [1]
            texels, uvs = np.zeros((1, 3)), np.zeros((1, 2))
        self.texture_offset = arr(np.asarray(offsets, np.int32), wp.int32)
        self.texture_width = arr(np.asarray(widths, np.int32), wp.int32)
        self.texture_height = arr(np.asarray(heights, np.int32), wp.int32)
        self.texels = arr(np.asarray(texels, np.float32), wp.vec3)
        self.uvs = arr(np.asarray(uvs, np.float32), wp.vec2)

    @property
    def triangle_count(self) -> int:
        return self.scene.triangle_count

    def __repr__(self) -> str:
        return (
            f"WarpScene({self.scene.name!r}, triangles={self.triangle_count}, device={self.device}, "
            f"bvh={self.bvh_constructor})"
        )


def upload_scene(scene, device=None, *, bvh_constructor: str = "sah", leaf_size: int | None = None) -> WarpScene:
    """Upload a :class:`shprobe.scene.Scene` to ``device``: a :class:`WarpScene`."""
    return WarpScene(scene, device, bvh_constructor=bvh_constructor, leaf_size=leaf_size)
