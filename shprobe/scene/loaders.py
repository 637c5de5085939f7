"""Loading scenes from files: glTF 2.0 / GLB, OBJ + MTL, PLY, and TOML scene manifests.

:func:`load_scene` reads any of them. The formats and what is read from each are described in
:mod:`shprobe.scene.formats`, the checks every loaded scene passes (and its coordinate limits) in
:mod:`shprobe.scene.parts`, and the manifest's keys in :mod:`shprobe.scene.manifest`.
"""

from __future__ import annotations

import os

from .core import Material, Scene
from .formats import MESH_EXTENSIONS, load_mesh
from .manifest import Z_UP_TO_Y_UP, load_manifest
from .parts import (MAX_COORDINATE, MIN_EXTENT, OFFSET_SPACINGS, RAY_OFFSET_FRACTION, MeshPart, SceneWarning,
                          existing_file, scene_from_parts)

__all__ = [
    "load_scene", "load_mesh", "load_manifest", "scene_from_parts", "MeshPart", "SceneWarning", "MESH_EXTENSIONS",
    "MAX_COORDINATE", "MIN_EXTENT", "OFFSET_SPACINGS", "RAY_OFFSET_FRACTION", "Z_UP_TO_Y_UP",
]


def load_scene(path: str | os.PathLike, *, default_material: Material | None = None) -> Scene:
    """A :class:`~shprobe.scene.Scene` from a mesh file (.glb, .gltf, .obj, .ply) or a manifest (.toml)."""
    p = existing_file(path)
    if p.suffix.lower() == ".toml":
        return load_manifest(p)
    parts = load_mesh(p, default_material=default_material)
    return scene_from_parts(parts, source=p, name=p.stem)
