"""Mesh parts (:class:`MeshPart`) and their assembly into one checked :class:`~shprobe.scene.Scene`.

Every loader checks what it read: a path that is not a ``str`` or ``os.PathLike`` raises
:class:`~shprobe.errors.InvalidArgumentError`; a missing file, an unknown extension, a file
that is not what its extension says, a truncated GLB, no triangles, NaN or infinite
positions, indices out of range and coordinates float32 cannot trace accurately (see
below) raise :class:`~shprobe.errors.SceneError` naming the file. Degenerate (zero-area)
triangles are dropped with a :class:`SceneWarning`, their count kept in
``scene.metadata["degenerate_triangles_dropped"]``.

Coordinate limits (checked on the assembled scene, in metres, after any manifest transform):
both tracers trace in float32 and move ray origins off surfaces by ``1e-4`` of the scene's
size (:data:`RAY_OFFSET_FRACTION`; never less than ``1e-7`` m).

* ``|coordinate| <= MAX_COORDINATE = 1e9``: the bake normalises cross products of triangle
  edges in float32, which raises edge lengths to the fourth power; float32 overflows beyond
  ``3.4e38``, so edges must stay below ``3.4e38 ** 0.25 = 4.3e9`` m (a furnace box scaled to
  3e9 m already bakes wrong). Coordinates within ``1e9`` keep every edge below
  ``2 sqrt(3) 1e9 = 3.5e9`` m.
* the diagonal of the bounds at least ``MIN_EXTENT = 1e-3`` m: below it the tracers' floor of
  ``1e-7`` m is no longer ``1e-4`` of the scene (such a scene is almost always a unit mistake).
* the ray offset spans at least ``OFFSET_SPACINGS = 4`` float32 spacings at the largest
  coordinate ``M``: ``4 * spacing(M) <= 1e-4 * diagonal``. A float32 coordinate is only
  known to half a spacing, so an offset of fewer spacings lets rays start behind the surface
  they leave (a 3.5 m box 1e4 m from the origin, where the spacing is 1e-3 m, bakes wrong).
  Roughly, a scene may lie up to about 200 of its diagonals from the origin.
"""

from __future__ import annotations

import os
import sys
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InvalidArgumentError, SceneError
from .core import EnvironmentLight, Material, Scene, Sun


#: Largest vertex coordinate magnitude of a loaded scene, metres (see the module docstring).
MAX_COORDINATE = 1.0e9
#: Smallest diagonal of a loaded scene's bounds, metres.
MIN_EXTENT = 1.0e-3
#: Float32 spacings at the largest coordinate the ray offset must span.
OFFSET_SPACINGS = 4
#: Ray-origin offset of the bake and the reference as a fraction of the scene's size.
RAY_OFFSET_FRACTION = 1.0e-4

_PACKAGE_DIR = str(Path(__file__).resolve().parent)


class SceneWarning(UserWarning):
    """A scene loaded, but something in it was changed, approximated or not used (dropped triangles,
    textures without uvs, specular terms)."""


def warn_scene(path: str | os.PathLike, message: str) -> None:
    """One :class:`SceneWarning` ``"<path>: <message>"``, attributed to the first caller outside shprobe."""
    frame, level = sys._getframe(1), 2
    while frame is not None and frame.f_code.co_filename.startswith(_PACKAGE_DIR):
        frame, level = frame.f_back, level + 1
    warnings.warn(f"{path}: {message}", SceneWarning, stacklevel=level)


@dataclass
class MeshPart:
    """Triangles that share one material, already in world space."""

    positions: np.ndarray  # [V, 3] float64
    indices: np.ndarray  # [T, 3] int64
    material: Material
    face_materials: list[Material] | None = None
    """Optional per-face materials: ``face_materials[face_material_ids[t]]`` for triangle t (then ``material`` is unused)."""
    face_material_ids: np.ndarray | None = None
    uvs: np.ndarray | None = None
    """Optional ``[T, 3, 2]`` texture coordinates of each triangle's corners (scene convention: origin top-left)."""


def existing_file(path: str | os.PathLike) -> Path:
    """``path`` as a :class:`~pathlib.Path` of an existing regular file, or one clear error naming it."""
    if not isinstance(path, (str, os.PathLike)):
        raise InvalidArgumentError("path", f"must be a file path (str or os.PathLike), got {type(path).__name__}")
    try:
        p = Path(path)
    except TypeError:  # an os.PathLike that gives bytes
        raise InvalidArgumentError("path", f"must name a file as text, got {path!r}") from None
    if not p.exists():
        raise SceneError(p, "no such file")
    if not p.is_file():
        raise SceneError(p, "not a regular file")
    return p


