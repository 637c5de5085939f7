"""Sampling math as Warp functions: spherical Fibonacci points, hemispheres, frames, rotations.

Pure math, no scene knowledge; every function has a float64 numpy twin in the tests.
"""

from __future__ import annotations

import warp as wp

from .random import GOLDEN_U32

PI = wp.constant(3.14159265358979323846)
TWO_PI = wp.constant(6.28318530717958647692)
INV_PI = wp.constant(0.31830988618379067154)
#: ``2**-32``: the golden-ratio fraction ``frac(i / phi)`` in 32-bit fixed point.
_INV_2_32 = wp.constant(2.3283064365386963e-10)


@wp.func
def spherical_fibonacci(index: int, count: int) -> wp.vec3:
    """Point ``index`` of ``count`` on the spherical Fibonacci lattice (equal-area bands in z).

    ``z = 1 - (2 i + 1) / N`` and azimuth ``2 pi frac(i / phi)`` (B. Keinert et al.,
    "Spherical Fibonacci Mapping", SIGGRAPH Asia 2015). The fraction is taken in 32-bit
    fixed point so it stays exact for millions of points.
    """
    z = 1.0 - (2.0 * float(index) + 1.0) / float(count)
    r = wp.sqrt(wp.max(0.0, 1.0 - z * z))
    frac = float(wp.uint32(index) * GOLDEN_U32) * _INV_2_32
    phi = TWO_PI * frac
    return wp.vec3(r * wp.cos(phi), r * wp.sin(phi), z)


@wp.func
def uniform_rotation(u: wp.vec3) -> wp.quat:
    """A uniformly distributed rotation from three uniforms (K. Shoemake, Graphics Gems III, 1992)."""
    a = wp.sqrt(1.0 - u[0])
    b = wp.sqrt(u[0])
    t1 = TWO_PI * u[1]
    t2 = TWO_PI * u[2]
    return wp.quat(a * wp.sin(t1), a * wp.cos(t1), b * wp.sin(t2), b * wp.cos(t2))


@wp.func
def orthonormal_frame_t(n: wp.vec3) -> wp.vec3:
    """First tangent of the frame around unit ``n`` (T. Duff et al., JCGT 6(1), 2017)."""
    s = wp.where(n[2] >= 0.0, 1.0, -1.0)
    a = -1.0 / (s + n[2])
    b = n[0] * n[1] * a
    return wp.vec3(1.0 + s * n[0] * n[0] * a, s * b, -s * n[0])


@wp.func
def orthonormal_frame_b(n: wp.vec3) -> wp.vec3:
    """Second tangent of the frame around unit ``n``: ``cross(n, t)``."""
    s = wp.where(n[2] >= 0.0, 1.0, -1.0)
    a = -1.0 / (s + n[2])
    b = n[0] * n[1] * a
    return wp.vec3(b, s + n[1] * n[1] * a, -n[1])


@wp.func
def to_world(local: wp.vec3, n: wp.vec3) -> wp.vec3:
    """A direction given in the frame (t, b, n) of unit ``n``, in world coordinates."""
    return local[0] * orthonormal_frame_t(n) + local[1] * orthonormal_frame_b(n) + local[2] * n


@wp.func
def cosine_hemisphere(u: wp.vec2) -> wp.vec3:
    """Cosine-distributed direction about +z (Malley), pdf ``cos(theta) / pi``."""
    r = wp.sqrt(u[0])
    phi = TWO_PI * u[1]
    return wp.vec3(r * wp.cos(phi), r * wp.sin(phi), wp.sqrt(wp.max(0.0, 1.0 - u[0])))


@wp.func
def uniform_sphere(u: wp.vec2) -> wp.vec3:
    """Uniform direction on the unit sphere, pdf ``1 / (4 pi)``."""
    z = 1.0 - 2.0 * u[0]
    r = wp.sqrt(wp.max(0.0, 1.0 - z * z))
    phi = TWO_PI * u[1]
    return wp.vec3(r * wp.cos(phi), r * wp.sin(phi), z)


@wp.func
def uniform_cone(u: wp.vec2, cos_max: float) -> wp.vec3:
    """Uniform direction in the cone about +z of half-angle ``acos(cos_max)``, pdf ``1 / (2 pi (1 - cos_max))``."""
    z = 1.0 - u[0] * (1.0 - cos_max)
    r = wp.sqrt(wp.max(0.0, 1.0 - z * z))
    phi = TWO_PI * u[1]
    return wp.vec3(r * wp.cos(phi), r * wp.sin(phi), z)


@wp.func
def power_heuristic(pdf_a: float, pdf_b: float) -> float:
    """MIS weight of strategy a against b, power heuristic with beta = 2 (Veach 1997)."""
    a2 = pdf_a * pdf_a
    b2 = pdf_b * pdf_b
    return wp.where(a2 + b2 > 0.0, a2 / (a2 + b2), 0.0)


@wp.kernel
def sampling_test_kernel(
    count: int,
    u3: wp.array(dtype=wp.vec3),
    normals: wp.array(dtype=wp.vec3),
    cos_max: float,
    fibonacci: wp.array(dtype=wp.vec3),
    rotated: wp.array(dtype=wp.vec3),
    cosine: wp.array(dtype=wp.vec3),
    sphere: wp.array(dtype=wp.vec3),
    cone: wp.array(dtype=wp.vec3),
    frame_t: wp.array(dtype=wp.vec3),
    frame_b: wp.array(dtype=wp.vec3),
):
    """Evaluates each function above once per thread, for the numpy comparisons in the tests."""
    i = wp.tid()
    u = u3[i]
    uv = wp.vec2(u[0], u[1])
    fibonacci[i] = spherical_fibonacci(i, count)
    rotated[i] = wp.quat_rotate(uniform_rotation(u), wp.vec3(1.0, 2.0, 3.0))
    cosine[i] = cosine_hemisphere(uv)
    sphere[i] = uniform_sphere(uv)
    cone[i] = uniform_cone(uv, cos_max)
    n = normals[i]
    frame_t[i] = orthonormal_frame_t(n)
    frame_b[i] = orthonormal_frame_b(n)
