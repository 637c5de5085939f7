"""Per-probe and single-environment exports: three.js, glTF ``EXT_lights_image_based``, Filament,
Godot ``LightmapGIData`` and Unity light probes (each format's source is cited where it is written)."""

from __future__ import annotations

import math
import os
import uuid
from pathlib import Path

import numpy as np
from scipy.spatial import Delaunay, QhullError

from ..convert import FILAMENT, GLTF_IBL, GODOT, SHPROBE, THREEJS, UNITY, Frame, convert, fit_order, frame_matrix
from ..errors import ShprobeFileError
from ..volume import ProbeVolume
from ._common import (ExportOptions, ImportedProbes, bounds_centre, coefficients_at, convention_header, json_writer,
                      read_json_document, source_header, world_coefficients, write_files)

__all__ = ["write_threejs", "write_gltf_ibl", "write_filament", "write_godot", "write_unity_probes", "import_threejs"]

#: Coefficients of every format here: bands 0..2.
NINE_COEFFICIENT_ORDER = 2
#: three.js's JSON object format version and generator (``Object3D.toJSON`` in ``src/core/Object3D.js``).
THREEJS_METADATA = {"version": 4.6, "type": "Object", "generator": "Object3D.toJSON"}
#: Namespace of the deterministic object UUIDs (a file written twice is the same file).
UUID_NAMESPACE = uuid.UUID("6f1e0f4e-2b9a-4c51-9d3e-5d1a1c7e0b11")
#: Tetrahedra of less than this fraction of the probes' bounding box (times 6) are slivers.
SLIVER_FRACTION = 1e-9


def _nine(coefficients: np.ndarray, options: ExportOptions, target: str) -> np.ndarray:
    return fit_order(coefficients, NINE_COEFFICIENT_ORDER, truncate=options.truncate, target=target)


def _point(volume: ProbeVolume, options: ExportOptions) -> np.ndarray:
    return np.asarray(options.point if options.point is not None else bounds_centre(volume), dtype=np.float64)


# --------------------------------------------------------------------------- three.js


def _light_probe(index: int, position: np.ndarray, sh9: np.ndarray) -> dict:
    """A ``LightProbe`` as ``LightProbe.toJSON`` writes it (``src/lights/LightProbe.js``): ``sh`` is
    ``SphericalHarmonics3.toArray()``, coefficient-major ``[c0.r, c0.g, c0.b, c1.r, ...]``; ``matrix``
    is column-major with the translation in elements 12..14."""
    matrix = np.eye(4)
    matrix[:3, 3] = position
    return {"uuid": str(uuid.uuid5(UUID_NAMESPACE, f"probe-{index}")), "type": "LightProbe",
            "name": f"shprobe probe {index}", "layers": 1, "matrix": matrix.T.reshape(-1).tolist(),
            "up": [0.0, 1.0, 0.0], "color": 0xFFFFFF, "intensity": 1.0, "sh": sh9.reshape(-1).tolist()}


def write_threejs(volume: ProbeVolume, path: Path, options: ExportOptions) -> list[Path]:
    """three.js ``ObjectLoader`` JSON: one ``LightProbe`` at :attr:`ExportOptions.point`, else a ``Group``
    holding one per probe at its baked position. three.js adds up every light probe of a scene, so the
    application chooses or blends the probes of a grid for each object."""
    if options.point is not None:
        positions = _point(volume, options)[None]
        c = coefficients_at(volume, positions)
    else:
        positions, c = volume.positions(), world_coefficients(volume)
    sh9 = convert(_nine(c, options, "three.js SphericalHarmonics3"), THREEJS)
    probes = [_light_probe(i, positions[i], sh9[i]) for i in range(positions.shape[0])]
    header = {"convention": convention_header(THREEJS, NINE_COEFFICIENT_ORDER), "source": source_header(volume)}
    if options.point is not None:
        obj = {**probes[0], "userData": {"shprobe": header}}
    else:
        obj = {"uuid": str(uuid.uuid5(UUID_NAMESPACE, "group")), "type": "Group", "name": "shprobe light probes",
               "layers": 1, "matrix": np.eye(4).reshape(-1).tolist(), "up": [0.0, 1.0, 0.0], "children": probes,
               "userData": {"shprobe": header}}
    return write_files([(path, json_writer({"metadata": THREEJS_METADATA, "object": obj}))])


