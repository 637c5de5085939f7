"""Shading from a probe volume as Warp functions: diffuse SH irradiance and the glossy models.

Outgoing radiance towards ``wo`` at a point of normal ``n``:

* diffuse: ``base_color (1 - metallic) / pi * E(n)``, ``E`` the blended irradiance
  (:mod:`shprobe.kernels.interpolate`);
* glossy, with ``F0 = lerp(0.04, base_color, metallic)`` and ``(A, B)`` the DFG table at
  ``(n.wo, roughness)`` (:mod:`shprobe.kernels.dfg`), in one of five kernel variants
  (:data:`GLOSSY_ZONAL`, ...; the models of :class:`shprobe.glossy.GlossyModel`):

  - zonal: ``L_pre(d) (F0 A + B)``, ``L_pre(d) = sum_lm Lambda_l(roughness) L_lm Y_lm(d)``
    the blended radiance SH convolved with a zonal lobe about ``d``, the reflection
    ``reflect(wo, n)`` or (dominant) Frostbite's ``lerp(n, r, s (sqrt(s) + alpha))``,
    ``s = 1 - alpha``. ``Lambda_l`` comes from a ``[rows, order+1]`` table over roughness
    ``j / (rows - 1)``, linearly interpolated;
  - seed: ``E(n) (F0 A + B)`` (with the table of ``integral f``);
  - transfer: ``sum_lm L_lm (F0 T_1,lm + T_2,lm)`` with the rows of the transfer table
    (:mod:`shprobe.kernels.transfer`) at ``(n.wo, roughness)`` turned from the shading
    frame (``z = n``, ``wo`` in the x-z plane) into the volume's by
    :func:`~shprobe.kernels.rotation.rotate_pair_func`;
  - auto: the transfer from ``ShadeTables.auto_roughness`` up, the zonal split sum below.

:class:`ShadeTables` carries the tables (built in :mod:`shprobe.shade`). ``n.wo`` is
clamped to at least :data:`MIN_N_DOT_V` (views at or below the horizon shade as grazing).
"""

import functools

import warp as wp

from .brdf import reflect
from .dfg import MIN_N_DOT_V, table_position
from .blend_weights import corner_weights_local
from .interpolate import blend2_func, blend3_func, blend_func, lobe_vector
from .lattice import VolumeData, vec8f, vec8i
from .rotation import rotate_pair_func
from .sampling import orthonormal_frame_t
from .sh import sh_basis_func, sh_vector_type
from .transfer import transfer_rows_func

wp.set_module_options({"enable_backward": False})

__all__ = ["ShadeTables", "MODE_FULL", "MODE_DIFFUSE", "MODE_GLOSSY", "MODE_IRRADIANCE", "GLOSSY_ZONAL",
           "GLOSSY_DOMINANT", "GLOSSY_SEED", "GLOSSY_TRANSFER", "GLOSSY_AUTO", "dfg_lookup", "glossy_basis_func",
           "shading_frame", "glossy_func", "shade_point_func", "shade_kernel", "prefilter_kernel",
           "encoded_diffuse_kernel"]

MODE_FULL = 0
MODE_DIFFUSE = 1
MODE_GLOSSY = 2
MODE_IRRADIANCE = 3

GLOSSY_ZONAL = 0
GLOSSY_DOMINANT = 1
GLOSSY_SEED = 2
GLOSSY_TRANSFER = 3
GLOSSY_AUTO = 4

INV_PI = wp.constant(0.31830988618379067)


