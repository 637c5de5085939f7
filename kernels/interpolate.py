"""Probe-volume interpolation as Warp functions, and the irradiance query kernel.

A :class:`VolumeData` struct carries one probe volume on a device (built by
:func:`shprobe.query.upload`). Blending follows DDGI's eight-probe lookup (Majercik et
al., "Dynamic Diffuse Global Illumination with Ray-Traced Irradiance Fields", JCGT 8(2),
2019, and RTXGI's ``DDGIGetVolumeIrradiance``), written here for SH probes:

1. The shading point ``p`` is biased to ``p_b = p + normal_bias n + view_bias wo`` (``wo``
   towards the viewer; zero when no view directions are given).
2. ``p_b``'s continuous lattice coordinates ``g = R^T (p_b - origin) / spacing`` are clamped
   to ``[0, resolution - 1]`` (points outside the volume take the border's values); the
   cell's corner ``base = min(floor(g), resolution - 2)`` and ``alpha = g - base``.
3. Each of the eight corner probes ``c`` gets the trilinear weight
   ``prod(alpha or 1 - alpha)`` times, where enabled,

   * validity: 0 for an invalid probe, unless all eight are invalid;
   * back face: ``((dot(normalize(x_c - p), n) + 1) / 2)^2 + 0.2`` with ``x_c`` the probe's
     baked (relocated) position;
   * visibility: Chebyshev's bound ``sigma^2 / (sigma^2 + (r - mu)^2)`` cubed when the
     distance ``r = |x_c - p_b|`` exceeds the mean hit distance ``mu`` seen from the probe
     towards ``p_b`` (``sigma^2 = |mu^2 - E[d^2]|``; both moments from the probe's
     order-1 SH), floored at 0.05;

   and, when back-face or visibility weighting is on, DDGI's small-weight crush
   (``w < 0.2`` becomes ``w^3 / 0.04``, after a floor of 1e-6) and a floor of
   :data:`TRILINEAR_FLOOR` on the trilinear factor (so a point exactly on an invalid or
   occluded probe still blends its neighbours). With every extra weight off the blend is
   exact trilinear interpolation.
4. The weights are normalised; SH coefficients blend linearly, so irradiance (or any
   linear functional of radiance) is the weighted sum of the probes' values.

Directions are looked up in the volume's frame: a world normal ``n`` is turned into it
(``R^T n``) rather than rotating every probe's coefficients.
"""

import functools

import warp as wp

from .sh import cosine_lobe_factor, sh_basis_func, sh_vector_type

wp.set_module_options({"enable_backward": False})

__all__ = [
    "VolumeData",
    "vec8i",
    "vec8f",
    "TRILINEAR_FLOOR",
    "corner_weights",
    "corner_weights_local",
    "lobe_vector",
    "blend_func",
    "blend2_func",
    "irradiance_kernel",
]

#: Distance, in cells of the smallest spacing, under which a probe counts as at the shading point.
COINCIDENT_CELLS = wp.constant(1.0e-4)

vec8i = wp.types.vector(length=8, dtype=wp.int32)
vec8f = wp.types.vector(length=8, dtype=wp.float32)

#: Floor of the trilinear factor when back-face or visibility weighting is on (DDGI uses 0.001).
TRILINEAR_FLOOR = wp.constant(1.0e-4)
#: DDGI's threshold below which a weight is crushed (w -> w^3 / threshold^2).
CRUSH_THRESHOLD = wp.constant(0.2)
INV_CRUSH_SQUARED = wp.constant(25.0)  # 1 / CRUSH_THRESHOLD^2
#: DDGI's floor of the Chebyshev visibility factor.
VISIBILITY_FLOOR = wp.constant(0.05)


