"""The scene model that bakes, the reference and validation all read.

SKELETON (interface fixed; the scenes issue fills in the bodies). Fields and method
signatures here are the contract between the scene module, the Warp bake and the Embree
reference; keep them.

Light transport model
---------------------
Surfaces are Lambertian with albedo ``base_color * (1 - metallic)`` plus emission
``emission`` (radiance, W/(sr m^2), the same in every direction of the front hemisphere
and the back one: emitters are two-sided). ``roughness`` and ``metallic`` are used only
when shading query points (the shading stage), never in the bake or the reference's
transport. Lights: emissive triangles, an environment map (lat-long, see
:mod:`shprobe.conventions`), and a sun (a uniform disc of given angular diameter).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Material", "EnvironmentLight", "Sun", "EmissiveTriangles", "Scene"]


@dataclass
class Material:
    """A surface material."""

    base_color: tuple[float, float, float] = (0.8, 0.8, 0.8)
    """Linear RGB albedo in [0, 1]."""
    emission: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Emitted radiance, linear RGB, W/(sr m^2)."""
    roughness: float = 0.5
    """Perceptual GGX roughness in [0, 1] (shading only)."""
    metallic: float = 0.0
    """Metalness in [0, 1]; transport uses albedo ``base_color * (1 - metallic)``."""
    name: str = ""

    @property
    def diffuse_albedo(self) -> np.ndarray:
        """The Lambertian albedo light transport uses, ``[3]``."""
        return np.asarray(self.base_color, dtype=np.float64) * (1.0 - float(self.metallic))


@dataclass
class EnvironmentLight:
    """A lat-long environment map of radiance ``image * intensity`` turned by ``rotation`` about +y."""

    image: np.ndarray
    """``[H, W, 3]`` float32 radiance, W/(sr m^2), in the lat-long mapping of the conventions."""
    intensity: float = 1.0
    """Scale applied to ``image``."""
    rotation: float = 0.0
    """Rotation about +y, radians: world direction d sees the map at ``R_y(-rotation) d``."""
    name: str = ""

    def radiance(self, dirs: np.ndarray) -> np.ndarray:
        """Bilinear radiance ``[N, 3]`` float64 along world unit directions ``[N, 3]``."""
        raise NotImplementedError

    def sample(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Importance-sample directions from uniforms ``u`` ``[N, 2]``: ``(dirs [N, 3], pdf [N])``, pdf per steradian."""
        raise NotImplementedError

    def pdf(self, dirs: np.ndarray) -> np.ndarray:
        """Solid-angle pdf ``[N]`` of :meth:`sample` for world directions ``[N, 3]``."""
        raise NotImplementedError


@dataclass
class Sun:
    """A distant disc light."""

    direction: tuple[float, float, float]
    """World direction towards the sun (normalised on construction)."""
    irradiance: tuple[float, float, float]
    """Irradiance on a surface facing the sun, linear RGB, W/m^2."""
    angular_diameter: float = float(np.deg2rad(0.53))
    """Full angular diameter of the disc, radians."""

    @property
    def radiance(self) -> np.ndarray:
        """Uniform radiance ``[3]`` of the disc, W/(sr m^2)."""
        raise NotImplementedError

    def sample(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Uniform directions in the sun's cone from uniforms ``[N, 2]``: ``(dirs [N, 3], pdf [N])``."""
        raise NotImplementedError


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

    def sample(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Points on emitters from uniforms ``[N, 3]``.

        Returns ``(points [N, 3], normals [N, 3], triangle [N] (scene triangle index),
        pdf_area [N])`` with ``pdf_area`` per square metre of the whole light list.
        """
        raise NotImplementedError

    def pdf_area(self, triangles: np.ndarray) -> np.ndarray:
        """Area pdf ``[N]`` of :meth:`sample` at points on the given scene triangles (0 for non-emitters)."""
        raise NotImplementedError


@dataclass
class Scene:
    """Triangles with materials, and the lights."""

    positions: np.ndarray
    """``[vertex_count, 3]`` float32 world positions, metres."""
    indices: np.ndarray
    """``[triangle_count, 3]`` int32 vertex indices (counter-clockwise front faces)."""
    material_ids: np.ndarray
    """``[triangle_count]`` int32 index into ``materials``."""
    materials: list[Material]
    environment: EnvironmentLight | None = None
    sun: Sun | None = None
    name: str = ""
    metadata: dict = field(default_factory=dict)

    @property
    def triangle_count(self) -> int:
        return int(self.indices.shape[0])

    @property
    def emitters(self) -> EmissiveTriangles:
        """The emissive triangles as a power-sampled light list (empty when none)."""
        raise NotImplementedError

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounds ``(lo [3], hi [3])`` float64."""
        p = np.asarray(self.positions, dtype=np.float64)
        return p.min(axis=0), p.max(axis=0)
