"""Loading scenes from files: glTF 2.0 / GLB, OBJ + MTL, PLY, and TOML scene manifests.

Geometry is read by trimesh (``process=False``: vertices as stored) and images by
OpenEXR (:func:`shprobe.imageio.read_exr`); only the JSON of a glTF is looked at here, to
pick up what trimesh does not keep exactly.

glTF 2.0 / GLB
    Every node instance of every mesh primitive, with its world transform (a mirroring
    transform flips the winding so front faces stay counter-clockwise). Materials:
    ``baseColorFactor`` (RGB; alpha ignored), ``metallicFactor``, ``roughnessFactor``,
    ``emissiveFactor`` times ``KHR_materials_emissive_strength.emissiveStrength`` (HDR
    emitters as Blender writes them; trimesh ignores the extension, so it is applied to
    the JSON before trimesh reads it). A ``baseColorTexture`` is kept as a
    :class:`~shprobe.scene.Texture` (8-bit sRGB texels decoded to linear) that multiplies
    the factor, with the primitive's ``TEXCOORD_0`` as per-corner uvs (glTF's origin, the
    image's top-left, is the scene's). Textures are looked up bilinearly with REPEAT
    wrapping; a ``texCoord`` other than 0, ``KHR_texture_transform``, another wrap mode or
    NEAREST filtering is not honoured and warned about, as are an ``emissiveTexture`` and a
    ``metallicRoughnessTexture`` (not used: their factors alone). Negative ``emissiveFactor`` or ``emissiveStrength``
    raise :class:`~shprobe.errors.SceneError`.
    Factors are read from the JSON in float precision (trimesh stores colours as 8 bits).
    A primitive without a material gets the default material (not glTF's metallic
    default, which would make it black in transport). glTF's frame is shprobe's (+y up,
    metres), so nothing is converted.
OBJ + MTL
    ``Kd`` is the albedo (linear), ``Ke`` the emitted radiance (negative values raise
    :class:`~shprobe.errors.SceneError`); a face without a material gets the default
    material. ``map_Kd`` is a base-colour texture (sRGB decoded) multiplying ``Kd`` (1 when
    the material gives no ``Kd``), with the ``vt`` coordinates as uvs (OBJ's origin is the
    image's bottom-left: ``v`` is turned to the scene's top-left origin). ``Ks``/``Ns``
    (specular) and ``map_Ke`` are not used, with a :class:`SceneWarning`. Assumed +y up,
    metres (a manifest can say otherwise).
PLY
    Vertex colours (8-bit, taken as sRGB-encoded and decoded to linear) are the albedo:
    each triangle gets the mean of its three vertices' colours, and triangles of equal
    colour share a material. Without colours: the default material. +y up, metres.

Textures: a textured material on a mesh without texture coordinates gets the texture's
mean colour (times the factor), and a texture that cannot be read leaves the factor alone;
each with one :class:`SceneWarning` per material.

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

Manifest (``*.toml``)
---------------------
::

    name = "atrium"            # optional
    unit_scale = 1.0           # metres per file unit, applied to every mesh (default 1)

    [default_material]         # for faces without one; Material fields
    base_color = [0.8, 0.8, 0.8]

    [[mesh]]
    path = "atrium.glb"        # relative to the manifest
    translation = [0, 0, 0]    # metres, after the scale and rotation
    rotation = [0, 90, 0]      # degrees about x, then y, then z (R = Rz Ry Rx)
    scale = 1.0                # number or [sx, sy, sz]
    # matrix = [[...4 rows of 4...]]  # instead of translation/rotation/scale
    unit_scale = 0.01          # this mesh's own unit (overrides the top-level one)
    up = "y"                   # "y" (default) or "z": a z-up file is turned to +y up
    material = { base_color = [0.5, 0.5, 0.5] }     # replaces every material of the mesh
    [mesh.materials]                                # or per material name: updates fields
    lamp = { emission = [20, 20, 20] }

    [environment]              # one of path / color / procedural
    path = "sky.exr"           # lat-long EXR, relative to the manifest
    # color = [0.5, 0.6, 0.8]  # a constant sky (radiance)
    # procedural = true        # the procedural sky of shprobe.envmap
    intensity = 1.0
    rotation = 0.0             # degrees about +y

    [sun]
    direction = [0.3, 1.0, 0.2]
    irradiance = [5, 5, 5]     # W/m^2, or radiance = [...] W/(sr m^2)
    angular_diameter = 0.53    # degrees

Unknown keys and values of the wrong type raise :class:`SceneError` naming the key.
"""

from __future__ import annotations

import dataclasses
import io
import json
import os
import re
import struct
import sys
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import ImageError, InvalidArgumentError, SceneError, ShprobeError
from .scene import EnvironmentLight, Material, Scene, Sun, Texture

