"""GGX microfacet math as Warp functions (independent of the numpy :mod:`shprobe.sampling`).

Roughness is perceptual: ``alpha = roughness**2``. Directions are in a local frame with
the normal along +z unless a function says otherwise.

* ``ggx_d(alpha, cos_h)``: the GGX (Trowbridge-Reitz) normal distribution
  ``alpha^2 / (pi (cos_h^2 (alpha^2 - 1) + 1)^2)``;
* ``smith_lambda(alpha, cos_t)``: ``(-1 + sqrt(1 + alpha^2 tan^2))/2``;
* ``smith_g2(alpha, n_v, n_l)`` (and ``smith_g2_over_n_l``, stable at grazing ``l``): the height-correlated masking-shadowing
  ``1 / (1 + Lambda(v) + Lambda(l))`` (Heitz 2014, eq. 99);
* ``schlick_weight(v_h)``: ``(1 - v_h)^5``, so Schlick's ``F = F0 + (1 - F0) w``;
* ``ggx_sample_half(alpha, u1, u2)``: a half vector drawn with pdf ``D(h) cos_h``
  (Karis 2013: ``cos^2 = (1 - u1) / (1 + (alpha^2 - 1) u1)``, ``phi = 2 pi u2``);
* ``ggx_half_from_tail(alpha, t, u2)``: the same with ``t = 1 - u1``, written
  ``cos^2 = t / (alpha^2 + t (1 - alpha^2))`` (no cancellation in the GGX tail, ``t -> 0``);
* ``reflect(v, n)``: ``2 (n.v) n - v``, the mirror of ``v`` (pointing away from the surface).
"""

import warp as wp

wp.set_module_options({"enable_backward": False})

PI = wp.constant(3.14159265358979323846)
TWO_PI = wp.constant(6.28318530717958647692)


@wp.func
def ggx_d(alpha: float, cos_h: float) -> float:
    a2 = alpha * alpha
    t = cos_h * cos_h * (a2 - 1.0) + 1.0
    return a2 / (PI * t * t)


@wp.func
def smith_lambda(alpha: float, cos_t: float) -> float:
    c2 = wp.max(cos_t * cos_t, 1.0e-12)
    tan2 = wp.max(1.0 - c2, 0.0) / c2
    return 0.5 * (wp.sqrt(1.0 + alpha * alpha * tan2) - 1.0)


@wp.func
def smith_g2(alpha: float, n_v: float, n_l: float) -> float:
    return 1.0 / (1.0 + smith_lambda(alpha, n_v) + smith_lambda(alpha, n_l))


@wp.func
def smith_g2_over_n_l(alpha: float, n_v: float, n_l: float) -> float:
    """``G2 / n.l`` without the clamp of :func:`smith_lambda`: ``n.l Lambda(n.l)`` is
    ``(sqrt(n.l^2 + alpha^2 (1 - n.l^2)) - n.l) / 2``, so the ratio tends to ``2 / alpha`` at grazing ``l``."""
    n_l_lambda = 0.5 * (wp.sqrt(n_l * n_l + alpha * alpha * wp.max(1.0 - n_l * n_l, 0.0)) - n_l)
    return 1.0 / (n_l * (1.0 + smith_lambda(alpha, n_v)) + n_l_lambda)


@wp.func
def schlick_weight(v_h: float) -> float:
    m = wp.clamp(1.0 - v_h, 0.0, 1.0)
    m2 = m * m
    return m2 * m2 * m


@wp.func
def ggx_sample_half(alpha: float, u1: float, u2: float) -> wp.vec3:
    a2 = alpha * alpha
    cos2 = (1.0 - u1) / (1.0 + (a2 - 1.0) * u1)
    cos_t = wp.sqrt(wp.clamp(cos2, 0.0, 1.0))
    sin_t = wp.sqrt(wp.clamp(1.0 - cos2, 0.0, 1.0))
    phi = TWO_PI * u2
    return wp.vec3(sin_t * wp.cos(phi), sin_t * wp.sin(phi), cos_t)


@wp.func
def ggx_half_from_tail(alpha: float, t: float, u2: float) -> wp.vec3:
    a2 = alpha * alpha
    cos2 = wp.clamp(t / wp.max(a2 + t * (1.0 - a2), 1.0e-30), 0.0, 1.0)
    cos_t = wp.sqrt(cos2)
    sin_t = wp.sqrt(1.0 - cos2)
    phi = TWO_PI * u2
    return wp.vec3(sin_t * wp.cos(phi), sin_t * wp.sin(phi), cos_t)


@wp.func
def reflect(v: wp.vec3, n: wp.vec3) -> wp.vec3:
    return n * (2.0 * wp.dot(n, v)) - v
