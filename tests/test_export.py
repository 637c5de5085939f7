"""shprobe.export against each target's own formula: every file is parsed as the engine reads it, the
engine's shader (transcribed in tests/test_convert.py, or below for APV and RTXGI, with its source) is
evaluated on it, and the irradiance agrees with shprobe's to 1e-5 relative over 1000 normals; the
reference is computed on the volume's own axes (``grid.directions_to_local``), independently of the
exporter's rotation to world. Plus the imports, the adaptive resampling, and the CLI."""

from __future__ import annotations

import json
import math

import numpy as np
import OpenEXR
import pytest
from scipy.spatial import ConvexHull

from shprobe import BlendOptions, cli, query
from shprobe import conventions as cv
from shprobe import sh
from shprobe.adaptive import AdaptiveGrid
from shprobe.errors import InvalidArgumentError, ShprobeFileError, VolumeFormatError
from shprobe.export import ExportOptions, export, import_texture3d, import_threejs
from shprobe.grid import ProbeGrid

from _query_volumes import random_visibility_maps, synthetic_volume
from test_convert import (NORMALS, assert_irradiance, babylon_ibl_irradiance, filament_irradiance_sh,
                          godot_lightmap_capture, random_coefficients, sh_eval_linear_l1, sh_eval_linear_l2,
                          threejs_irradiance, unity_shade_sh9)

#: A tilted grid, so that the exporters' turn to world axes is tested too.
ROTATION = cv.rotation_y(0.6) @ np.array([[1.0, 0.0, 0.0], [0.0, math.cos(0.3), -math.sin(0.3)],
                                          [0.0, math.sin(0.3), math.cos(0.3)]])
UNITY_FROM_SHPROBE = np.diag([-1.0, 1.0, 1.0])
#: Probes whose irradiance each per-probe test checks (of 60).
CHECKED = (0, 17, 59)


def make_volume(rng, *, order: int = 2, rotation=ROTATION, grid=None, maps: bool = True):
    if grid is None:
        grid = ProbeGrid(origin=(0.1, 0.2, -0.3), spacing=(0.5, 0.4, 0.6), resolution=(4, 3, 5), rotation=rotation)
    n = grid.probe_count
    c = random_coefficients(rng, (n,), order)
    if isinstance(grid, AdaptiveGrid):
        c = grid.stitch(c)
    state = rng.choice([0, 1, 2], size=n, p=[0.8, 0.1, 0.1])
    offsets = np.where((state == 1)[:, None], rng.normal(size=(n, 3)) * 0.05, 0.0)
    return synthetic_volume(grid, c, state=state, offsets=offsets,
                            visibility_map=random_visibility_maps(rng, n) if maps else None)


def probe_irradiance(volume, probe: int, normals_world: np.ndarray) -> np.ndarray:
    """Reference ``[N, 3]``: the probe's own SH, looked up on the volume's axes."""
    local = volume.grid.directions_to_local(normals_world)
    return sh.irradiance_f64(volume.coefficients[probe].astype(np.float64), local)


def blended_irradiance(volume, point, normals_world: np.ndarray) -> np.ndarray:
    """Reference ``[N, 3]`` at a point: the query's plain trilinear blend."""
    pts = np.repeat(np.asarray(point, np.float64)[None], normals_world.shape[0], axis=0)
    return query.irradiance_f64(volume, pts, normals_world, blend=BlendOptions.trilinear())


def read_json(path):
    return json.loads(path.read_text(encoding="utf-8"))


def read_exr_channels(path) -> np.ndarray:
    """``[H, W, C]`` float64, every channel (R, G, B and A when present), straight from OpenEXR."""
    with OpenEXR.File(str(path), separate_channels=True) as f:
        ch = f.channels()
        return np.stack([np.asarray(ch[c].pixels, np.float64) for c in "RGBA" if c in ch], axis=-1)


@pytest.fixture
def volume(rng):
    return make_volume(rng)