__all__ = [
    "load_scene", "load_mesh", "load_manifest", "scene_from_parts", "MeshPart", "SceneWarning", "MESH_EXTENSIONS",
    "MAX_COORDINATE", "MIN_EXTENT", "OFFSET_SPACINGS", "RAY_OFFSET_FRACTION",
]

MESH_EXTENSIONS = (".glb", ".gltf", ".obj", ".ply")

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


def _warn(path, message: str) -> None:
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


def load_scene(path: str | os.PathLike, *, default_material: Material | None = None) -> Scene:
    """A :class:`~shprobe.scene.Scene` from a mesh file (.glb, .gltf, .obj, .ply) or a manifest (.toml)."""
    p = _existing(path)
    if p.suffix.lower() == ".toml":
        return load_manifest(p)
    parts = load_mesh(p, default_material=default_material)
    return scene_from_parts(parts, source=p, name=p.stem)


def _existing(path) -> Path:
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


def load_mesh(path, *, default_material: Material | None = None) -> list[MeshPart]:
    """The triangles of a mesh file as :class:`MeshPart` s (world space, metres, +y up)."""
    p = _existing(path)
    default = default_material or Material(name="default")
    ext = p.suffix.lower()
    if ext in (".glb", ".gltf"):
        return _load_gltf(p, default)
    if ext == ".obj":
        return _load_obj(p, default)
    if ext == ".ply":
        return _load_ply(p, default)
    raise SceneError(p, f"unknown extension {p.suffix!r} (expected one of {', '.join(MESH_EXTENSIONS)} or .toml)")


# ---------------------------------------------------------------- glTF


