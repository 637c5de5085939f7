"""A :class:`shprobe.scene.Scene` on a Warp device: the ``wp.Mesh`` and the arrays behind
:class:`shprobe.kernels.scene.SceneData`.

:func:`upload_scene` (or ``Scene.to_warp(device)``) returns a :class:`WarpScene` that keeps the
mesh and every array alive; kernels take its ``.data``. Absent parts (no environment, no sun,
no emitters, no textures) are uploaded as the one-entry dummies and flags that
:mod:`shprobe.kernels.scene` documents, so one kernel handles every scene.
"""

from __future__ import annotations

import enum
import warnings
from typing import TYPE_CHECKING, Any, Callable

import numpy as np
import warp as wp

from .._arrays import DeviceLike, as_enum, resolve_device
from ..errors import InvalidArgumentError
from ..kernels import scene as kernel_scene
from ..kernels.scene import SceneData

if TYPE_CHECKING:  # the scene model imports this module for Scene.to_warp
    from .core import Scene

__all__ = ["BvhConstructor", "WarpScene", "upload_scene"]

#: Most texels of all textures together: texel offsets are int32 in the kernels.
MAX_TEXELS = 2**31


class BvhConstructor(str, enum.Enum):
    """The ``wp.Mesh`` BVH builders."""

    SAH = "sah"
    MEDIAN = "median"
    LBVH = "lbvh"
    """CUDA only: a CPU upload builds SAH instead (Warp has no CPU LBVH builder)."""


_Upload = Callable[[Any, Any], wp.array]


class WarpScene:
    """A scene on a Warp device: keeps the ``wp.Mesh`` and arrays alive.

    ``.data`` is the :class:`SceneData` to pass to kernels, ``.mesh`` the ``wp.Mesh``,
    ``.device`` the device, ``.scene`` the host :class:`shprobe.scene.Scene`.
    """

    def __init__(self, scene, device: DeviceLike, *, bvh_constructor: BvhConstructor | str = BvhConstructor.SAH,
                 leaf_size: int | None = None):
        device = resolve_device(device)
        if scene.triangle_count < 1:  # a zero-triangle wp.Mesh corrupts Warp's CUDA allocator
            raise InvalidArgumentError("scene", "has no triangles; refusing to build an empty wp.Mesh")
        constructor = as_enum(BvhConstructor, bvh_constructor, "bvh_constructor")
        if leaf_size is not None and int(leaf_size) < 1:
            raise InvalidArgumentError("leaf_size", f"must be at least 1, got {leaf_size}")
        if constructor is BvhConstructor.LBVH and device.is_cpu:
            constructor = BvhConstructor.SAH  # Warp has no CPU LBVH builder and would warn
        self.scene = scene
        self.device = device
        self.bvh_constructor = constructor.value
        self.leaf_size = leaf_size

        def upload(a, dtype) -> wp.array:
            return wp.array(np.ascontiguousarray(a), dtype=dtype, device=device)

        data = SceneData()
        self._upload_geometry(scene, upload, data)
        self._upload_textures(scene, upload, data)
        self._upload_environment(scene.environment, upload, data)
        _set_sun(scene.sun, data)
        self._upload_emitters(scene.emitters, upload, data)
        self.data = data

    def _upload_geometry(self, scene, upload: _Upload, d: SceneData) -> None:
        """The mesh (positions ``[V]`` vec3, indices ``[3 T]`` int32) and the per-material albedo and emission."""
        self.positions = upload(scene.positions.astype(np.float32), wp.vec3)
        self.indices = upload(scene.indices.astype(np.int32).reshape(-1), wp.int32)
        self.mesh = wp.Mesh(points=self.positions, indices=self.indices, bvh_constructor=self.bvh_constructor,
                            bvh_leaf_size=None if self.leaf_size is None else int(self.leaf_size))
        self.material_ids = upload(scene.material_ids.astype(np.int32), wp.int32)
        self.albedo = upload(np.array([m.diffuse_albedo for m in scene.materials], dtype=np.float32), wp.vec3)
        self.emission = upload(np.array([m.emission for m in scene.materials], dtype=np.float32), wp.vec3)
        d.mesh = self.mesh.id
        d.triangle_count = scene.triangle_count
        self._share(d, "positions", "indices", "material_ids", "albedo", "emission")

    def _upload_textures(self, scene, upload: _Upload, d: SceneData) -> None:
        """The texture arrays of :class:`SceneData` (one-entry dummies when no material is textured)."""
        textures = scene.textures
        index = {id(t): k for k, t in enumerate(textures)}
        mats = scene.materials
        self.albedo_factor = upload(np.array([m.albedo_factor for m in mats], dtype=np.float32), wp.vec3)
        self.material_texture = upload(np.array([index.get(id(m.texture), -1) for m in mats], np.int32), wp.int32)
        if textures:
            sizes = np.array([t.width * t.height for t in textures], np.int64)
            offsets = np.concatenate([[0], np.cumsum(sizes)[:-1]])
            if int(sizes.sum()) >= MAX_TEXELS:
                raise InvalidArgumentError("scene", "its textures hold 2**31 texels or more; too many to upload")
            texels = np.concatenate([t.image.reshape(-1, 3) for t in textures])
            widths = [t.width for t in textures]
            heights = [t.height for t in textures]
            uvs = scene.uvs.reshape(-1, 2)
        else:
            offsets, widths, heights = [0], [1], [1]
            texels, uvs = np.zeros((1, 3)), np.zeros((1, 2))
        self.texture_offset = upload(np.asarray(offsets, np.int32), wp.int32)
        self.texture_width = upload(np.asarray(widths, np.int32), wp.int32)
        self.texture_height = upload(np.asarray(heights, np.int32), wp.int32)
        self.texels = upload(np.asarray(texels, np.float32), wp.vec3)
        self.uvs = upload(np.asarray(uvs, np.float32), wp.vec2)
        self._share(d, "albedo_factor", "material_texture", "texture_offset", "texture_width", "texture_height",
                    "texels", "uvs")

    def _upload_environment(self, env, upload: _Upload, d: SceneData) -> None:
        """The lat-long image ``[H, W]`` and its sampling tables; absent: a black texel and one-bin tables."""
        if env is not None:
            d.env_present = 1
            image = env.image.astype(np.float32)
            marginal, conditional, pdf, cos_edges = env.marginal_cdf, env.conditional_cdf, env.pdf_table, env.cos_edges
            d.env_intensity = float(env.intensity)
            d.env_cos_rot = float(np.cos(env.rotation))
            d.env_sin_rot = float(np.sin(env.rotation))
        else:
            d.env_present = 0
            image = np.zeros((1, 1, 3), np.float32)
            marginal = np.array([0.0, 1.0])
            conditional = np.array([[0.0, 1.0]])
            pdf = np.full((1, 1), 1.0 / (4.0 * np.pi))
            cos_edges = np.array([1.0, -1.0])
            d.env_intensity = 0.0
            d.env_cos_rot = 1.0
            d.env_sin_rot = 0.0
        self.env_image = upload(image, wp.vec3)
        self.env_marginal_cdf = upload(marginal.astype(np.float32), float)
        self.env_conditional_cdf = upload(conditional.astype(np.float32), float)
        self.env_pdf = upload(pdf.astype(np.float32), float)
        self.env_cos_edges = upload(cos_edges.astype(np.float32), float)
        d.env_width = int(image.shape[1])
        d.env_height = int(image.shape[0])
        self._share(d, "env_image", "env_marginal_cdf", "env_conditional_cdf", "env_pdf", "env_cos_edges")

    def _upload_emitters(self, em, upload: _Upload, d: SceneData) -> None:
        """The power-sampled emitter list (``[E]``, CDF ``[E + 1]``) and the per-triangle area pdf ``[T]``."""
        d.emitter_count = len(em)
        if len(em):
            tris, cdf, pdf_area = em.triangles, em.cdf_with_zero, em.pdf_area_of_emitter
        else:
            tris, cdf, pdf_area = np.zeros(1, np.int32), np.array([0.0, 1.0]), np.zeros(1)
        self.emitter_triangles = upload(tris.astype(np.int32), wp.int32)
        self.emitter_cdf = upload(cdf.astype(np.float32), float)
        self.emitter_pdf_area = upload(pdf_area.astype(np.float32), float)
        self.triangle_pdf_area = upload(em.pdf_area_by_triangle.astype(np.float32), float)
        self._share(d, "emitter_triangles", "emitter_cdf", "emitter_pdf_area", "triangle_pdf_area")
        d.emitter_total_weight = float(em.total_weight)

    def _share(self, d: SceneData, *names: str) -> None:
        """Point the struct's fields ``names`` at the arrays of the same names kept here."""
        for name in names:
            setattr(d, name, getattr(self, name))

    @property
    def triangle_count(self) -> int:
        return self.scene.triangle_count

    def __repr__(self) -> str:
        return (
            f"WarpScene({self.scene.name!r}, triangles={self.triangle_count}, device={self.device}, "
            f"bvh={self.bvh_constructor})"
        )