def import_threejs(path: str | os.PathLike) -> ImportedProbes:
    """The ``LightProbe`` objects of a three.js JSON file (any nesting of groups; each probe's world
    matrix is the product of its ancestors'), their ``sh`` times ``intensity`` as three.js's renderer
    sums them (``WebGLLights``), in shprobe's convention."""
    p = Path(path)
    doc = read_json_document(p)
    positions, coefficients = [], []

    def visit(obj, parent: np.ndarray) -> None:
        try:
            world = parent @ np.asarray(obj.get("matrix", np.eye(4).reshape(-1)), dtype=np.float64).reshape(4, 4).T
            if obj.get("type") == "LightProbe":
                sh9 = np.asarray(obj["sh"], dtype=np.float64).reshape(9, 3) * float(obj.get("intensity", 1.0))
                positions.append(world[:3, 3])
                coefficients.append(sh9)
        except (AttributeError, KeyError, TypeError, ValueError) as exc:
            raise ShprobeFileError(p, f"holds an unreadable object ({exc})") from None
        for child in obj.get("children", []):
            visit(child, world)

    if not isinstance(doc.get("object"), dict):
        raise ShprobeFileError(p, "has no 'object': not a three.js ObjectLoader file")
    visit(doc["object"], np.eye(4))
    if not positions:
        raise ShprobeFileError(p, "holds no LightProbe")
    return ImportedProbes(np.array(positions), convert(np.array(coefficients), SHPROBE, source=THREEJS))


# --------------------------------------------------------------------------- glTF


def write_gltf_ibl(volume: ProbeVolume, path: Path, options: ExportOptions) -> list[Path]:
    """A glTF JSON fragment declaring one ``EXT_lights_image_based`` light (README of
    ``extensions/2.0/Vendor/EXT_lights_image_based``: ``irradianceCoefficients`` [9][3], ``intensity``,
    ``rotation``) and a scene that uses it. The schema also requires ``specularImages`` and
    ``specularImageSize``, a prefiltered specular cube map that low-order SH cannot supply: merge the
    light into a glTF that has its own, or give it one."""
    point = _point(volume, options)
    c = _nine(coefficients_at(volume, point[None]), options, "EXT_lights_image_based")[0]
    light = {"name": "shprobe", "intensity": 1.0, "rotation": [0.0, 0.0, 0.0, 1.0],
             "irradianceCoefficients": convert(c, GLTF_IBL).tolist()}
    doc = {
        "extensionsUsed": ["EXT_lights_image_based"],
        "extensions": {"EXT_lights_image_based": {"lights": [light]}},
        "scenes": [{"extensions": {"EXT_lights_image_based": {"light": 0}}}],
        "extras": {"shprobe": {"point": point.tolist(), "convention": convention_header(GLTF_IBL, 2),
                               "source": source_header(volume),
                               "missing": "specularImages and specularImageSize are not written"}},
    }
    return write_files([(path, json_writer(doc))])


# --------------------------------------------------------------------------- Filament


def cmgen_lines(prescaled: np.ndarray) -> str:
    """The text ``cmgen --sh-shader`` writes (``tools/cmgen/src/cmgen.cpp``, ``outputSh``): one line per
    coefficient, ``std::fixed``, 15 decimals, width 18, named ``L<l><m>, irradiance, pre-scaled base``."""
    lines = []
    for i, rgb in enumerate(prescaled):
        l = int(math.isqrt(i))
        values = ", ".join(f"{float(v):18.15f}" for v in rgb)
        lines.append(f"({values}); // L{l}{i - l * (l + 1)}, irradiance, pre-scaled base")
    return "\n".join(lines) + "\n"