def _read_gltf_json(p: Path) -> tuple[dict, bytes | None]:
    """The glTF JSON and, for a GLB, its binary chunk; checks the GLB container."""
    data = p.read_bytes()
    if p.suffix.lower() == ".glb":
        if len(data) < 12 or data[:4] != b"glTF":
            raise SceneError(p, "not a GLB file (no 'glTF' magic)")
        version, length = struct.unpack("<II", data[4:12])
        if version != 2:
            raise SceneError(p, f"GLB version {version}, only glTF 2.0 is supported")
        if length > len(data):
            raise SceneError(p, f"truncated GLB: header says {length} bytes, file has {len(data)}")
        offset = 12
        chunks = []
        while offset < length:
            if offset + 8 > length:
                raise SceneError(p, "truncated GLB: incomplete chunk header")
            chunk_len, chunk_type = struct.unpack("<II", data[offset : offset + 8])
            if offset + 8 + chunk_len > length:
                raise SceneError(p, f"truncated GLB: chunk of {chunk_len} bytes runs past the end of the file")
            chunks.append((chunk_type, data[offset + 8 : offset + 8 + chunk_len]))
            offset += 8 + chunk_len
        if not chunks or chunks[0][0] != 0x4E4F534A:  # "JSON"
            raise SceneError(p, "GLB has no JSON chunk first")
        text = chunks[0][1]
        binary = next((c for t, c in chunks[1:] if t == 0x004E4942), None)  # "BIN\0"
    else:
        text, binary = data, None
    try:
        header = json.loads(text.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise SceneError(p, f"not a glTF file (JSON does not parse: {exc})") from None
    if not isinstance(header, dict) or "asset" not in header:
        raise SceneError(p, "not a glTF file (no 'asset' object)")
    return header, binary


def _pack_glb(header: dict, binary: bytes | None) -> bytes:
    js = json.dumps(header).encode("utf-8")
    js += b" " * (-len(js) % 4)
    chunks = struct.pack("<II", len(js), 0x4E4F534A) + js
    if binary is not None:
        binary = binary + b"\0" * (-len(binary) % 4)
        chunks += struct.pack("<II", len(binary), 0x004E4942) + binary
    return b"glTF" + struct.pack("<II", 2, 12 + len(chunks)) + chunks


def _srgb_to_linear(c: np.ndarray) -> np.ndarray:
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def _factor(p: Path, mat: dict, where: dict, key: str, default, size: int | None):
    value = where.get(key, default)
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise SceneError(p, f"material {mat.get('name', '')!r}: {key} is not numeric") from None
    if size is not None:
        if arr.shape != (size,):
            raise SceneError(p, f"material {mat.get('name', '')!r}: {key} must have {size} numbers")
    if not np.all(np.isfinite(arr)):
        raise SceneError(p, f"material {mat.get('name', '')!r}: {key} is not finite")
    return arr


_REPEAT = 10497  # glTF sampler wrap mode
_NEAREST = 9728  # glTF sampler filter


def _gltf_texture_notes(header: dict, info: dict) -> list[str]:
    """What of a glTF ``baseColorTexture`` reference the lookup does not honour (it is bilinear, REPEAT, TEXCOORD_0)."""
    notes = []
    if info.get("texCoord", 0) != 0:
        notes.append(f"texCoord {info['texCoord']} is not used (TEXCOORD_0 is)")
    if "KHR_texture_transform" in info.get("extensions", {}):
        notes.append("KHR_texture_transform is ignored")
    try:
        texture = header["textures"][info["index"]]
        sampler = header["samplers"][texture["sampler"]] if "sampler" in texture else {}
    except (KeyError, IndexError, TypeError):
        return notes
    if {sampler.get("wrapS", _REPEAT), sampler.get("wrapT", _REPEAT)} != {_REPEAT}:
        notes.append("its clamped or mirrored wrap mode is not honoured (REPEAT is used)")
    if sampler.get("magFilter") == _NEAREST:
        notes.append("its NEAREST filter is not honoured (bilinear is used)")
    return notes


def _gltf_image_name(header: dict, info: dict) -> tuple[int, str]:
    """``(image index, name)`` of the image a texture reference samples (index -1 when the JSON does not say)."""
    try:
        source = int(header["textures"][info["index"]]["source"])
        image = header["images"][source]
    except (KeyError, IndexError, TypeError, ValueError):
        return -1, "baseColorTexture"
    return source, str(image.get("uri") or image.get("name") or f"image {source}")


def _gltf_materials(p: Path, header: dict) -> list[dict]:
    """Material fields of each glTF material from the JSON, in float precision."""
    out = []
    for k, mat in enumerate(header.get("materials", [])):
        name = str(mat.get("name", f"material_{k}"))
        pbr = mat.get("pbrMetallicRoughness", {})
        base = _factor(p, mat, pbr, "baseColorFactor", [1.0, 1.0, 1.0, 1.0], 4)[:3]
        emissive = _factor(p, mat, mat, "emissiveFactor", [0.0, 0.0, 0.0], 3)
        strength = mat.get("extensions", {}).get("KHR_materials_emissive_strength", {})
        s = _factor(p, mat, strength, "emissiveStrength", 1.0, None)
        for key, value in (("emissiveFactor", emissive), ("emissiveStrength", s)):
            if np.any(value < 0.0):
                raise SceneError(p, f"material {name!r}: {key} must be non-negative, got {value.tolist()}")
        if "emissiveTexture" in mat:
            _warn(p, f"material {name!r}: emissiveTexture is not used (emissiveFactor alone)")
        if "metallicRoughnessTexture" in pbr:
            _warn(p, f"material {name!r}: metallicRoughnessTexture is not used (metallicFactor and roughnessFactor alone)")
        info = pbr.get("baseColorTexture")
        if isinstance(info, dict):
            notes = _gltf_texture_notes(header, info)
            if notes:
                _warn(p, f"material {name!r}: baseColorTexture: {'; '.join(notes)}")
        out.append(
            dict(
                name=name,
                base_color=np.clip(base, 0.0, 1.0),
                emission=emissive * float(s),
                metallic=float(np.clip(_factor(p, mat, pbr, "metallicFactor", 1.0, None), 0, 1)),
                roughness=float(np.clip(_factor(p, mat, pbr, "roughnessFactor", 1.0, None), 0, 1)),
                image=_gltf_image_name(header, info) if isinstance(info, dict) else None,
            )
        )
    return out


def _decode_texture(p: Path, image, material: str, name: str, fallback: str) -> Texture | None:
    """A :class:`Texture` of a PIL image (8-bit sRGB decoded to linear), or None with a warning when it cannot be read."""
    try:
        texels = np.asarray(image.convert("RGB"), dtype=np.float64) / 255.0
    except Exception as exc:
        _warn(p, f"material {material!r}: texture {name!r} cannot be read ({type(exc).__name__}: {exc}); "
                 f"using {fallback} alone")
        return None
    return Texture(_srgb_to_linear(texels).astype(np.float32), name=name)


_MATERIAL_TAG = "shprobe-material-"


def _load_gltf(p: Path, default: Material) -> list[MeshPart]:
    import trimesh

    header, binary = _read_gltf_json(p)
    fields = _gltf_materials(p, header)
    # Tag each material's name with its index so trimesh's objects map back to the JSON.
    for k, mat in enumerate(header.get("materials", [])):
        mat["name"] = f"{_MATERIAL_TAG}{k}"
    try:
        if p.suffix.lower() == ".glb":
            loaded = trimesh.load(io.BytesIO(_pack_glb(header, binary)), file_type="glb", force="scene", process=False)
        else:
            resolver = trimesh.resolvers.FilePathResolver(str(p.parent))
            loaded = trimesh.load(
                io.BytesIO(json.dumps(header).encode()), file_type="gltf", resolver=resolver, force="scene", process=False
            )
    except ShprobeError:
        raise
    except Exception as exc:
        raise SceneError(p, f"cannot read glTF ({type(exc).__name__}: {exc})") from None

    cache: dict[int, Material] = {}
    textures: dict[int, Texture | None] = {}

    def texture_of(f: dict, mat) -> Texture | None:
        source, name = f["image"]
        if source in textures:
            return textures[source]
        image = getattr(mat, "baseColorTexture", None)
        if image is None:
            _warn(p, f"material {f['name']!r}: baseColorTexture {name!r} cannot be read; using baseColorFactor alone")
            texture = None
        else:
            texture = _decode_texture(p, image, f["name"], name, "baseColorFactor")
        if source >= 0:
            textures[source] = texture
        return texture

    def material_of(geom) -> Material:
        mat = getattr(getattr(geom, "visual", None), "material", None)
        name = getattr(mat, "name", None) or ""
        if not name.startswith(_MATERIAL_TAG):
            return default
        k = int(name[len(_MATERIAL_TAG) :])
        if k not in cache:
            f = fields[k]
            cache[k] = Material(
                base_color=tuple(f["base_color"]), emission=tuple(f["emission"]), roughness=f["roughness"],
                metallic=f["metallic"], name=f["name"], texture=texture_of(f, mat) if f["image"] else None,
            )
        return cache[k]

    return _trimesh_scene_parts(p, loaded, material_of)


def _trimesh_scene_parts(p: Path, loaded, material_of) -> list[MeshPart]:
    import trimesh

    parts = []
    untextured: dict[int, Material] = {}
    for node in loaded.graph.nodes_geometry:
        transform, geom_name = loaded.graph[node]
        geom = loaded.geometry.get(geom_name)
        if not isinstance(geom, trimesh.Trimesh) or len(geom.faces) == 0:
            continue  # points, lines and empty primitives carry no triangles
        v = _finite_vertices(p, geom.vertices)
        f = np.asarray(geom.faces, dtype=np.int64)
        t = np.asarray(transform, dtype=np.float64)
        v = v @ t[:3, :3].T + t[:3, 3]
        if np.linalg.det(t[:3, :3]) < 0:
            f = f[:, ::-1]
        mat, uvs = material_of(geom), None
        if mat.texture is not None:
            uvs = _corner_uvs(geom, f)
            if uvs is None:
                mat = _without_texture(p, mat, untextured)
        parts.append(MeshPart(v, f, mat, uvs=uvs))
    return parts


def _corner_uvs(geom, faces: np.ndarray) -> np.ndarray | None:
    """``[T, 3, 2]`` uvs of each face's corners in the scene's convention (origin top-left), or None without usable uvs.

    trimesh keeps uvs with OBJ's origin (bottom-left) for every format, turning glTF's as it loads them.
    """
    uv = getattr(getattr(geom, "visual", None), "uv", None)
    if uv is None:
        return None
    uv = np.asarray(uv, dtype=np.float64)
    if uv.ndim != 2 or uv.shape[0] != len(geom.vertices) or uv.shape[1] < 2 or not np.all(np.isfinite(uv[:, :2])):
        return None
    corners = uv[:, :2][faces]
    corners[..., 1] = 1.0 - corners[..., 1]
    return corners


def _without_texture(p: Path, mat: Material, cache: dict[int, Material]) -> Material:
    """The stand-in of a textured material on a mesh without uvs: its mean base colour, warned once."""
    if id(mat) not in cache:
        mean = mat.mean_base_color
        _warn(p, f"material {mat.name!r}: has a base-colour texture but the mesh has no texture coordinates; "
                 f"using the texture's mean colour {np.round(mean, 4).tolist()}")
        cache[id(mat)] = dataclasses.replace(mat, base_color=tuple(mean), texture=None)
    return cache[id(mat)]


def _finite_vertices(p: Path, vertices) -> np.ndarray:
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    bad = ~np.isfinite(v).all(axis=1)
    if bad.any():
        raise SceneError(p, f"{int(bad.sum())} vertex position(s) are NaN or infinite (first: vertex {int(np.argmax(bad))})")
    return v


# ---------------------------------------------------------------- OBJ, PLY


def _trimesh_load(p: Path, file_type: str):
    import trimesh

    try:
        return trimesh.load(str(p), file_type=file_type, force="scene", process=False)
    except ShprobeError:
        raise
    except Exception as exc:
        raise SceneError(p, f"cannot read {file_type.upper()} ({type(exc).__name__}: {exc})") from None


def _floats(p: Path, what: str, value) -> np.ndarray:
    try:
        a = np.asarray([float(x) for x in np.atleast_1d(value)], dtype=np.float64)
    except (TypeError, ValueError):
        raise SceneError(p, f"{what} is not numeric ({value!r})") from None
    if a.size == 1:
        a = np.repeat(a, 3)
    if a.size < 3 or not np.all(np.isfinite(a)):
        raise SceneError(p, f"{what} must be 3 finite numbers, got {value!r}")
    return a[:3]


def _load_obj(p: Path, default: Material) -> list[MeshPart]:
    _sniff_text(p, "OBJ")
    loaded = _trimesh_load(p, "obj")
    declared = _declared_textures(p)
    cache: dict[int, Material] = {}
    unused: dict[str, list[str]] = {}

    def material_of(geom) -> Material:
        mat = getattr(getattr(geom, "visual", None), "material", None)
        kw = getattr(mat, "kwargs", None)
        name = getattr(mat, "name", "") or ""
        if mat is None or kw is None or not ({"kd", "ke"} & set(kw) or name in declared):
            return default
        if id(mat) not in cache:
            cache[id(mat)] = _mtl_material(p, mat, name, declared.get(name), default)
            for note in _mtl_unused(kw):
                unused.setdefault(note, []).append(name)
        return cache[id(mat)]

    parts = _trimesh_scene_parts(p, loaded, material_of)
    for note, names in unused.items():
        _warn(p, f"{_material_list(names)}: {note}")
    return parts


def _mtl_material(p: Path, mat, name: str, map_kd: str | None, default: Material) -> Material:
    """The :class:`Material` of one MTL material (trimesh's ``SimpleMaterial``)."""
    kw = mat.kwargs
    image = getattr(mat, "image", None)
    texture = None
    if image is not None:
        texture = _decode_texture(p, image, name, str(image.info.get("file_path") or map_kd), "Kd")
    elif map_kd is not None:
        _warn(p, f"material {name!r}: texture map_Kd {map_kd!r} cannot be read; using Kd alone")
    plain = (1.0, 1.0, 1.0) if texture is not None else default.base_color
    kd = _floats(p, f"material {name!r} Kd", kw["kd"]) if "kd" in kw else np.asarray(plain)
    ke = _floats(p, f"material {name!r} Ke", kw["ke"]) if "ke" in kw else np.zeros(3)
    if np.any(ke < 0.0):
        raise SceneError(p, f"material {name!r}: Ke must be non-negative, got {ke.tolist()}")
    return Material(
        base_color=tuple(np.clip(kd, 0.0, 1.0)), emission=tuple(ke), roughness=default.roughness,
        metallic=default.metallic, name=name, texture=texture,
    )


def _material_list(names: list[str], shown: int = 3) -> str:
    """``material 'a'``, ``materials 'a', 'b'`` or ``84 materials ('a', 'b', 'c' and 81 more)``: a warning stays a line."""
    if len(names) == 1:
        return f"material {names[0]!r}"
    if len(names) <= shown:
        return f"materials {', '.join(map(repr, names))}"
    return f"{len(names)} materials ({', '.join(map(repr, names[:shown]))} and {len(names) - shown} more)"


def _mtl_unused(kw: dict) -> list[str]:
    """What of an MTL material light transport does not use, as warning notes."""
    notes = []
    try:
        specular = "ks" in kw and float(np.max(np.asarray(kw["ks"], dtype=np.float64))) > 0.0
    except (TypeError, ValueError):
        specular = True
    if specular:
        notes.append("Ks/Ns (specular terms) are not used; transport is Lambertian with Kd")
    if "map_ke" in kw:
        notes.append("map_Ke (emission texture) is not used; Ke alone")
    return notes


_MTLLIB = re.compile(rb"^[ \t]*mtllib[ \t]+(.+?)[ \t\r]*$", re.MULTILINE)


def _declared_textures(p: Path) -> dict[str, str]:
    """``{material: map_Kd file as written}`` from the MTL files an OBJ names.

    trimesh drops a texture it cannot load without a word; this is what tells the loader one was asked for.
    """
    out: dict[str, str] = {}
    for match in _MTLLIB.finditer(p.read_bytes()):
        names = match.group(1).decode("utf-8", "replace")
        libs = [names] if (p.parent / names).is_file() else names.split()
        for lib in libs:
            try:
                text = (p.parent / lib).read_text(encoding="utf-8", errors="replace")
            except OSError:
                continue
            current = None
            for line in text.splitlines():
                words = line.strip().split(None, 1)
                if len(words) == 2 and words[0].lower() == "newmtl":
                    current = words[1].strip()
                elif len(words) == 2 and words[0].lower() == "map_kd" and current is not None:
                    out[current] = words[1].strip()
    return out


def _sniff_text(p: Path, kind: str) -> None:
    head = p.read_bytes()[:4096]
    if b"\0" in head:
        raise SceneError(p, f"not an {kind} file (binary data)")
    try:
        head.decode("utf-8")
    except UnicodeDecodeError:
        try:
            head[:-4].decode("utf-8")
        except UnicodeDecodeError:
            raise SceneError(p, f"not an {kind} file (not text)") from None


def _load_ply(p: Path, default: Material) -> list[MeshPart]:
    import trimesh

    if not p.read_bytes()[:3] == b"ply":
        raise SceneError(p, "not a PLY file (no 'ply' magic)")
    loaded = _trimesh_load(p, "ply")
    parts: list[MeshPart] = []
    for node in loaded.graph.nodes_geometry:
        transform, geom_name = loaded.graph[node]
        geom = loaded.geometry.get(geom_name)
        if not isinstance(geom, trimesh.Trimesh) or len(geom.faces) == 0:
            continue
        v = _finite_vertices(p, geom.vertices)
        t = np.asarray(transform, dtype=np.float64)
        v = v @ t[:3, :3].T + t[:3, 3]
        f = np.asarray(geom.faces, dtype=np.int64)
        colors = None
        if geom.visual.kind == "vertex" and "vertex_colors" in geom.visual._data:
            colors = np.asarray(geom.visual.vertex_colors, dtype=np.float64)[:, :3] / 255.0
        if colors is None or len(colors) != len(v) or f.size == 0 or f.max() >= len(v):
            parts.append(MeshPart(v, f, default))
            continue
        linear = _srgb_to_linear(colors)
        tri_color = linear[f].mean(axis=1).astype(np.float32)
        unique, inverse = np.unique(tri_color, axis=0, return_inverse=True)
        inverse = inverse.reshape(-1)
        mats = [
            Material(base_color=tuple(float(x) for x in c), roughness=default.roughness,
                     metallic=default.metallic, name=f"vertex_color_{k}")
            for k, c in enumerate(unique)
        ]
        parts.append(MeshPart(v, f, default, face_materials=mats, face_material_ids=inverse))
    return parts


# ---------------------------------------------------------------- assembly


def scene_from_parts(
    parts: list[MeshPart],
    *,
    source,
    name: str = "",
    environment: EnvironmentLight | None = None,
    sun: Sun | None = None,
    metadata: dict | None = None,
) -> Scene:
    """Merge parts into one :class:`Scene`, checking geometry and dropping degenerate triangles.

    ``source`` (a path) names the file in errors and warnings.
    """
    src = str(source)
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
    positions = np.concatenate(pos_list)
    indices = np.concatenate(idx_list)
    material_ids = np.concatenate(mid_list)
    uvs = np.concatenate(uv_list)
    _check_coordinates(src, positions)

    p32 = positions.astype(np.float32).astype(np.float64)
    c = p32[indices]
    e1, e2 = c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]
    cross = np.linalg.norm(np.cross(e1, e2), axis=1)
    degenerate = ~(cross > 0.0)
    dropped = int(degenerate.sum())
    meta = dict(metadata or {})
    meta.setdefault("source", src)
    meta["degenerate_triangles_dropped"] = dropped
    if dropped:
        _warn(src, f"dropped {dropped} degenerate (zero-area) triangle(s)")
        keep = ~degenerate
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


