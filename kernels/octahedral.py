"""Octahedral direction maps as Warp functions: encoding, texel centres and bilinear lookup.

The mapping, texel layout and fold border are stated in :mod:`shprobe.conventions`
("Octahedral maps"), whose float64 numpy functions these mirror. A volume's bordered maps
are one flat ``vec2`` array, ``[probe_count * S * S]`` with ``S = N + 2``, texel
``(row y, column x)`` of probe ``p`` at ``(p * S + y) * S + x``.
"""

import warp as wp

wp.set_module_options({"enable_backward": False})

__all__ = ["sign_not_zero", "octahedral_encode", "octahedral_decode", "octahedral_texel_direction",
           "octahedral_texel", "octahedral_bilinear", "octahedral_lookup"]


@wp.func
def sign_not_zero(x: float) -> float:
    return wp.where(x >= 0.0, 1.0, -1.0)


@wp.func
def octahedral_encode(d: wp.vec3) -> wp.vec2:
    """Octahedral coordinates in ``[-1, 1]^2`` of direction ``d`` (need not be unit; not zero)."""
    inv = 1.0 / (wp.abs(d[0]) + wp.abs(d[1]) + wp.abs(d[2]))
    ox = d[0] * inv
    oy = d[1] * inv
    if d[2] < 0.0:
        fx = (1.0 - wp.abs(oy)) * sign_not_zero(ox)
        fy = (1.0 - wp.abs(ox)) * sign_not_zero(oy)
        return wp.vec2(fx, fy)
    return wp.vec2(ox, oy)


@wp.func
def octahedral_decode(o: wp.vec2) -> wp.vec3:
    """Unit direction of octahedral coordinates ``o``."""
    z = 1.0 - wp.abs(o[0]) - wp.abs(o[1])
    x = o[0]
    y = o[1]
    if z < 0.0:
        x = (1.0 - wp.abs(o[1])) * sign_not_zero(o[0])
        y = (1.0 - wp.abs(o[0])) * sign_not_zero(o[1])
    return wp.normalize(wp.vec3(x, y, z))


@wp.func
def octahedral_texel_direction(i: int, j: int, size: int) -> wp.vec3:
    """Direction of the centre of texel (column ``i``, row ``j``) of an unbordered ``size x size`` map."""
    scale = 2.0 / float(size)
    return octahedral_decode(wp.vec2((float(i) + 0.5) * scale - 1.0, (float(j) + 0.5) * scale - 1.0))


@wp.func
def octahedral_texel(probe: int, x: int, y: int, side: int) -> int:
    """Flat index of texel ``(x, y)`` of probe ``probe``'s bordered map (``side = N + 2``)."""
    return (probe * side + y) * side + x


@wp.func
def octahedral_bilinear(maps: wp.array(dtype=wp.vec2), probe: int, size: int, u: float, v: float) -> wp.vec2:
    """Bilinear read at octahedral coordinates ``(u, v)`` of probe ``probe``'s bordered ``size x size`` map."""
    half = 0.5 * float(size)
    x = (u + 1.0) * half + 0.5
    y = (v + 1.0) * half + 0.5
    x0 = wp.clamp(int(wp.floor(x)), 0, size)
    y0 = wp.clamp(int(wp.floor(y)), 0, size)
    fx = x - float(x0)
    fy = y - float(y0)
    side = size + 2
    row0 = octahedral_texel(probe, x0, y0, side)
    row1 = row0 + side
    top = maps[row0] * (1.0 - fx) + maps[row0 + 1] * fx
    bottom = maps[row1] * (1.0 - fx) + maps[row1 + 1] * fx
    return top * (1.0 - fy) + bottom * fy


@wp.func
def octahedral_lookup(maps: wp.array(dtype=wp.vec2), probe: int, size: int, d: wp.vec3) -> wp.vec2:
    """Bilinear lookup along ``d`` in probe ``probe``'s bordered ``size x size`` map (``size`` = N, interior)."""
    o = octahedral_encode(d)
    return octahedral_bilinear(maps, probe, size, o[0], o[1])