# --------------------------------------------------------------------------- per-probe formats


def test_threejs_grid(volume, tmp_path):
    path = export(volume, tmp_path / "probes.json", "threejs")[0]
    doc = read_json(path)
    assert doc["metadata"]["type"] == "Object" and doc["object"]["type"] == "Group"
    probes = doc["object"]["children"]
    assert len(probes) == volume.probe_count and all(p["type"] == "LightProbe" for p in probes)
    for i in CHECKED:
        matrix = np.asarray(probes[i]["matrix"]).reshape(4, 4).T  # Matrix4.toArray is column-major
        np.testing.assert_allclose(matrix[:3, 3], volume.positions()[i], atol=1e-12)
        sh9 = np.asarray(probes[i]["sh"]).reshape(9, 3) * probes[i]["intensity"]  # SphericalHarmonics3.fromArray
        assert_irradiance(threejs_irradiance(sh9, NORMALS), probe_irradiance(volume, i, NORMALS))


def test_threejs_single_probe_round_trip(volume, tmp_path):
    point = (0.7, 0.5, 0.9)
    path = export(volume, tmp_path / "one.json", "threejs", ExportOptions(point=point))[0]
    obj = read_json(path)["object"]
    assert obj["type"] == "LightProbe"
    engine = threejs_irradiance(np.asarray(obj["sh"]).reshape(9, 3), NORMALS)
    assert_irradiance(engine, blended_irradiance(volume, point, NORMALS))
    back = import_threejs(path)
    np.testing.assert_allclose(back.positions, [point])
    assert_irradiance(sh.irradiance_f64(back.coefficients[0], NORMALS), blended_irradiance(volume, point, NORMALS))


def test_threejs_grid_imports_back(volume, tmp_path):
    back = import_threejs(export(volume, tmp_path / "probes.json", "threejs")[0])
    np.testing.assert_allclose(back.positions, volume.positions(), atol=1e-12)
    for i in CHECKED:
        assert_irradiance(sh.irradiance_f64(back.coefficients[i], NORMALS), probe_irradiance(volume, i, NORMALS))


def test_gltf_ibl_light(volume, tmp_path):
    point = (0.4, 0.6, 1.1)
    doc = read_json(export(volume, tmp_path / "ibl.gltf", "gltf-ibl", ExportOptions(point=point))[0])
    assert "EXT_lights_image_based" in doc["extensionsUsed"]
    light = doc["extensions"]["EXT_lights_image_based"]["lights"][doc["scenes"][0]["extensions"]
                                                                  ["EXT_lights_image_based"]["light"]]
    coeffs = np.asarray(light["irradianceCoefficients"])
    assert coeffs.shape == (9, 3)
    engine = math.pi * babylon_ibl_irradiance(coeffs, NORMALS, light["intensity"])
    assert_irradiance(engine, blended_irradiance(volume, point, NORMALS))


def parse_cmgen(text: str) -> np.ndarray:
    """The coefficients of an ``sh.txt``, as Filament's samples read it: the numbers between the parentheses."""
    rows = [line[line.index("(") + 1:line.index(")")] for line in text.splitlines() if line.strip()]
    return np.array([[float(v) for v in row.split(",")] for row in rows])


def test_filament_sh_txt(volume, tmp_path):
    text = export(volume, tmp_path / "sh.txt", "filament")[0].read_text()
    lines = text.splitlines()
    assert len(lines) == 9 and lines[0].endswith("// L00, irradiance, pre-scaled base")
    assert lines[1].endswith("// L1-1, irradiance, pre-scaled base")
    engine = math.pi * filament_irradiance_sh(parse_cmgen(text), NORMALS)
    pos = volume.grid.positions()
    assert_irradiance(engine, blended_irradiance(volume, 0.5 * (pos.min(axis=0) + pos.max(axis=0)), NORMALS))


