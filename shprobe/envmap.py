"""Environment maps as lat-long images: loading and the built-in procedural sky.

The mapping between texels and directions is the one in :mod:`shprobe.conventions`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from . import conventions as cv
from .imageio import read_exr

__all__ = ["ProceduralSky", "procedural_sky", "load_latlong", "projection_image", "box_downsample",
           "brute_force_irradiance", "MIN_PROJECTION_HEIGHT", "MIN_PROJECTION_WIDTH"]

#: Smallest lat-long map projected as it is (rows, columns). SH projection sums each texel's
#: radiance at its centre direction; on a map this coarse that point rule misses the integral over
#: the texel (a 1 x 1 map, a constant sky of radiance L, would get ``L_10 = -sqrt(12 pi) L``
#: instead of 0). :func:`projection_image`, which ``shprobe sh`` applies, repeats the texels of
#: smaller maps until they reach this size. Against a float64 integral over the texels (each split
#: 256 / height times per axis) of maps of random texels, the point rule's largest coefficient error
#: at orders 2, 4 and 8 is 2.2-4.1 times ``L_00`` on a 1 x 1 map, 0.48-1.9 times on 2 x 4, 1.4-2.5%
#: of it on 8 x 16 and 0.02% on 64 x 128; repeated to 64 x 128, every smaller size stays within 0.04%.
MIN_PROJECTION_HEIGHT, MIN_PROJECTION_WIDTH = 64, 128


@dataclass(frozen=True)
class ProceduralSky:
    """A simple analytic sky: a zenith-to-horizon gradient, a uniform ground and a sun disc."""

    zenith: tuple[float, float, float] = (0.25, 0.45, 0.95)
    """Sky radiance straight up, linear RGB, W/(sr m^2)."""
    horizon: tuple[float, float, float] = (0.9, 0.95, 1.0)
    """Sky radiance at the horizon, linear RGB, W/(sr m^2)."""
    ground: tuple[float, float, float] = (0.18, 0.16, 0.14)
    """Radiance of the lower hemisphere, linear RGB, W/(sr m^2)."""
    sun_direction: tuple[float, float, float] = (0.4, 0.7, -0.6)
    """Direction towards the sun (normalised on use), world frame."""
    sun_irradiance: tuple[float, float, float] = (20.0, 18.0, 15.0)
    """Irradiance of the sun disc on a surface facing it, linear RGB, W/m^2."""
    sun_angular_diameter: float = np.deg2rad(3.0)
    """Full angular diameter of the sun disc, radians (wider than the real 0.53 deg so a
    small map resolves it)."""

    def radiance(self, dirs: np.ndarray) -> np.ndarray:
        """Radiance ``[..., 3]`` seen along unit directions ``[..., 3]`` (sky and ground, no sun)."""
        d = np.asarray(dirs, dtype=np.float64)
        y = d[..., 1:2]
        t = np.sqrt(np.clip(y, 0.0, 1.0))
        sky = (1.0 - t) * np.asarray(self.horizon) + t * np.asarray(self.zenith)
        return np.where(y >= 0.0, sky, np.asarray(self.ground))

    def sun_radiance(self) -> np.ndarray:
        """Radiance of the sun disc ``[3]``: irradiance over the disc's solid angle."""
        half = 0.5 * self.sun_angular_diameter
        # a uniform disc of half-angle a facing the surface gives E = L pi sin^2(a)
        return np.asarray(self.sun_irradiance) / (np.pi * np.sin(half) ** 2)

    def to_latlong(self, height: int = 128, width: int = 256, *, supersample: int = 4) -> np.ndarray:
        """Render the sky as an ``[height, width, 3]`` float32 lat-long image.

        Each texel averages ``supersample**2`` sub-texel directions, so the sun disc's
        partial coverage of its texels is resolved.
        """
        s = int(supersample)
        offs = (np.arange(s) + 0.5) / s
        u = (np.arange(width)[:, None] + offs[None, :]).reshape(-1) / width
        v = (np.arange(height)[:, None] + offs[None, :]).reshape(-1) / height
        # integrate over each texel in solid angle: weight sub-samples by sin(theta)
        uu, vv = np.meshgrid(u, v)
        d = cv.latlong_to_direction(uu, vv)
        rad = self.radiance(d)
        sun = np.asarray(self.sun_direction, dtype=np.float64)
        sun = sun / np.linalg.norm(sun)
        in_sun = (d @ sun) >= np.cos(0.5 * self.sun_angular_diameter)
        rad = np.where(in_sun[..., None], self.sun_radiance(), rad)
        w = np.sin(np.pi * vv)[..., None]
        num = (rad * w).reshape(height, s, width, s, 3).sum(axis=(1, 3))
        den = w.reshape(height, s, width, s, 1).sum(axis=(1, 3))
        return (num / den).astype(np.float32)


