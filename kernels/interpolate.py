"""Probe-volume interpolation as Warp functions, and the irradiance query kernel.

A :class:`~shprobe.kernels.lattice.VolumeData` struct carries one probe volume on a device (built by
:func:`shprobe.launch.upload`). Blending follows DDGI's eight-probe lookup (Majercik et
al., "Dynamic Diffuse Global Illumination with Ray-Traced Irradiance Fields", JCGT 8(2),
2019, and RTXGI's ``DDGIGetVolumeIrradiance``), written here for SH probes:

1. The shading point ``p`` is biased to ``p_b = p + normal_bias n + view_bias wo`` (``wo``
   towards the viewer; zero when no view directions are given).
2. ``p_b``'s continuous lattice coordinates ``g = R^T (p_b - origin) / spacing`` are clamped
   to ``[0, resolution - 1]`` (points outside the volume take the border's values); the
   cell's corner ``base = min(floor(g), resolution - 2)`` and ``alpha = g - base``. An
   adaptive volume (``vol.octree``, :mod:`shprobe.adaptive`) instead reads the leaf that
   covers ``p_b``'s finest-lattice cell from its indirection grid (:func:`leaf_at`, clamped the
   same way), takes that leaf's eight corner probes and ``alpha`` the point's fractions in the
   leaf, clamped to ``[0, 1]``.
3. Each of the eight corner probes ``c`` gets the trilinear weight
   ``prod(alpha or 1 - alpha)`` times, where enabled,

   * validity: 0 for an invalid probe, unless all eight are invalid;
   * back face: ``((dot(normalize(x_c - p), n) + 1) / 2)^2 + 0.2`` with ``x_c`` the probe's
     baked (relocated) position;
   * visibility: Chebyshev's bound ``sigma^2 / (sigma^2 + (r - mu)^2)`` cubed when the
     distance ``r = |x_c - p_b|`` exceeds the mean hit distance ``mu`` seen from the probe
     towards ``p_b`` (``sigma^2 = |mu^2 - E[d^2]|``), floored at 0.05. Both moments are a
     bilinear lookup in the probe's octahedral distance map (:mod:`shprobe.kernels.octahedral`,
     ``vol.map_size > 0``), which resolves a wall as a step in distance; volumes without
     maps evaluate the probe's order-1 SH moments instead, which cannot;

   and, when back-face or visibility weighting is on, DDGI's small-weight crush
   (``w < 0.2`` becomes ``w^3 / 0.04``, after a floor of 1e-6) and a floor of
   :data:`TRILINEAR_FLOOR` on the trilinear factor (so a point exactly on an invalid or
   occluded probe still blends its neighbours). With every extra weight off the blend is
   exact trilinear interpolation.
4. The weights are normalised; SH coefficients blend linearly, so irradiance (or any
   linear functional of radiance) is the weighted sum of the probes' values.

Directions are looked up in the volume's frame: a world normal ``n`` is turned into it
(``R^T n``) rather than rotating every probe's coefficients.

The eight corners are handled as the lanes of ``vec8f`` values (one helper per weight,
shared by every variant), which the CPU compiler turns into 8-wide SIMD. The query kernel
(:func:`irradiance_kernel`) is specialised on the three weight switches and reads two
per-volume tables instead of the per-probe arrays, built once per uploaded volume
(:meth:`shprobe.launch.DeviceVolume.cells` and :meth:`~shprobe.launch.DeviceVolume.irradiance_coefficients`):

* ``cells`` (:data:`CELL_FIELDS` ``vec8f`` per lattice cell, :func:`cell_index`): the eight
  corner probes' positions, validity multipliers and order-1 distance moments, corner-major,
  so a point loads its cell with contiguous vector loads and no gather (the octahedral maps
  are too large for the table: each corner's four texels are gathered from ``vol``);
* ``coeffs`` (:func:`irradiance_vector_type`): each probe's coefficients already
  multiplied by the cosine-lobe factors ``A_l``, flattened (``k * 3 + channel``) and
  padded to a multiple of 8, so the eight corners blend as whole vectors and the basis
  is applied once to the blend.

Both tables are read through :func:`row_loader`: on CUDA as 16-byte vector loads, a quarter
of the load instructions (not yet timed on a GPU; docs/performance.md). With every extra
weight off the kernel skips the normalisation (trilinear weights sum to 1 up to rounding).
:func:`corner_weights` / :func:`corner_weights_local` (run-time switches, per-probe arrays)
remain for the shading and render kernels; both give the same weights.

The pieces live in their own modules: the volume struct and the cell around a point in
:mod:`~shprobe.kernels.lattice`, the visibility test in :mod:`~shprobe.kernels.visibility`, the
weights in :mod:`~shprobe.kernels.blend_weights`; this module blends the corners and holds the
query kernels, and hands the others' names on.
"""


import functools

import warp as wp

