"""Scene files: glTF/GLB, OBJ+MTL, PLY and TOML manifests round trip; every class of bad input is one clear error."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
import trimesh
from trimesh.visual import TextureVisuals
from trimesh.visual.material import PBRMaterial

import shprobe
from shprobe.errors import InvalidArgumentError, SceneError, ShprobeError
from shprobe.imageio import write_exr
from shprobe.scene import MAX_COORDINATE, OFFSET_SPACINGS, RAY_OFFSET_FRACTION, SceneWarning, load_scene
from shprobe.scene.formats import _pack_glb, _read_gltf_json

from _textured import (quad_point, srgb_to_linear, top_half_texels, write_gltf_quad, write_glb_quad_trimesh,
                       write_obj_quad)


def _patch_glb(path, patch):
    """Rewrite a GLB's JSON chunk with ``patch(header)`` (trimesh writes no KHR_materials_emissive_strength)."""
    header, binary = _read_gltf_json(path)
    patch(header)
    path.write_bytes(_pack_glb(header, binary))


def write_test_glb(path):
    """A white box at the origin and a lamp box instanced twice (one mirrored)."""
    white = PBRMaterial(name="white", baseColorFactor=[0.8, 0.7, 0.6, 1.0], metallicFactor=0.25, roughnessFactor=0.4)
    lamp = PBRMaterial(name="lamp", baseColorFactor=[0.5, 0.5, 0.5, 1.0], emissiveFactor=[1.0, 0.5, 0.25],
                       metallicFactor=0.0, roughnessFactor=1.0)
    box = trimesh.creation.box((1.0, 1.0, 1.0))
    box.visual = TextureVisuals(material=white)
    small = trimesh.creation.box((0.2, 0.2, 0.2))
    small.visual = TextureVisuals(material=lamp)
    s = trimesh.Scene()
    s.add_geometry(box, node_name="box", geom_name="box")
    s.add_geometry(small, node_name="lamp_a", geom_name="lamp",
                   transform=trimesh.transformations.translation_matrix([0.0, 2.0, 0.0]))
    mirror = np.diag([-1.0, 1.0, 1.0, 1.0])
    mirror[:3, 3] = [3.0, 2.0, 0.0]
    s.add_geometry(small, node_name="lamp_b", geom_name="lamp", transform=mirror)
    path.write_bytes(s.export(file_type="glb"))

    def patch(h):
        for m in h["materials"]:
            if m.get("name") == "white":  # trimesh's exporter rounds colours to 8 bits; glTF keeps floats
                m["pbrMetallicRoughness"]["baseColorFactor"] = [0.8, 0.7, 0.6, 1.0]
            if m.get("name") == "lamp":
                m.setdefault("extensions", {})["KHR_materials_emissive_strength"] = {"emissiveStrength": 40.0}
        h.setdefault("extensionsUsed", []).append("KHR_materials_emissive_strength")

    _patch_glb(path, patch)
    return path


def _outward(scene, material_name, centre):
    """Whether every triangle of a material faces away from ``centre``."""
    k = [m.name for m in scene.materials].index(material_name)
    sel = scene.material_ids == k
    tri_centres = scene.positions[scene.indices[sel]].mean(axis=1)
    return np.all(np.einsum("ij,ij->i", scene.triangle_normals[sel], tri_centres - np.asarray(centre)) > 0)


