"""Deprecated: the loaders live in :mod:`shprobe.scene` (:mod:`shprobe.scene.loaders`, with the mesh formats in
:mod:`shprobe.scene.formats`, the manifest in :mod:`shprobe.scene.manifest` and the mesh parts in
:mod:`shprobe.scene.parts`); this module re-exports its old names for one release, each access warning with a
:class:`DeprecationWarning`.
"""

from __future__ import annotations

import warnings
from typing import Any

from . import scene
from .scene import formats, loaders, manifest, parts

#: Old name -> (its new place, the object).
_MOVED: dict[str, tuple[str, Any]] = {
    "load_scene": ("shprobe.scene.loaders.load_scene", loaders.load_scene),
    **{name: (f"shprobe.scene.formats.{name}", getattr(formats, name)) for name in ("load_mesh", "MESH_EXTENSIONS")},
    **{name: (f"shprobe.scene.manifest.{name}", getattr(manifest, name)) for name in ("load_manifest", "Z_UP_TO_Y_UP")},
    **{name: (f"shprobe.scene.parts.{name}", getattr(parts, name)) for name in (
        "scene_from_parts", "MeshPart", "SceneWarning", "MAX_COORDINATE", "MIN_EXTENT", "OFFSET_SPACINGS",
        "RAY_OFFSET_FRACTION")},
    # the scene classes the module imported
    **{name: (f"shprobe.scene.{name}", getattr(scene, name)) for name in (
        "Scene", "Material", "Texture", "EnvironmentLight", "Sun")},
}
#: What ``from shprobe.loaders import *`` gave.
__all__ = sorted(set(_MOVED) - {"Scene", "Material", "Texture", "EnvironmentLight", "Sun"})


def __getattr__(name: str) -> Any:
    try:
        new_place, value = _MOVED[name]
    except KeyError:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
    also = "" if new_place == f"shprobe.scene.{name}" else f" (or shprobe.scene.{name})"
    warnings.warn(f"shprobe.loaders.{name} is deprecated; use {new_place}{also}", DeprecationWarning, stacklevel=2)
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_MOVED))
