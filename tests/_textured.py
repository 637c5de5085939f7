"""Textured test scenes written to disk: PNG textures, an OBJ + MTL quad and a glTF quad, with
the texture coordinates written as raw numbers (so each format's uv convention is what is tested),
and float64 numpy twins of the texture lookup and the sRGB decoding."""

from __future__ import annotations

import base64
import json
from pathlib import Path

import numpy as np

#: The quad: y = 0, x and z in [-1, 1], front face +y; corners in this order.
QUAD = np.array([[-1.0, 0.0, -1.0], [1.0, 0.0, -1.0], [1.0, 0.0, 1.0], [-1.0, 0.0, 1.0]])
#: Raw texture coordinates written at those corners (in each file's own convention).
RAW_UV = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
#: The two triangles, counter-clockwise seen from +y.
QUAD_FACES = np.array([[0, 2, 1], [0, 3, 2]])


def srgb_to_linear(c):
    """IEC 61966-2-1 decoding of sRGB values in [0, 1], float64."""
    c = np.asarray(c, dtype=np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def bilinear_repeat_reference(image, u, v):
    """The texel lookup written out: bilinear, REPEAT on both axes, (0, 0) the image's top-left corner,
    texel centres at ((i + 0.5) / W, (j + 0.5) / H). ``u, v`` scalars or arrays of one shape; float64."""
    img = np.asarray(image, dtype=np.float64)
    h, w = img.shape[:2]
    x = np.mod(np.asarray(u, dtype=np.float64), 1.0) * w - 0.5
    y = np.mod(np.asarray(v, dtype=np.float64), 1.0) * h - 0.5
    i, j = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
    fx, fy = (x - i)[..., None], (y - j)[..., None]

    def at(ii, jj):
        return img[np.mod(jj, h), np.mod(ii, w)]

    return ((1 - fx) * (1 - fy) * at(i, j) + fx * (1 - fy) * at(i + 1, j)
            + (1 - fx) * fy * at(i, j + 1) + fx * fy * at(i + 1, j + 1))


def checker_texels(colours, checkers=2, texels_per_checker=4) -> np.ndarray:
    """``[H, W, 3]`` uint8: ``checkers x checkers`` squares, ``colours[0]`` at the top-left and alternating."""
    n = checkers * texels_per_checker
    j, i = np.mgrid[0:n, 0:n] // texels_per_checker
    pick = (i + j) % 2
    return np.asarray(colours, dtype=np.uint8)[pick]


def top_half_texels(top, bottom, size=8) -> np.ndarray:
    """``[size, size, 3]`` uint8: the top half of the image ``top``, the bottom half ``bottom``."""
    out = np.empty((size, size, 3), np.uint8)
    out[: size // 2] = top
    out[size // 2 :] = bottom
    return out


def write_png(path: Path, texels: np.ndarray) -> Path:
    from PIL import Image

    Image.fromarray(np.asarray(texels, np.uint8), mode="RGB").save(path, format="PNG")
    return path


def write_obj_quad(folder: Path, texels=None, *, kd=(1.0, 1.0, 1.0), uv=RAW_UV, with_vt=True, map_kd="tex.png",
                   extra_mtl="") -> Path:
    """``quad.obj`` + ``quad.mtl`` (material ``tex``) in ``folder``; ``texels`` (uint8) written to ``map_kd``
    unless None (then the MTL names a file that is not there)."""
    if texels is not None:
        write_png(folder / map_kd, texels)
    (folder / "quad.mtl").write_text(f"newmtl tex\nKd {kd[0]} {kd[1]} {kd[2]}\nmap_Kd {map_kd}\n{extra_mtl}")
    lines = ["mtllib quad.mtl"] + [f"v {x} {y} {z}" for x, y, z in QUAD]
    if with_vt:
        lines += [f"vt {float(a)!r} {float(b)!r}" for a, b in uv]
    lines.append("usemtl tex")
    for f in QUAD_FACES + 1:
        lines.append("f " + " ".join(f"{k}/{k}" if with_vt else f"{k}" for k in f))
    path = folder / "quad.obj"
    path.write_text("\n".join(lines) + "\n")
    return path


def write_gltf_quad(folder: Path, texels, *, factor=(1.0, 1.0, 1.0, 1.0), uv=RAW_UV, sampler=None,
                    name="quad.gltf") -> Path:
    """A glTF 2.0 quad with ``TEXCOORD_0 = uv`` and a ``baseColorTexture`` (PNG beside it), written by hand."""
    write_png(folder / "tex.png", texels)
    pos = QUAD.astype(np.float32).tobytes()
    tex = np.asarray(uv, np.float32).tobytes()
    idx = QUAD_FACES.astype(np.uint16).tobytes() + b"\0" * 4  # pad to 4 bytes
    blob = pos + tex + idx
    header = {
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0, "TEXCOORD_0": 1}, "indices": 2, "material": 0}]}],
        "materials": [{"name": "tex", "pbrMetallicRoughness": {
            "baseColorFactor": list(factor), "baseColorTexture": {"index": 0}, "metallicFactor": 0.0}}],
        "textures": [{"source": 0, "sampler": 0}],
        "samplers": [sampler or {"magFilter": 9729, "minFilter": 9987, "wrapS": 10497, "wrapT": 10497}],
        "images": [{"uri": "tex.png"}],
        "buffers": [{"uri": "data:application/octet-stream;base64," + base64.b64encode(blob).decode(),
                     "byteLength": len(blob)}],
        "bufferViews": [
            {"buffer": 0, "byteOffset": 0, "byteLength": len(pos)},
            {"buffer": 0, "byteOffset": len(pos), "byteLength": len(tex)},
            {"buffer": 0, "byteOffset": len(pos) + len(tex), "byteLength": 12},
        ],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": 4, "type": "VEC3",
             "min": QUAD.min(axis=0).tolist(), "max": QUAD.max(axis=0).tolist()},
            {"bufferView": 1, "componentType": 5126, "count": 4, "type": "VEC2"},
            {"bufferView": 2, "componentType": 5123, "count": 6, "type": "SCALAR"},
        ],
    }
    path = folder / name
    path.write_text(json.dumps(header))
    return path


def write_glb_quad_trimesh(path: Path, texels, *, factor=(1.0, 1.0, 1.0, 1.0), uv_obj=RAW_UV) -> Path:
    """The quad as trimesh writes a GLB, from uvs in trimesh's (OBJ's) convention (trimesh flips them for glTF)."""
    import trimesh
    from PIL import Image
    from trimesh.visual import TextureVisuals
    from trimesh.visual.material import PBRMaterial

    mat = PBRMaterial(name="tex", baseColorFactor=list(factor), metallicFactor=0.0,
                      baseColorTexture=Image.fromarray(np.asarray(texels, np.uint8)))
    mesh = trimesh.Trimesh(vertices=QUAD, faces=QUAD_FACES, process=False)
    mesh.visual = TextureVisuals(uv=np.asarray(uv_obj, np.float64), material=mat)
    path.write_bytes(trimesh.Scene(mesh).export(file_type="glb"))
    return path


def quad_point(u, v) -> np.ndarray:
    """The point of the quad where the texture coordinates interpolate to raw ``(u, v)`` (bilinear over RAW_UV)."""
    return QUAD[0] + u * (QUAD[1] - QUAD[0]) + v * (QUAD[3] - QUAD[0])