@wp.struct
class VolumeData:
    to_local: wp.mat33
    """R^T: world directions to the volume's frame."""
    origin: wp.vec3
    """World position of probe (0, 0, 0)'s lattice point."""
    inv_spacing: wp.vec3
    """1 / spacing along the local axes, 1/m."""
    resolution: wp.vec3i
    probe_positions: wp.array(dtype=wp.vec3)
    """[probe_count] baked world positions (lattice point + offset)."""
    probe_local: wp.array(dtype=wp.vec3)
    """[probe_count] the same in the volume's frame relative to ``origin``: R^T (x - origin)."""
    probe_valid: wp.array(dtype=wp.int32)
    """[probe_count] 1 when the probe was baked from its own rays, else 0."""
    coefficients: wp.array2d(dtype=wp.vec3)
    """[probe_count, coeff_count] radiance SH (RGB), volume frame."""
    visibility: wp.array2d(dtype=wp.vec2)
    """[probe_count, 4] order-1 SH of (d, d^2), volume frame."""
    normal_bias: float
    view_bias: float
    use_validity: int
    use_backface: int
    use_visibility: int


@wp.func
def _probe_index(vol: VolumeData, i: int, j: int, k: int) -> int:
    return i + vol.resolution[0] * (j + vol.resolution[1] * k)


@wp.func
def _axis_cell(g: float, n: int):
    """Clamped cell corner and fraction along one lattice axis of ``n`` probes."""
    gc = wp.clamp(g, 0.0, float(n - 1))
    b = wp.min(int(wp.floor(gc)), wp.max(n - 2, 0))
    return b, gc - float(b)


@wp.func
def _distance_moments(vol: VolumeData, probe: int, d_local: wp.vec3) -> wp.vec2:
    """Mean hit distance and mean squared hit distance of ``probe`` along unit ``d_local``."""
    c = vol.visibility
    y0 = 0.28209479177387814
    k = 0.48860251190291992
    return c[probe, 0] * y0 + c[probe, 1] * (k * d_local[1]) + c[probe, 2] * (k * d_local[2]) + c[probe, 3] * (k * d_local[0])


@wp.func
def corner_weights(vol: VolumeData, p: wp.vec3, n: wp.vec3, wo: wp.vec3):
    """Indices and normalised weights ``(vec8i, vec8f)`` of the eight probes blended at ``p``.

    ``n`` unit surface normal, ``wo`` unit direction to the viewer (or zero). World frame.
    """
    return corner_weights_local(vol, p, vol.to_local * n, wo)