def test_glb_round_trip(tmp_path):
    path = write_test_glb(tmp_path / "scene.glb")
    scene = load_scene(path)
    by_name = {m.name: m for m in scene.materials}
    assert set(by_name) == {"white", "lamp"}
    np.testing.assert_allclose(by_name["white"].base_color, [0.8, 0.7, 0.6], rtol=1e-7)
    assert by_name["white"].metallic == pytest.approx(0.25) and by_name["white"].roughness == pytest.approx(0.4)
    np.testing.assert_allclose(by_name["white"].diffuse_albedo, np.array([0.8, 0.7, 0.6]) * 0.75)
    np.testing.assert_allclose(by_name["lamp"].emission, [40.0, 20.0, 10.0])
    assert scene.triangle_count == 12 + 12 + 12
    # node transforms: the lamps sit at y = 2 around x = 0 and x = 3; mirroring keeps front faces outward
    em = scene.emitters
    assert len(em) == 24
    centres = em.corners.mean(axis=1)
    assert np.all(np.abs(centres[:, 1] - 2.0) <= 0.1 + 1e-6)
    assert np.sum(centres[:, 0] > 1.5) == 12
    assert _outward(scene, "white", [0, 0, 0])
    lamp_id = [m.name for m in scene.materials].index("lamp")
    for x in (0.0, 3.0):
        sel = (scene.material_ids == lamp_id) & (np.abs(scene.positions[scene.indices].mean(axis=1)[:, 0] - x) < 0.5)
        c = scene.positions[scene.indices[sel]].mean(axis=1)
        assert np.all(np.einsum("ij,ij->i", scene.triangle_normals[sel], c - [x, 2.0, 0.0]) > 0)
    np.testing.assert_allclose(em.area.sum(), 2 * 6 * 0.04, rtol=1e-6)
    np.testing.assert_allclose(scene.bounds[0], [-0.5, -0.5, -0.5], atol=1e-6)
    np.testing.assert_allclose(scene.bounds[1], [3.1, 2.1, 0.5], atol=1e-6)


# ------------------------------------------------------------------ textures

RED, BLUE = (255, 0, 0), (0, 0, 255)


def _albedo_at_raw_uv(scene, u, v):
    """The scene's albedo where the file's raw texture coordinates are ``(u, v)`` (found by a ray down onto the quad)."""
    x = quad_point(u, v)
    tri = int(np.argmin([np.linalg.norm(scene.positions[t].mean(axis=0) - x) for t in scene.indices]))
    c = scene.positions[scene.indices[tri]].astype(np.float64)
    # barycentrics (b1, b2) of x in triangle tri
    b = np.linalg.lstsq(np.stack([c[1] - c[0], c[2] - c[0]], axis=1), x - c[0], rcond=None)[0]
    assert np.all(b >= -1e-9) and b.sum() <= 1 + 1e-9, "the point is not in the triangle"
    return scene.albedo_at([tri], [b])[0]