def test_godot_probe_data(volume, tmp_path):
    data = read_json(export(volume, tmp_path / "probes.json", "godot")[0])["probe_data"]
    assert {"bounds", "points", "tetrahedra", "bsp", "sh", "interior", "baked_exposure"} <= set(data)
    points = np.asarray(data["points"])
    colours = np.asarray(data["sh"]).reshape(-1, 9, 4)
    assert points.shape == (volume.probe_count, 3) and colours.shape[0] == volume.probe_count
    np.testing.assert_allclose(points, volume.positions(), atol=1e-12)
    for i in CHECKED:
        engine = math.pi * godot_lightmap_capture(colours[i, :, :3], NORMALS)
        assert_irradiance(engine, probe_irradiance(volume, i, NORMALS))
    tets = np.asarray(data["tetrahedra"]).reshape(-1, 4)
    assert tets.shape[0] > 0 and tets.min() >= 0 and tets.max() < volume.probe_count
    corners = points[tets]
    volumes = np.abs(np.einsum("ti,ti->t", np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]),
                               corners[:, 3] - corners[:, 0])) / 6.0
    hull = ConvexHull(points).volume
    assert np.all(volumes > 1e-9 * hull) and volumes.sum() == pytest.approx(hull, rel=1e-9)  # no slivers, no gaps


def test_unity_light_probes(volume, tmp_path):
    doc = read_json(export(volume, tmp_path / "probes.json", "unity-probes")[0])
    positions = np.asarray(doc["positions"])
    baked = np.asarray(doc["bakedProbes"])
    assert baked.shape == (volume.probe_count, 27)
    np.testing.assert_allclose(positions, volume.positions() @ UNITY_FROM_SHPROBE.T, atol=1e-12)
    for i in CHECKED:
        sh_l2 = baked[i].reshape(3, 9)  # SphericalHarmonicsL2[rgb, coefficient]
        engine = math.pi * unity_shade_sh9(sh_l2, NORMALS @ UNITY_FROM_SHPROBE.T)
        assert_irradiance(engine, probe_irradiance(volume, i, NORMALS))


def test_nine_coefficient_formats_refuse_higher_orders(rng, tmp_path):
    high = make_volume(rng, order=4)
    for fmt in ("threejs", "gltf-ibl", "filament", "godot", "unity-probes", "unity-apv"):
        with pytest.raises(InvalidArgumentError, match="order 4.*--truncate"):
            export(high, tmp_path / f"{fmt}.json", fmt)
    assert list(tmp_path.iterdir()) == []
    doc = read_json(export(high, tmp_path / "t.json", "threejs", ExportOptions(truncate=True))[0])
    nine = high.coefficients[:, :9].astype(np.float64)
    i = CHECKED[1]
    engine = threejs_irradiance(np.asarray(doc["object"]["children"][i]["sh"]).reshape(9, 3), NORMALS)
    assert_irradiance(engine, sh.irradiance_f64(nine[i], high.grid.directions_to_local(NORMALS)))


def test_lower_orders_are_padded(rng, tmp_path):
    low = make_volume(rng, order=1)
    baked = np.asarray(read_json(export(low, tmp_path / "u.json", "unity-probes")[0])["bakedProbes"])
    i = CHECKED[2]
    engine = math.pi * unity_shade_sh9(baked[i].reshape(3, 9), NORMALS @ UNITY_FROM_SHPROBE.T)
    assert_irradiance(engine, probe_irradiance(low, i, NORMALS))


# --------------------------------------------------------------------------- Unity APV