def procedural_sky(height: int = 128, width: int = 256, **kwargs: Any) -> np.ndarray:
    """The built-in default sky as a lat-long image ``[height, width, 3]``.

    Keyword arguments override :class:`ProceduralSky` fields.
    """
    return ProceduralSky(**kwargs).to_latlong(height, width)


def load_latlong(source: str | os.PathLike | None) -> tuple[np.ndarray, str]:
    """A lat-long image and its name: an EXR path, or ``None`` for the procedural sky."""
    if source is None:
        return procedural_sky(), "procedural sky"
    return read_exr(source), os.fspath(source)


def projection_image(image: ArrayLike) -> np.ndarray:
    """``image`` ``[H, W, C]`` with each texel repeated so that it has at least
    :data:`MIN_PROJECTION_HEIGHT` rows and :data:`MIN_PROJECTION_WIDTH` columns.

    Repeating a texel splits it into sub-texels of equal angular size that carry its radiance, so
    the image shows the same light; summing at the sub-texels' centres then integrates each
    original texel accurately. Maps at least that large are returned as they are.
    """
    img = np.asarray(image)
    h, w = img.shape[:2]
    ky = -(-MIN_PROJECTION_HEIGHT // h) if h < MIN_PROJECTION_HEIGHT else 1
    kx = -(-MIN_PROJECTION_WIDTH // w) if w < MIN_PROJECTION_WIDTH else 1
    if ky == 1 and kx == 1:
        return img
    return np.ascontiguousarray(np.repeat(np.repeat(img, ky, axis=0), kx, axis=1))


def _box_weights(n_in: int, n_out: int, edges_in: np.ndarray, edges_out: np.ndarray) -> np.ndarray:
    """``[n_out, n_in]`` overlap of output intervals with input intervals (in the edges' measure)."""
    lo = np.maximum(edges_out[:-1, None], edges_in[None, :-1])
    hi = np.minimum(edges_out[1:, None], edges_in[None, 1:])
    return np.maximum(hi - lo, 0.0)


def box_downsample(image: ArrayLike, height: int, width: int) -> np.ndarray:
    """Box-filter a lat-long ``[H, W, C]`` image to at most ``height x width`` (float64).

    Each output texel is the solid-angle-weighted mean of the input texels it covers
    (fractional overlaps included), so ``sum L dOmega`` is preserved exactly. Images
    already no larger are returned as they are.
    """
    img = np.asarray(image, dtype=np.float64)
    h, w = img.shape[:2]
    if h <= height and w <= width:
        return img
    ho, wo = min(h, height), min(w, width)
    # columns: overlap in azimuth; rows: overlap in -cos(theta), i.e. solid angle
    wx = _box_weights(w, wo, np.linspace(0.0, 1.0, w + 1), np.linspace(0.0, 1.0, wo + 1))
    row_edge = lambda n: -np.cos(np.pi * np.arange(n + 1) / n)  # noqa: E731
    wy = _box_weights(h, ho, row_edge(h), row_edge(ho))
    rows = (wy @ img.reshape(h, -1)).reshape(ho, w, -1)  # [ho, w, C]
    num = np.einsum("aic,bi->abc", rows, wx, optimize=True)
    den = wy.sum(axis=1)[:, None, None] * wx.sum(axis=1)[None, :, None]
    return num / den


def brute_force_irradiance(image: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Float64 ``E(n) = sum_texels L max(0, n . d) dOmega`` ``[N, C]`` of a lat-long ``[H, W, C]`` image."""
    h, w, c = image.shape
    dirs = cv.latlong_texel_directions(h, w).reshape(-1, 3)
    sa = np.repeat(cv.latlong_texel_solid_angles(h, w), w)
    cos = np.maximum(normals @ dirs.T, 0.0)
    return cos @ (image.reshape(-1, c) * sa[:, None])
