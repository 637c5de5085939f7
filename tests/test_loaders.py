"""Scene files: glTF/GLB, OBJ+MTL, PLY and TOML manifests round trip; every class of bad input is one clear error."""

from __future__ import annotations

import json
import struct
import warnings

import numpy as np
import pytest
import trimesh
from trimesh.visual import TextureVisuals
from trimesh.visual.material import PBRMaterial

import shprobe
from shprobe.errors import SceneError, ShprobeError
from shprobe.imageio import write_exr
from shprobe.loaders import SceneWarning, _pack_glb, _read_gltf_json, load_scene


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


def test_glb_base_color_texture_is_averaged(tmp_path):
    Image = pytest.importorskip("PIL.Image", reason="trimesh decodes glTF textures with Pillow")
    texels = np.zeros((4, 4, 3), np.uint8)
    texels[:, :2] = 255  # half white, half black: linear mean 0.5
    textured = PBRMaterial(name="checker", baseColorFactor=[1.0, 0.5, 1.0, 1.0], metallicFactor=0.0,
                           baseColorTexture=Image.fromarray(texels))
    plane = trimesh.Trimesh(vertices=[[-1, 0, -1], [1, 0, -1], [1, 0, 1], [-1, 0, 1]],
                            faces=[[0, 2, 1], [0, 3, 2]], process=False)
    plane.visual = TextureVisuals(uv=[[0, 0], [1, 0], [1, 1], [0, 1]], material=textured)
    path = tmp_path / "plane.glb"
    path.write_bytes(trimesh.Scene(plane).export(file_type="glb"))
    with pytest.warns(SceneWarning, match="baseColorTexture reduced to its mean"):
        scene = load_scene(path)
    # trimesh's glTF writer stores the factor through 8 bits (0.5 -> 128/255)
    np.testing.assert_allclose(scene.materials[0].base_color, [0.5, 0.25, 0.5], atol=0.5 / 255)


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