def apv_evaluate(tex: dict, n: np.ndarray, l2: bool) -> np.ndarray:
    """APV's diffuse lighting at one texel (com.unity.render-pipelines.core/Runtime/Lighting/ProbeVolume/):
    ``SampleAPV`` unpacks L0_L1Rx, L1G_L1Ry, L1B_L1Rz (and L2_0..L2_3), ``APVSample.Decode`` applies
    ``DecodeSH`` / ``DecodeSH_L2`` (DecodeSH.hlsl: scales 2.0 and 3.5777088; L0 -= L2.z; L2.z *= 3), and
    ``EvaluateAdaptiveProbeVolume`` adds L0 to ``EvaluateAPVL1`` / ``EvaluateAPVL1L2``: E / pi."""
    l0 = tex["L0_L1Rx"][:3].copy()
    l1_r = np.array([tex["L0_L1Rx"][3], tex["L1G_L1Ry"][3], tex["L1B_L1Rz"][3]])
    l1_g, l1_b = tex["L1G_L1Ry"][:3], tex["L1B_L1Rz"][:3]
    l1_r, l1_g, l1_b = ((v - 0.5) * (2.0 * 2.0 * l0[c]) for c, v in enumerate((l1_r, l1_g, l1_b)))
    out = sh_eval_linear_l1(n, l1_r, l1_g, l1_b)
    if l2:
        scale = 3.5777088
        l2_rgb = [(tex[f"L2_{c}"][:4] - 0.5) * (scale * l0[c]) for c in range(3)]
        l2_c = (tex["L2_3"][:3] - 0.5) * scale * l0
        l0 = l0 - np.array([l2_rgb[c][2] for c in range(3)])
        for c in range(3):
            l2_rgb[c][2] *= 3.0
        out = out + sh_eval_linear_l2(n, l2_rgb[0], l2_rgb[1], l2_rgb[2], l2_c)
    return out + l0[None, :]


def _apv_texels(path, header, name: str) -> np.ndarray:
    nx, ny, nz = header["lattice"]["resolution"]
    file = path.with_name(header["files"][name])
    if header["encoding"] == "raw":
        return np.fromfile(file, dtype="<f4").astype(np.float64).reshape(nz, ny, nx, -1)
    return read_exr_channels(file).reshape(nz, ny, nx, -1)


@pytest.mark.parametrize("bands, raw", [("l2", False), ("l1", False), ("l2", True)])
def test_unity_apv_textures(rng, tmp_path, bands, raw):
    vol = make_volume(rng, order=1 if bands == "l1" else 2)
    opts = ExportOptions(apv_bands=bands, texture_encoding="raw" if raw else "exr")
    path = export(vol, tmp_path / "apv.json", "unity-apv", opts)[0]
    header = read_json(path)
    assert header["encoded_texels_outside_unorm"] == 0
    textures = {name: _apv_texels(path, header, name) for name in header["files"]}
    lat = header["lattice"]
    origin, rotation, spacing = (np.asarray(lat[k], np.float64) for k in ("origin", "rotation", "spacing"))
    assert np.linalg.det(rotation) == pytest.approx(1.0)  # a rotation of Unity's axes (the lattice's x reversed)
    for k, j, i in [(0, 0, 0), (2, 1, 3), (4, 2, 1)]:
        # where the texel is in Unity's world, and which probe sits there in shprobe's
        world = UNITY_FROM_SHPROBE.T @ (origin + rotation @ (spacing * np.array([i, j, k])))
        probe = int(vol.grid.index(*np.round(vol.grid.world_to_grid(world)).astype(int)))
        texel = {name: t[k, j, i] for name, t in textures.items()}
        engine = math.pi * apv_evaluate(texel, NORMALS @ UNITY_FROM_SHPROBE.T, bands == "l2")
        assert_irradiance(engine, probe_irradiance(vol, probe, NORMALS))


# --------------------------------------------------------------------------- DDGI


def rtxgi_probe_index(x: int, y: int, z: int, counts) -> int:
    """``DDGIGetProbeIndex`` (rtxgi-sdk/shaders/ddgi/include/ProbeIndexing.hlsl), y-up."""
    return (y * counts[0] * counts[2]) + x + counts[0] * z