@wp.struct
class ShadeTables:
    dfg: wp.array2d(dtype=wp.vec2)
    """[size, size] (A, B) at n.v = i / (size - 1), roughness = j / (size - 1)."""
    dfg_size: int
    dfg_scaled: int
    """1: ``dfg`` holds ``n.v (A, B)`` (the tables of ``integral f`` grow like ``1 / n.v`` at grazing views,
    which bilinear interpolation of ``(A, B)`` itself follows badly)."""
    lobe: wp.array2d(dtype=float)
    """[rows, bands] Lambda_l at roughness j / (rows - 1)."""
    lobe_rows: int
    transfer: wp.array4d(dtype=float)
    """[size, size, 2, coeff_count] T_1 and T_2 at n.v = i / (size - 1), roughness = j / (size - 1)
    (only for the transfer variant)."""
    transfer_size: int
    auto_roughness: float
    """The auto variant uses the transfer from this roughness up, the split sum below."""


@wp.func
def dfg_lookup(t: ShadeTables, n_v: float, rough: float) -> wp.vec2:
    """Bilinear lookup between the table's nodes (both ends included), clamped."""
    i0, j0, i1, j1, fx, fy = table_position(n_v, rough, t.dfg_size)
    top = t.dfg[i0, j0] * (1.0 - fy) + t.dfg[i0, j1] * fy
    bottom = t.dfg[i1, j0] * (1.0 - fy) + t.dfg[i1, j1] * fy
    ab = top * (1.0 - fx) + bottom * fx
    if t.dfg_scaled != 0:
        ab = ab / wp.max(n_v, MIN_N_DOT_V)
    return ab


@functools.lru_cache(maxsize=None)
def glossy_basis_func(order: int):
    """``@wp.func (t, d_local: vec3, rough: float) -> vec``: ``Y_lm(d) Lambda_l(rough)``."""
    vec_t = sh_vector_type(order)
    basis = sh_basis_func(order)
    ORDER = int(order)

    def glossy_basis(t: ShadeTables, d: wp.vec3, rough: float) -> vec_t:
        y = basis(d)
        x = wp.clamp(rough, 0.0, 1.0) * float(t.lobe_rows - 1)
        r0 = wp.min(int(x), t.lobe_rows - 1)
        r1 = wp.min(r0 + 1, t.lobe_rows - 1)
        f = x - float(r0)
        for l in range(ORDER + 1):
            lam = t.lobe[r0, l] * (1.0 - f) + t.lobe[r1, l] * f
            for m in range(2 * l + 1):
                y[l * l + m] = y[l * l + m] * lam
        return y

    return wp.func(glossy_basis, name=f"glossy_basis_o{order}")


@wp.func
def diffuse(base_color: wp.vec3, metallic: float, e: wp.vec3) -> wp.vec3:
    """The Lambertian term ``base_color (1 - metallic) / pi * E``."""
    return wp.cw_mul(base_color, e) * ((1.0 - metallic) * INV_PI)


@wp.func
def shading_frame(n: wp.vec3, wo: wp.vec3) -> wp.mat33:
    """Columns ``(x, y, z)``: ``z = n``, ``x`` towards ``wo`` in the tangent plane (any tangent at normal view)."""
    x = wo - n * wp.dot(n, wo)
    length = wp.length(x)
    if length > 1.0e-6:
        x = x / length
    else:
        x = orthonormal_frame_t(n)
    y = wp.cross(n, x)
    return wp.mat33(x[0], y[0], n[0], x[1], y[1], n[1], x[2], y[2], n[2])


