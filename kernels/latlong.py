"""The lat-long mapping of :mod:`shprobe.conventions` as Warp functions."""

from __future__ import annotations

import warp as wp

from .sampling import PI, TWO_PI


@wp.func
def latlong_to_direction(u: float, v: float) -> wp.vec3:
    """Unit direction of lat-long coordinates (u, v) in [0, 1]."""
    theta = PI * v
    phi = TWO_PI * (u - 0.5)
    st = wp.sin(theta)
    return wp.vec3(st * wp.sin(phi), wp.cos(theta), -st * wp.cos(phi))


@wp.func
def direction_to_latlong(d: wp.vec3) -> wp.vec2:
    """Lat-long (u, v) in [0, 1) x [0, 1] of a unit direction."""
    v = wp.acos(wp.clamp(d[1], -1.0, 1.0)) / PI
    u = wp.atan2(d[0], -d[2]) / TWO_PI + 0.5
    u = u - wp.floor(u)
    return wp.vec2(u, v)