def scene_from_parts(
    parts: list[MeshPart],
    *,
    source: str | os.PathLike,
    name: str = "",
    environment: EnvironmentLight | None = None,
    sun: Sun | None = None,
    metadata: dict | None = None,
) -> Scene:
    """Merge parts into one :class:`Scene`, checking geometry and dropping degenerate triangles.

    ``source`` (a path) names the file in errors and warnings.
    """
    src = str(source)
    positions, indices, material_ids, uvs, materials = _merged(parts, src)
    _check_coordinates(src, positions)
    meta = dict(metadata or {})
    meta.setdefault("source", src)
    keep = _nondegenerate(positions, indices)
    dropped = int(keep.size - np.count_nonzero(keep))
    meta["degenerate_triangles_dropped"] = dropped
    if dropped:
        warn_scene(src, f"dropped {dropped} degenerate (zero-area) triangle(s)")
        indices, material_ids, uvs = indices[keep], material_ids[keep], uvs[keep]
        if len(indices) == 0:
            raise SceneError(src, f"contains no triangles (all {dropped} are degenerate)")
    # keep only the materials in use, in order of first use
    used = np.unique(material_ids)
    remap = np.full(len(materials), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    materials = [materials[k] for k in used]
    material_ids = remap[material_ids]
    textured = any(m.texture is not None for m in materials)
    try:
        return Scene(
            positions.astype(np.float32), indices.astype(np.int32), material_ids.astype(np.int32), materials,
            environment=environment, sun=sun, name=name, metadata=meta, uvs=uvs.astype(np.float32) if textured else None,
        )
    except InvalidArgumentError as exc:
        raise SceneError(src, str(exc)) from None


def _merged(parts: list[MeshPart], src: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, list[Material]]:
    """The parts laid end to end: positions ``[V, 3]``, indices ``[T, 3]``, material ids ``[T]`` into the
    distinct materials (in order of first appearance), uvs ``[T, 3, 2]`` (0 where a part has none)."""
    pos_list, idx_list, mid_list, uv_list, materials = [], [], [], [], []
    mat_index: dict[int, int] = {}
    offset = 0
    for part in parts:
        v = np.asarray(part.positions, dtype=np.float64).reshape(-1, 3)
        f = np.asarray(part.indices, dtype=np.int64).reshape(-1, 3)
        if len(f) == 0:
            continue
        if f.min() < 0 or f.max() >= len(v):
            raise SceneError(src, f"triangle indices out of range: [{f.min()}, {f.max()}] for {len(v)} vertices")
        if not np.all(np.isfinite(v)):
            raise SceneError(src, f"{int((~np.isfinite(v)).any(axis=1).sum())} vertex position(s) are NaN or infinite")
        local = part.face_materials if part.face_materials is not None else [part.material]
        ids = (
            np.asarray(part.face_material_ids, dtype=np.int64).reshape(-1)
            if part.face_materials is not None
            else np.zeros(len(f), dtype=np.int64)
        )
        lut = np.empty(len(local), dtype=np.int64)
        for k, mat in enumerate(local):
            if id(mat) not in mat_index:
                mat_index[id(mat)] = len(materials)
                materials.append(mat)
            lut[k] = mat_index[id(mat)]
        pos_list.append(v)
        idx_list.append(f + offset)
        mid_list.append(lut[ids])
        uv_list.append(np.zeros((len(f), 3, 2)) if part.uvs is None else np.asarray(part.uvs, np.float64).reshape(-1, 3, 2))
        offset += len(v)
    if not idx_list:
        raise SceneError(src, "contains no triangles")
    return (np.concatenate(pos_list), np.concatenate(idx_list), np.concatenate(mid_list), np.concatenate(uv_list),
            materials)


def _nondegenerate(positions: np.ndarray, indices: np.ndarray) -> np.ndarray:
    """``[T]`` whether each triangle has a non-zero area at float32 precision (as the tracers see it)."""
    c = positions.astype(np.float32).astype(np.float64)[indices]
    e1, e2 = c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]
    return np.linalg.norm(np.cross(e1, e2), axis=1) > 0.0


def _check_coordinates(src: str, positions: np.ndarray) -> None:
    """Refuse coordinates float32 cannot trace accurately (the limits of the module docstring)."""
    big = float(np.abs(positions).max())
    if big > MAX_COORDINATE:
        raise SceneError(src, f"a vertex coordinate of magnitude {big:.3g} m exceeds the limit of {MAX_COORDINATE:.0e} m "
                              "for float32 tracing (is the unit scale right?)")
    lo = np.array([positions[:, k].min() for k in range(3)])
    hi = np.array([positions[:, k].max() for k in range(3)])
    extent = float(np.linalg.norm(hi - lo))
    if extent < MIN_EXTENT:
        raise SceneError(src, f"the scene is only {extent:.3g} m across, below the smallest extent of "
                              f"{MIN_EXTENT:g} m (is the unit scale right?)")
    spacing = float(np.spacing(np.float32(big)))
    offset = RAY_OFFSET_FRACTION * extent
    if OFFSET_SPACINGS * spacing > offset:
        raise SceneError(src, f"the scene is {extent:.3g} m across but lies {big:.3g} m from the origin, where float32 "
                              f"resolves only {spacing:.3g} m: too coarse for the ray offset of {offset:.3g} m; move it "
                              "nearer the origin (a manifest's [[mesh]] translation)")