from .blend_weights import TRILINEAR_FLOOR, corner_weights, corner_weights_func, corner_weights_local, weights_tag
from .lattice import CELL_FIELDS, VolumeData, cell_index, leaf_at, row_loader, vec8f, vec8i
from .sh import cosine_lobe_factor, sh_basis_func, sh_vector_type

wp.set_module_options({"enable_backward": False})

__all__ = [
    "VolumeData",
    "vec8i",
    "vec8f",
    "TRILINEAR_FLOOR",
    "CELL_FIELDS",
    "corner_weights",
    "corner_weights_local",
    "corner_weights_func",
    "weights_tag",
    "cell_index",
    "lobe_vector",
    "blend_func",
    "blend2_func",
    "blend3_func",
    "irradiance_vector_type",
    "irradiance_kernel",
    "probe_irradiance_kernel",
    "row_loader",
    "query_directions",
    "leaf_at",
    "leaf_index_kernel",
]


@functools.lru_cache(maxsize=None)
def lobe_vector(order: int):
    """The clamped-cosine factors ``A_l`` repeated over each band, a ``vec`` constant."""
    values = []
    for l in range(int(order) + 1):
        values += [cosine_lobe_factor(l)] * (2 * l + 1)
    return sh_vector_type(order)(*values)


@functools.lru_cache(maxsize=None)
def blend_func(order: int):
    """``@wp.func (vol, idx: vec8i, w: vec8f, y: vec) -> vec3``: ``sum_c w_c sum_k y_k L_c,k``."""
    vec_t = sh_vector_type(order)
    COUNT = (int(order) + 1) ** 2

    def blend(vol: VolumeData, idx: vec8i, w: vec8f, y: vec_t) -> wp.vec3:
        out = wp.vec3(0.0)
        for c in range(8):
            wc = w[c]
            if wc > 0.0:
                probe = idx[c]
                acc = wp.vec3(0.0)
                for k in range(COUNT):
                    acc += vol.coefficients[probe, k] * y[k]
                out += acc * wc
        return out

    return wp.func(blend, name=f"probe_blend_o{order}")


@functools.lru_cache(maxsize=None)
def blend2_func(order: int):
    """``@wp.func (vol, idx, w, ya: vec, yb: vec) -> (vec3, vec3)``: two functionals in one pass over the probes."""
    vec_t = sh_vector_type(order)
    COUNT = (int(order) + 1) ** 2

    def blend2(vol: VolumeData, idx: vec8i, w: vec8f, ya: vec_t, yb: vec_t):
        out_a = wp.vec3(0.0)
        out_b = wp.vec3(0.0)
        for c in range(8):
            wc = w[c]
            if wc > 0.0:
                probe = idx[c]
                acc_a = wp.vec3(0.0)
                acc_b = wp.vec3(0.0)
                for k in range(COUNT):
                    coeff = vol.coefficients[probe, k]
                    acc_a += coeff * ya[k]
                    acc_b += coeff * yb[k]
                out_a += acc_a * wc
                out_b += acc_b * wc
        return out_a, out_b

    return wp.func(blend2, name=f"probe_blend2_o{order}")


@functools.lru_cache(maxsize=None)
def blend3_func(order: int):
    """``@wp.func (vol, idx, w, ya, yb, yc: vec) -> (vec3, vec3, vec3)``: three functionals in one pass."""
    vec_t = sh_vector_type(order)
    COUNT = (int(order) + 1) ** 2

    def blend3(vol: VolumeData, idx: vec8i, w: vec8f, ya: vec_t, yb: vec_t, yc: vec_t):
        out_a = wp.vec3(0.0)
        out_b = wp.vec3(0.0)
        out_c = wp.vec3(0.0)
        for c in range(8):
            wc = w[c]
            if wc > 0.0:
                probe = idx[c]
                acc_a = wp.vec3(0.0)
                acc_b = wp.vec3(0.0)
                acc_c = wp.vec3(0.0)
                for k in range(COUNT):
                    coeff = vol.coefficients[probe, k]
                    acc_a += coeff * ya[k]
                    acc_b += coeff * yb[k]
                    acc_c += coeff * yc[k]
                out_a += acc_a * wc
                out_b += acc_b * wc
                out_c += acc_c * wc
        return out_a, out_b, out_c

    return wp.func(blend3, name=f"probe_blend3_o{order}")