def rtxgi_probe_texel_coords(index: int, counts) -> tuple[int, int, int]:
    """``DDGIGetProbeTexelCoords`` (ProbeIndexing.hlsl), y-up: ``(x, z, plane = y)``."""
    plane = index // (counts[0] * counts[2])
    return index % counts[0], (index // counts[0]) % counts[2], plane


def rtxgi_probe_uv(index: int, oct: np.ndarray, interior: int, counts) -> tuple[np.ndarray, int]:
    """``DDGIGetProbeUV`` (ProbeIndexing.hlsl), y-up: the uv in a plane of the texture array."""
    cx, cy, plane = rtxgi_probe_texel_coords(index, counts)
    texels = interior + 2.0
    uv = np.array([cx * texels, cy * texels]) + texels * 0.5 + oct * (interior * 0.5)
    return uv / np.array([texels * counts[0], texels * counts[2]]), plane


def rtxgi_normalized_octahedral_coordinates(tex: np.ndarray, texels: int) -> np.ndarray:
    """``DDGIGetNormalizedOctahedralCoordinates`` (ProbeOctahedral.hlsl): the top left texel is (-1, -1)."""
    return ((tex % texels) + 0.5) / texels * 2.0 - 1.0


def rtxgi_octahedral_direction(coords: np.ndarray) -> np.ndarray:
    """``DDGIGetOctahedralDirection`` (ProbeOctahedral.hlsl)."""
    d = np.concatenate([coords, 1.0 - np.abs(coords[:, :1]) - np.abs(coords[:, 1:])], axis=1)
    folded = (1.0 - np.abs(d[:, [1, 0]])) * np.where(d[:, :2] >= 0.0, 1.0, -1.0)
    d[:, :2] = np.where(d[:, 2:] < 0.0, folded, d[:, :2])
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def rtxgi_octahedral_coordinates(d: np.ndarray) -> np.ndarray:
    """``DDGIGetOctahedralCoordinates`` (ProbeOctahedral.hlsl)."""
    uv = d[:, :2] / np.abs(d).sum(axis=1, keepdims=True)
    folded = (1.0 - np.abs(uv[:, [1, 0]])) * np.where(uv >= 0.0, 1.0, -1.0)
    return np.where(d[:, 2:] < 0.0, folded, uv)


def bilinear(plane: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """A GPU bilinear fetch of ``plane [H, W, C]`` at normalised ``uv [N, 2]`` (texel centres at +0.5)."""
    h, w = plane.shape[:2]
    x, y = uv[:, 0] * w - 0.5, uv[:, 1] * h - 0.5
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    x0, y0 = np.clip(x0, 0, w - 2), np.clip(y0, 0, h - 2)
    return ((plane[y0, x0] * (1 - fx) + plane[y0, x0 + 1] * fx) * (1 - fy)
            + (plane[y0 + 1, x0] * (1 - fx) + plane[y0 + 1, x0 + 1] * fx) * fy)


def _planes(image: np.ndarray, counts, interior: int) -> np.ndarray:
    """The atlas EXR as RTXGI's texture array ``[ny, nz * T, nx * T, C]`` (planes stacked in the EXR)."""
    return image.reshape(counts[1], counts[2] * (interior + 2), counts[0] * (interior + 2), -1)


def test_ddgi_irradiance_as_rtxgi_decodes_it(volume, tmp_path):
    texels = 32
    path = export(volume, tmp_path / "ddgi.json", "ddgi", ExportOptions(ddgi_irradiance_texels=texels))[0]
    header = read_json(path)
    counts, gamma = header["probe_counts"], header["irradiance_gamma"]
    planes = _planes(read_exr_channels(path.with_name(header["files"]["irradiance"])), counts, texels)
    grid = np.stack(np.meshgrid(np.arange(texels), np.arange(texels)), axis=-1).reshape(-1, 2)
    oct = rtxgi_normalized_octahedral_coordinates(grid, texels)
    dirs = rtxgi_octahedral_direction(oct)  # the volume's frame
    for x, y, z in [(0, 0, 0), (3, 1, 2), (1, 2, 4)]:
        uv, plane = rtxgi_probe_uv(rtxgi_probe_index(x, y, z, counts), oct, texels, counts)
        t = bilinear(planes[plane], uv)[:, :3]
        engine = 2.0 * math.pi * np.power(np.power(t, gamma * 0.5), 2.0)  # DDGIGetVolumeIrradiance's decode
        probe = int(volume.grid.index(x, y, z))
        assert_irradiance(engine, sh.irradiance_f64(volume.coefficients[probe].astype(np.float64), dirs))


def test_ddgi_borders_distance_and_probe_data(volume, tmp_path, rng):
    texels = 6
    opts = ExportOptions(ddgi_irradiance_texels=texels, ddgi_encoding="linear")
    linear = read_json(export(volume, tmp_path / "lin.json", "ddgi", opts)[0])
    counts = linear["probe_counts"]
    irr = _planes(read_exr_channels(tmp_path / linear["files"]["irradiance"]), counts, texels)
    # bilinear lookups anywhere, borders included, are those of the bordered maps (conventions.octahedral_sample)
    d = rng.normal(size=(500, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    probe = int(volume.grid.index(2, 1, 3))
    maps = cv.octahedral_add_border(sh.irradiance_f64(volume.coefficients[probe].astype(np.float64),
                                                      cv.octahedral_texel_directions(texels).reshape(-1, 3))
                                    .reshape(1, texels, texels, 3))
    uv, plane = rtxgi_probe_uv(rtxgi_probe_index(2, 1, 3, counts), rtxgi_octahedral_coordinates(d), texels, counts)
    np.testing.assert_allclose(bilinear(irr[plane], uv)[:, :3], cv.octahedral_sample(maps, np.zeros(500, int), d),
                               rtol=1e-5)
    rtxgi = read_json(export(volume, tmp_path / "ddgi.json", "ddgi", ExportOptions(ddgi_irradiance_texels=texels))[0])
    n = rtxgi["distance_interior_texels"]
    dist = _planes(read_exr_channels(tmp_path / rtxgi["files"]["distance"]), counts, n)
    tile = dist[1, 3 * (n + 2):4 * (n + 2), 2 * (n + 2):3 * (n + 2), :2]
    np.testing.assert_allclose(2.0 * tile, volume.visibility_map[probe], rtol=1e-6)  # filteredDistance = 2 * rg
    data = _planes(read_exr_channels(tmp_path / rtxgi["files"]["probe_data"]), counts, -1)  # one texel a probe
    for x, y, z in [(0, 0, 0), (2, 1, 3), (3, 2, 4)]:
        p = int(volume.grid.index(x, y, z))
        texel = data[y, z, x]
        offset = volume.grid.rotation @ (texel[:3] * volume.grid.spacing)  # DDGILoadProbeDataOffset, volume axes
        np.testing.assert_allclose(offset, volume.offsets[p], atol=1e-6)
        assert texel[3] == float(volume.state[p] == 2)


def test_ddgi_refuses_adaptive_volumes(rng, tmp_path):
    with pytest.raises(InvalidArgumentError, match="ddgi needs a uniform grid"):
        export(make_volume(rng, grid=two_level_grid()), tmp_path / "d.json", "ddgi")


# --------------------------------------------------------------------------- generic 3D texture, adaptive volumes


def two_level_grid(rotation=None) -> AdaptiveGrid:
    """An octree of 8 root cells (2 finest cells a side) with the first split into 8 leaves."""
    fine = [(1, x, y, z) for z in (0, 1) for y in (0, 1) for x in (0, 1)]
    coarse = [(0, x, y, z) for z in (0, 2) for y in (0, 2) for x in (0, 2) if (x, y, z) != (0, 0, 0)]
    leaves = np.array(fine + coarse)
    return AdaptiveGrid((0.1, -0.2, 0.3), (0.25, 0.2, 0.3), (4, 4, 4), [(2, 2, 2), (1, 1, 1)], leaves[:, 0],
                        leaves[:, 1:], rotation)


def texture_irradiance(doc: dict, textures: list[np.ndarray], i: int, j: int, k: int, n: np.ndarray) -> np.ndarray:
    """The sidecar's own formula: ``E(n) = sum A_l c_lm Y_lm(n)``, radiance coefficients on the world axes."""
    order = doc["convention"]["order"]
    c = np.stack([t[k, j, i] for t in textures])  # [K, 3]
    assert doc["convention"]["kind"] == "radiance" and doc["coefficient_frame"] == "world"
    a_l = [math.pi, 2 * math.pi / 3, math.pi / 4, 0.0, -math.pi / 24][:order + 1]  # Ramamoorthi & Hanrahan, eq. 9
    lobe = np.repeat(a_l, 2 * np.arange(order + 1) + 1)
    return (sh.eval_basis_f64(n, order) * lobe) @ c


@pytest.mark.parametrize("raw", [False, True])
def test_texture3d_sidecar_and_import(volume, tmp_path, raw):
    opts = ExportOptions(texture_encoding="raw" if raw else "exr")
    path = export(volume, tmp_path / "tex.json", "texture3d", opts)[0]
    doc = read_json(path)
    nx, ny, nz = doc["lattice"]["resolution"]
    textures = []
    for i in range(9):
        f = tmp_path / doc["files"][f"c{i:02d}"]
        texels = np.fromfile(f, "<f4") if raw else read_exr_channels(f)
        textures.append(texels.reshape(nz, ny, nx, 3))
    for i, j, k in [(0, 0, 0), (3, 2, 4), (1, 1, 2)]:
        probe = int(volume.grid.index(i, j, k))
        assert_irradiance(texture_irradiance(doc, textures, i, j, k, NORMALS), probe_irradiance(volume, probe, NORMALS))
    back = import_texture3d(path)
    assert back.grid == volume.grid
    np.testing.assert_allclose(back.positions, volume.grid.positions(), atol=1e-12)
    for i in CHECKED:
        assert_irradiance(sh.irradiance_f64(back.coefficients[i], NORMALS), probe_irradiance(volume, i, NORMALS))


def test_adaptive_volume_resamples_to_the_same_blend(rng, tmp_path):
    """The lattice of the finest leaves, interpolated trilinearly, is the adaptive volume's own blend."""
    vol = make_volume(rng, grid=two_level_grid(ROTATION), maps=False)
    back = import_texture3d(export(vol, tmp_path / "tex.json", "texture3d")[0])
    assert back.grid.resolution == (5, 5, 5) and read_json(tmp_path / "tex.json")["source"]["resampled_from_adaptive"]
    lo, hi = back.grid.world_to_grid(back.positions).min(axis=0), back.grid.world_to_grid(back.positions).max(axis=0)
    for _ in range(3):
        local = lo + rng.uniform(size=3) * (hi - lo)
        point = back.grid.origin + back.grid.rotation @ (local * back.grid.spacing)
        base = np.minimum(np.floor(local).astype(int), np.array(back.grid.resolution) - 2)
        f = local - base
        c = np.zeros((9, 3))
        for dz in (0, 1):
            for dy in (0, 1):
                for dx in (0, 1):
                    w = (f[0] if dx else 1 - f[0]) * (f[1] if dy else 1 - f[1]) * (f[2] if dz else 1 - f[2])
                    c += w * back.coefficients[int(back.grid.index(base[0] + dx, base[1] + dy, base[2] + dz))]
        assert_irradiance(sh.irradiance_f64(c, NORMALS), blended_irradiance(vol, point, NORMALS))


def test_adaptive_volume_per_probe_formats_take_the_probe_list(rng, tmp_path):
    vol = make_volume(rng, grid=two_level_grid(), maps=False)
    doc = read_json(export(vol, tmp_path / "u.json", "unity-probes")[0])
    assert len(doc["positions"]) == vol.probe_count
    i = vol.probe_count - 1
    engine = math.pi * unity_shade_sh9(np.asarray(doc["bakedProbes"][i]).reshape(3, 9), NORMALS @ UNITY_FROM_SHPROBE.T)
    assert_irradiance(engine, probe_irradiance(vol, i, NORMALS))


def test_imports_refuse_foreign_files(tmp_path):
    (tmp_path / "x.json").write_text('{"format": "something else"}')
    with pytest.raises(VolumeFormatError, match="x.json"):
        import_texture3d(tmp_path / "x.json")
    (tmp_path / "y.json").write_text('{"metadata": {}, "object": {"type": "Mesh"}}')
    with pytest.raises(ShprobeFileError, match="holds no LightProbe"):
        import_threejs(tmp_path / "y.json")


def test_options_are_checked():
    with pytest.raises(InvalidArgumentError, match="point"):
        ExportOptions(point=(0.0, float("nan"), 1.0))
    with pytest.raises(InvalidArgumentError, match="apv_bands"):
        ExportOptions(apv_bands="l3")
    with pytest.raises(InvalidArgumentError, match="format"):
        export(None, "x.json", "obj")


# --------------------------------------------------------------------------- the command line


def test_export_command_writes_every_format(volume, tmp_path, capsys):
    vpath = volume.save(tmp_path / "v.npz")
    for fmt in ("threejs", "gltf-ibl", "filament", "godot", "unity-probes", "unity-apv", "ddgi", "texture3d"):
        out = tmp_path / fmt / "out.json"
        assert cli.main(["export", str(vpath), "--format", fmt, "-o", str(out)]) == 0
        assert f"wrote {out}" in capsys.readouterr().out and out.is_file()
        assert not [p for p in out.parent.iterdir() if p.name.startswith(".")]  # no temporary files left
    assert cli.main(["export", str(vpath), "--format", "threejs", "--at", "0.7", "0.5", "0.9",
                     "-o", str(tmp_path / "one.json")]) == 0
    engine = threejs_irradiance(np.asarray(read_json(tmp_path / "one.json")["object"]["sh"]).reshape(9, 3), NORMALS)
    assert_irradiance(engine, blended_irradiance(volume, (0.7, 0.5, 0.9), NORMALS))


def test_export_command_errors_are_one_line(rng, tmp_path, capsys):
    vpath = make_volume(rng, order=3).save(tmp_path / "v3.npz")
    out = tmp_path / "out.json"
    with pytest.raises(SystemExit) as stop:  # argparse ends the run itself, with one line
        cli.main(["export", str(vpath), "--format", "obj", "-o", str(out)])
    err = capsys.readouterr().err
    assert stop.value.code == 2 and "invalid choice: 'obj'" in err and len(err.strip().splitlines()) == 1
    for argv, fragment in [
        (["--format", "godot"], "--format godot: Godot LightmapGI probes holds SH up to order 2"),
        (["--format", "threejs", "--at", "1", "nan", "2"], "--at"),
        (["--format", "ddgi", "--ddgi-texels", "1"], "--ddgi-texels"),
    ]:
        assert cli.main(["export", str(vpath), *argv, "-o", str(out)]) == 2
        err = capsys.readouterr().err
        assert fragment in err and len(err.strip().splitlines()) == 1, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["v3.npz"]
    assert cli.main(["export", str(vpath), "--format", "godot", "--truncate", "-o", str(out)]) == 0


def test_a_failed_write_leaves_nothing(volume, tmp_path):
    """A texture that cannot be written (its name taken by a folder) fails the whole set: no header, no
    other texture and no temporary file appears."""
    (tmp_path / "tex.c04.exr").mkdir()
    with pytest.raises(ShprobeFileError, match="tex.c04.exr"):
        export(volume, tmp_path / "tex.json", "texture3d")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tex.c04.exr"]
