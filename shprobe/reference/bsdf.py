"""The reference's BSDFs at a set of path vertices.

Each has ``cos(wi [3, K])`` (the cosine that decides which light samples count, None for free
points), ``value(rows, wi, cos) -> (f cos [3, K], pdf [K])`` at light samples along ``wi [3, K]``
with that cosine, and ``sample(keys, vertex) -> (wi [3, N], f cos / pdf [3, N], pdf [N])``.
Roughness is perceptual: ``alpha = roughness**2`` (:func:`shprobe.sampling.roughness_to_alpha`).
"""

from __future__ import annotations

from typing import Optional, Protocol

import numpy as np

from .. import sampling as smp
from .columns import _F32, _INV_PI, _dot, _gather, _soa
from .rng import _SLOT_BSDF, _hash, _pair24, _uniforms



class BSDF(Protocol):
    """What the tracer asks of a BSDF at ``N`` vertices (the module docstring gives the shapes)."""

    normal: Optional[np.ndarray]

    def cos(self, wi: np.ndarray) -> Optional[np.ndarray]: ...

    def value(self, rows: np.ndarray, wi: np.ndarray, cos: Optional[np.ndarray]) -> tuple[np.ndarray, np.ndarray]: ...

    def sample(self, keys: np.ndarray, vertex: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...


def _cosine_directions(normal: np.ndarray, bits: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cosine-weighted unit directions ``[3, N]`` about unit ``normal [3, N]``, and their pdf ``cos / pi``.

    ``normalize(normal + s)`` with ``s`` uniform on the unit sphere is cosine distributed
    about ``normal``, and its cosine is ``|normal + s| / 2`` (no tangent frame needed).
    """
    a, b = _pair24(bits)  # u0 = a / 2**24, u1 = b / 2**24
    d = np.empty_like(normal)
    np.multiply(a, _F32(-(2.0**-23)), out=d[2])
    d[2] += 1.0  # z = 1 - 2 u0
    r = 16777216.0 - a
    r *= a
    np.sqrt(r, out=r)
    r *= _F32(2.0**-23)  # sqrt(1 - z^2) = 2 sqrt(u0 (1 - u0))
    b *= _F32(2.0 * np.pi * 2.0**-24)  # phi
    np.multiply(r, np.cos(b), out=d[0])
    np.multiply(r, np.sin(b), out=d[1])
    d += normal
    length = np.sqrt(_dot(d, d))
    bad = length < 1e-6  # s = -normal: measure zero
    if bad.any():
        d[:, bad] = normal[:, bad]
        length[bad] = 2.0
    d /= length
    return d, length * _F32(0.5 / np.pi)


class _Lambert:
    """``f cos = weight * max(0, n.wi) / pi`` about unit normals ``[3, N]`` (``weight`` the albedo, times any throughput)."""

    def __init__(self, normal: np.ndarray, weight: np.ndarray):
        self.normal = normal
        self.weight = weight

    def cos(self, wi: np.ndarray) -> np.ndarray:
        return _dot(self.normal, wi)

    def value(self, rows: np.ndarray, wi: np.ndarray, cos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        c = cos * _F32(_INV_PI)
        return _gather(self.weight, rows) * c, c

    def sample(self, keys: np.ndarray, vertex: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        d, pdf = _cosine_directions(self.normal, _hash(keys, vertex, _SLOT_BSDF))
        return d, self.weight, pdf


class _GGX:
    """GGX specular reflection seen from ``wo`` (unit, towards the viewer), visible-normal sampled (float64 rows)."""

    def __init__(self, normal: np.ndarray, wo: np.ndarray, alpha: np.ndarray, f0: np.ndarray):
        self.rows_normal = normal
        self.normal = _soa(normal)
        self.t, self.b = smp.orthonormal_basis(normal)
        self.wo_local = smp.to_local(wo, self.t, self.b, normal)
        self.alpha = alpha
        self.f0 = f0

    def cos(self, wi: np.ndarray) -> np.ndarray:
        return _dot(self.normal, wi)

    def value(self, rows: np.ndarray, wi: np.ndarray, cos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        wi_l = smp.to_local(wi.T.astype(np.float64), self.t[rows], self.b[rows], self.rows_normal[rows])
        wo_l, a = self.wo_local[rows], self.alpha[rows]
        f_cos = smp.ggx_brdf_cos(wo_l, wi_l, a, self.f0[rows])
        return _soa(f_cos), smp.ggx_reflection_pdf(wo_l, wi_l, a).astype(_F32)

    def sample(self, keys: np.ndarray, vertex: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        u = _uniforms(keys, vertex, _SLOT_BSDF, 2)
        h = smp.sample_ggx_vndf(self.wo_local, self.alpha, u)
        wi_l = smp.reflect(self.wo_local, h)
        f_cos = smp.ggx_brdf_cos(self.wo_local, wi_l, self.alpha, self.f0)
        pdf = smp.ggx_reflection_pdf(self.wo_local, wi_l, self.alpha)
        ok = pdf > 0.0
        weight = np.where(ok[:, None], f_cos / np.where(ok, pdf, 1.0)[:, None], 0.0)
        return _soa(smp.to_world(wi_l, self.t, self.b, self.rows_normal)), _soa(weight), pdf.astype(_F32)


class _Sphere:
    """The whole sphere of directions at free points, uniformly sampled (``f cos = 1``; weights and pdfs float64)."""

    normal = None

    def __init__(self, count: int):
        self.count = count

    def cos(self, wi: np.ndarray) -> None:
        return None

    def value(self, rows: np.ndarray, wi: np.ndarray, cos) -> tuple[np.ndarray, np.ndarray]:
        return np.ones((3, rows.shape[0])), np.full(rows.shape[0], smp.UNIFORM_SPHERE_PDF)

    def sample(self, keys: np.ndarray, vertex: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        d, pdf = smp.sample_uniform_sphere(_uniforms(keys, vertex, _SLOT_BSDF, 2))
        return _soa(d), np.full((3, keys.shape[0]), 1.0 / smp.UNIFORM_SPHERE_PDF), pdf