@functools.lru_cache(maxsize=None)
def irradiance_vector_type(order: int):
    """The ``vec`` of one probe's row in the query's ``coeffs`` table: ``A_l L_lm`` at ``k * 3 + channel``
    (``k = l(l+1) + m``), zero-padded to a multiple of 8 floats."""
    count = 3 * (int(order) + 1) ** 2
    return wp.types.vector(length=(count + 7) // 8 * 8, dtype=wp.float32)


@wp.func
def query_directions(vol: VolumeData, normals: wp.array(dtype=wp.vec3), view_dirs: wp.array(dtype=wp.vec3),
                      has_view: int, i: int):
    """Point ``i``'s unit normal in the volume's frame and its unit view direction (world; zero without one)."""
    wo = wp.vec3(0.0)
    if has_view != 0:
        wo = wp.normalize(view_dirs[i])
    return vol.to_local * wp.normalize(normals[i]), wo


@functools.lru_cache(maxsize=None)
def irradiance_kernel(order: int, validity: bool = True, backface: bool = True, visibility: bool = True,
                      octahedral: bool = False, octree: bool = False):
    """Kernel ``(base, vol, cells, coeffs, points [N] vec3, normals [N] vec3, view_dirs [N or 1] vec3, has_view)
    -> (out [N] vec3)``, with the given weights (``vol.use_*`` are not read; ``octahedral``: visibility
    from the volume's octahedral maps; ``octree``: an adaptive volume; see :func:`corner_weights_func`).

    Irradiance ``E(n) = sum_lm Y_lm(R^T n) sum_c w_c A_l L_c,lm`` of the blended probes, W/m^2:
    ``cells`` is the volume's corner table (:data:`CELL_FIELDS`; any ``vec8f`` array when
    every extra weight is off), ``coeffs [probe_count]`` :func:`irradiance_vector_type`.
    Normals and view directions are normalised here.
    """
    K = (int(order) + 1) ** 2
    basis = sh_basis_func(order)
    weights = corner_weights_func(validity, backface, visibility, octahedral, octree)
    vec_t = irradiance_vector_type(order)
    load_coeffs = row_loader(vec_t)
    COEFF_QUADS = (3 * K + 3) // 4

    def query_irradiance(
        base: int,
        vol: VolumeData,
        cells: wp.array(dtype=vec8f),
        coeffs: wp.array(dtype=vec_t),
        points: wp.array(dtype=wp.vec3),
        normals: wp.array(dtype=wp.vec3),
        view_dirs: wp.array(dtype=wp.vec3),
        has_view: int,
        out: wp.array(dtype=wp.vec3),
    ):
        i = base + wp.tid()
        nl, wo = query_directions(vol, normals, view_dirs, has_view, i)
        idx, w = weights(vol, cells, points[i], nl, wo)
        # blend whole coefficient rows (no branch on zero weights: the float64 reference multiplies too)
        acc = vec_t()
        for c in range(8):
            acc = acc + load_coeffs(coeffs, idx[c], COEFF_QUADS) * w[c]
        y = basis(nl)
        e = wp.vec3(0.0)
        for k in range(wp.static(K)):
            e += wp.vec3(acc[3 * k], acc[3 * k + 1], acc[3 * k + 2]) * y[k]
        out[i] = e

    tag = weights_tag(validity, backface, visibility, octahedral, octree)
    return wp.kernel(query_irradiance, module="unique", enable_backward=False, name=f"query_irradiance_o{order}_{tag}")


@functools.lru_cache(maxsize=None)
def probe_irradiance_kernel(order: int):
    """Kernel ``(base, vol, points [N] vec3, normals [N] vec3, view_dirs [N or 1] vec3, has_view) -> (out [N] vec3)``:
    the same irradiance as :func:`irradiance_kernel`, reading the per-probe arrays of ``vol``
    (weights switched by ``vol.use_*`` at run time, as the shading kernels do) and no tables.

    The CUDA layout. On an H100 the table kernel ran 2.6x slower than this one (its 384-byte
    cell rows and 32-float coefficient rows are made for the CPU's 8-wide lanes), while on
    the CPU the tables are 1.5-2x faster; benchmarks/RESULTS.md has the figures. That was
    before the tables were read with :func:`row_loader`, which is not yet timed on a GPU.
    """
    basis = sh_basis_func(order)
    blend = blend_func(order)
    lobe = lobe_vector(order)

    def query_irradiance_probes(
        base: int,
        vol: VolumeData,
        points: wp.array(dtype=wp.vec3),
        normals: wp.array(dtype=wp.vec3),
        view_dirs: wp.array(dtype=wp.vec3),
        has_view: int,
        out: wp.array(dtype=wp.vec3),
    ):
        i = base + wp.tid()
        nl, wo = query_directions(vol, normals, view_dirs, has_view, i)
        idx, w = corner_weights_local(vol, points[i], nl, wo)
        out[i] = blend(vol, idx, w, wp.cw_mul(basis(nl), wp.static(lobe)))

    return wp.kernel(query_irradiance_probes, module="unique", enable_backward=False,
                     name=f"query_irradiance_probes_o{order}")


@wp.kernel(enable_backward=False)
def leaf_index_kernel(base: int, vol: VolumeData, points: wp.array(dtype=wp.vec3), out: wp.array(dtype=wp.int32)):
    """The octree leaf holding each world point ``[N]`` (no biases): :func:`leaf_at`, for tests and tools."""
    i = base + wp.tid()
    out[i] = leaf_at(vol, vol.to_local * (points[i] - vol.origin))
