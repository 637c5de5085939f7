"""Shading from a probe volume as Warp functions: diffuse SH irradiance and glossy split-sum.

Outgoing radiance towards ``wo`` at a point of normal ``n``:

* diffuse: ``base_color (1 - metallic) / pi * E(n)``, ``E`` the blended irradiance
  (:mod:`shprobe.kernels.interpolate`);
* glossy: ``L_pre(r) (F0 A + B)`` with ``r = reflect(wo, n)``, ``F0 = lerp(0.04, base_color,
  metallic)``, ``(A, B)`` the DFG table at ``(n.wo, roughness)`` (:mod:`shprobe.kernels.dfg`)
  and ``L_pre`` the blended radiance SH convolved with a zonal lobe:
  ``L_pre(r) = sum_lm Lambda_l(roughness) L_lm Y_lm(R^T r)``. ``Lambda_l`` comes from a
  ``[rows, order+1]`` table over roughness ``j / (rows - 1)``, linearly interpolated
  (built in :mod:`shprobe.shade`).

:class:`ShadeTables` carries both tables. ``n.wo`` is clamped to at least
:data:`MIN_N_DOT_V` (views at or below the horizon shade as grazing).
"""

import functools

import warp as wp

from .brdf import reflect
from .interpolate import VolumeData, blend2_func, blend_func, corner_weights_local, lobe_vector
from .sh import sh_basis_func, sh_vector_type

wp.set_module_options({"enable_backward": False})

__all__ = ["ShadeTables", "MODE_FULL", "MODE_DIFFUSE", "MODE_GLOSSY", "MODE_IRRADIANCE", "dfg_lookup",
           "glossy_basis_func", "shade_point_func", "shade_kernel", "prefilter_kernel"]

MODE_FULL = 0
MODE_DIFFUSE = 1
MODE_GLOSSY = 2
MODE_IRRADIANCE = 3

INV_PI = wp.constant(0.31830988618379067)
MIN_N_DOT_V = wp.constant(1.0e-4)


@wp.struct
class ShadeTables:
    dfg: wp.array2d(dtype=wp.vec2)
    """[size, size] (A, B) at n.v = (i + 0.5) / size, roughness = (j + 0.5) / size."""
    dfg_size: int
    lobe: wp.array2d(dtype=float)
    """[rows, bands] Lambda_l at roughness j / (rows - 1)."""
    lobe_rows: int


@wp.func
def dfg_lookup(t: ShadeTables, n_v: float, rough: float) -> wp.vec2:
    """Bilinear lookup between cell centres, clamped at the table's edges."""
    s = t.dfg_size
    x = wp.clamp(n_v * float(s) - 0.5, 0.0, float(s - 1))
    y = wp.clamp(rough * float(s) - 0.5, 0.0, float(s - 1))
    i0 = wp.min(int(x), s - 1)
    j0 = wp.min(int(y), s - 1)
    i1 = wp.min(i0 + 1, s - 1)
    j1 = wp.min(j0 + 1, s - 1)
    fx = x - float(i0)
    fy = y - float(j0)
    top = t.dfg[i0, j0] * (1.0 - fy) + t.dfg[i0, j1] * fy
    bottom = t.dfg[i1, j0] * (1.0 - fy) + t.dfg[i1, j1] * fy
    return top * (1.0 - fx) + bottom * fx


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


@functools.lru_cache(maxsize=None)
def shade_point_func(order: int):
    """``@wp.func (vol, t, p, n, wo, base_color, rough, metallic, mode) -> vec3`` outgoing radiance.

    ``mode``: MODE_FULL (diffuse + glossy), MODE_DIFFUSE, MODE_GLOSSY or MODE_IRRADIANCE
    (the irradiance ``E(n)`` itself). ``n`` and ``wo`` unit, world frame.
    """
    basis = sh_basis_func(order)
    blend = blend_func(order)
    blend2 = blend2_func(order)
    glossy_basis = glossy_basis_func(order)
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
            return wp.cw_mul(base_color, e) * ((1.0 - metallic) * INV_PI)
        n_v = wp.max(wp.dot(n, wo), MIN_N_DOT_V)
        r = wp.normalize(reflect(wo, n))
        yb = glossy_basis(t, vol.to_local * r, rough)
        e, pre = blend2(vol, idx, w, ya, yb)
        ab = dfg_lookup(t, n_v, rough)
        f0 = wp.vec3(0.04) * (1.0 - metallic) + base_color * metallic
        spec = wp.cw_mul(pre, f0 * ab[0] + wp.vec3(ab[1]))
        if mode == MODE_GLOSSY:
            return spec
        return spec + wp.cw_mul(base_color, e) * ((1.0 - metallic) * INV_PI)

    return wp.func(shade_point, name=f"shade_point_o{order}")


@functools.lru_cache(maxsize=None)
def shade_kernel(order: int):
    """Kernel ``(base, vol, tables, points, normals, view_dirs [N] vec3, base_color [N] vec3, roughness [N],
    metallic [N], mode) -> (out [N] vec3)``; normals and view directions normalised here."""
    shade_point = shade_point_func(order)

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

    return wp.kernel(shade, module="unique", enable_backward=False, name=f"shade_o{order}")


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
