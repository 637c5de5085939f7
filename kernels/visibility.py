"""Chebyshev's visibility test for the eight corner probes of a cell, as ``vec8f`` lanes.

Step 3's visibility factor of :mod:`shprobe.kernels.interpolate`: Chebyshev's bound
``sigma^2 / (sigma^2 + (r - mu)^2)`` cubed where the distance ``r`` from a probe to the biased
point exceeds the mean hit distance ``mu`` seen from the probe towards it, floored at
:data:`VISIBILITY_FLOOR`. The two moments come from the probes' octahedral distance maps
(:func:`map_visibility_lanes`) or, for volumes without maps, their order-1 SH
(:func:`moment_visibility_lanes` from given moments, :func:`sh_visibility_lanes` reading them).
"""

import warp as wp

from .lattice import VolumeData, vec8f, vec8i
from .octahedral import octahedral_bilinear, sign_not_zero

wp.set_module_options({"enable_backward": False})

__all__ = ["VISIBILITY_FLOOR", "moment_visibility_lanes", "map_visibility_lanes", "sh_visibility_lanes"]

#: DDGI's floor of the Chebyshev visibility factor.
VISIBILITY_FLOOR = wp.constant(0.05)

# The lane helpers keep the scalar formulas' operation order (so every variant rounds alike)
# and put the variable first in max(): fmax(x, c) with a constant c is one SIMD instruction.


@wp.func
def _offset_lanes(px: vec8f, py: vec8f, pz: vec8f, pb: wp.vec3):
    """``(qx, qy, qz, r)``: the offsets from the eight corners to the biased point and their lengths."""
    qx = vec8f(pb[0]) - px
    qy = vec8f(pb[1]) - py
    qz = vec8f(pb[2]) - pz
    r = wp.cw_mul(qx, qx) + wp.cw_mul(qy, qy) + wp.cw_mul(qz, qz)
    for c in range(8):
        r[c] = wp.sqrt(r[c])
    return qx, qy, qz, r


@wp.func
def _chebyshev_lanes(r: vec8f, mean: vec8f, mean2: vec8f) -> vec8f:
    """``max(VISIBILITY_FLOOR, (sigma^2 / (sigma^2 + (r - mean)^2))^3)`` where ``r > mean``, else 1."""
    variance = wp.abs(wp.cw_mul(mean, mean) - mean2)
    v = r - mean
    cheb = wp.cw_div(variance, wp.max(variance + wp.cw_mul(v, v), vec8f(1.0e-30)))
    cheb = wp.cw_mul(wp.cw_mul(cheb, cheb), cheb)
    for c in range(8):
        cheb[c] = wp.where(r[c] > mean[c], wp.where(r[c] > 0.0, cheb[c], 1.0), 1.0)
    return wp.max(cheb, vec8f(VISIBILITY_FLOOR))


@wp.func
def moment_visibility_lanes(px: vec8f, py: vec8f, pz: vec8f, pb: wp.vec3, m0: vec8f, m1: vec8f, m2: vec8f, m3: vec8f,
                      s0: vec8f, s1: vec8f, s2: vec8f, s3: vec8f) -> vec8f:
    """Chebyshev's visibility factor per corner from order-1 SH moments (the fallback without maps).

    ``m*`` / ``s*``: the corners' order-1 SH of the hit distance / squared hit distance.
    """
    qx, qy, qz, r = _offset_lanes(px, py, pz, pb)
    inv = wp.cw_div(vec8f(1.0), wp.max(r, vec8f(1.0e-20)))
    # direction to the point, times the order-1 basis constant (x, y, z are SH indices 3, 1, 2)
    kdx = wp.cw_mul(qx, inv) * 0.48860251190291992
    kdy = wp.cw_mul(qy, inv) * 0.48860251190291992
    kdz = wp.cw_mul(qz, inv) * 0.48860251190291992
    mean = m0 * 0.28209479177387814 + wp.cw_mul(m1, kdy) + wp.cw_mul(m2, kdz) + wp.cw_mul(m3, kdx)
    mean2 = s0 * 0.28209479177387814 + wp.cw_mul(s1, kdy) + wp.cw_mul(s2, kdz) + wp.cw_mul(s3, kdx)
    return _chebyshev_lanes(r, mean, mean2)