@wp.func
def corner_weights_local(vol: VolumeData, p: wp.vec3, nl: wp.vec3, wo: wp.vec3):
    """:func:`corner_weights` with the normal already in the volume's frame (``nl = R^T n``)."""
    # everything in the volume's frame: lengths and dot products are unchanged by the rotation
    pl = vol.to_local * (p - vol.origin)
    pb = pl + nl * vol.normal_bias
    if vol.view_bias != 0.0:
        pb = pb + (vol.to_local * wo) * vol.view_bias
    g = wp.cw_mul(pb, vol.inv_spacing)
    bx, ax = _axis_cell(g[0], vol.resolution[0])
    by, ay = _axis_cell(g[1], vol.resolution[1])
    bz, az = _axis_cell(g[2], vol.resolution[2])
    nx = vol.resolution[0]
    ny = vol.resolution[1]
    x1 = wp.min(bx + 1, nx - 1)
    y1 = wp.min(by + 1, ny - 1)
    z1 = wp.min(bz + 1, vol.resolution[2] - 1)
    r00 = nx * (by + ny * bz)
    r10 = nx * (y1 + ny * bz)
    r01 = nx * (by + ny * z1)
    r11 = nx * (y1 + ny * z1)
    # corner c has offsets (c & 1, (c >> 1) & 1, (c >> 2) & 1)
    idx = vec8i(bx + r00, x1 + r00, bx + r10, x1 + r10, bx + r01, x1 + r01, bx + r11, x1 + r11)
    any_valid = int(0)
    if vol.use_validity != 0:
        for c in range(8):
            any_valid = any_valid | vol.probe_valid[idx[c]]
    shaped = vol.use_backface != 0 or vol.use_visibility != 0
    floor = float(0.0)
    if shaped:
        floor = TRILINEAR_FLOOR
    # one uniform pass per enabled weight, each branch-free over the eight corners
    bx0 = 1.0 - ax
    by0 = 1.0 - ay
    bz0 = 1.0 - az
    w = vec8f(bx0 * by0 * bz0, ax * by0 * bz0, bx0 * ay * bz0, ax * ay * bz0,
              bx0 * by0 * az, ax * by0 * az, bx0 * ay * az, ax * ay * az)
    if shaped:
        for c in range(8):
            w[c] = wp.max(w[c], floor)
    if any_valid != 0:
        for c in range(8):
            w[c] = w[c] * float(vol.probe_valid[idx[c]])
    if shaped:
        shape = vec8f(1.0)
        if vol.use_backface != 0:
            # a probe at the point itself (closer than 1e-4 cells) has no direction: it faces the point
            near = COINCIDENT_CELLS / wp.max(wp.max(vol.inv_spacing[0], vol.inv_spacing[1]), vol.inv_spacing[2])
            for c in range(8):
                to_probe = vol.probe_local[idx[c]] - pl
                d2 = wp.dot(to_probe, to_probe)
                cos_t = wp.where(d2 > near * near, wp.dot(to_probe, nl) / wp.sqrt(wp.max(d2, 1.0e-30)), 1.0)
                wrap = 0.5 * (cos_t + 1.0)
                shape[c] = wrap * wrap + 0.2
        if vol.use_visibility != 0:
            for c in range(8):
                probe = idx[c]
                to_point = pb - vol.probe_local[probe]
                r = wp.sqrt(wp.dot(to_point, to_point))
                m = _distance_moments(vol, probe, to_point * (1.0 / wp.max(r, 1.0e-20)))
                mean = m[0]
                variance = wp.abs(mean * mean - m[1])
                v = r - mean
                cheb = variance / wp.max(variance + v * v, 1.0e-30)
                cheb = wp.where(r > mean and r > 0.0, cheb * cheb * cheb, 1.0)
                shape[c] = shape[c] * wp.max(VISIBILITY_FLOOR, cheb)
        for c in range(8):
            sc = wp.max(shape[c], 1.0e-6)
            sc = wp.where(sc < CRUSH_THRESHOLD, sc * sc * sc * INV_CRUSH_SQUARED, sc)
            w[c] = w[c] * sc
    total = float(0.0)
    for c in range(8):
        total += w[c]
    if total > 0.0:
        w = w * (1.0 / total)
    return idx, w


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
def irradiance_kernel(order: int):
    """Kernel ``(base, vol, points [N] vec3, normals [N] vec3, view_dirs [N or 1] vec3, has_view) -> (out [N] vec3)``.

    Irradiance ``E(n) = sum_lm A_l L_lm Y_lm(R^T n)`` of the blended probes, W/m^2.
    Normals and view directions are normalised here.
    """
    basis = sh_basis_func(order)
    blend = blend_func(order)
    lobe = lobe_vector(order)

    def query_irradiance(
        base: int,
        vol: VolumeData,
        points: wp.array(dtype=wp.vec3),
        normals: wp.array(dtype=wp.vec3),
        view_dirs: wp.array(dtype=wp.vec3),
        has_view: int,
        out: wp.array(dtype=wp.vec3),
    ):
        i = base + wp.tid()
        n = wp.normalize(normals[i])
        wo = wp.vec3(0.0)
        if has_view != 0:
            wo = wp.normalize(view_dirs[i])
        nl = vol.to_local * n
        idx, w = corner_weights_local(vol, points[i], nl, wo)
        out[i] = blend(vol, idx, w, wp.cw_mul(basis(nl), wp.static(lobe)))

    return wp.kernel(query_irradiance, module="unique", enable_backward=False, name=f"query_irradiance_o{order}")
