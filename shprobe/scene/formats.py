"""Mesh files as :class:`~shprobe.scene.parts.MeshPart` s: glTF 2.0 / GLB, OBJ + MTL and PLY.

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
"""

from __future__ import annotations

import dataclasses
import io
import json
import re
import os
import struct
from pathlib import Path

import numpy as np

from ..errors import SceneError, ShprobeError
from .core import Material, Texture
from .parts import MeshPart, existing_file, warn_scene

MESH_EXTENSIONS = (".glb", ".gltf", ".obj", ".ply")


def _trimesh():
    """The trimesh module, imported on first use: it takes about a second to import, and only mesh files need it."""
    import trimesh

    return trimesh


def load_mesh(path: str | os.PathLike, *, default_material: Material | None = None) -> list[MeshPart]:
    """The triangles of a mesh file as :class:`MeshPart` s (world space, metres, +y up)."""
    p = existing_file(path)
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
            warn_scene(p, f"material {name!r}: emissiveTexture is not used (emissiveFactor alone)")
        if "metallicRoughnessTexture" in pbr:
            warn_scene(p, f"material {name!r}: metallicRoughnessTexture is not used (metallicFactor and roughnessFactor alone)")
        info = pbr.get("baseColorTexture")
        if isinstance(info, dict):
            notes = _gltf_texture_notes(header, info)
            if notes:
                warn_scene(p, f"material {name!r}: baseColorTexture: {'; '.join(notes)}")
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
        warn_scene(p, f"material {material!r}: texture {name!r} cannot be read ({type(exc).__name__}: {exc}); "
                 f"using {fallback} alone")
        return None
    return Texture(_srgb_to_linear(texels).astype(np.float32), name=name)


_MATERIAL_TAG = "shprobe-material-"


def _load_gltf(p: Path, default: Material) -> list[MeshPart]:
    trimesh = _trimesh()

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
            warn_scene(p, f"material {f['name']!r}: baseColorTexture {name!r} cannot be read; using baseColorFactor alone")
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
    trimesh = _trimesh()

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
        warn_scene(p, f"material {mat.name!r}: has a base-colour texture but the mesh has no texture coordinates; "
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
    trimesh = _trimesh()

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
        warn_scene(p, f"{_material_list(names)}: {note}")
    return parts


def _mtl_material(p: Path, mat, name: str, map_kd: str | None, default: Material) -> Material:
    """The :class:`Material` of one MTL material (trimesh's ``SimpleMaterial``)."""
    kw = mat.kwargs
    image = getattr(mat, "image", None)
    texture = None
    if image is not None:
        texture = _decode_texture(p, image, name, str(image.info.get("file_path") or map_kd), "Kd")
    elif map_kd is not None:
        warn_scene(p, f"material {name!r}: texture map_Kd {map_kd!r} cannot be read; using Kd alone")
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
    trimesh = _trimesh()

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