# ---------------------------------------------------------------- manifest


class _Keys:
    """Reads a manifest table, checking types and that no unknown keys remain."""

    def __init__(self, path: Path, table, where: str):
        self.path, self.where = path, where
        if not isinstance(table, dict):
            raise SceneError(path, f"{where or 'manifest'} must be a table, got {type(table).__name__}")
        self.table = dict(table)
        self.seen: set[str] = set()

    def key(self, k: str) -> str:
        return f"{self.where}.{k}" if self.where else k

    def error(self, k: str, problem: str) -> SceneError:
        return SceneError(self.path, f"key '{self.key(k)}' {problem}")

    def has(self, k: str) -> bool:
        return k in self.table

    def raw(self, k: str, default=None):
        self.seen.add(k)
        return self.table.get(k, default)

    def number(self, k: str, default=None, *, positive=False, nonnegative=False):
        v = self.raw(k, default)
        if v is None:
            return None
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.error(k, f"must be a number, got {type(v).__name__} {v!r}")
        v = float(v)
        if not np.isfinite(v) or (positive and v <= 0) or (nonnegative and v < 0):
            want = "positive" if positive else "non-negative" if nonnegative else "finite"
            raise self.error(k, f"must be {want}, got {v}")
        return v

    def vector(self, k: str, n: int, default=None):
        v = self.raw(k, default)
        if v is None:
            return None
        if (
            not isinstance(v, list)
            or len(v) != n
            or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)
        ):
            raise self.error(k, f"must be a list of {n} numbers, got {v!r}")
        a = np.asarray(v, dtype=np.float64)
        if not np.all(np.isfinite(a)):
            raise self.error(k, f"must be finite, got {v!r}")
        return a

    def string(self, k: str, default=None, *, choices=None):
        v = self.raw(k, default)
        if v is None:
            return None
        if not isinstance(v, str):
            raise self.error(k, f"must be a string, got {type(v).__name__} {v!r}")
        if choices and v not in choices:
            raise self.error(k, f"must be one of {', '.join(map(repr, choices))}, got {v!r}")
        return v

    def boolean(self, k: str, default=None):
        v = self.raw(k, default)
        if v is not None and not isinstance(v, bool):
            raise self.error(k, f"must be true or false, got {v!r}")
        return v

    def table_of(self, k: str) -> "_Keys | None":
        v = self.raw(k)
        return None if v is None else _Keys(self.path, v, self.key(k))

    def done(self) -> None:
        unknown = sorted(set(self.table) - self.seen)
        if unknown:
            raise SceneError(self.path, f"unknown key '{self.key(unknown[0])}'")