def write_filament(volume: ProbeVolume, path: Path, options: ExportOptions) -> list[Path]:
    """Filament's ``sh.txt``: the 9 pre-scaled irradiance coefficients ``IndirectLight::Builder::irradiance``
    takes, of the blend at :attr:`ExportOptions.point`."""
    c = _nine(coefficients_at(volume, _point(volume, options)[None]), options, "Filament's 3-band SH")[0]
    text = cmgen_lines(convert(c, FILAMENT))
    return write_files([(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))])


# --------------------------------------------------------------------------- Godot


def _tetrahedra(points: np.ndarray) -> list[int]:
    """Delaunay tetrahedra of the probes, 4 indices each (Godot's ``LightmapGI`` bake tetrahedralizes its
    probes with ``Delaunay3D``); empty when the probes are fewer than 4 or coplanar. A lattice's cells are
    cospherical, so Qhull's triangulated output holds flat slivers: they cover nothing and are dropped."""
    if points.shape[0] < 4:
        return []
    try:
        tets = Delaunay(points).simplices
    except QhullError:
        return []
    c = points[tets]
    volume = np.abs(np.einsum("ti,ti->t", np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]), c[:, 3] - c[:, 0]))
    extent = float(np.prod(np.ptp(points, axis=0)))
    return tets[volume > SLIVER_FRACTION * extent].astype(np.int64).reshape(-1).tolist()


def write_godot(volume: ProbeVolume, path: Path, options: ExportOptions) -> list[Path]:
    """``LightmapGIData``'s ``probe_data`` dictionary (``scene/3d/lightmap_gi.cpp``,
    ``_set_probe_data``: ``bounds``, ``points``, ``tetrahedra``, ``bsp``, ``sh``, ``interior``,
    ``baked_exposure``), 9 colours per probe. ``bsp`` is empty: Godot builds its BSP over the tetrahedra
    while baking (``LightmapGI::_compute_bsp_tree``), so a loader has to rebuild it."""
    positions = volume.positions()
    sh9 = convert(_nine(world_coefficients(volume), options, "Godot LightmapGI probes"), GODOT)
    colours = np.concatenate([sh9, np.ones(sh9.shape[:2] + (1,))], axis=-1).reshape(-1, 4)
    lo, hi = positions.min(axis=0), positions.max(axis=0)
    data = {"bounds": [*lo.tolist(), *(hi - lo).tolist()], "points": positions.tolist(), "sh": colours.tolist(),
            "tetrahedra": _tetrahedra(positions), "bsp": [], "interior": False, "baked_exposure": 1.0}
    doc = {"probe_data": data, "shprobe": {"convention": convention_header(GODOT, 2), "source": source_header(volume),
                                           "sh_layout": "9 RGBA colours per probe, probe-major"}}
    return write_files([(path, json_writer(doc))])


# --------------------------------------------------------------------------- Unity


def write_unity_probes(volume: ProbeVolume, path: Path, options: ExportOptions) -> list[Path]:
    """Unity light probes: ``positions`` in Unity's frame (x negated) and ``bakedProbes``, one
    ``SphericalHarmonicsL2`` each as its 27 floats ``[rgb, coefficient]`` rgb-major (the struct's
    ``shr0..shr8, shg0..shg8, shb0..shb8``), ready for ``LightProbes.bakedProbes``."""
    m = frame_matrix(Frame.Y_UP_LEFT)
    sh9 = convert(_nine(world_coefficients(volume), options, "Unity SphericalHarmonicsL2"), UNITY)
    doc = {"positions": (volume.positions() @ m.T).tolist(),
           "bakedProbes": sh9.transpose(0, 2, 1).reshape(-1, 27).tolist(),
           "shprobe": {"convention": convention_header(UNITY, 2), "source": source_header(volume),
                       "layout": "SphericalHarmonicsL2[rgb, coefficient], 27 floats rgb-major"}}
    return write_files([(path, json_writer(doc))])