@functools.lru_cache(maxsize=None)
def glossy_func(order: int, variant: int):
    """``@wp.func (vol, t, idx, w, n, wo, ya, rough, f0) -> (E, specular)`` of one glossy variant.

    ``n`` and ``wo`` unit in the world frame, ``ya`` the irradiance functional at ``n``;
    ``E`` the blended irradiance ``E(n)``, found in the same pass over the probes.
    """
    blend = blend_func(order)
    blend2 = blend2_func(order)
    blend3 = blend3_func(order)
    glossy_basis = glossy_basis_func(order)
    vec_t = sh_vector_type(order)
    rows = transfer_rows_func(order)
    rotate_pair = rotate_pair_func(order)
    DOMINANT = variant == GLOSSY_DOMINANT

    def zonal(vol: VolumeData, t: ShadeTables, idx: vec8i, w: vec8f, n: wp.vec3, wo: wp.vec3, ya: vec_t,
              rough: float, f0: wp.vec3):
        d = wp.normalize(reflect(wo, n))
        if wp.static(DOMINANT):
            alpha = rough * rough
            s = 1.0 - alpha
            d = wp.normalize(wp.lerp(n, d, s * (wp.sqrt(s) + alpha)))
        yb = glossy_basis(t, vol.to_local * d, rough)
        e, pre = blend2(vol, idx, w, ya, yb)
        ab = dfg_lookup(t, wp.max(wp.dot(n, wo), MIN_N_DOT_V), rough)
        return e, wp.cw_mul(pre, f0 * ab[0] + wp.vec3(ab[1]))

    def seed(vol: VolumeData, t: ShadeTables, idx: vec8i, w: vec8f, n: wp.vec3, wo: wp.vec3, ya: vec_t,
             rough: float, f0: wp.vec3):
        e = blend(vol, idx, w, ya)
        ab = dfg_lookup(t, wp.max(wp.dot(n, wo), MIN_N_DOT_V), rough)
        return e, wp.cw_mul(e, f0 * ab[0] + wp.vec3(ab[1]))

    def transfer(vol: VolumeData, t: ShadeTables, idx: vec8i, w: vec8f, n: wp.vec3, wo: wp.vec3, ya: vec_t,
                 rough: float, f0: wp.vec3):
        frame = vol.to_local * shading_frame(n, wo)
        t1, t2 = rows(t.transfer, t.transfer_size, wp.max(wp.dot(n, wo), MIN_N_DOT_V), rough)
        t1w, t2w = rotate_pair(frame, t1, t2)
        e, s1, s2 = blend3(vol, idx, w, ya, t1w, t2w)
        return e, wp.cw_mul(f0, s1) + s2

    if variant != GLOSSY_AUTO:
        body = {GLOSSY_ZONAL: zonal, GLOSSY_DOMINANT: zonal, GLOSSY_SEED: seed, GLOSSY_TRANSFER: transfer}[variant]
        return wp.func(body, name=f"glossy_v{variant}_o{order}")
    by_zonal = wp.func(zonal, name=f"glossy_auto_zonal_o{order}")
    by_transfer = wp.func(transfer, name=f"glossy_auto_transfer_o{order}")

    def auto(vol: VolumeData, t: ShadeTables, idx: vec8i, w: vec8f, n: wp.vec3, wo: wp.vec3, ya: vec_t,
             rough: float, f0: wp.vec3):
        if rough >= t.auto_roughness:
            return by_transfer(vol, t, idx, w, n, wo, ya, rough, f0)
        return by_zonal(vol, t, idx, w, n, wo, ya, rough, f0)

    return wp.func(auto, name=f"glossy_v{variant}_o{order}")


@functools.lru_cache(maxsize=None)
def shade_point_func(order: int, variant: int = GLOSSY_ZONAL):
    """``@wp.func (vol, t, p, n, wo, base_color, rough, metallic, mode) -> vec3`` outgoing radiance.

    ``mode``: MODE_FULL (diffuse + glossy), MODE_DIFFUSE, MODE_GLOSSY or MODE_IRRADIANCE
    (the irradiance ``E(n)`` itself). ``n`` and ``wo`` unit, world frame; ``variant`` the
    glossy kernel variant (:data:`GLOSSY_ZONAL`, ...).
    """
    basis = sh_basis_func(order)
    blend = blend_func(order)
    glossy = glossy_func(order, variant)
    lobe = lobe_vector(order)

    def shade_point(vol: VolumeData, t: ShadeTables, p: wp.vec3, n: wp.vec3, wo: wp.vec3, base_color: wp.vec3,
                    rough: float, metallic: float, mode: int) -> wp.vec3:
        nl = vol.to_local * n
        idx, w = corner_weights_local(vol, p, nl, wo)
        ya = wp.cw_mul(basis(nl), wp.static(lobe))
        if mode == MODE_IRRADIANCE or mode == MODE_DIFFUSE:
            e = blend(vol, idx, w, ya)
            if mode == MODE_IRRADIANCE:
                return e
            return diffuse(base_color, metallic, e)
        f0 = wp.vec3(0.04) * (1.0 - metallic) + base_color * metallic
        e, spec = glossy(vol, t, idx, w, n, wo, ya, rough, f0)
        if mode == MODE_GLOSSY:
            return spec
        return spec + diffuse(base_color, metallic, e)

    return wp.func(shade_point, name=f"shade_point_v{variant}_o{order}")


