"""The scene model, the built-in scenes, the Warp upload and ``shprobe scene info``."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

import shprobe
from shprobe._arrays import resolve_device
from shprobe.errors import InvalidArgumentError, ShprobeError
from shprobe.kernels import scene as ks
from shprobe.scene import EnvironmentLight, Material, Scene, Sun


@wp.kernel
def _first_hit(
    scene: ks.SceneData,
    origins: wp.array(dtype=wp.vec3),
    dirs: wp.array(dtype=wp.vec3),
    face: wp.array(dtype=int),
    front: wp.array(dtype=float),
    albedo: wp.array(dtype=wp.vec3),
    emission: wp.array(dtype=wp.vec3),
):
    t = wp.tid()
    q = wp.mesh_query_ray(scene.mesh, origins[t], dirs[t], 1.0e6)
    if q.result:
        face[t] = q.face
        front[t] = wp.dot(ks.triangle_normal(scene, q.face), dirs[t])
        albedo[t] = ks.surface_albedo(scene, q.face)
        emission[t] = ks.surface_emission(scene, q.face)
    else:
        face[t] = -1


def cast(scene: Scene, origins, dirs, device="cpu", **upload):
    ws = scene.to_warp(device, **upload)
    dev = resolve_device(device)
    n = len(dirs)
    outs = [wp.zeros(n, dtype=int, device=dev), wp.zeros(n, dtype=float, device=dev),
            wp.zeros(n, dtype=wp.vec3, device=dev), wp.zeros(n, dtype=wp.vec3, device=dev)]
    wp.launch(_first_hit, dim=n, inputs=[ws.data, wp.array(np.broadcast_to(origins, (n, 3)).astype(np.float32),
              dtype=wp.vec3, device=dev), wp.array(dirs.astype(np.float32), dtype=wp.vec3, device=dev)],
              outputs=outs, device=dev)
    return [o.numpy() for o in outs]


def sphere_dirs(n, seed=0):
    d = np.random.default_rng(seed).normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


@pytest.mark.parametrize("name", shprobe.scenes.names())
def test_builtin_loads_and_uploads(name, device):
    kwargs = {"box_count": 500} if name == "box_field" else {}
    scene = shprobe.scenes.load(name, **kwargs)
    assert scene.name == name
    assert scene.triangle_count == len(scene.material_ids) > 0
    assert all(isinstance(m, Material) for m in scene.materials)
    assert scene.metadata["degenerate_triangles_dropped"] == 0
    lo, hi = scene.bounds
    assert np.all(hi > lo - 1e-9)
    ws = scene.to_warp(device)
    assert ws.mesh.id == ws.data.mesh
    assert ws.data.triangle_count == scene.triangle_count
    assert ws.data.emitter_count == len(scene.emitters)
    assert ws.data.env_present == (scene.environment is not None)
    assert ws.data.sun_present == (scene.sun is not None)


def test_box_field_is_about_240k_triangles():
    scene = shprobe.scenes.load("box_field")
    assert scene.triangle_count == 20_000 * 12 + 2
    again = shprobe.scenes.load("box_field")
    assert again.fingerprint() == scene.fingerprint()  # the seed fixes it
    assert shprobe.scenes.load("box_field", seed=8).fingerprint() != scene.fingerprint()


@pytest.mark.parametrize("name, inside", [
    ("cornell_box", [0.278, 0.274, 0.05]),
    ("furnace", [0.1, -0.2, 0.3]),
    ("two_rooms", [1.0, 1.2, 1.0]),
    ("two_rooms", [7.0, 1.2, 3.0]),
])
def test_closed_scenes_are_closed_with_front_faces_inside(name, inside, device):
    """Every ray from inside hits something (the Cornell box: unless it leaves through the open front), and
    from the front side (normals face the viewer)."""
    scene = shprobe.scenes.load(name)
    dirs = sphere_dirs(4000)
    face, front, _, _ = cast(scene, np.asarray(inside), dirs, device)
    if name == "cornell_box":  # open at its front, z = 0, where the camera looks in
        exits = dirs[:, 2] < 0
        x = inside[0] + dirs[:, 0] * (0 - inside[2]) / np.where(exits, dirs[:, 2], -1)
        y = inside[1] + dirs[:, 1] * (0 - inside[2]) / np.where(exits, dirs[:, 2], -1)
        through_front = exits & (x > 0.0) & (x < 0.5528) & (y > 0.0) & (y < 0.5488)
        # the front opening's edge is 552.8 mm at the floor, 556 mm at the ceiling: allow either outcome within 4 mm
        edge = exits & ((np.abs(x) < 4e-3) | (np.abs(x - 0.5528) < 4e-3) | (np.abs(y) < 4e-3) | (np.abs(y - 0.5488) < 4e-3))
        assert np.array_equal((face < 0)[~edge], through_front[~edge])
        through_front |= edge & (face < 0)
        face, front = face[~through_front], front[~through_front]
    assert np.all(face >= 0)
    # the light panel of two_rooms hangs in the room: its back side faces the ceiling above it
    emitter_hit = np.isin(face, scene.emitters.triangles)
    assert np.all(front[~emitter_hit] < 0)


def test_cornell_box_measurements():
    scene = shprobe.scenes.load("cornell_box")
    lo, hi = scene.bounds
    np.testing.assert_allclose(lo, [0, 0, 0], atol=1e-7)
    np.testing.assert_allclose(hi, [0.556, 0.5488, 0.5592], rtol=1e-6)
    em = scene.emitters
    np.testing.assert_allclose(em.area.sum(), 0.130 * 0.105, rtol=1e-5)
    np.testing.assert_allclose(em.radiance[0], [18.387, 13.9873, 6.75357])
    np.testing.assert_allclose(em.normals, np.tile([0, -1.0, 0], (len(em), 1)), atol=1e-6)  # the light faces down
    by_name = {m.name: m for m in scene.materials}
    np.testing.assert_allclose(by_name["red"].base_color, [0.570068, 0.0430135, 0.0443706])
    # looking from the camera side towards +x (left in the camera's view) sees the red wall, -x the green
    _, _, albedo, _ = cast(scene, np.array([0.278, 0.45, 0.28]), np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0]]))
    np.testing.assert_allclose(albedo[0], by_name["red"].base_color, rtol=1e-6)
    np.testing.assert_allclose(albedo[1], by_name["green"].base_color, rtol=1e-6)
    _, _, _, emission = cast(scene, np.array([0.278, 0.45, 0.28]), np.array([[0, 1.0, 0]]))
    np.testing.assert_allclose(emission[0], [18.387, 13.9873, 6.75357], rtol=1e-6)  # straight up: the light


def test_two_rooms_light_only_in_first_room():
    scene = shprobe.scenes.load("two_rooms")
    (a_lo, a_hi), (b_lo, b_hi) = np.asarray(scene.metadata["room_a"]), np.asarray(scene.metadata["room_b"])
    c = scene.emitters.corners.reshape(-1, 3)
    assert len(scene.emitters) > 0 and np.all((c >= a_lo) & (c <= a_hi))
    wall_lo, wall_hi = np.asarray(scene.metadata["wall"])
    np.testing.assert_allclose(wall_hi[0] - wall_lo[0], 0.1)
    # from the dark room, the light is visible only through the doorway: a ray straight at it hits the wall
    light_centre = c.mean(axis=0)
    origin = np.array([6.0, light_centre[1] - 0.3, light_centre[2]])
    d = light_centre - origin
    face, _, _, emission = cast(scene, origin, (d / np.linalg.norm(d))[None])
    assert face[0] >= 0 and np.all(emission[0] == 0)
    # and through the doorway (low, centred) rays reach room A's floor
    face, _, _, _ = cast(scene, np.array([6.0, 0.9, 2.0]), np.array([[-1.0, 0.0, 0.0]]))
    assert face[0] >= 0
    np.testing.assert_allclose(scene.positions[scene.indices[face[0]]][:, 0], a_lo[0], atol=1e-6)  # room A's far wall


def test_furnace_parameters():
    scene = shprobe.scenes.load("furnace", albedo=(0.3, 0.5, 0.7), emission=2.0)
    np.testing.assert_allclose(scene.metadata["albedo"], [0.3, 0.5, 0.7])
    np.testing.assert_allclose(scene.metadata["emission"], [2.0, 2.0, 2.0])
    np.testing.assert_allclose(scene.metadata["radiance"], 2.0 / (1 - np.array([0.3, 0.5, 0.7])))
    assert len(scene.emitters) == scene.triangle_count
    with pytest.raises(InvalidArgumentError, match="albedo"):
        shprobe.scenes.load("furnace", albedo=1.0)


def test_courtyard_sky(hdri_path):
    path = hdri_path("courtyard")
    scene = shprobe.scenes.load("courtyard")
    assert scene.metadata["sky"] == "hdri courtyard.exr"
    assert scene.environment.name == str(path)
    assert scene.sun is not None and scene.sun.direction[1] > 0
    fallback = shprobe.scenes.load("courtyard", hdri=None)
    assert fallback.metadata["sky"] == "procedural" and fallback.sun is not None
    # the procedural sky's disc is the Sun, not also in the image
    d = np.asarray(fallback.sun.direction)[None]
    assert fallback.environment.radiance(d).max() < 5.0


def test_scene_validation():
    pos = np.eye(3, dtype=np.float32)
    with pytest.raises(InvalidArgumentError, match="at least one triangle"):
        Scene(pos, np.zeros((0, 3), int), np.zeros(0, int), [Material()])
    with pytest.raises(InvalidArgumentError, match="indices"):
        Scene(pos, [[0, 1, 3]], [0], [Material()])
    with pytest.raises(InvalidArgumentError, match="material_ids"):
        Scene(pos, [[0, 1, 2]], [1], [Material()])
    with pytest.raises(InvalidArgumentError, match="positions"):
        Scene(np.full((3, 3), np.nan), [[0, 1, 2]], [0], [Material()])
    with pytest.raises(InvalidArgumentError, match="base_color"):
        Material(base_color=(1.5, 0, 0))
    with pytest.raises(InvalidArgumentError, match="image"):
        EnvironmentLight(-np.ones((2, 4, 3), np.float32))
    with pytest.raises(InvalidArgumentError, match="direction"):
        Sun((0, 0, 0), (1, 1, 1))
    scene = Scene(pos, [[0, 1, 2]], [0], [Material()])
    with pytest.raises(InvalidArgumentError, match="bvh_constructor"):
        scene.to_warp("cpu", bvh_constructor="octree")
    with pytest.raises(InvalidArgumentError, match="emissive"):
        scene.emitters.sample(np.zeros((1, 3)))


@pytest.mark.parametrize("constructor", ["sah", "median", "lbvh"])
def test_bvh_choices_give_the_same_hits(constructor, device):
    scene = shprobe.scenes.load("cornell_box")
    dirs = sphere_dirs(2000, seed=3)
    ref, _, _, _ = cast(scene, np.array([0.3, 0.3, 0.3]), dirs, device)
    got, _, _, _ = cast(scene, np.array([0.3, 0.3, 0.3]), dirs, device, bvh_constructor=constructor, leaf_size=2)
    # rays through shared edges may report either neighbour; those are a handful at most
    assert np.mean(got == ref) > 0.995


def test_fingerprint_is_stable_and_sensitive():
    a = shprobe.scenes.load("cornell_box")
    b = shprobe.scenes.load("cornell_box")
    assert a.fingerprint() == b.fingerprint() and len(a.fingerprint()) == 64
    assert shprobe.scenes.load("cornell_box", light_scale=2.0).fingerprint() != a.fingerprint()
    with_sky = Scene(a.positions, a.indices, a.material_ids, a.materials,
                     environment=shprobe.scenes.skies.constant_sky((1, 1, 1)))
    assert with_sky.fingerprint() != a.fingerprint()
    turned = Scene(a.positions, a.indices, a.material_ids, a.materials,
                   environment=EnvironmentLight(with_sky.environment.image, rotation=0.1))
    assert turned.fingerprint() != with_sky.fingerprint()


def test_emissive_power_is_two_sided_lambertian():
    scene = shprobe.scenes.load("cornell_box")
    em = scene.emitters
    np.testing.assert_allclose(em.power.sum(axis=0), 2 * np.pi * 0.130 * 0.105 * np.array([18.387, 13.9873, 6.75357]),
                               rtol=1e-5)


def test_resolve_name_or_path(tmp_path):
    assert shprobe.scenes.resolve("furnace").name == "furnace"
    (tmp_path / "tri.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    assert shprobe.scenes.resolve(str(tmp_path / "tri.obj")).triangle_count == 1
    with pytest.raises(ShprobeError, match="no such file"):
        shprobe.scenes.resolve("no_such_scene")
    with pytest.raises(InvalidArgumentError):
        shprobe.scenes.load("no_such_scene")


def test_cli_scene_info_builtin(capsys):
    from shprobe.cli import main

    assert main(["scene", "info", "cornell_box"]) == 0
    out = capsys.readouterr().out
    assert "triangles: 38" in out
    assert "materials: 4" in out
    assert "emitters: 2 triangles" in out and "power" in out
    assert "environment: none" in out and "sun: none" in out
    assert "bounds: min [0.0, 0.0, 0.0] max [0.556, 0.5488, 0.5592]" in out


def test_cli_scene_info_glb(tmp_path, capsys):
    from test_loaders import write_test_glb

    from shprobe.cli import main

    path = write_test_glb(tmp_path / "s.glb")
    assert main(["scene", "info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "triangles: 36" in out
    assert "lamp" in out and "emission [40.0, 20.0, 10.0]" in out
    assert "emitters: 24 triangles" in out


def test_cli_scene_list(capsys):
    from shprobe.cli import main

    assert main(["scene", "list"]) == 0
    assert capsys.readouterr().out.split() == shprobe.scenes.names()


# -- textures ------------------------------------------------------------------------------

from _textured import QUAD, QUAD_FACES, bilinear_repeat_reference  # noqa: E402

from shprobe.scene import Texture  # noqa: E402


@wp.kernel
def _albedo_at(scene: ks.SceneData, tri: wp.array(dtype=int), bary: wp.array(dtype=wp.vec2),
               out: wp.array(dtype=wp.vec3)):
    t = wp.tid()
    out[t] = ks.surface_albedo_at(scene, tri[t], bary[t][0], bary[t][1])


@wp.kernel
def _albedo_at_hit(scene: ks.SceneData, origins: wp.array(dtype=wp.vec3), dirs: wp.array(dtype=wp.vec3),
                   out: wp.array(dtype=wp.vec3)):
    t = wp.tid()
    q = wp.mesh_query_ray(scene.mesh, origins[t], dirs[t], 1.0e6)
    if q.result:
        out[t] = ks.surface_albedo_at(scene, q.face, q.u, q.v)


def _textured_scene(rng) -> Scene:
    """Three triangles: two textures of odd sizes on two materials (one metallic), and an untextured one."""
    pos = rng.uniform(-1, 1, size=(9, 3))
    tex_a = Texture(rng.uniform(0, 1, size=(5, 7, 3)).astype(np.float32), name="a")
    tex_b = Texture(rng.uniform(0, 1, size=(3, 4, 3)).astype(np.float32), name="b")
    mats = [Material(base_color=(0.9, 0.5, 0.7), texture=tex_a, name="a"),
            Material(base_color=(0.3, 0.6, 0.2), name="plain"),
            Material(base_color=(1.0, 0.8, 0.6), metallic=0.25, texture=tex_b, name="b")]
    uvs = rng.uniform(-3.0, 4.0, size=(3, 3, 2))  # outside [0, 1]: the lookup repeats
    return Scene(pos, np.arange(9).reshape(3, 3), [0, 1, 2], mats, uvs=uvs)


def _reference_albedo(scene, tri, b_corner):
    """float64: factor x (1 - metallic) x bilinear texel at the uv interpolated with corner weights ``b_corner [3]``."""
    m = scene.materials[scene.material_ids[tri]]
    if m.texture is None:
        return np.asarray(m.base_color) * (1 - m.metallic)
    uv = b_corner @ scene.uvs[tri].astype(np.float64)
    return np.asarray(m.base_color) * (1 - m.metallic) * bilinear_repeat_reference(m.texture.image, uv[0], uv[1])


def test_texture_sample_matches_the_written_out_lookup(rng):
    tex = Texture(rng.uniform(0, 1, size=(5, 7, 3)).astype(np.float32))
    uv = rng.uniform(-2.0, 3.0, size=(500, 2))
    expected = np.array([bilinear_repeat_reference(tex.image, u, v) for u, v in uv])
    np.testing.assert_allclose(tex.sample(uv), expected, rtol=1e-12, atol=1e-12)
    # texel centres give the texel; (0, 0) is the top-left corner of the image
    j, i = np.mgrid[0:5, 0:7]
    centres = np.stack([(i.ravel() + 0.5) / 7, (j.ravel() + 0.5) / 5], axis=1)
    np.testing.assert_allclose(tex.sample(centres), tex.image.reshape(-1, 3), atol=1e-7)
    # REPEAT: whole periods change nothing, and the seam u = 0 blends the first and last columns
    np.testing.assert_allclose(tex.sample(uv + [3.0, -2.0]), tex.sample(uv), atol=1e-9)
    np.testing.assert_allclose(tex.sample([[0.0, 0.1]]), 0.5 * (tex.image[0, 0] + tex.image[0, 6])[None], atol=1e-7)


def test_warp_albedo_lookup_matches_float64(rng, device):
    scene = _textured_scene(rng)
    n = 600
    tri = rng.integers(0, 3, size=n)
    b = rng.dirichlet([1, 1, 1], size=n)  # corner weights (w0, w1, w2)
    dev = resolve_device(device)
    ws = scene.to_warp(device)
    out = wp.zeros(n, dtype=wp.vec3, device=dev)
    # Warp's barycentrics (u, v) weight corners 0 and 1
    wp.launch(_albedo_at, dim=n, inputs=[ws.data, wp.array(tri, dtype=int, device=dev),
              wp.array(b[:, :2].astype(np.float32), dtype=wp.vec2, device=dev)], outputs=[out], device=dev)
    expected = np.array([_reference_albedo(scene, t, w) for t, w in zip(tri, b)])
    # float32 uvs up to |4| times 7 texels carry ~2e-6 of a texel; texels and factors are at most 1
    np.testing.assert_allclose(out.numpy(), expected, atol=1e-5)
    # the host-side lookup (Embree's barycentrics weight corners 1 and 2) agrees
    np.testing.assert_allclose(scene.albedo_at(tri, b[:, 1:]), expected, atol=1e-12)
    # untextured triangles give the material's albedo exactly; the mean albedo averages the texture
    plain = tri == 1
    assert np.array_equal(out.numpy()[plain], np.tile(np.float32([0.3, 0.6, 0.2]), (plain.sum(), 1)))
    np.testing.assert_allclose(scene.triangle_albedo[0], np.array([0.9, 0.5, 0.7]) * scene.materials[0].texture.image
                               .astype(np.float64).mean(axis=(0, 1)))


def test_warp_hit_barycentrics_select_the_right_uv(rng, device):
    """Rays down onto a textured quad: the albedo at each hit is the texture at the point's uv."""
    texels = rng.uniform(0, 1, size=(6, 6, 3)).astype(np.float32)
    uvs = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], np.float64)[QUAD_FACES]  # u along +x, v along +z
    scene = Scene(QUAD, QUAD_FACES, [0, 0], [Material(base_color=(1, 1, 1), texture=Texture(texels))], uvs=uvs)
    xz = rng.uniform(-0.98, 0.98, size=(300, 2))
    origins = np.stack([xz[:, 0], np.full(300, 1.0), xz[:, 1]], axis=1)
    dev = resolve_device(device)
    ws = scene.to_warp(device)
    out = wp.zeros(300, dtype=wp.vec3, device=dev)
    wp.launch(_albedo_at_hit, dim=300, inputs=[ws.data, wp.array(origins.astype(np.float32), dtype=wp.vec3, device=dev),
              wp.array(np.tile([[0.0, -1.0, 0.0]], (300, 1)).astype(np.float32), dtype=wp.vec3, device=dev)],
              outputs=[out], device=dev)
    expected = np.array([bilinear_repeat_reference(texels, (x + 1) / 2, (z + 1) / 2) for x, z in xz])
    np.testing.assert_allclose(out.numpy(), expected, atol=1e-5)