def _material_fields(keys: _Keys, base: Material | None = None, *, name: str | None = None) -> Material:
    """A :class:`Material` of ``base``'s fields (its texture included) updated by the table ``keys``.

    ``name`` replaces ``base``'s name unless the table gives one.
    """
    base = base or Material()
    fields = dict(
        base_color=keys.vector("base_color", 3, list(base.base_color)),
        emission=keys.vector("emission", 3, list(base.emission)),
        roughness=keys.number("roughness", base.roughness),
        metallic=keys.number("metallic", base.metallic),
        name=keys.string("name", base.name if name is None else name),
    )
    keys.done()
    try:
        return Material(**fields, texture=base.texture)
    except InvalidArgumentError as exc:
        raise keys.error(exc.argument, exc.problem) from None


def _euler_xyz_deg(angles: np.ndarray) -> np.ndarray:
    ax, ay, az = np.deg2rad(angles)
    rx = np.array([[1, 0, 0], [0, np.cos(ax), -np.sin(ax)], [0, np.sin(ax), np.cos(ax)]])
    ry = np.array([[np.cos(ay), 0, np.sin(ay)], [0, 1, 0], [-np.sin(ay), 0, np.cos(ay)]])
    rz = np.array([[np.cos(az), -np.sin(az), 0], [np.sin(az), np.cos(az), 0], [0, 0, 1]])
    return rz @ ry @ rx