@wp.func
def _sign_lanes(x: vec8f) -> vec8f:
    s = vec8f(1.0)
    for c in range(8):
        s[c] = sign_not_zero(x[c])
    return s


@wp.func
def map_visibility_lanes(px: vec8f, py: vec8f, pz: vec8f, pb: wp.vec3, maps: wp.array(dtype=wp.vec2),
                          idx: vec8i, size: int, nearest: vec8f) -> vec8f:
    """Chebyshev's visibility factor per corner from the corners' octahedral distance maps.

    :func:`shprobe.kernels.octahedral.octahedral_lookup` across the eight lanes: the encoding
    and folding vectorise, the bilinear read (:func:`~shprobe.kernels.octahedral.octahedral_bilinear`)
    is per corner.
    ``nearest``: each corner's smallest mean distance over its map. A bilinear lookup never
    falls below it, so a corner no farther than that from the point is visible and its
    texels are not read (the same result, without the gather).
    """
    qx, qy, qz, r = _offset_lanes(px, py, pz, pb)
    hidden = int(0)
    for c in range(8):
        hidden = hidden | int(r[c] > nearest[c])
    if hidden == 0:  # every corner nearer than anything its map saw: all visible, no lookup
        return vec8f(1.0)
    # a point at the probe (r = 0) is visible whatever the map says; its lane looks up +z
    l1 = wp.abs(qx) + wp.abs(qy) + wp.abs(qz)
    for c in range(8):
        if l1[c] <= 0.0:
            qz[c] = 1.0
            l1[c] = 1.0
    inv = wp.cw_div(vec8f(1.0), l1)
    ox = wp.cw_mul(qx, inv)
    oy = wp.cw_mul(qy, inv)
    fx = wp.cw_mul(vec8f(1.0) - wp.abs(oy), _sign_lanes(ox))
    fy = wp.cw_mul(vec8f(1.0) - wp.abs(ox), _sign_lanes(oy))
    mean = vec8f()
    mean2 = vec8f()
    for c in range(8):
        if r[c] <= nearest[c]:
            mean[c] = r[c]  # r > mean fails: visible
        else:
            folded = qz[c] < 0.0
            m = octahedral_bilinear(maps, idx[c], size, wp.where(folded, fx[c], ox[c]), wp.where(folded, fy[c], oy[c]))
            mean[c] = m[0]
            mean2[c] = m[1]
    return _chebyshev_lanes(r, mean, mean2)


@wp.func
def sh_visibility_lanes(vol: VolumeData, idx: vec8i, px: vec8f, py: vec8f, pz: vec8f, pb: wp.vec3) -> vec8f:
    """:func:`moment_visibility_lanes` with the corners' order-1 moments read from ``vol.visibility``."""
    m0 = vec8f()
    m1 = vec8f()
    m2 = vec8f()
    m3 = vec8f()
    s0 = vec8f()
    s1 = vec8f()
    s2 = vec8f()
    s3 = vec8f()
    for c in range(8):
        probe = idx[c]
        c0 = vol.visibility[probe, 0]
        c1 = vol.visibility[probe, 1]
        c2 = vol.visibility[probe, 2]
        c3 = vol.visibility[probe, 3]
        m0[c] = c0[0]
        m1[c] = c1[0]
        m2[c] = c2[0]
        m3[c] = c3[0]
        s0[c] = c0[1]
        s1[c] = c1[1]
        s2[c] = c2[1]
        s3[c] = c3[1]
    return moment_visibility_lanes(px, py, pz, pb, m0, m1, m2, m3, s0, s1, s2, s3)