def test_untextured_upload_has_dummy_texture_arrays():
    ws = shprobe.scenes.load("cornell_box").to_warp("cpu")
    assert np.all(ws.material_texture.numpy() == -1)
    assert ws.texels.shape == (1,) and ws.uvs.shape == (1,)
    np.testing.assert_array_equal(ws.albedo.numpy(), ws.albedo_factor.numpy())


def test_texture_validation_and_fingerprint(rng):
    with pytest.raises(InvalidArgumentError, match="image"):
        Texture(np.full((2, 2, 3), 1.5, np.float32))
    with pytest.raises(InvalidArgumentError, match="image"):
        Texture(np.zeros((2, 2), np.float32))
    with pytest.raises(InvalidArgumentError, match="texture"):
        Material(texture=np.zeros((2, 2, 3)))
    tex = Texture(rng.uniform(0, 1, size=(2, 2, 3)).astype(np.float32))
    with pytest.raises(InvalidArgumentError, match="uvs"):
        Scene(QUAD, QUAD_FACES, [0, 0], [Material(texture=tex, name="t")])
    with pytest.raises(InvalidArgumentError, match="uvs"):
        Scene(QUAD, QUAD_FACES, [0, 0], [Material(texture=tex)], uvs=np.zeros((1, 3, 2)))
    uvs = rng.uniform(0, 1, size=(2, 3, 2))
    a = Scene(QUAD, QUAD_FACES, [0, 0], [Material(texture=tex)], uvs=uvs)
    plain = Scene(QUAD, QUAD_FACES, [0, 0], [Material()])
    assert a.fingerprint() != plain.fingerprint()
    assert a.fingerprint() != Scene(QUAD, QUAD_FACES, [0, 0], [Material(texture=tex)], uvs=uvs[:, ::-1]).fingerprint()
    other = Texture(np.clip(tex.image + 0.1, 0, 1))
    assert a.fingerprint() != Scene(QUAD, QUAD_FACES, [0, 0], [Material(texture=other)], uvs=uvs).fingerprint()
    # uvs on an untextured scene change nothing
    assert Scene(QUAD, QUAD_FACES, [0, 0], [Material()], uvs=uvs).fingerprint() == plain.fingerprint()
    assert a.textures == [tex] and plain.textures == []
    assert "texture (image) 2x2" in a.summary()


