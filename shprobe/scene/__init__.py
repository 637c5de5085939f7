"""The scene model that bakes, the reference and validation all read.

Fields and method signatures here are the contract between the scene module, the Warp
bake (:mod:`shprobe.kernels.scene`, through :meth:`Scene.to_warp`) and the Embree
reference (which uses the numpy methods below).

Geometry
--------
Triangles: ``positions [vertex_count, 3]`` float32 metres in the frame of
:mod:`shprobe.conventions` (+y up), ``indices [triangle_count, 3]`` int32 with
counter-clockwise front faces, one material index per triangle. A scene has at least one
triangle (the loaders refuse empty meshes; ``wp.Mesh`` must never see zero triangles).

Per-corner texture coordinates (``uvs [triangle_count, 3, 2]`` float32, optional) are in
the image convention of glTF: ``(0, 0)`` is the top-left corner of the image, ``v`` grows
downwards (row ``v * height``); the OBJ loader turns OBJ's bottom-left origin into it.

Light transport model
---------------------
Surfaces are Lambertian with albedo ``base_color * texture(uv) * (1 - metallic)`` plus emission
``emission`` (radiance, W/(sr m^2), the same in every direction of the front hemisphere
and the back one: **emitters are two-sided**, and so is the Lambertian reflection).
``roughness`` and ``metallic`` are used only when shading query points (the shading
stage), never in the bake or the reference's transport; ``metallic`` only darkens the
transport albedo.

Base-colour textures (:class:`Texture`) hold linear RGB texels (8-bit sRGB files are
decoded by the loaders). A lookup at ``(u, v)`` is **bilinear with REPEAT wrapping** on
both axes: ``u`` and ``v`` are first reduced to ``[0, 1)`` (``u - floor(u)``), then texel
centres sit at ``((i + 0.5) / W, (j + 0.5) / H)``, row ``j = 0`` at the top. The ``uv`` of a
point on a triangle interpolates its corners' ``uvs`` linearly in the barycentrics. The
Warp bake (:func:`shprobe.kernels.scene.surface_albedo_at`) and the Embree reference
(:meth:`Texture.sample`) use this same rule, in float32 and float64.

Lights
------
* Emissive triangles (:class:`EmissiveTriangles`, ``scene.emitters``): every triangle
  whose material has non-zero emission. A triangle is chosen with probability
  proportional to ``area * luminance(emission)``, then a point uniformly on it, so the
  area pdf on triangle ``t`` is ``luminance(L_t) / sum_k(area_k luminance(L_k))``.
* An environment map (:class:`EnvironmentLight`): a lat-long image in the mapping of
  :mod:`shprobe.conventions`, scaled by ``intensity`` and turned by ``rotation`` about +y.
  Lookups are bilinear (texel centres at ``(i + 0.5) / W``, wrapping in ``u``, clamped in
  ``v``). Importance sampling is piecewise constant over texels: texel ``(i, j)`` has
  probability proportional to ``lum(i, j) * solid_angle(j)`` where ``lum`` is the
  luminance of the bilinear reconstruction averaged over the texel (the luminance
  filtered by ``[1, 6, 1] / 8`` along each axis, so every texel the bilinear lookup lights
  has a non-zero probability); the direction is then uniform in solid angle inside the
  texel, so the solid-angle pdf is constant over a texel. A black map falls back to
  uniform sphere sampling.
* A sun (:class:`Sun`): a disc of uniform radiance of the given angular diameter, sampled
  uniformly in its cone (``pdf = 1 / (2 pi (1 - cos(half_angle)))``).

The Warp side mirrors every sampler with the same uniforms-to-sample mapping (see
:mod:`shprobe.kernels.scene`), so a given ``u`` gives the same direction and pdf up to
float32 rounding.

The package's modules: :mod:`shprobe.scene.core` (:class:`Scene`), :mod:`shprobe.scene.materials`
(:class:`Material`, :class:`Texture`), :mod:`shprobe.scene.lights` (the lights),
:mod:`shprobe.scene.device` (the upload to a Warp device), and the loaders:
:mod:`shprobe.scene.loaders` (:func:`load_scene`), :mod:`shprobe.scene.formats` (mesh files),
:mod:`shprobe.scene.manifest` (TOML manifests) and :mod:`shprobe.scene.parts` (mesh parts and the
checks every loaded scene passes); all their names are importable from here.
"""

from __future__ import annotations

from .core import Scene
from .device import BvhConstructor, WarpScene, upload_scene
from .formats import MESH_EXTENSIONS, load_mesh
from .lights import EmissiveTriangles, EnvironmentLight, Sun, orthonormal_frame
from .loaders import load_scene
from .manifest import Z_UP_TO_Y_UP, load_manifest
from .materials import Material, Texture, bilinear_repeat
from .parts import (MAX_COORDINATE, MIN_EXTENT, OFFSET_SPACINGS, RAY_OFFSET_FRACTION, MeshPart, SceneWarning,
                    scene_from_parts)

__all__ = [
    "Texture", "Material", "EnvironmentLight", "Sun", "EmissiveTriangles", "Scene", "orthonormal_frame",
    "bilinear_repeat", "BvhConstructor", "WarpScene", "upload_scene",
    "load_scene", "load_mesh", "load_manifest", "scene_from_parts", "MeshPart", "SceneWarning", "MESH_EXTENSIONS",
    "MAX_COORDINATE", "MIN_EXTENT", "OFFSET_SPACINGS", "RAY_OFFSET_FRACTION", "Z_UP_TO_Y_UP",
]
