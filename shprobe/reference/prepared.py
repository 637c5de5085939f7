"""The scene on Embree: its BVH built once, with the per-triangle tables and lights the tracer reads."""

from __future__ import annotations

import numpy as np
from embreex import rtcore_scene as rtcs
from embreex.mesh_construction import TriangleMesh

from .. import conventions as cv
from ..errors import InvalidArgumentError
from ..scene import Scene
from .columns import _F32, _soa
from .rng import _Alias

#: Ray-origin offset as a fraction of the scene size.
OFFSET_SCALE = 1e-4
#: Emitter lists up to this long are sampled by comparisons with their CDF.
_FEW_EMITTERS = 8


class PreparedScene:
    """A scene on Embree (its BVH built once) with the per-triangle tables and lights the tracer reads.

    Every estimator of :mod:`shprobe.reference` accepts a :class:`~shprobe.scene.Scene` (prepared on each
    call) or one of these (prepared once with :func:`prepare`, for many queries).
    """

    def __init__(self, scene: Scene):
        if not isinstance(scene, Scene):
            raise InvalidArgumentError("scene", f"must be a shprobe.scene.Scene, got {type(scene).__name__}")
        self.scene = scene
        pos = np.asarray(scene.positions, dtype=np.float64)
        idx = np.asarray(scene.indices, dtype=np.int64).reshape(-1, 3)
        self.triangle_count = int(idx.shape[0])
        lo, hi = (pos.min(axis=0), pos.max(axis=0)) if pos.size else (np.zeros(3), np.zeros(3))
        size = max(float(np.linalg.norm(hi - lo)), float(np.abs(np.concatenate([lo, hi])).max()), 1e-3)
        #: Ray-origin offset along the geometric normal, metres.
        self.offset = OFFSET_SCALE * size
        self.embree = None
        self.emitters = None
        self.textured = False
        if self.triangle_count:
            self._prepare_mesh(scene, pos, idx)
        self.env = scene.environment
        if self.env is not None:
            self._prepare_environment(self.env)
        self.sun = scene.sun
        if self.sun is not None:
            self._prepare_sun(self.sun)
        self._fingerprint: str | None = None

    def fingerprint(self) -> str:
        """The scene's :meth:`~shprobe.scene.Scene.fingerprint`, hashed once: a prepared scene is a
        snapshot of the scene as its BVH was built (hashing a sky's texels costs tens of ms a call)."""
        if self._fingerprint is None:
            self._fingerprint = self.scene.fingerprint()
        return self._fingerprint

    def _prepare_mesh(self, scene: Scene, pos: np.ndarray, idx: np.ndarray) -> None:
        """The triangles' normals and materials, the Embree BVH and the emitters of ``pos [V, 3]``, ``idx [T, 3]``."""
        t_count = self.triangle_count
        v0 = pos[idx[:, 0]]
        ng = np.cross(pos[idx[:, 1]] - v0, pos[idx[:, 2]] - v0)
        length = np.linalg.norm(ng, axis=1, keepdims=True)
        #: ``[T, 3]`` float64 unit geometric normals (what the validation reads).
        self.normal = np.where(length > 0.0, ng / np.where(length > 0.0, length, 1.0), 0.0)
        #: The same, ``[3, T]`` float32, for the tracer.
        self.normals = _soa(self.normal)
        mats = scene.materials
        albedo = np.array([m.albedo_factor for m in mats], dtype=np.float64).reshape(-1, 3)
        emission = np.array([m.emission for m in mats], dtype=np.float64).reshape(-1, 3)
        #: ``[T + 1]`` material of each triangle; entry ``-1`` (Embree's miss) is an extra black material.
        self.triangle_material = np.full(t_count + 1, len(mats), np.intp)
        self.triangle_material[:t_count] = np.asarray(scene.material_ids, dtype=np.intp)
        #: ``[3, M + 1]`` float32 albedo (before any texture) and emission of each material (and the black one).
        self.material_albedo = _soa(np.concatenate([albedo, np.zeros((1, 3))]))
        self.material_emission = _soa(np.concatenate([emission, np.zeros((1, 3))]))
        #: ``[M + 1]`` whether a material scatters (non-zero albedo) or emits.
        self.material_scatters = np.concatenate([albedo.max(axis=1) > 0.0, [False]])
        self.material_emits = np.concatenate([emission.max(axis=1) > 0.0, [False]])
        #: whether any material has a texture (sampled at the hits by the tracer)
        self.textured = any(m.texture is not None for m in mats)
        self.embree = rtcs.EmbreeScene()
        TriangleMesh(self.embree, np.ascontiguousarray(pos, dtype=np.float32), np.ascontiguousarray(idx, dtype=np.int32))
        # The first query commits (builds the BVH); do it here, not racing in the pool.
        self.embree.run(np.zeros((1, 3), np.float32), np.array([[0.0, 1.0, 0.0]], np.float32))
        if np.any(emission[np.asarray(scene.material_ids, dtype=np.intp)] > 0.0):
            em = scene.emitters
            if len(em.triangles):
                self.emitters = em
                self._prepare_emitters(em, t_count)

    def _prepare_sun(self, sun) -> None:
        self.sun_radiance = np.asarray(sun.radiance, dtype=np.float64).reshape(3)
        t, b, n = sun.frame
        #: ``[3, 3]`` float32 columns: the cone's tangent, bitangent and axis.
        self.sun_frame = np.stack([t, b, n], axis=1).astype(_F32)
        self.sun_direction = np.asarray(sun.direction, dtype=np.float64)
        self.sun_pdf = 1.0 / sun.solid_angle
        self.sun_cos_half = sun.cos_half_angle

    def _prepare_emitters(self, em, t_count: int) -> None:
        c = np.asarray(em.corners, dtype=np.float64)
        #: ``[12, E]`` float32 geometry of each emitter, ``v0, e1, e2`` (its points are
        #: ``v0 + b1 e1 + b2 e2``) and unit normal; ``[4, E]`` its radiance and area pdf.
        self.emitter_geometry = np.concatenate([_soa(c[:, 0]), _soa(c[:, 1] - c[:, 0]), _soa(c[:, 2] - c[:, 0]),
                                                _soa(em.normals)])
        self.emitter_shading = np.concatenate([_soa(em.radiance), np.asarray(em.pdf_area_of_emitter, dtype=_F32)[None]])
        #: Emitter selection: a few are picked by comparing with the CDF, more by an alias table.
        self.emitter_cdf = np.asarray(em.cdf, dtype=np.float64)[:-1]
        self.emitter_pick = _Alias(np.diff(em.cdf_with_zero)) if len(em) > _FEW_EMITTERS else None
        #: ``[T]`` float32 area pdf of light sampling on each scene triangle (0 off the light list).
        self.triangle_pdf_area = np.asarray(em.pdf_area_by_triangle[:t_count], dtype=_F32)

    def _prepare_environment(self, env) -> None:
        h, w = env.height, env.width
        img = np.asarray(env.image, dtype=np.float64) * env.intensity
        # Padded by one texel all round (wrapping in u, clamped in v), so bilinear lookups need no index fix-ups.
        img = np.concatenate([img[:, -1:], img, img[:, :1]], axis=1)
        img = np.concatenate([img[:1], img, img[-1:]], axis=0)
        #: ``[3, (H + 2) (W + 2)]`` float32 radiance of the padded map.
        self.env_image = _soa(img.reshape(-1, 3))
        self.env_size = (h, w)
        #: ``[H W]`` float64 solid-angle pdf of each texel (the scene's :meth:`EnvironmentLight.pdf`).
        self.env_pdf = np.asarray(env.pdf_table, dtype=np.float64).reshape(-1)
        solid = cv.latlong_texel_solid_angles(h, w)
        self.env_pick = _Alias((np.asarray(env.pdf_table, dtype=np.float64) * solid[:, None]).reshape(-1))
        rows = np.repeat(np.arange(h), w)
        edges = np.asarray(env.cos_edges, dtype=np.float64)
        #: Per texel: cos(theta) at its top edge, its span in cos(theta), and its left edge in u.
        self.env_texel_cos = edges[rows].astype(_F32)
        self.env_texel_dcos = (edges[rows + 1] - edges[rows]).astype(_F32)
        self.env_texel_u = (np.tile(np.arange(w), h) / w).astype(_F32)
        self.env_rotation = (float(np.cos(env.rotation)), float(np.sin(env.rotation)))


def prepare(scene: Scene) -> PreparedScene:
    """Build the Embree BVH of ``scene`` once, for many queries (pass the result as ``scene``)."""
    return scene if isinstance(scene, PreparedScene) else PreparedScene(scene)

