"""The lights of a scene and their sampling: emissive triangles, a lat-long environment, a sun
(their definitions and pdfs are stated in :mod:`shprobe.scene`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from .. import conventions as cv
from .._arrays import check_array
from ..errors import InvalidArgumentError
from ..imageio import MAX_TEXEL
from .materials import ImageSize, Material, check_rgb


def orthonormal_frame(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Tangent and bitangent ``([..., 3], [..., 3])`` completing unit normals ``n [..., 3]``.

    Duff et al., "Building an Orthonormal Basis, Revisited" (JCGT 6(1), 2017), listing 3;
    the Warp side uses the same formula.
    """
    n = np.asarray(n, dtype=np.float64)
    x, y, z = n[..., 0], n[..., 1], n[..., 2]
    sign = np.where(z >= 0.0, 1.0, -1.0)
    a = -1.0 / (sign + z)
    b = x * y * a
    t = np.stack([1.0 + sign * x * x * a, sign * b, -sign * x], axis=-1)
    bt = np.stack([b, sign + y * y * a, -y], axis=-1)
    return t, bt


def _search(cdf: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bin ``k`` with ``cdf[k] <= u < cdf[k+1]`` of a ``[n+1]`` CDF (``cdf[0] = 0``) and ``u``'s position in it.

    Zero-width bins are never returned for ``u < 1``. Returns ``(k [N] int64, t [N] in [0, 1))``.
    """
    n = cdf.shape[-1] - 1
    k = np.clip(np.searchsorted(cdf, u, side="right") - 1, 0, n - 1)
    lo, hi = cdf[k], cdf[k + 1]
    width = hi - lo
    t = np.where(width > 0.0, (u - lo) / np.where(width > 0.0, width, 1.0), 0.0)
    return k, np.clip(t, 0.0, np.nextafter(1.0, 0.0))


def _check_uniforms(u, columns: int) -> np.ndarray:
    a = check_array("u", u, shape=(None, columns), dtype=np.float64)
    if a.size and (a.min() < 0.0 or a.max() > 1.0):
        raise InvalidArgumentError("u", "uniforms must lie in [0, 1]")
    return a


def _filter_121(lum: np.ndarray) -> np.ndarray:
    """Mean of the bilinear reconstruction over each texel: ``[1, 6, 1] / 8`` per axis (wrap in u, clamp in v)."""
    horiz = (np.roll(lum, 1, axis=1) + 6.0 * lum + np.roll(lum, -1, axis=1)) / 8.0
    up = np.concatenate([horiz[:1], horiz[:-1]], axis=0)
    down = np.concatenate([horiz[1:], horiz[-1:]], axis=0)
    return (up + 6.0 * horiz + down) / 8.0


@dataclass
class EnvironmentLight(ImageSize):
    """A lat-long environment map of radiance ``image * intensity`` turned by ``rotation`` about +y."""

    image: np.ndarray
    """``[H, W, 3]`` float32 radiance, W/(sr m^2), in the lat-long mapping of the conventions."""
    intensity: float = 1.0
    """Scale applied to ``image``."""
    rotation: float = 0.0
    """Rotation about +y, radians: world direction d sees the map at ``R_y(-rotation) d``."""
    name: str = ""

    def __post_init__(self):
        img = check_array("image", self.image, shape=(None, None, 3), dtype=np.float32)
        if img.shape[0] < 1 or img.shape[1] < 1:
            raise InvalidArgumentError("image", f"must have at least one texel, got shape {list(img.shape)}")
        if (img < 0).any():
            raise InvalidArgumentError("image", f"holds {int((img < 0).any(axis=-1).sum())} negative texel(s)")
        self.image = np.ascontiguousarray(img)
        self.intensity = float(self.intensity)
        if not np.isfinite(self.intensity) or self.intensity < 0:
            raise InvalidArgumentError("intensity", f"must be finite and non-negative, got {self.intensity}")
        if float(img.max(initial=0.0)) * self.intensity > MAX_TEXEL:
            raise InvalidArgumentError("intensity", f"radiance {float(img.max()):.3g} x intensity {self.intensity:.3g} "
                                                    f"is beyond what float32 light transport can carry ({MAX_TEXEL:.2g})")
        self.rotation = float(self.rotation)
        if not np.isfinite(self.rotation):
            raise InvalidArgumentError("rotation", f"must be finite, got {self.rotation}")
        self._build_tables()


    def _build_tables(self) -> None:
        h, w = self.height, self.width
        solid = cv.latlong_texel_solid_angles(h, w)  # [H]
        lum = _filter_121(cv.luminance(self.image.astype(np.float64)))
        weight = lum * solid[:, None]
        total = float(weight.sum())
        if not total > 0.0:
            weight = np.broadcast_to(solid[:, None], (h, w)).copy()
            total = float(weight.sum())
        #: ``[H, W]`` solid-angle pdf of each texel (constant over the texel).
        self.pdf_table = weight / (total * solid[:, None])
        rows = weight.sum(axis=1)
        marginal = np.concatenate([[0.0], np.cumsum(rows)]) / total
        marginal[-1] = 1.0
        #: ``[H + 1]`` CDF over rows (``[0] = 0``, ``[H] = 1``).
        self.marginal_cdf = marginal
        cond = np.concatenate([np.zeros((h, 1)), np.cumsum(weight, axis=1)], axis=1)
        row_sum = cond[:, -1:]
        uniform = np.broadcast_to(np.arange(w + 1) / w, (h, w + 1))
        cond = np.where(row_sum > 0, cond / np.where(row_sum > 0, row_sum, 1.0), uniform)
        cond[:, -1] = 1.0
        #: ``[H, W + 1]`` CDF over columns of each row.
        self.conditional_cdf = np.ascontiguousarray(cond)
        self._stacked_cdf = (cond + 2.0 * np.arange(h)[:, None]).ravel()
        #: ``[H + 1]`` cos(theta) at the row edges, from +1 (top) to -1 (bottom).
        self.cos_edges = np.cos(np.pi * np.arange(h + 1) / h)
        self.cos_edges[0], self.cos_edges[-1] = 1.0, -1.0

    def _to_map(self, dirs: np.ndarray) -> np.ndarray:
        # R_y(-rotation) d
        c, s = np.cos(self.rotation), np.sin(self.rotation)
        x, y, z = dirs[:, 0], dirs[:, 1], dirs[:, 2]
        return np.stack([c * x - s * z, y, s * x + c * z], axis=1)

    def _to_world(self, dirs: np.ndarray) -> np.ndarray:
        # R_y(rotation) d
        c, s = np.cos(self.rotation), np.sin(self.rotation)
        x, y, z = dirs[:, 0], dirs[:, 1], dirs[:, 2]
        return np.stack([c * x + s * z, y, -s * x + c * z], axis=1)

    def radiance(self, dirs: np.ndarray) -> np.ndarray:
        """Bilinear radiance ``[N, 3]`` float64 along world unit directions ``[N, 3]``."""
        d = self._to_map(np.asarray(dirs, dtype=np.float64).reshape(-1, 3))
        u, v = cv.direction_to_latlong(d)
        h, w = self.height, self.width
        x = u * w - 0.5
        y = v * h - 0.5
        x0 = np.floor(x)
        y0 = np.floor(y)
        fx = (x - x0)[:, None]
        fy = (y - y0)[:, None]
        i0 = np.mod(x0.astype(np.int64), w)
        i1 = np.mod(i0 + 1, w)
        j0 = np.clip(y0.astype(np.int64), 0, h - 1)
        j1 = np.clip(y0.astype(np.int64) + 1, 0, h - 1)
        img = self.image
        top = img[j0, i0] * (1.0 - fx) + img[j0, i1] * fx
        bottom = img[j1, i0] * (1.0 - fx) + img[j1, i1] * fx
        return (top * (1.0 - fy) + bottom * fy) * self.intensity

    def sample(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Importance-sample directions from uniforms ``u`` ``[N, 2]``: ``(dirs [N, 3], pdf [N])``, pdf per steradian."""
        u = _check_uniforms(u, 2)
        j, fv = _search(self.marginal_cdf, u[:, 0])
        w = self.width
        # One search over every row at once: row r's CDF, shifted by 2r, occupies [2r, 2r + 1].
        k = np.searchsorted(self._stacked_cdf, u[:, 1] + 2.0 * j, side="right") - 1
        i = np.clip(k - j * (w + 1), 0, w - 1)
        lo, hi = self.conditional_cdf[j, i], self.conditional_cdf[j, i + 1]
        width = hi - lo
        fu = np.where(width > 0.0, (u[:, 1] - lo) / np.where(width > 0.0, width, 1.0), 0.0)
        fu = np.clip(fu, 0.0, np.nextafter(1.0, 0.0))
        c0, c1 = self.cos_edges[j], self.cos_edges[j + 1]
        cos_t = c0 + fv * (c1 - c0)
        sin_t = np.sqrt(np.maximum(0.0, 1.0 - cos_t * cos_t))
        phi = 2.0 * np.pi * ((i + fu) / w - 0.5)
        d = np.stack([sin_t * np.sin(phi), cos_t, -sin_t * np.cos(phi)], axis=1)
        return self._to_world(d), self.pdf_table[j, i]

    def texel_of(self, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Texel ``(row [N], column [N])`` containing world directions ``[N, 3]``."""
        d = self._to_map(np.asarray(dirs, dtype=np.float64).reshape(-1, 3))
        u, v = cv.direction_to_latlong(d)
        i = np.clip((u * self.width).astype(np.int64), 0, self.width - 1)
        j = np.clip((v * self.height).astype(np.int64), 0, self.height - 1)
        return j, i

    def pdf(self, dirs: np.ndarray) -> np.ndarray:
        """Solid-angle pdf ``[N]`` of :meth:`sample` for world directions ``[N, 3]``."""
        j, i = self.texel_of(dirs)
        return self.pdf_table[j, i]

    def average_radiance(self) -> np.ndarray:
        """Solid-angle mean of the texel radiances ``[3]`` (times ``intensity``)."""
        sa = cv.latlong_texel_solid_angles(self.height, self.width)
        return (self.image.astype(np.float64) * sa[:, None, None]).sum(axis=(0, 1)) / (4 * np.pi) * self.intensity


@dataclass
class Sun:
    """A distant disc light."""

    direction: tuple[float, float, float]
    """World direction towards the sun (normalised on construction)."""
    irradiance: tuple[float, float, float]
    """Irradiance on a surface facing the sun, linear RGB, W/m^2."""
    angular_diameter: float = float(np.deg2rad(0.53))
    """Full angular diameter of the disc, radians."""

    def __post_init__(self):
        d = check_array("direction", self.direction, shape=(3,), dtype=np.float64)
        n = float(np.linalg.norm(d))
        if n < 1e-12:
            raise InvalidArgumentError("direction", "must be non-zero")
        self.direction = tuple(float(x) for x in d / n)
        self.irradiance = check_rgb("irradiance", self.irradiance)
        self.angular_diameter = float(self.angular_diameter)
        if not 0.0 < self.angular_diameter < np.pi:
            raise InvalidArgumentError(
                "angular_diameter", f"must lie in (0, 180) degrees, got {np.rad2deg(self.angular_diameter):.4g} "
                f"({self.angular_diameter:.4g} radians)"
            )
        disc = max(self.irradiance) / (np.pi * np.sin(0.5 * self.angular_diameter) ** 2)
        if disc > MAX_TEXEL:
            raise InvalidArgumentError("irradiance", f"gives a disc radiance of {disc:.3g} W/(sr m^2), beyond what "
                                                     f"float32 light transport can carry ({MAX_TEXEL:.2g})")

    @classmethod
    def from_radiance(cls, direction: ArrayLike, radiance: ArrayLike, angular_diameter: float = float(np.deg2rad(0.53))) -> "Sun":
        """A sun given its disc radiance ``[3]`` W/(sr m^2) instead of its irradiance."""
        half = 0.5 * float(angular_diameter)
        rad = np.asarray(check_rgb("radiance", radiance))
        return cls(direction, tuple(rad * np.pi * np.sin(half) ** 2), angular_diameter)

    @property
    def cos_half_angle(self) -> float:
        return float(np.cos(0.5 * self.angular_diameter))

    @property
    def one_minus_cos_half_angle(self) -> float:
        """``1 - cos(half_angle)`` as ``2 sin^2(half_angle / 2)``, exact even for the real sun's 1e-5."""
        return float(2.0 * np.sin(0.25 * self.angular_diameter) ** 2)

    @property
    def solid_angle(self) -> float:
        """Solid angle of the disc, sr: ``2 pi (1 - cos(half_angle))``."""
        return float(2.0 * np.pi * self.one_minus_cos_half_angle)

    @property
    def radiance(self) -> np.ndarray:
        """Uniform radiance ``[3]`` of the disc, W/(sr m^2).

        A uniform disc of half-angle ``a`` seen face on gives irradiance ``L pi sin^2(a)``
        (the same relation as :meth:`shprobe.envmap.ProceduralSky.sun_radiance`).
        """
        half = 0.5 * self.angular_diameter
        return np.asarray(self.irradiance, dtype=np.float64) / (np.pi * np.sin(half) ** 2)

    @property
    def frame(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(tangent, bitangent, direction)``, each ``[3]``: the cone's local frame."""
        n = np.asarray(self.direction)
        t, b = orthonormal_frame(n)
        return t, b, n

    def sample(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Uniform directions in the sun's cone from uniforms ``[N, 2]``: ``(dirs [N, 3], pdf [N])``.

        ``cos(theta) = 1 - u0 (1 - cos(half_angle))``, ``phi = 2 pi u1`` about the direction.
        """
        u = _check_uniforms(u, 2)
        t, b, n = self.frame
        x = u[:, 0] * self.one_minus_cos_half_angle
        cos_t = 1.0 - x
        sin_t = np.sqrt(np.maximum(0.0, x * (2.0 - x)))
        phi = 2.0 * np.pi * u[:, 1]
        d = (sin_t * np.cos(phi))[:, None] * t + (sin_t * np.sin(phi))[:, None] * b + cos_t[:, None] * n
        return d, np.full(len(u), 1.0 / self.solid_angle)

    def in_cone(self, dirs: np.ndarray) -> np.ndarray:
        """Whether world unit directions ``[N, 3]`` see the disc ``[N]`` bool."""
        d = np.asarray(dirs, dtype=np.float64).reshape(-1, 3)
        return d @ np.asarray(self.direction) >= self.cos_half_angle

    def pdf(self, dirs: np.ndarray) -> np.ndarray:
        """Solid-angle pdf ``[N]`` of :meth:`sample`: ``1 / solid_angle`` inside the cone, else 0."""
        return np.where(self.in_cone(dirs), 1.0 / self.solid_angle, 0.0)


@dataclass
class EmissiveTriangles:
    """The light list of emissive triangles, sampled in proportion to power (area x luminance)."""

    triangles: np.ndarray
    """``[emitter_count]`` int32 triangle indices into the scene."""
    radiance: np.ndarray
    """``[emitter_count, 3]`` float64 emitted radiance of each."""
    area: np.ndarray
    """``[emitter_count]`` float64 area, m^2."""
    cdf: np.ndarray
    """``[emitter_count]`` float64 cumulative selection probability (last entry 1)."""
    corners: np.ndarray = None
    """``[emitter_count, 3, 3]`` float64 vertex positions of each emitter."""
    triangle_count: int = 0
    """Triangle count of the scene (the length of :attr:`pdf_area_by_triangle`)."""

    def __post_init__(self):
        self.triangles = np.asarray(self.triangles, dtype=np.int32).reshape(-1)
        e = len(self.triangles)
        self.radiance = np.asarray(self.radiance, dtype=np.float64).reshape(e, 3)
        self.area = np.asarray(self.area, dtype=np.float64).reshape(e)
        self.cdf = np.asarray(self.cdf, dtype=np.float64).reshape(e)
        self.corners = (
            np.zeros((e, 3, 3)) if self.corners is None else np.asarray(self.corners, dtype=np.float64).reshape(e, 3, 3)
        )
        self.triangle_count = max(int(self.triangle_count), int(self.triangles.max()) + 1 if e else 0)
        weight = self.area * cv.luminance(self.radiance)
        total = float(weight.sum())
        #: ``sum(area * luminance(radiance))`` over the list, W/(sr) luminance-weighted.
        self.total_weight = total
        #: ``[emitter_count]`` area pdf of a point on each emitter (``luminance / total_weight``).
        self.pdf_area_of_emitter = cv.luminance(self.radiance) / total if total > 0 else np.zeros(e)
        table = np.zeros(self.triangle_count)
        table[self.triangles] = self.pdf_area_of_emitter
        #: ``[triangle_count]`` area pdf by scene triangle (0 for non-emitters).
        self.pdf_area_by_triangle = table

    @classmethod
    def from_arrays(cls, positions: ArrayLike, indices: ArrayLike, material_ids: ArrayLike,
                    materials: list[Material]) -> "EmissiveTriangles":
        emission = np.array([m.emission for m in materials], dtype=np.float64).reshape(-1, 3)
        tri_emission = emission[material_ids]
        tris = np.nonzero(cv.luminance(tri_emission) > 0.0)[0].astype(np.int32)
        p = np.asarray(positions, dtype=np.float64)
        corners = p[np.asarray(indices)[tris]]  # [E, 3, 3]
        area = 0.5 * np.linalg.norm(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1)
        radiance = tri_emission[tris]
        weight = area * cv.luminance(radiance)
        total = weight.sum()
        cdf = np.cumsum(weight) / total if len(tris) else np.zeros(0)
        if len(cdf):
            cdf[-1] = 1.0
        return cls(tris, radiance, area, cdf, corners, triangle_count=len(indices))

    def __len__(self) -> int:
        return int(len(self.triangles))

    @property
    def normals(self) -> np.ndarray:
        """``[emitter_count, 3]`` unit geometric normals (front side, counter-clockwise)."""
        c = self.corners
        n = np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0])
        return n / np.linalg.norm(n, axis=1, keepdims=True)

    @property
    def power(self) -> np.ndarray:
        """``[emitter_count, 3]`` emitted power, W: ``2 pi area radiance`` (two-sided Lambertian)."""
        return 2.0 * np.pi * self.area[:, None] * self.radiance

    @property
    def cdf_with_zero(self) -> np.ndarray:
        """``[emitter_count + 1]`` the CDF with a leading 0 (the Warp layout)."""
        return np.concatenate([[0.0], self.cdf])

    def sample(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Points on emitters from uniforms ``[N, 3]``.

        Returns ``(points [N, 3], normals [N, 3], triangle [N] (scene triangle index),
        pdf_area [N])`` with ``pdf_area`` per square metre of the whole light list.
        ``u[:, 0]`` picks the emitter by its CDF, ``u[:, 1:]`` the point:
        barycentrics ``(1 - sqrt(u1), u2 sqrt(u1), ...)`` (uniform on the triangle).
        """
        u = _check_uniforms(u, 3)
        if len(self) == 0:
            raise InvalidArgumentError("emitters", "the scene has no emissive triangles to sample")
        k, _ = _search(self.cdf_with_zero, u[:, 0])
        su = np.sqrt(u[:, 1])
        b0 = 1.0 - su
        b1 = u[:, 2] * su
        b2 = 1.0 - b0 - b1
        c = self.corners[k]
        points = b0[:, None] * c[:, 0] + b1[:, None] * c[:, 1] + b2[:, None] * c[:, 2]
        return points, self.normals[k], self.triangles[k], self.pdf_area_of_emitter[k]

    def pdf_area(self, triangles: np.ndarray) -> np.ndarray:
        """Area pdf ``[N]`` of :meth:`sample` at points on the given scene triangles (0 for non-emitters)."""
        t = np.asarray(triangles, dtype=np.int64).reshape(-1)
        out = np.zeros(len(t))
        ok = (t >= 0) & (t < len(self.pdf_area_by_triangle))
        out[ok] = self.pdf_area_by_triangle[t[ok]]
        return out


