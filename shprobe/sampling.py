"""Monte Carlo sampling and microfacet BRDF math, float64 numpy, with no scene knowledge.

Seeded points in a scene are drawn by :mod:`shprobe.points`.

Every sampler maps uniforms ``u`` in [0, 1) to directions and returns the solid-angle pdf
of what it produced. Local frames put the normal on **+z** (the world frame of
:mod:`shprobe.conventions` is +y up, but a shading frame is built around each normal, so
the local axis is a free choice); :func:`orthonormal_basis` builds them.

Microfacet conventions (isotropic GGX / Trowbridge-Reitz):

* ``alpha`` is the GGX width; shprobe's ``roughness`` is perceptual, ``alpha = roughness**2``
  (B. Burley, "Physically-Based Shading at Disney", SIGGRAPH 2012), see :func:`roughness_to_alpha`.
* ``D(h) = alpha^2 / (pi ((n.h)^2 (alpha^2 - 1) + 1)^2)``, normalised so that
  ``integral D(h) (n.h) dh = 1``.
* Smith masking ``G1(w) = 1 / (1 + Lambda(w))`` with
  ``Lambda = (-1 + sqrt(1 + alpha^2 tan^2 theta)) / 2``; the shadowing-masking term is the
  height-correlated ``G2 = 1 / (1 + Lambda(wo) + Lambda(wi))`` (E. Heitz, "Understanding the
  Masking-Shadowing Function in Microfacet-Based BRDFs", JCGT 3(2), 2014).
* Schlick's Fresnel ``F = f0 + (1 - f0) (1 - cos)^5``.
* Visible-normal sampling as in E. Heitz, "Sampling the GGX Distribution of Visible
  Normals", JCGT 7(4), 2018: the pdf of the half vector is
  ``D_wo(h) = G1(wo) max(0, wo.h) D(h) / (n.wo)`` and of the reflected direction
  ``D_wo(h) / (4 wo.h) = G1(wo) D(h) / (4 n.wo)``.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "orthonormal_basis",
    "to_local",
    "to_world",
    "sample_cosine_hemisphere",
    "cosine_hemisphere_pdf",
    "sample_uniform_sphere",
    "UNIFORM_SPHERE_PDF",
    "roughness_to_alpha",
    "ggx_d",
    "smith_lambda",
    "smith_g1",
    "smith_g2",
    "schlick_fresnel",
    "sample_ggx_vndf",
    "ggx_vndf_pdf",
    "ggx_reflection_pdf",
    "ggx_brdf_cos",
    "reflect",
    "power_heuristic",
]

#: Solid-angle pdf of :func:`sample_uniform_sphere`, ``1 / (4 pi)``.
UNIFORM_SPHERE_PDF = 1.0 / (4.0 * np.pi)


def orthonormal_basis(normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Tangents ``t`` and bitangents ``b`` ``[N, 3]`` with ``(t, b, n)`` right-handed orthonormal.

    Branchless construction of T. Duff et al., "Building an Orthonormal Basis, Revisited"
    (JCGT 6(1), 2017); ``normals`` ``[N, 3]`` must be unit length.
    """
    n = np.asarray(normals, dtype=np.float64)
    sign = np.where(n[:, 2] >= 0.0, 1.0, -1.0)
    a = -1.0 / (sign + n[:, 2])
    b = n[:, 0] * n[:, 1] * a
    t = np.stack([1.0 + sign * n[:, 0] ** 2 * a, sign * b, -sign * n[:, 0]], axis=1)
    bt = np.stack([b, sign + n[:, 1] ** 2 * a, -n[:, 1]], axis=1)
    return t, bt


def to_local(v: np.ndarray, t: np.ndarray, b: np.ndarray, n: np.ndarray) -> np.ndarray:
    """World vectors ``[N, 3]`` in the frame ``(t, b, n)`` (normal on +z)."""
    return np.stack([np.einsum("ij,ij->i", v, t), np.einsum("ij,ij->i", v, b), np.einsum("ij,ij->i", v, n)], axis=1)


