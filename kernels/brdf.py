"""GGX microfacet math as Warp functions (independent of the numpy :mod:`shprobe.sampling`).

Roughness is perceptual: ``alpha = roughness**2``. Directions are in a local frame with
the normal along +z unless a function says otherwise.

The functions that serve the precomputed tables (:mod:`shprobe.kernels.dfg`,
:mod:`shprobe.kernels.transfer`) work in float64: near the mirror ``sin^2(theta_h)`` is
``alpha^2 (1 - t) / d`` (below), a few ulps of ``cos^2`` in float32 and below them as ``t -> 1``,
and at grazing views the reflected ``n.l`` is a difference of nearly equal terms. In float32
both would be decided by rounding, and by whether the compiler fuses multiply-adds, so CPU
and CUDA tables would differ (docs/accuracy.md).

* ``smith_lambda(alpha, cos_t)``: ``(-1 + sqrt(1 + alpha^2 tan^2))/2``;
* ``smith_g2(alpha, n_v, n_l)`` (and ``smith_g2_over_n_l``, stable at grazing ``l``): the height-correlated
  masking-shadowing ``1 / (1 + Lambda(v) + Lambda(l))`` (Heitz 2014, eq. 99);
* ``schlick_weight(v_h)``: ``(1 - v_h)^5``, so Schlick's ``F = F0 + (1 - F0) w``;
* ``ggx_half_from_tail(alpha, t, t_rest, u2)``: a half vector drawn with pdf ``D(h) cos_h`` (Karis
  2013, with ``t = 1 - u1``): ``cos^2 = t / d`` and ``sin^2 = alpha^2 t_rest / d``, ``d = alpha^2 + t
  (1 - alpha^2)``, from ``t`` and ``t_rest = 1 - t`` given separately so that neither cancels;
  ``phi = 2 pi u2``;
* ``reflect(v, n)`` (float32): ``2 (n.v) n - v``, the mirror of ``v`` (pointing away from the surface).
"""

import warp as wp

wp.set_module_options({"enable_backward": False})

TWO_PI = wp.constant(wp.float64(6.28318530717958647692))
ZERO = wp.constant(wp.float64(0.0))
HALF = wp.constant(wp.float64(0.5))
ONE = wp.constant(wp.float64(1.0))


@wp.func
def smith_lambda(alpha: wp.float64, cos_t: wp.float64) -> wp.float64:
    c2 = wp.max(cos_t * cos_t, wp.float64(1.0e-24))
    tan2 = wp.max(ONE - c2, ZERO) / c2
    return HALF * (wp.sqrt(ONE + alpha * alpha * tan2) - ONE)


@wp.func
def smith_g2(alpha: wp.float64, n_v: wp.float64, n_l: wp.float64) -> wp.float64:
    return ONE / (ONE + smith_lambda(alpha, n_v) + smith_lambda(alpha, n_l))


@wp.func
def smith_g2_over_n_l(alpha: wp.float64, n_v: wp.float64, n_l: wp.float64) -> wp.float64:
    """``G2 / n.l`` without the clamp of :func:`smith_lambda`: ``n.l Lambda(n.l)`` is
    ``(sqrt(n.l^2 + alpha^2 (1 - n.l^2)) - n.l) / 2``, so the ratio tends to ``2 / alpha`` at grazing ``l``."""
    n_l_lambda = HALF * (wp.sqrt(n_l * n_l + alpha * alpha * wp.max(ONE - n_l * n_l, ZERO)) - n_l)
    return ONE / (n_l * (ONE + smith_lambda(alpha, n_v)) + n_l_lambda)


@wp.func
def schlick_weight(v_h: wp.float64) -> wp.float64:
    m = wp.clamp(ONE - v_h, ZERO, ONE)
    m2 = m * m
    return m2 * m2 * m


@wp.func
def ggx_half_from_tail(alpha: wp.float64, t: wp.float64, t_rest: wp.float64, u2: wp.float64) -> wp.vec3d:
    a2 = alpha * alpha
    d = wp.max(a2 + t * (ONE - a2), wp.float64(1.0e-300))
    cos_t = wp.sqrt(wp.clamp(t / d, ZERO, ONE))
    sin_t = wp.sqrt(wp.clamp(a2 * t_rest / d, ZERO, ONE))
    phi = TWO_PI * u2
    return wp.vec3d(sin_t * wp.cos(phi), sin_t * wp.sin(phi), cos_t)


@wp.func
def reflect(v: wp.vec3, n: wp.vec3) -> wp.vec3:
    return n * (2.0 * wp.dot(n, v)) - v