#: Turns a z-up file (x right, y forward, z up) into +y up (x right, -z forward).
Z_UP_TO_Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def load_manifest(path: str | os.PathLike) -> Scene:
    """A scene from a TOML manifest (see the module docstring for the keys)."""
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10: the same parser as the tomli package
        import tomli as tomllib

    p = _existing(path)
    try:
        doc = tomllib.loads(p.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise SceneError(p, "not a TOML manifest (not UTF-8 text)") from None
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(p, f"not a valid TOML manifest ({exc})") from None
    top = _Keys(p, doc, "")
    for k in sorted(doc):
        if k not in ("name", "unit_scale", "default_material", "mesh", "environment", "sun"):
            raise top.error(k, "is not a manifest key (unknown key)")
    name = top.string("name", p.stem)
    unit_scale = top.number("unit_scale", 1.0, positive=True)
    dm = top.table_of("default_material")
    default = _material_fields(dm, Material(name="default")) if dm else Material(name="default")

    meshes = top.raw("mesh", [])
    if not isinstance(meshes, list):
        raise top.error("mesh", "must be an array of tables ([[mesh]])")
    parts: list[MeshPart] = []
    for k, entry in enumerate(meshes):
        mk = _Keys(p, entry, f"mesh[{k}]")
        rel = mk.string("path")
        if rel is None:
            raise mk.error("path", "is required")
        mesh_path = (p.parent / rel).resolve() if not Path(rel).is_absolute() else Path(rel)
        scale_unit = mk.number("unit_scale", unit_scale, positive=True)
        up = mk.string("up", "y", choices=("y", "z"))
        if mk.has("matrix"):
            if any(mk.has(x) for x in ("translation", "rotation", "scale")):
                raise mk.error("matrix", "excludes translation, rotation and scale")
            m = mk.raw("matrix")
            try:
                mat4 = np.asarray(m, dtype=np.float64)
            except (TypeError, ValueError):
                mat4 = None
            if mat4 is None or mat4.shape != (4, 4) or not np.all(np.isfinite(mat4)):
                raise mk.error("matrix", f"must be 4 rows of 4 numbers, got {m!r}")
        else:
            t = mk.vector("translation", 3, [0.0, 0.0, 0.0])
            r = mk.vector("rotation", 3, [0.0, 0.0, 0.0])
            s_raw = mk.raw("scale", 1.0)
            if isinstance(s_raw, list):
                s = mk.vector("scale", 3)
            else:
                s = np.repeat(mk.number("scale", 1.0), 3)
            if np.any(s == 0):
                raise mk.error("scale", "must be non-zero")
            mat4 = np.eye(4)
            mat4[:3, :3] = _euler_xyz_deg(r) @ np.diag(s)
            mat4[:3, 3] = t
        override = mk.table_of("material")
        # named after the mesh it replaces every material of, unless it names itself
        override_mat = _material_fields(override, default, name=f"mesh[{k}] {Path(rel).name}") if override else None
        by_name = mk.table_of("materials")
        name_overrides: dict[str, _Keys] = {}
        if by_name:
            for mname in list(by_name.table):
                name_overrides[mname] = by_name.table_of(mname)
                # check the fields now, whether or not the mesh has this material
                _material_fields(_Keys(p, dict(name_overrides[mname].table), name_overrides[mname].where))
            by_name.done()
        mk.done()

        mesh_parts = load_mesh(mesh_path, default_material=default)
        pre = np.eye(4)
        pre[:3, :3] = scale_unit * (Z_UP_TO_Y_UP if up == "z" else np.eye(3))
        full = mat4 @ pre
        flip = np.linalg.det(full[:3, :3]) < 0
        replaced: dict[int, Material] = {}
        def overridden(mat: Material) -> Material:
            if override_mat is not None:
                return override_mat
            if mat.name in name_overrides:
                if id(mat) not in replaced:
                    keys = _Keys(p, dict(name_overrides[mat.name].table), name_overrides[mat.name].where)
                    replaced[id(mat)] = _material_fields(keys, mat)
                return replaced[id(mat)]
            return mat

        for part in mesh_parts:
            v = part.positions @ full[:3, :3].T + full[:3, 3]
            f = part.indices[:, ::-1] if flip else part.indices
            uvs = part.uvs[:, ::-1] if flip and part.uvs is not None else part.uvs
            face = None if part.face_materials is None else [overridden(m) for m in part.face_materials]
            parts.append(MeshPart(v, f, overridden(part.material), face, part.face_material_ids, uvs))

    environment = None
    ek = top.table_of("environment")
    if ek is not None:
        sources = [x for x in ("path", "color", "procedural") if ek.has(x)]
        if len(sources) != 1:
            raise SceneError(p, "[environment] needs exactly one of path, color, procedural")
        intensity = ek.number("intensity", 1.0, nonnegative=True)
        rotation = np.deg2rad(ek.number("rotation", 0.0))
        if sources[0] == "path":
            rel = ek.string("path")
            exr = (p.parent / rel) if not Path(rel).is_absolute() else Path(rel)
            from .imageio import read_exr

            try:
                image = read_exr(exr)
            except ImageError as exc:
                raise SceneError(p, f"key 'environment.path': {exc}") from None
            env_name = str(rel)
        elif sources[0] == "color":
            c = ek.vector("color", 3)
            if np.any(c < 0):
                raise ek.error("color", f"must be non-negative, got {c.tolist()}")
            image = np.broadcast_to(c.astype(np.float32), (8, 16, 3)).copy()
            env_name = f"constant {c.tolist()}"
        else:
            if ek.boolean("procedural") is not True:
                raise ek.error("procedural", "must be true when given")
            from .envmap import procedural_sky

            if top.table_of("sun") is not None:  # the [sun] is the sun: the sky's own disc would light twice
                image = procedural_sky(sun_irradiance=(0.0, 0.0, 0.0))
                env_name = "procedural sky (its sun disc replaced by [sun])"
            else:
                image = procedural_sky()
                env_name = "procedural sky"
        ek.done()
        try:
            environment = EnvironmentLight(image, intensity=intensity, rotation=rotation, name=env_name)
        except InvalidArgumentError as exc:
            raise ek.error(sources[0] if exc.argument == "image" else exc.argument, exc.problem) from None

    sun = None
    sk = top.table_of("sun")
    if sk is not None:
        direction = sk.vector("direction", 3)
        if direction is None:
            raise sk.error("direction", "is required")
        irr = sk.vector("irradiance", 3)
        rad = sk.vector("radiance", 3)
        diameter = np.deg2rad(sk.number("angular_diameter", 0.53, positive=True))
        sk.done()
        if (irr is None) == (rad is None):
            raise SceneError(p, "[sun] needs exactly one of irradiance, radiance")
        try:
            sun = Sun(direction, irr, diameter) if irr is not None else Sun.from_radiance(direction, rad, diameter)
        except InvalidArgumentError as exc:
            raise sk.error(exc.argument, exc.problem) from None
    top.done()
    if not meshes:
        raise SceneError(p, "manifest lists no [[mesh]]")
    return scene_from_parts(
        parts, source=p, name=name, environment=environment, sun=sun, metadata={"unit_scale": unit_scale}
    )
