"""The scene model, :class:`Scene` (its contract, the geometry and the light transport model, is stated
in :mod:`shprobe.scene`)."""

from __future__ import annotations

import functools
import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from .._arrays import DeviceLike, check_array
from ..errors import InvalidArgumentError, SceneError
from .device import BvhConstructor, WarpScene, upload_scene
from .materials import Material, Texture, bilinear_repeat
from .lights import EmissiveTriangles, EnvironmentLight, Sun, orthonormal_frame

__all__ = ["Texture", "Material", "EnvironmentLight", "Sun", "EmissiveTriangles", "Scene", "orthonormal_frame",
           "bilinear_repeat"]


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
    uvs: np.ndarray | None = None
    """``[triangle_count, 3, 2]`` float32 texture coordinates of each triangle's corners
    (origin at the image's top-left, see the module docstring), or None. Required when a
    material has a texture; read only on triangles of textured materials."""

    def __post_init__(self):
        self.positions = np.ascontiguousarray(check_array("positions", self.positions, shape=(None, 3), dtype=np.float32))
        idx = check_array("indices", self.indices, shape=(None, 3), dtype=np.int64)
        if idx.shape[0] == 0:
            raise InvalidArgumentError("indices", "a scene needs at least one triangle")
        if idx.min() < 0 or idx.max() >= len(self.positions):
            raise InvalidArgumentError(
                "indices", f"must lie in [0, {len(self.positions)}), got [{idx.min()}, {idx.max()}]"
            )
        self.indices = np.ascontiguousarray(idx.astype(np.int32))
        self.materials = list(self.materials)
        if not self.materials or not all(isinstance(m, Material) for m in self.materials):
            raise InvalidArgumentError("materials", "must be a non-empty list of Material")
        mids = check_array("material_ids", self.material_ids, shape=(len(idx),), dtype=np.int64)
        if mids.min() < 0 or mids.max() >= len(self.materials):
            raise InvalidArgumentError(
                "material_ids", f"must lie in [0, {len(self.materials)}), got [{mids.min()}, {mids.max()}]"
            )
        self.material_ids = np.ascontiguousarray(mids.astype(np.int32))
        if self.environment is not None and not isinstance(self.environment, EnvironmentLight):
            raise InvalidArgumentError("environment", "must be an EnvironmentLight or None")
        if self.sun is not None and not isinstance(self.sun, Sun):
            raise InvalidArgumentError("sun", "must be a Sun or None")
        self._check_uvs()

    def _check_uvs(self) -> None:
        if self.uvs is not None:
            uvs = check_array("uvs", self.uvs, shape=(self.triangle_count, 3, 2), dtype=np.float32)
            self.uvs = np.ascontiguousarray(uvs)
        textured = [m.name or f"[{k}]" for k, m in enumerate(self.materials) if m.texture is not None]
        if textured and self.uvs is None:
            raise InvalidArgumentError("uvs", f"material {textured[0]!r} has a texture but the scene has no uvs")

    @property
    def textures(self) -> list[Texture]:
        """The distinct textures of the materials, in material order (empty when untextured)."""
        out: dict[int, Texture] = {}
        for m in self.materials:
            if m.texture is not None:
                out.setdefault(id(m.texture), m.texture)
        return list(out.values())

    def albedo_at(self, triangles: ArrayLike, barycentrics: ArrayLike) -> np.ndarray:
        """Transport albedo ``[N, 3]`` float64 at points on ``triangles [N]``, textures included.

        ``barycentrics [N, 2]`` are ``(b1, b2)``, the weights of corners 1 and 2: the point is
        ``(1 - b1 - b2) p0 + b1 p1 + b2 p2`` (Embree's ``u, v``).
        """
        t = check_array("triangles", triangles, shape=(None,), dtype=np.int64)
        return np.array([m.albedo_factor for m in self.materials])[self.material_ids[t]] * self.texture_at(t, barycentrics)

    def texture_at(self, triangles: ArrayLike, barycentrics: ArrayLike) -> np.ndarray:
        """The base-colour texture ``[N, 3]`` float64 at points on ``triangles [N]`` (1 where a material has
        none): what the material's factor is multiplied by there. ``barycentrics [N, 2]`` as :meth:`albedo_at`."""
        t = check_array("triangles", triangles, shape=(None,), dtype=np.int64)
        b = check_array("barycentrics", barycentrics, shape=(len(t), 2), dtype=np.float64)
        if t.size and (t.min() < 0 or t.max() >= self.triangle_count):
            raise InvalidArgumentError("triangles", f"must lie in [0, {self.triangle_count})")
        mids = self.material_ids[t]
        out = np.ones((t.size, 3))
        for k, m in enumerate(self.materials):
            if m.texture is None:  # untextured materials cost nothing (the tracer calls this every bounce)
                continue
            rows = np.flatnonzero(mids == k)
            if rows.size == 0:
                continue
            c = self.uvs[t[rows]].astype(np.float64)  # [K, 3, 2]
            w = np.stack([1.0 - b[rows, 0] - b[rows, 1], b[rows, 0], b[rows, 1]], axis=1)
            out[rows] = m.texture.sample(np.einsum("kc,kcj->kj", w, c))
        return out

    @property
    def triangle_count(self) -> int:
        return int(self.indices.shape[0])

    @property
    def vertex_count(self) -> int:
        return int(self.positions.shape[0])

    @functools.cached_property
    def emitters(self) -> EmissiveTriangles:
        """The emissive triangles as a power-sampled light list (empty when none).

        Computed once; build a new Scene rather than editing materials in place.
        """
        return EmissiveTriangles.from_arrays(self.positions, self.indices, self.material_ids, self.materials)

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounds ``(lo [3], hi [3])`` float64."""
        p = np.asarray(self.positions)
        # column by column: numpy's axis-0 reduction of a narrow [N, 3] array is ~10x slower,
        # and min/max are exact in the stored precision
        lo = np.array([p[:, k].min() for k in range(3)], dtype=np.float64)
        hi = np.array([p[:, k].max() for k in range(3)], dtype=np.float64)
        return lo, hi

    def require_light(self, source: str | os.PathLike, *, allow_dark: bool = False) -> None:
        """Raise :class:`SceneError` (naming ``source``) when the scene :attr:`is_dark`, unless ``allow_dark``
        (the command line's ``--allow-dark``)."""
        if self.is_dark and not allow_dark:
            raise SceneError(source, self.dark_scene_message().replace("(docs/guide.md)",
                                                                       "(docs/guide.md), or pass --allow-dark"))

    def dark_scene_message(self) -> str:
        """What to say of a scene that :attr:`is_dark`: it bakes to zeros, and how to light it."""
        return (f"scene {self.name or '(unnamed)'} has no light (no emissive material, environment or sun): it "
                "bakes to an all-zero volume and renders black; light it in a TOML manifest with an [environment] or [sun] section or a "
                "material with emission (docs/guide.md)")

    @property
    def is_dark(self) -> bool:
        """True when nothing lights the scene: no emitter with positive emission, no
        environment with positive radiance and no sun with positive irradiance."""
        env = self.environment
        env_lit = env is not None and env.intensity > 0.0 and float(env.image.max()) > 0.0
        sun_lit = self.sun is not None and max(self.sun.irradiance) > 0.0
        return not (len(self.emitters) > 0 or env_lit or sun_lit)

    def light_sources(self) -> str:
        """What lights the scene, in one line: e.g. ``"2 emissive triangles, environment 'sky.exr', sun"``.

        An environment or sun that gives no light is listed as such (``"environment (black)"``);
        ``"none"`` when there is no light at all (see :attr:`is_dark`).
        """
        parts = []
        n = len(self.emitters)
        if n:
            parts.append(f"{n} emissive triangle{'' if n == 1 else 's'}")
        env = self.environment
        if env is not None:
            dark = not (env.intensity > 0.0 and float(env.image.max()) > 0.0)
            label = f" {Path(env.name).name!r}" if env.name else ""  # a file's name, not its whole path
            parts.append(f"environment{label}{' (black)' if dark else ''}")
        if self.sun is not None:
            parts.append("sun" + (" (zero irradiance)" if max(self.sun.irradiance) <= 0.0 else ""))
        return ", ".join(parts) or "none"

    @property
    def triangle_albedo(self) -> np.ndarray:
        """``[triangle_count, 3]`` float64 transport albedo of each triangle (averaged over textures)."""
        return np.array([m.diffuse_albedo for m in self.materials])[self.material_ids]

    @property
    def triangle_emission(self) -> np.ndarray:
        """``[triangle_count, 3]`` float64 emitted radiance of each triangle."""
        return np.array([m.emission for m in self.materials], dtype=np.float64)[self.material_ids]

    @property
    def triangle_normals(self) -> np.ndarray:
        """``[triangle_count, 3]`` float64 unit geometric normals (counter-clockwise front)."""
        p = self.positions.astype(np.float64)[self.indices]
        n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
        return n / np.linalg.norm(n, axis=1, keepdims=True)

    def fingerprint(self) -> str:
        """sha256 hex digest of the geometry, materials and lights (stable across runs and machines)."""
        h = hashlib.sha256()

        def put(tag: str, data: bytes) -> None:
            h.update(tag.encode() + len(data).to_bytes(8, "little") + data)

        put("positions", np.ascontiguousarray(self.positions, dtype="<f4").tobytes())
        put("indices", np.ascontiguousarray(self.indices, dtype="<i4").tobytes())
        put("material_ids", np.ascontiguousarray(self.material_ids, dtype="<i4").tobytes())
        put("materials", json.dumps([m.to_dict() for m in self.materials], sort_keys=True).encode())
        if self.uvs is not None and self.textures:
            put("uvs", np.ascontiguousarray(self.uvs, dtype="<f4").tobytes())
        if self.environment is not None:
            env = self.environment
            put("env.image", np.ascontiguousarray(env.image, dtype="<f4").tobytes())
            put("env.shape", json.dumps(list(env.image.shape)).encode())
            put("env.params", json.dumps([env.intensity, env.rotation]).encode())
        if self.sun is not None:
            s = self.sun
            put("sun", json.dumps([list(s.direction), list(s.irradiance), s.angular_diameter]).encode())
        return h.hexdigest()

    def to_warp(self, device: DeviceLike = None, *, bvh_constructor: BvhConstructor | str = BvhConstructor.SAH,
                leaf_size: int | None = None) -> WarpScene:
        """Upload to a Warp device: a :class:`shprobe.scene.device.WarpScene` (``.mesh``, ``.data``).

        ``bvh_constructor`` is one of ``"sah"``, ``"median"``, ``"lbvh"`` (CUDA only; CPU
        falls back to SAH) as ``wp.Mesh`` takes; ``leaf_size`` its ``bvh_leaf_size``
        (None: Warp's default).
        """
        return upload_scene(self, device, bvh_constructor=bvh_constructor, leaf_size=leaf_size)

    def summary(self) -> str:
        """A multi-line human-readable description (what ``shprobe scene info`` prints)."""
        lo, hi = self.bounds
        lines = [
            f"scene: {self.name or '(unnamed)'}",
            f"triangles: {self.triangle_count}",
            f"vertices: {self.vertex_count}",
            f"bounds: min {np.round(lo, 4).tolist()} max {np.round(hi, 4).tolist()} (m)",
            f"lights: {self.light_sources()}" + (" (dark: bake and render refuse it without --allow-dark)"
                                                 if self.is_dark else ""),
            f"materials: {len(self.materials)}",
        ]
        counts = np.bincount(self.material_ids, minlength=len(self.materials))
        for k, m in enumerate(self.materials):
            lines.append(
                f"  [{k}] {m.name or '(unnamed)'}: triangles {int(counts[k])}, "
                f"base_color {[round(c, 4) for c in m.base_color]}, emission {[round(c, 4) for c in m.emission]}, "
                f"roughness {m.roughness:.3g}, metallic {m.metallic:.3g}"
                + (f", texture {m.texture.name or '(image)'} {m.texture.width}x{m.texture.height}" if m.texture else "")
            )
        em = self.emitters
        if len(em):
            power = em.power.sum(axis=0)
            lines.append(
                f"emitters: {len(em)} triangles, area {em.area.sum():.6g} m^2, "
                f"power {np.round(power, 4).tolist()} W (RGB, two-sided)"
            )
        else:
            lines.append("emitters: none")
        if self.environment is not None:
            env = self.environment
            lines.append(
                f"environment: {env.name or '(image)'} {env.width}x{env.height}, intensity {env.intensity:.6g}, "
                f"rotation {np.rad2deg(env.rotation):.3g} deg, mean radiance "
                f"{[float(f'{v:.4g}') for v in env.average_radiance()]} W/(sr m^2)"
            )
        else:
            lines.append("environment: none")
        if self.sun is not None:
            s = self.sun
            lines.append(
                f"sun: direction {np.round(s.direction, 4).tolist()}, irradiance {np.round(s.irradiance, 4).tolist()} W/m^2, "
                f"angular diameter {np.rad2deg(s.angular_diameter):.3g} deg"
            )
        else:
            lines.append("sun: none")
        dropped = self.metadata.get("degenerate_triangles_dropped")
        if dropped:
            lines.append(f"degenerate triangles dropped: {dropped}")
        return "\n".join(lines)
