"""Light sampling of the reference from the scene's own tables: one sample each of the emitter list,
the environment and the sun, at path vertices ``x [3, M]``.

Each sampler returns ``(rows [K], wi [3, K], cos, pdf_light [K], radiance [3, K], target)`` for
the vertex rows whose sample can carry light (``cos`` the BSDF's cosines ``[M]`` or None at free
points, ``target [3, K]`` the sampled point on an emitter, None for lights at infinity), or None.
"""

from __future__ import annotations

from typing import Callable, Optional, Tuple

import numpy as np

from .bsdf import BSDF
from .columns import _F32, _dot, _gather
from .prepared import PreparedScene
from .rng import _SLOT_EMITTER, _SLOT_ENV, _SLOT_SUN, _hash, _pair24, _pair32, _unit64

#: ``(rows, wi, cos, pdf_light, radiance, target)`` (the module docstring gives the shapes).
LightSample = Tuple[np.ndarray, np.ndarray, Optional[np.ndarray], np.ndarray, np.ndarray, Optional[np.ndarray]]


def env_uv(scene: PreparedScene, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lat-long ``(u, v)`` in [0, 1] of unit world directions ``[3, K]`` (the conventions' mapping)."""
    c, s = scene.env_rotation
    x, z = d[0], d[2]
    if s != 0.0 or c != 1.0:  # R_y(-rotation) d
        x, z = c * x - s * z, s * x + c * z
    u = np.arctan2(x, -z)
    u *= _F32(0.5 / np.pi)
    u += 0.5
    v = np.arccos(np.clip(d[1], -1.0, 1.0))
    v *= _F32(1.0 / np.pi)
    return u, v


def env_texel(scene: PreparedScene, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Texel index ``[K]`` (row-major in the unpadded map) holding lat-long ``(u, v)``."""
    h, w = scene.env_size
    i = np.minimum((u * w).astype(np.intp), w - 1)
    j = np.minimum((v * h).astype(np.intp), h - 1)
    j *= w
    j += i
    return j


def env_radiance(scene: PreparedScene, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Bilinear radiance ``[3, K]`` of the map at lat-long ``(u, v)`` (as :meth:`EnvironmentLight.radiance`)."""
    h, w = scene.env_size
    x = np.clip(u, 0.0, 1.0) * w + 0.5  # texel coordinates in the padded map
    y = np.clip(v, 0.0, 1.0) * h + 0.5
    x0, y0 = np.floor(x), np.floor(y)
    x -= x0
    y -= y0
    k = y0.astype(np.intp)
    k *= w + 2
    k += x0.astype(np.intp)
    img = scene.env_image
    a, b = _gather(img, k), _gather(img, k + 1)
    k += w + 2
    c, d = _gather(img, k), _gather(img, k + 1)
    b -= a
    b *= x
    a += b  # top row
    d -= c
    d *= x
    c += d  # bottom row
    c -= a
    c *= y
    a += c
    return a


def _pick_emitters(scene: PreparedScene, u: np.ndarray) -> np.ndarray:
    """Emitter index ``[M]`` for float64 uniforms ``u``: by the alias table, or for a few emitters
    ``k = #{j : cdf[j] <= u}`` (zero-width bins never picked, as ``searchsorted(cdf, u, "right")``)."""
    if scene.emitter_pick is not None:
        return scene.emitter_pick.sample(u)[0]
    k = np.zeros(u.shape[0], np.intp)
    for c in scene.emitter_cdf:
        k += u >= c
    return k


def sample_emitters(scene: PreparedScene, keys: np.ndarray, vertex: int, x: np.ndarray,
                    bsdf: BSDF) -> LightSample | None:
    """A point on an emitter (picked by power, uniform in area) seen from each vertex."""
    k = _pick_emitters(scene, _unit64(_hash(keys, vertex, _SLOT_EMITTER)))
    su, b1 = _pair32(_hash(keys, vertex, _SLOT_EMITTER + 1))
    np.sqrt(su, out=su)
    b1 *= su
    su -= b1  # b2
    em = _gather(scene.emitter_geometry, k)
    p = em[3:6] * b1
    p += em[6:9] * su
    p += em[0:3]
    wi = p - x
    dist2 = _dot(wi, wi)
    dist = np.sqrt(dist2)
    wi /= dist
    cos_l = np.abs(_dot(em[9:12], wi))
    # cos_l below 1e-6 is float32 noise (e.g. vertices coplanar with the light: exactly 0)
    ok = (cos_l > 1e-6) & (dist > 2.0 * scene.offset)
    cos = bsdf.cos(wi)
    if cos is not None:
        ok &= cos > 0.0
    rows = np.flatnonzero(ok)
    if rows.size == 0:
        return None
    em = _gather(scene.emitter_shading, k[rows])  # radiance, area pdf
    pdf = em[3] * dist2[rows]
    pdf /= cos_l[rows]
    return rows, _gather(wi, rows), cos, pdf, em[:3], _gather(p, rows)


def sample_environment(scene: PreparedScene, keys: np.ndarray, vertex: int, x: np.ndarray,
                       bsdf: BSDF) -> LightSample | None:
    """A direction towards the environment, by texel (the scene's pdf table) and uniform within it."""
    m = x.shape[1]
    tex, r = scene.env_pick.sample(_unit64(_hash(keys, vertex, _SLOT_ENV)))
    h, w = scene.env_size
    cos_t = scene.env_texel_cos[tex] + r.astype(_F32) * scene.env_texel_dcos[tex]
    u = _pair24(_hash(keys, vertex, _SLOT_ENV + 1))[0]
    u *= _F32(1.0 / (16777216.0 * w))
    u += scene.env_texel_u[tex]
    sin_t = np.sqrt(np.maximum(0.0, 1.0 - cos_t * cos_t))
    phi = u - 0.5
    phi *= _F32(2.0 * np.pi)
    wi = np.empty((3, m), _F32)
    c, s = scene.env_rotation
    sx, sz = sin_t * np.sin(phi), sin_t * np.cos(phi)  # map frame: (sx, cos_t, -sz)
    np.subtract(c * sx, s * sz, out=wi[0])  # R_y(rotation)
    wi[1] = cos_t
    np.add(-s * sx, -c * sz, out=wi[2])
    cos = bsdf.cos(wi)
    rows = np.flatnonzero(cos > 0.0) if cos is not None else np.arange(m)
    if rows.size == 0:
        return None
    le = env_radiance(scene, u[rows], np.arccos(np.clip(cos_t[rows], -1.0, 1.0)) * _F32(1.0 / np.pi))
    return rows, _gather(wi, rows), cos, scene.env_pdf[tex[rows]], le, None


def sample_sun(scene: PreparedScene, keys: np.ndarray, vertex: int, x: np.ndarray, bsdf: BSDF) -> LightSample | None:
    """A direction uniform in the sun's cone."""
    m = x.shape[1]
    xs, phi = _pair32(_hash(keys, vertex, _SLOT_SUN))
    xs *= _F32(scene.sun.one_minus_cos_half_angle)
    sin_t = np.sqrt(xs * (2.0 - xs))
    phi *= _F32(2.0 * np.pi)
    f = scene.sun_frame
    wi = f[:, 0:1] * (sin_t * np.cos(phi))
    wi += f[:, 1:2] * (sin_t * np.sin(phi))
    wi += f[:, 2:3] * (1.0 - xs)
    cos = bsdf.cos(wi)
    rows = np.flatnonzero(cos > 0.0) if cos is not None else np.arange(m)
    if rows.size == 0:
        return None
    le = np.broadcast_to(scene.sun_radiance.astype(_F32)[:, None], (3, rows.size))
    return rows, _gather(wi, rows), cos, np.full(rows.size, scene.sun_pdf), le, None


def light_samplers(scene: PreparedScene) -> list[Callable[..., LightSample | None]]:
    """The samplers of the light types ``scene`` has, in the order their shadow rays are cast."""
    samplers = []
    if scene.emitters is not None:
        samplers.append(sample_emitters)
    if scene.env is not None:
        samplers.append(sample_environment)
    if scene.sun is not None:
        samplers.append(sample_sun)
    return samplers