def _set_sun(sun, d: SceneData) -> None:
    """The sun's cone (direction towards it, frame, ``1 - cos`` in float64) and radiance; absent: an empty cone."""
    if sun is not None:
        t, b, n = sun.frame
        d.sun_present = 1
        d.sun_direction = wp.vec3(*n.astype(np.float32))
        d.sun_radiance = wp.vec3(*sun.radiance.astype(np.float32))
        d.sun_cos_half = float(sun.cos_half_angle)
        d.sun_one_minus_cos = float(sun.one_minus_cos_half_angle)
        d.sun_pdf = float(1.0 / sun.solid_angle)
        d.sun_tangent = wp.vec3(*t.astype(np.float32))
        d.sun_bitangent = wp.vec3(*b.astype(np.float32))
    else:
        d.sun_present = 0
        d.sun_direction = wp.vec3(0.0, 1.0, 0.0)
        d.sun_radiance = wp.vec3(0.0)
        d.sun_cos_half = 2.0  # no direction is inside
        d.sun_one_minus_cos = 0.0
        d.sun_pdf = 0.0
        d.sun_tangent = wp.vec3(1.0, 0.0, 0.0)
        d.sun_bitangent = wp.vec3(0.0, 0.0, -1.0)


def upload_scene(scene: "Scene", device: DeviceLike = None, *,
                 bvh_constructor: BvhConstructor | str = BvhConstructor.SAH, leaf_size: int | None = None) -> WarpScene:
    """Upload a :class:`shprobe.scene.Scene` to ``device``: a :class:`WarpScene`.

    ``bvh_constructor``: a :class:`BvhConstructor` or its name; ``leaf_size``: triangles per BVH
    leaf (None: Warp's default).
    """
    return WarpScene(scene, device, bvh_constructor=bvh_constructor, leaf_size=leaf_size)


def _moved_from_kernels(name: str):
    """The names this module's classes had in :mod:`shprobe.kernels.scene`, kept there one release, deprecated
    (set from here, so that the kernel package imports no host module)."""
    if name in ("WarpScene", "upload_scene"):
        warnings.warn(f"shprobe.kernels.scene.{name} moved to shprobe.scene.device.{name}", DeprecationWarning,
                      stacklevel=2)
        return globals()[name]
    raise AttributeError(f"module 'shprobe.kernels.scene' has no attribute {name!r}")


kernel_scene.__getattr__ = _moved_from_kernels