def to_world(v: np.ndarray, t: np.ndarray, b: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Local vectors ``[N, 3]`` (normal on +z) back in world coordinates."""
    return v[:, 0:1] * t + v[:, 1:2] * b + v[:, 2:3] * n


def sample_cosine_hemisphere(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cosine-weighted local directions ``[N, 3]`` about +z from uniforms ``[N, 2]``, and their pdf ``cos / pi``.

    Malley's method: a uniform point on the unit disc (polar mapping) lifted to the hemisphere.
    """
    u = np.asarray(u, dtype=np.float64)
    r = np.sqrt(u[:, 0])
    phi = 2.0 * np.pi * u[:, 1]
    z = np.sqrt(np.maximum(0.0, 1.0 - u[:, 0]))
    d = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
    return d, z / np.pi


def cosine_hemisphere_pdf(cos_theta: np.ndarray) -> np.ndarray:
    """Solid-angle pdf ``max(0, cos) / pi`` of :func:`sample_cosine_hemisphere`."""
    return np.maximum(0.0, np.asarray(cos_theta, dtype=np.float64)) / np.pi


def sample_uniform_sphere(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Uniform directions ``[N, 3]`` on the unit sphere from uniforms ``[N, 2]``, and their pdf ``1 / (4 pi)``."""
    u = np.asarray(u, dtype=np.float64)
    z = 1.0 - 2.0 * u[:, 0]
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = 2.0 * np.pi * u[:, 1]
    d = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
    return d, np.full(d.shape[0], UNIFORM_SPHERE_PDF)


def roughness_to_alpha(roughness: float | np.ndarray) -> np.ndarray:
    """GGX width ``alpha = roughness**2`` of perceptual roughness."""
    r = np.asarray(roughness, dtype=np.float64)
    return r * r


def ggx_d(cos_h: np.ndarray, alpha: float | np.ndarray) -> np.ndarray:
    """GGX normal distribution ``D`` at half vectors with ``n.h = cos_h`` (0 below the surface)."""
    c = np.asarray(cos_h, dtype=np.float64)
    a2 = np.asarray(alpha, dtype=np.float64) ** 2
    denom = c * c * (a2 - 1.0) + 1.0
    return np.where(c > 0.0, a2 / (np.pi * denom * denom), 0.0)


def smith_lambda(cos_theta: np.ndarray, alpha: float | np.ndarray) -> np.ndarray:
    """Smith's ``Lambda`` of GGX for a direction at ``cos_theta`` from the normal (> 0)."""
    c = np.clip(np.asarray(cos_theta, dtype=np.float64), 1e-150, 1.0)
    a2 = np.asarray(alpha, dtype=np.float64) ** 2
    tan2 = (1.0 - c * c) / (c * c)
    return 0.5 * (np.sqrt(1.0 + a2 * tan2) - 1.0)


def smith_g1(cos_theta: np.ndarray, alpha: float | np.ndarray) -> np.ndarray:
    """Smith masking ``G1 = 1 / (1 + Lambda)`` (0 for directions below the surface)."""
    c = np.asarray(cos_theta, dtype=np.float64)
    return np.where(c > 0.0, 1.0 / (1.0 + smith_lambda(c, alpha)), 0.0)


def smith_g2(cos_o: np.ndarray, cos_i: np.ndarray, alpha: float | np.ndarray) -> np.ndarray:
    """Height-correlated Smith shadowing-masking ``1 / (1 + Lambda(wo) + Lambda(wi))``."""
    co = np.asarray(cos_o, dtype=np.float64)
    ci = np.asarray(cos_i, dtype=np.float64)
    g = 1.0 / (1.0 + smith_lambda(co, alpha) + smith_lambda(ci, alpha))
    return np.where((co > 0.0) & (ci > 0.0), g, 0.0)


def schlick_fresnel(cos_theta: np.ndarray, f0: np.ndarray) -> np.ndarray:
    """Schlick's Fresnel ``[N, 3]`` for ``cos_theta`` ``[N]`` and reflectance at normal incidence ``f0`` (``[3]`` or ``[N, 3]``)."""
    c = np.clip(np.asarray(cos_theta, dtype=np.float64), 0.0, 1.0)
    f0 = np.asarray(f0, dtype=np.float64)
    return f0 + (1.0 - f0) * ((1.0 - c) ** 5)[:, None]


def reflect(v: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Mirror ``v`` (pointing away from the surface) about ``h``: ``2 (v.h) h - v``."""
    return 2.0 * np.einsum("ij,ij->i", v, h)[:, None] * h - v


def sample_ggx_vndf(wo: np.ndarray, alpha: float | np.ndarray, u: np.ndarray) -> np.ndarray:
    """Half vectors ``[N, 3]`` (local, +z normal) distributed as GGX visible normals seen from ``wo`` ``[N, 3]``.

    Heitz 2018, listing 1, isotropic; ``wo`` must be in the upper hemisphere.
    """
    wo = np.asarray(wo, dtype=np.float64)
    u = np.asarray(u, dtype=np.float64)
    alpha = np.broadcast_to(np.asarray(alpha, dtype=np.float64), wo.shape[:1])
    vh = np.stack([alpha * wo[:, 0], alpha * wo[:, 1], wo[:, 2]], axis=1)
    vh /= np.linalg.norm(vh, axis=1, keepdims=True)
    lensq = vh[:, 0] ** 2 + vh[:, 1] ** 2
    inv = np.where(lensq > 0.0, 1.0 / np.sqrt(np.maximum(lensq, 1e-300)), 0.0)
    t1 = np.where(
        (lensq > 0.0)[:, None],
        np.stack([-vh[:, 1] * inv, vh[:, 0] * inv, np.zeros_like(lensq)], axis=1),
        np.array([1.0, 0.0, 0.0]),
    )
    t2 = np.cross(vh, t1)
    r = np.sqrt(u[:, 0])
    phi = 2.0 * np.pi * u[:, 1]
    p1 = r * np.cos(phi)
    p2 = r * np.sin(phi)
    s = 0.5 * (1.0 + vh[:, 2])
    p2 = (1.0 - s) * np.sqrt(np.maximum(0.0, 1.0 - p1 * p1)) + s * p2
    p3 = np.sqrt(np.maximum(0.0, 1.0 - p1 * p1 - p2 * p2))
    nh = p1[:, None] * t1 + p2[:, None] * t2 + p3[:, None] * vh
    ne = np.stack([alpha * nh[:, 0], alpha * nh[:, 1], np.maximum(1e-300, nh[:, 2])], axis=1)
    return ne / np.linalg.norm(ne, axis=1, keepdims=True)


def ggx_vndf_pdf(wo: np.ndarray, h: np.ndarray, alpha: float | np.ndarray) -> np.ndarray:
    """Pdf ``G1(wo) max(0, wo.h) D(h) / (n.wo)`` of :func:`sample_ggx_vndf` over half vectors (local frames)."""
    wo = np.asarray(wo, dtype=np.float64)
    h = np.asarray(h, dtype=np.float64)
    cos_o = wo[:, 2]
    wo_h = np.maximum(0.0, np.einsum("ij,ij->i", wo, h))
    safe = np.where(cos_o > 0.0, cos_o, 1.0)
    return np.where(cos_o > 0.0, smith_g1(cos_o, alpha) * wo_h * ggx_d(h[:, 2], alpha) / safe, 0.0)


def ggx_reflection_pdf(wo: np.ndarray, wi: np.ndarray, alpha: float | np.ndarray) -> np.ndarray:
    """Solid-angle pdf of ``wi = reflect(wo, h)`` with ``h`` from :func:`sample_ggx_vndf`: ``G1(wo) D(h) / (4 n.wo)``."""
    wo = np.asarray(wo, dtype=np.float64)
    wi = np.asarray(wi, dtype=np.float64)
    h = wo + wi
    hn = np.linalg.norm(h, axis=1, keepdims=True)
    h = h / np.where(hn > 0.0, hn, 1.0)
    cos_o = wo[:, 2]
    safe = np.where(cos_o > 0.0, cos_o, 1.0)
    ok = (cos_o > 0.0) & (wi[:, 2] > 0.0) & (hn[:, 0] > 0.0)
    return np.where(ok, smith_g1(cos_o, alpha) * ggx_d(h[:, 2], alpha) / (4.0 * safe), 0.0)


def ggx_brdf_cos(wo: np.ndarray, wi: np.ndarray, alpha: float | np.ndarray, f0: np.ndarray) -> np.ndarray:
    """``f(wo, wi) (n.wi)`` ``[N, 3]`` of the GGX specular BRDF ``D G2 F / (4 (n.wo)(n.wi))`` (local frames).

    Fresnel is evaluated at ``wo.h``; zero when either direction is below the surface.
    """
    wo = np.asarray(wo, dtype=np.float64)
    wi = np.asarray(wi, dtype=np.float64)
    h = wo + wi
    hn = np.linalg.norm(h, axis=1, keepdims=True)
    h = h / np.where(hn > 0.0, hn, 1.0)
    cos_o, cos_i = wo[:, 2], wi[:, 2]
    ok = (cos_o > 0.0) & (cos_i > 0.0) & (hn[:, 0] > 0.0)
    safe = np.where(cos_o > 0.0, cos_o, 1.0)
    scalar = ggx_d(h[:, 2], alpha) * smith_g2(cos_o, cos_i, alpha) / (4.0 * safe)
    fres = schlick_fresnel(np.einsum("ij,ij->i", wo, h), f0)
    return np.where(ok[:, None], scalar[:, None] * fres, 0.0)


def power_heuristic(pdf_a: np.ndarray, pdf_b: np.ndarray) -> np.ndarray:
    """Veach's power heuristic (beta = 2) weight of technique a: ``pa^2 / (pa^2 + pb^2)`` (0 where both are 0)."""
    a2 = np.asarray(pdf_a, dtype=np.float64) ** 2
    b2 = np.asarray(pdf_b, dtype=np.float64) ** 2
    s = a2 + b2
    return np.where(s > 0.0, a2 / np.where(s > 0.0, s, 1.0), 0.0)