# -- what lights a scene -------------------------------------------------------------------


@pytest.mark.parametrize("name, expected", [
    ("cornell_box", "2 emissive triangles"),
    ("two_rooms", "2 emissive triangles"),
    ("furnace", "12 emissive triangles"),
    ("courtyard", "environment '*', sun"),
    ("box_field", "environment 'procedural sky (sun separate)', sun"),
    ("atrium", "environment '*', sun"),
])
def test_light_sources_of_builtin_scenes(name, expected):
    import fnmatch

    scene = shprobe.scenes.load(name, **({"box_count": 50} if name == "box_field" else {}))
    assert fnmatch.fnmatchcase(scene.light_sources(), expected), scene.light_sources()
    assert "/" not in scene.light_sources()  # an HDRI is named by its file, not its path
    assert not scene.is_dark


def test_a_mesh_without_lights_is_dark(tmp_path):
    (tmp_path / "tri.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    scene = shprobe.load_scene(tmp_path / "tri.obj")
    assert scene.is_dark and scene.light_sources() == "none"
    pos, idx, mids = scene.positions, scene.indices, scene.material_ids
    black_sky = EnvironmentLight(np.zeros((4, 8, 3), np.float32), name="black")
    dim_sky = EnvironmentLight(np.ones((4, 8, 3), np.float32), intensity=0.0)
    zero_sun = Sun((0, 1, 0), (0, 0, 0))
    dark = Scene(pos, idx, mids, [Material(emission=(0, 0, 0))], environment=black_sky, sun=zero_sun)
    assert dark.is_dark and dark.light_sources() == "environment 'black' (black), sun (zero irradiance)"
    assert Scene(pos, idx, mids, scene.materials, environment=dim_sky).is_dark
    # any one positive light makes it lit
    assert not Scene(pos, idx, mids, [Material(emission=(0, 0, 0.1))]).is_dark
    assert not Scene(pos, idx, mids, scene.materials, sun=Sun((0, 1, 0), (0, 0.5, 0))).is_dark
    sky = EnvironmentLight(np.zeros((4, 8, 3), np.float32) + np.float32([0, 0, 1e-3]))
    lit = Scene(pos, idx, mids, scene.materials, environment=sky)
    assert not lit.is_dark and lit.light_sources() == "environment"


def test_environment_too_bright_for_float32_is_refused():
    from shprobe.imageio import MAX_TEXEL
    from shprobe.scene import EnvironmentLight

    img = np.full((4, 8, 3), 1.0e20, np.float32)
    EnvironmentLight(img, intensity=MAX_TEXEL / 2e20)
    with pytest.raises(InvalidArgumentError, match="float32"):
        EnvironmentLight(img, intensity=MAX_TEXEL / 1e19)


def test_sun_too_bright_for_float32_is_refused():
    from shprobe.scene import Sun

    Sun((0.0, 1.0, 0.0), (1.0e3, 1.0e3, 1.0e3))
    with pytest.raises(InvalidArgumentError, match="float32"):
        Sun((0.0, 1.0, 0.0), (1.0e38, 5.0, 5.0))
    with pytest.raises(InvalidArgumentError, match="degrees"):
        Sun((0.0, 1.0, 0.0), (1.0, 1.0, 1.0), angular_diameter=np.deg2rad(200.0))


def test_scene_names_stay_importable_from_shprobe_scene():
    from shprobe import scene
    from shprobe.scene import lights as scene_lights, materials

    assert scene.Material is materials.Material and scene.Texture is materials.Texture
    assert scene.EnvironmentLight is scene_lights.EnvironmentLight and scene.Sun is scene_lights.Sun
    assert scene.EmissiveTriangles is scene_lights.EmissiveTriangles
    assert scene.orthonormal_frame is scene_lights.orthonormal_frame
    assert all(hasattr(scene, name) for name in scene.__all__)