@wp.kernel
def encoded_diffuse_kernel(
    e: wp.array(dtype=wp.vec3),
    base_color: wp.array(dtype=wp.vec3),
    metallic: wp.array(dtype=float),
    glossy: wp.array(dtype=wp.vec3),
    mode: int,
    out: wp.array(dtype=wp.vec3),
):
    """``out = E`` (MODE_IRRADIANCE), the diffuse term of ``E`` (MODE_DIFFUSE) or that plus ``glossy`` (MODE_FULL):
    shading a volume whose irradiance comes from a per-probe encoding."""
    i = wp.tid()
    value = e[i]
    if mode != MODE_IRRADIANCE:
        value = diffuse(base_color[i], metallic[i], e[i])
        if mode == MODE_FULL:
            value = value + glossy[i]
    out[i] = value


@functools.lru_cache(maxsize=None)
def shade_kernel(order: int, variant: int = GLOSSY_ZONAL):
    """Kernel ``(base, vol, tables, points, normals, view_dirs [N] vec3, base_color [N] vec3, roughness [N],
    metallic [N], mode) -> (out [N] vec3)``; normals and view directions normalised here."""
    shade_point = shade_point_func(order, variant)

    def shade(
        base: int,
        vol: VolumeData,
        tables: ShadeTables,
        points: wp.array(dtype=wp.vec3),
        normals: wp.array(dtype=wp.vec3),
        view_dirs: wp.array(dtype=wp.vec3),
        base_color: wp.array(dtype=wp.vec3),
        roughness: wp.array(dtype=float),
        metallic: wp.array(dtype=float),
        mode: int,
        out: wp.array(dtype=wp.vec3),
    ):
        i = base + wp.tid()
        n = wp.normalize(normals[i])
        wo = wp.normalize(view_dirs[i])
        out[i] = shade_point(vol, tables, points[i], n, wo, base_color[i], roughness[i], metallic[i], mode)

    return wp.kernel(shade, module="unique", enable_backward=False, name=f"shade_v{variant}_o{order}")


@functools.lru_cache(maxsize=None)
def prefilter_kernel(order: int):
    """Kernel ``(base, tables, coeffs [coeff_count] vec3, dirs [N] vec3, roughness [N]) -> (out [N] vec3)``:
    prefiltered radiance ``sum_lm Lambda_l L_lm Y_lm(d)`` of one SH set (an environment)."""
    glossy_basis = glossy_basis_func(order)
    COUNT = (int(order) + 1) ** 2

    def prefilter(
        base: int,
        tables: ShadeTables,
        coeffs: wp.array(dtype=wp.vec3),
        dirs: wp.array(dtype=wp.vec3),
        roughness: wp.array(dtype=float),
        out: wp.array(dtype=wp.vec3),
    ):
        i = base + wp.tid()
        y = glossy_basis(tables, wp.normalize(dirs[i]), roughness[i])
        acc = wp.vec3(0.0)
        for k in range(COUNT):
            acc += coeffs[k] * y[k]
        out[i] = acc

    return wp.kernel(prefilter, module="unique", enable_backward=False, name=f"prefilter_o{order}")