@pytest.mark.parametrize("writer", ["gltf", "obj"])
def test_texture_top_half_lands_where_the_format_says(tmp_path, writer):
    """The same raw texture coordinates, (0, 0) at the quad's z = -1 corner and v = 1 at z = +1: glTF's
    origin is the image's top-left, so red (the image's top half) lands at z < 0; OBJ's is the bottom-left,
    so red lands at z > 0."""
    texels = top_half_texels(RED, BLUE)
    path = write_gltf_quad(tmp_path, texels) if writer == "gltf" else write_obj_quad(tmp_path, texels)
    scene = load_scene(path)
    near, far = _albedo_at_raw_uv(scene, 0.5, 0.25), _albedo_at_raw_uv(scene, 0.5, 0.75)  # z = -0.5 and z = +0.5
    red_side, blue_side = (near, far) if writer == "gltf" else (far, near)
    np.testing.assert_allclose(red_side, [1.0, 0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(blue_side, [0.0, 0.0, 1.0], atol=1e-6)
    assert quad_point(0.5, 0.25)[2] < 0 < quad_point(0.5, 0.75)[2]


def test_trimesh_written_glb_keeps_obj_orientation(tmp_path):
    """trimesh takes uvs in OBJ's convention and flips them into a GLB: the texture lands as the OBJ's does."""
    texels = top_half_texels(RED, BLUE)
    scene = load_scene(write_glb_quad_trimesh(tmp_path / "q.glb", texels))
    np.testing.assert_allclose(_albedo_at_raw_uv(scene, 0.5, 0.75), [1.0, 0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(_albedo_at_raw_uv(scene, 0.5, 0.25), [0.0, 0.0, 1.0], atol=1e-6)


@pytest.mark.parametrize("writer", ["gltf", "obj"])
def test_texture_is_srgb_decoded_and_multiplies_the_factor(tmp_path, writer):
    texels = np.random.default_rng(4).integers(0, 256, size=(4, 8, 3), dtype=np.uint8)
    factor = (0.5, 0.8, 1.0)
    path = (write_gltf_quad(tmp_path, texels, factor=factor + (1.0,)) if writer == "gltf"
            else write_obj_quad(tmp_path, texels, kd=factor))
    scene = load_scene(path)
    (mat,) = scene.materials
    np.testing.assert_allclose(mat.base_color, factor)
    np.testing.assert_allclose(mat.texture.image, srgb_to_linear(texels / 255.0), atol=1e-7)
    np.testing.assert_allclose(mat.mean_base_color, np.asarray(factor) * srgb_to_linear(texels / 255.0).mean(axis=(0, 1)),
                               rtol=1e-6)
    # at a texel centre the lookup is that texel (times the factor)
    j, i = 1, 5
    u = (i + 0.5) / 8
    v_image = (j + 0.5) / 4
    raw_v = v_image if writer == "gltf" else 1.0 - v_image
    np.testing.assert_allclose(_albedo_at_raw_uv(scene, u, raw_v), np.asarray(factor) * srgb_to_linear(texels[j, i] / 255.0),
                               rtol=1e-6)


def test_texture_without_uvs_uses_its_mean_once(tmp_path):
    texels = top_half_texels(RED, BLUE)
    write_obj_quad(tmp_path, texels, kd=(1.0, 0.5, 0.5), with_vt=False)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        scene = load_scene(tmp_path / "quad.obj")
    notes = [str(w.message) for w in caught if issubclass(w.category, SceneWarning)]
    assert len(notes) == 1 and "no texture coordinates" in notes[0] and "'tex'" in notes[0], notes
    assert scene.uvs is None and scene.materials[0].texture is None
    np.testing.assert_allclose(scene.materials[0].base_color, [0.5, 0.0, 0.25])  # (red + blue) / 2 times Kd


def test_unreadable_texture_uses_the_factor_once(tmp_path):
    write_obj_quad(tmp_path, None, kd=(0.3, 0.4, 0.5), map_kd="missing.png")
    with pytest.warns(SceneWarning, match="map_Kd 'missing.png' cannot be read; using Kd alone") as caught:
        scene = load_scene(tmp_path / "quad.obj")
    assert sum(issubclass(w.category, SceneWarning) for w in caught) == 1
    assert scene.materials[0].texture is None and scene.uvs is None
    np.testing.assert_allclose(scene.materials[0].base_color, [0.3, 0.4, 0.5])
    # a glTF whose image is corrupt
    path = write_gltf_quad(tmp_path, top_half_texels(RED, BLUE), factor=(0.2, 0.3, 0.4, 1.0))
    (tmp_path / "tex.png").write_bytes((tmp_path / "tex.png").read_bytes()[:40])
    with pytest.warns(SceneWarning, match="'tex'.*using baseColorFactor alone"):
        scene = load_scene(path)
    assert scene.materials[0].texture is None
    np.testing.assert_allclose(scene.materials[0].base_color, [0.2, 0.3, 0.4])


def test_gltf_sampler_and_emissive_texture_not_honoured_are_warned(tmp_path):
    sampler = {"magFilter": 9728, "wrapS": 33071, "wrapT": 10497}
    path = write_gltf_quad(tmp_path, top_half_texels(RED, BLUE), sampler=sampler)
    header = json.loads(path.read_text())
    header["materials"][0]["emissiveTexture"] = {"index": 0}
    path.write_text(json.dumps(header))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        scene = load_scene(path)
    notes = " | ".join(str(w.message) for w in caught if issubclass(w.category, SceneWarning))
    assert "REPEAT is used" in notes and "NEAREST" in notes and "emissiveTexture is not used" in notes, notes
    assert scene.materials[0].texture is not None


def test_manifest_keeps_textures_and_mirrors_uvs(tmp_path):
    write_obj_quad(tmp_path, top_half_texels(RED, BLUE))
    (tmp_path / "s.toml").write_text('[[mesh]]\npath = "quad.obj"\nscale = [-1, 1, 1]\n'
                                     '[mesh.materials]\ntex = { base_color = [0.5, 0.5, 0.5] }\n')
    scene = load_scene(tmp_path / "s.toml")
    (mat,) = scene.materials
    assert mat.name == "tex" and mat.texture is not None
    assert np.all(scene.triangle_normals[:, 1] > 0.99)  # the mirror flipped the winding back to +y
    # x -> -x maps the quad onto itself; the texture's halves stay on their z sides
    np.testing.assert_allclose(_albedo_at_raw_uv(scene, 0.5, 0.75), [0.5, 0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(_albedo_at_raw_uv(scene, 0.5, 0.25), [0.0, 0.0, 0.5], atol=1e-6)


# ------------------------------------------------------------------ MTL and glTF fields not used or refused


def test_mtl_specular_terms_are_warned_once_per_file(tmp_path):
    (tmp_path / "m.mtl").write_text("newmtl a\nKd 0.5 0.5 0.5\nKs 0.5 0.5 0.5\nNs 250\n"
                                    "newmtl b\nKd 0.2 0.2 0.2\nKs 0.1 0 0\nnewmtl c\nKd 0.1 0.1 0.1\nKs 0 0 0\nNs 10\n")
    (tmp_path / "m.obj").write_text("mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\n"
                                    "usemtl a\nf 1 2 3\nusemtl b\nf 1 3 4\nusemtl c\nf 1 2 4\n")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        scene = load_scene(tmp_path / "m.obj")
    notes = [str(w.message) for w in caught if issubclass(w.category, SceneWarning)]
    assert len(notes) == 1, notes
    assert "Ks/Ns" in notes[0] and "'a'" in notes[0] and "'b'" in notes[0] and "'c'" not in notes[0]
    assert str(tmp_path / "m.obj") in notes[0]
    assert {m.name for m in scene.materials} == {"a", "b", "c"}


def test_negative_mtl_emission_is_refused(tmp_path):
    (tmp_path / "m.mtl").write_text("newmtl lamp\nKd 0.5 0.5 0.5\nKe -5 -5 -5\n")
    (tmp_path / "m.obj").write_text("mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nusemtl lamp\nf 1 2 3\n")
    _raises(tmp_path / "m.obj", "material 'lamp'", "Ke must be non-negative", "[-5.0, -5.0, -5.0]")


@pytest.mark.parametrize("key, value, shown", [
    ("emissiveStrength", -5.0, "-5.0"), ("emissiveFactor", [1.0, -0.5, 0.0], "[1.0, -0.5, 0.0]")])
def test_negative_gltf_emission_is_refused(tmp_path, key, value, shown):
    path = write_test_glb(tmp_path / "scene.glb")

    def patch(h):
        lamp = next(m for m in h["materials"] if m.get("name") == "lamp")
        if key == "emissiveFactor":
            lamp["emissiveFactor"] = value
        else:
            lamp["extensions"]["KHR_materials_emissive_strength"]["emissiveStrength"] = value

    _patch_glb(path, patch)
    _raises(path, "material 'lamp'", f"{key} must be non-negative", shown)


def test_negative_manifest_emission_message_is_the_same_style(tmp_path):
    (tmp_path / "tri.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    (tmp_path / "s.toml").write_text('[[mesh]]\npath = "tri.obj"\nmaterial = { emission = [-5, 0, 0] }\n')
    _raises(tmp_path / "s.toml", "emission", "must be non-negative, got [-5.0, 0.0, 0.0]")


def test_manifest_materials_keep_their_names(tmp_path):
    (tmp_path / "tri.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    (tmp_path / "named.mtl").write_text("newmtl red\nKd 0.5 0 0\n")
    (tmp_path / "named.obj").write_text("mtllib named.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nusemtl red\nf 1 2 3\n")
    (tmp_path / "s.toml").write_text(
        '[[mesh]]\npath = "tri.obj"\nmaterial = { base_color = [0.5, 0.5, 0.5] }\n'
        '[[mesh]]\npath = "tri.obj"\ntranslation = [2, 0, 0]\nmaterial = { base_color = [0.1, 0.5, 0.5], name = "teal" }\n'
        '[[mesh]]\npath = "named.obj"\ntranslation = [4, 0, 0]\n[mesh.materials]\nred = { emission = [1, 1, 1] }\n'
        '[[mesh]]\npath = "tri.obj"\ntranslation = [6, 0, 0]\n'
    )
    scene = load_scene(tmp_path / "s.toml")
    names = [m.name for m in scene.materials]
    assert names == ["mesh[0] tri.obj", "teal", "red", "default"]
    summary = scene.summary()
    assert all(f"] {n}:" in summary for n in names)


# ------------------------------------------------------------------ coordinates


@pytest.mark.parametrize("unit_scale", [1e30, 1e12, 2e9])
def test_huge_coordinates_are_refused(tmp_path, unit_scale):
    (tmp_path / "tri.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    (tmp_path / "s.toml").write_text(f'unit_scale = {unit_scale!r}\n[[mesh]]\npath = "tri.obj"\n')
    _raises(tmp_path / "s.toml", "exceeds the limit of 1e+09 m")


def test_coordinates_at_the_limit_load(tmp_path):
    (tmp_path / "tri.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    (tmp_path / "s.toml").write_text(f'unit_scale = {MAX_COORDINATE!r}\n[[mesh]]\npath = "tri.obj"\n')
    assert load_scene(tmp_path / "s.toml").bounds[1].max() == pytest.approx(MAX_COORDINATE)


def test_a_scene_far_from_the_origin_for_its_size_is_refused(tmp_path):
    """A 1.7 m triangle 1e4 m out: float32's spacing there (1e-3 m) is coarser than the ray offset (1.7e-4 m)."""
    (tmp_path / "tri.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    (tmp_path / "far.toml").write_text('[[mesh]]\npath = "tri.obj"\ntranslation = [10000, 0, 0]\n')
    _raises(tmp_path / "far.toml", "lies 1e+04 m from the origin", "nearer the origin")
    # 100 m out the spacing is 7.6e-6 m: four of them fit in the offset
    (tmp_path / "near.toml").write_text('[[mesh]]\npath = "tri.obj"\ntranslation = [100, 0, 0]\n')
    assert load_scene(tmp_path / "near.toml").triangle_count == 1


def test_a_degenerate_extent_is_refused(tmp_path):
    (tmp_path / "tri.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    (tmp_path / "s.toml").write_text('unit_scale = 1e-5\n[[mesh]]\npath = "tri.obj"\n')
    _raises(tmp_path / "s.toml", "across, below the smallest extent of 0.001 m")


def test_the_limits_follow_from_float32():
    """The documented reasoning, as numbers: edges within 2 sqrt(3) MAX_COORDINATE survive the fourth power of the
    normalised cross product, and at MAX_COORDINATE the ray offset of a scene as large spans OFFSET_SPACINGS spacings."""
    longest = 2.0 * np.sqrt(3.0) * MAX_COORDINATE
    assert np.isfinite(np.float32(longest) ** 2 * np.float32(longest) ** 2)
    with np.errstate(over="ignore"):
        assert not np.isfinite(np.float32(3e9 * 2) ** 2 * np.float32(3e9 * 2) ** 2)
    assert OFFSET_SPACINGS * np.spacing(np.float32(MAX_COORDINATE)) <= RAY_OFFSET_FRACTION * MAX_COORDINATE


@pytest.mark.parametrize("bad", [None, 3, 2.5, ["scene.glb"], b"scene.glb"])
def test_non_path_arguments(bad):
    for fn in (load_scene, shprobe.scene.load_mesh, shprobe.scene.load_manifest):
        with pytest.raises(InvalidArgumentError, match="path"):
            fn(bad)


def test_truncated_exr_environment_is_one_clean_error(tmp_path, capfd):
    (tmp_path / "tri.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    write_exr(tmp_path / "full.exr", np.random.default_rng(0).random((64, 128, 3)).astype(np.float32))
    data = (tmp_path / "full.exr").read_bytes()
    (tmp_path / "sky.exr").write_bytes(data[: len(data) // 2])
    (tmp_path / "s.toml").write_text('[[mesh]]\npath = "tri.obj"\n[environment]\npath = "sky.exr"\n')
    capfd.readouterr()
    err = _raises(tmp_path / "s.toml", "environment.path", "sky.exr")
    assert isinstance(err, ShprobeError)
    printed = capfd.readouterr()
    assert printed.out == "" and printed.err == "", f"library output leaked: {printed}"


def test_gltf_text_with_external_buffer(tmp_path):
    glb = write_test_glb(tmp_path / "scene.glb")
    header, binary = _read_gltf_json(glb)
    (tmp_path / "scene.bin").write_bytes(binary)
    header["buffers"] = [{"uri": "scene.bin", "byteLength": len(binary)}]
    (tmp_path / "scene.gltf").write_text(json.dumps(header))
    scene = load_scene(tmp_path / "scene.gltf")
    np.testing.assert_allclose({m.name: m for m in scene.materials}["lamp"].emission, [40.0, 20.0, 10.0])
    assert scene.triangle_count == 36


def test_obj_mtl_round_trip(tmp_path):
    (tmp_path / "room.mtl").write_text(
        "newmtl red\nKd 0.7 0.1 0.05\nnewmtl lamp\nKd 0.5 0.5 0.5\nKe 10 8 6\n"
    )
    (tmp_path / "room.obj").write_text(
        "mtllib room.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nusemtl red\nf 1 2 3\nusemtl lamp\nf 1 3 4\n"
    )
    scene = load_scene(tmp_path / "room.obj")
    by_name = {m.name: m for m in scene.materials}
    np.testing.assert_allclose(by_name["red"].base_color, [0.7, 0.1, 0.05])
    np.testing.assert_allclose(by_name["red"].emission, [0, 0, 0])
    np.testing.assert_allclose(by_name["lamp"].emission, [10, 8, 6])
    assert len(scene.emitters) == 1
    tri = scene.emitters.triangles[0]
    np.testing.assert_allclose(scene.positions[scene.indices[tri]], [[0, 0, 0], [0, 1, 0], [0, 0, 1]])


def test_ply_vertex_colours(tmp_path):
    colours = np.array([[255, 0, 0, 255], [255, 0, 0, 255], [255, 0, 0, 255], [0, 0, 255, 255]], np.uint8)
    mesh = trimesh.Trimesh(vertices=[[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]],
                           faces=[[0, 1, 2], [0, 2, 3]], vertex_colors=colours, process=False)
    (tmp_path / "m.ply").write_bytes(mesh.export(file_type="ply"))
    scene = load_scene(tmp_path / "m.ply")
    assert len(scene.materials) == 2
    albedo = scene.triangle_albedo
    np.testing.assert_allclose(albedo[0], [1.0, 0.0, 0.0], atol=1e-6)  # all-red triangle
    np.testing.assert_allclose(albedo[1], [2 / 3, 0.0, 1 / 3], atol=1e-6)  # mean of red, red, blue (linear)


def test_manifest(tmp_path):
    (tmp_path / "tri.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    write_test_glb(tmp_path / "scene.glb")
    sky = np.full((8, 16, 3), 0.5, np.float32)
    write_exr(tmp_path / "sky.exr", sky)
    (tmp_path / "scene.toml").write_text(
        """
name = "test"
[default_material]
base_color = [0.2, 0.3, 0.4]
[[mesh]]
path = "tri.obj"
translation = [0, 0, 5]
scale = 2.0
up = "z"
[[mesh]]
path = "scene.glb"
rotation = [0, 90, 0]
[mesh.materials]
lamp = { emission = [5, 5, 5] }
[environment]
path = "sky.exr"
intensity = 2.0
rotation = 90
[sun]
direction = [0, 2, 0]
irradiance = [3, 3, 3]
angular_diameter = 1.0
"""
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SceneWarning)
        scene = shprobe.load_scene(tmp_path / "scene.toml")
    assert scene.name == "test"
    tri = [m.name for m in scene.materials].index("default")
    np.testing.assert_allclose(scene.materials[tri].base_color, [0.2, 0.3, 0.4])
    sel = scene.material_ids == tri
    # z-up file: (1, 0, 0) stays on x, (0, 1, 0) (forward) becomes -z; scale 2, then moved to z = 5
    np.testing.assert_allclose(scene.positions[scene.indices[sel][0]], [[0, 0, 5], [2, 0, 5], [0, 0, 3]], atol=1e-6)
    np.testing.assert_allclose({m.name: m for m in scene.materials}["lamp"].emission, [5, 5, 5])
    # rotation by 90 degrees about y takes the lamp at x = 3 to z = -3
    assert np.all(scene.emitters.corners.mean(axis=1)[:, 2] < 0.2)
    assert scene.environment.intensity == 2.0
    assert scene.environment.rotation == pytest.approx(np.pi / 2)
    np.testing.assert_allclose(scene.environment.radiance(np.array([[0, 1.0, 0]])), [[1.0, 1.0, 1.0]], rtol=1e-6)
    np.testing.assert_allclose(scene.sun.direction, [0, 1, 0])
    assert scene.sun.angular_diameter == pytest.approx(np.deg2rad(1.0))


# ------------------------------------------------------------------ bad input


def _raises(path, *fragments):
    with pytest.raises(SceneError) as info:
        load_scene(path)
    message = str(info.value)
    assert str(path) in message
    for f in fragments:
        assert f in message, message
    return info.value


def test_missing_file(tmp_path):
    _raises(tmp_path / "nope.glb", "no such file")


def test_unknown_extension(tmp_path):
    (tmp_path / "m.stl").write_text("solid x\nendsolid x\n")
    _raises(tmp_path / "m.stl", "unknown extension")


@pytest.mark.parametrize("name, content, fragment", [
    ("m.glb", b"this is a text file", "not a GLB"),
    ("m.ply", b"\x00\x01\x02 binary junk" * 8, "not a PLY"),
    ("m.obj", bytes(range(256)) * 4, "not an OBJ"),
    ("m.gltf", b"{ not json", "not a glTF"),
])
def test_not_what_the_extension_says(tmp_path, name, content, fragment):
    (tmp_path / name).write_bytes(content)
    _raises(tmp_path / name, fragment)


def test_truncated_glb(tmp_path):
    path = write_test_glb(tmp_path / "full.glb")
    data = path.read_bytes()
    (tmp_path / "cut.glb").write_bytes(data[: len(data) // 2])
    _raises(tmp_path / "cut.glb", "truncated GLB")


def test_empty_mesh(tmp_path):
    (tmp_path / "empty.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    _raises(tmp_path / "empty.obj", "no triangles")


@pytest.mark.parametrize("value", ["nan", "inf"])
def test_nonfinite_positions(tmp_path, value):
    (tmp_path / "bad.obj").write_text(f"v 0 0 0\nv {value} 0 0\nv 0 1 0\nf 1 2 3\n")
    _raises(tmp_path / "bad.obj", "NaN or infinite")


def test_indices_out_of_range(tmp_path):
    (tmp_path / "bad.ply").write_text(
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
        "element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n"
    )
    _raises(tmp_path / "bad.ply", "out of range")


def test_degenerate_triangles_dropped(tmp_path):
    (tmp_path / "d.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 2 0 0\nf 1 2 3\nf 1 2 4\nf 1 1 3\n")
    with pytest.warns(SceneWarning, match="dropped 2 degenerate"):
        scene = load_scene(tmp_path / "d.obj")
    assert scene.triangle_count == 1
    assert scene.metadata["degenerate_triangles_dropped"] == 2
    (tmp_path / "all.obj").write_text("v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n")
    with pytest.warns(SceneWarning):
        _raises(tmp_path / "all.obj", "no triangles")


@pytest.mark.parametrize("bad, fragment", [(np.nan, "NaN or infinite"), (np.inf, "NaN or infinite"), (-5.0, "negative")])
def test_bad_exr_through_manifest(tmp_path, bad, fragment):
    (tmp_path / "tri.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    sky = np.full((8, 16, 3), 0.5, np.float32)
    sky[3, 4, 1] = bad
    write_exr(tmp_path / "sky.exr", sky)
    (tmp_path / "s.toml").write_text('[[mesh]]\npath = "tri.obj"\n[environment]\npath = "sky.exr"\n')
    err = _raises(tmp_path / "s.toml", "environment.path", "sky.exr", fragment)
    assert isinstance(err, ShprobeError)


@pytest.mark.parametrize("text, fragment", [
    ('[[mesh]]\npath = "tri.obj"\ncolour = 3\n', "mesh[0].colour"),
    ('wrong = 1\n[[mesh]]\npath = "tri.obj"\n', "wrong"),
    ('[[mesh]]\npath = "tri.obj"\n[sun]\ndirection = [0, 1, 0]\nirradiance = [1, 1, 1]\nsize = 2\n', "sun.size"),
    ('[[mesh]]\npath = "tri.obj"\nscale = "big"\n', "mesh[0].scale"),
    ('[[mesh]]\npath = "tri.obj"\ntranslation = [1, 2]\n', "mesh[0].translation"),
    ('[[mesh]]\npath = 5\n', "mesh[0].path"),
    ('[[mesh]]\npath = "tri.obj"\n[environment]\ncolor = [1, 1, 1]\nintensity = "x"\n', "environment.intensity"),
    ('[[mesh]]\npath = "tri.obj"\n[mesh.materials]\nfoo = { albedo = 1 }\n', "mesh[0].materials.foo.albedo"),
    ('[default_material]\nbase_color = [2, 0, 0]\n[[mesh]]\npath = "tri.obj"\n', "default_material.base_color"),
    ('[[mesh]]\npath = "tri.obj"\nup = "x"\n', "mesh[0].up"),
    ('mesh = [', "not a valid TOML"),
])
def test_manifest_errors_name_the_key(tmp_path, text, fragment):
    (tmp_path / "tri.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    (tmp_path / "s.toml").write_text(text)
    _raises(tmp_path / "s.toml", fragment)


def test_manifest_missing_mesh_file(tmp_path):
    (tmp_path / "s.toml").write_text('[[mesh]]\npath = "gone.obj"\n')
    with pytest.raises(SceneError, match="gone.obj: no such file"):
        load_scene(tmp_path / "s.toml")


def test_cli_bad_input_is_one_line(tmp_path, capsys):
    from shprobe.cli import main

    (tmp_path / "m.glb").write_bytes(b"garbage")
    assert main(["scene", "info", str(tmp_path / "m.glb")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "m.glb" in err and "not a GLB" in err and "Traceback" not in err


def test_procedural_sky_with_a_sun_section_has_one_sun(tmp_path):
    """A [sun] beside the procedural sky is the scene's sun: the sky's own disc is left out, not added to it."""
    from shprobe.envmap import procedural_sky
    from shprobe.scene import load_scene

    (tmp_path / "quad.obj").write_text("v 0 0 0\nv 1 0 0\nv 1 0 1\nv 0 0 1\nf 1 3 2\nf 1 4 3\n")
    both = tmp_path / "both.toml"
    both.write_text('[[mesh]]\npath = "quad.obj"\n[environment]\nprocedural = true\n'
                    '[sun]\ndirection = [0.3, 1.0, 0.2]\nirradiance = [5, 5, 5]\n')
    sky_only = tmp_path / "sky.toml"
    sky_only.write_text('[[mesh]]\npath = "quad.obj"\n[environment]\nprocedural = true\n')
    with_sun, alone = load_scene(both), load_scene(sky_only)
    assert with_sun.sun is not None and alone.sun is None
    np.testing.assert_array_equal(with_sun.environment.image, procedural_sky(sun_irradiance=(0.0, 0.0, 0.0)))
    np.testing.assert_array_equal(alone.environment.image, procedural_sky())
    assert alone.environment.image.max() > 10.0 * with_sun.environment.image.max()  # the disc is that bright


def test_a_warning_names_at_most_three_materials(tmp_path):
    """Many materials with an unused term make one short warning, not a list of them all."""
    lines = ["v 0 0 0", "v 1 0 0", "v 0 1 0"]
    mtl = []
    for k in range(6):
        mtl += [f"newmtl m{k}", "Kd 0.5 0.5 0.5", "Ks 0.5 0.5 0.5", "Ns 20"]
        lines += [f"usemtl m{k}", "f 1 2 3"]
    (tmp_path / "a.mtl").write_text("\n".join(mtl) + "\n")
    (tmp_path / "a.obj").write_text("mtllib a.mtl\n" + "\n".join(lines) + "\n")
    from shprobe.scene import SceneWarning, load_scene

    with pytest.warns(SceneWarning) as record:
        load_scene(tmp_path / "a.obj")
    text = [str(w.message) for w in record if "Ks/Ns" in str(w.message)]
    assert len(text) == 1 and "6 materials ('" in text[0] and "' and 3 more)" in text[0]


def test_loader_names_are_the_scene_package_modules_own():
    from shprobe import scene
    from shprobe.scene import formats, loaders, manifest, parts

    assert scene.load_scene is loaders.load_scene
    assert scene.load_manifest is manifest.load_manifest and scene.Z_UP_TO_Y_UP is manifest.Z_UP_TO_Y_UP
    assert scene.load_mesh is formats.load_mesh and scene.MESH_EXTENSIONS == formats.MESH_EXTENSIONS
    assert scene.scene_from_parts is parts.scene_from_parts and scene.MeshPart is parts.MeshPart
    assert scene.SceneWarning is parts.SceneWarning
    assert all(hasattr(scene, name) for name in scene.__all__)


def test_old_loaders_module_is_a_deprecated_alias():
    import importlib
    import warnings

    from shprobe import loaders as old, scene

    assert "load_scene" in old.__all__ and "Z_UP_TO_Y_UP" in old.__all__
    for name in [*old.__all__, "Scene", "Material"]:
        with pytest.warns(DeprecationWarning, match=f"shprobe.loaders.{name} is deprecated"):
            assert getattr(old, name) is getattr(scene, name)
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)
        importlib.reload(old)  # (re)importing it warns nothing; using a name does
    with pytest.raises(AttributeError):
        old.no_such_name
