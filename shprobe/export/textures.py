"""3D-texture and atlas exports: the generic coefficient texture (and its import), Unity Adaptive Probe
Volume textures and the DDGI octahedral atlases. Each needs a regular lattice: an adaptive volume is
resampled onto the lattice of its finest leaves (:func:`~shprobe.export._common.regular_lattice`),
except for DDGI, whose visibility maps belong to the probes themselves."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from .. import conventions as cv
from .. import sh
from ..adaptive import AdaptiveGrid
from ..convert import SHPROBE, UNITY, Frame, convert, fit_order, frame_matrix
from ..errors import InvalidArgumentError, ShprobeFileError, VolumeFormatError
from ..grid import ProbeGrid
from ..imageio import read_exr
from ..volume import VISIBILITY_ORDER, ProbeState, ProbeVolume
from ._common import (TEXTURE_LAYOUT, ApvBands, DdgiEncoding, ExportOptions, ImportedProbes, TextureEncoding,
                      companion, convention_header, image_writer, json_writer, lattice_header, lattice_in_frame,
                      read_json_document, regular_lattice, source_header, texture_suffix, texture_writer, write_files)

__all__ = ["write_texture3d", "import_texture3d", "write_unity_apv", "write_ddgi", "TEXTURE3D_FORMAT",
           "APV_L1_ENCODING_SCALE", "APV_L2_ENCODING_SCALE"]

#: ``format`` of the generic texture's sidecar, and its version.
TEXTURE3D_FORMAT = "shprobe.texture3d"
TEXTURE3D_VERSION = 1
#: APV's L1 and L2 encoding scales (``DecodeSH.hlsl`` of the SRP core package).
APV_L1_ENCODING_SCALE = 2.0
APV_L2_ENCODING_SCALE = 3.5777088
#: Texels per side of the visibility maps made for volumes that only hold order-1 distance moments.
FALLBACK_VISIBILITY_TEXELS = 16


def _lattice_texture(values: np.ndarray, grid: ProbeGrid) -> np.ndarray:
    """Per-probe values ``[P, ...]`` (x fastest) as a texture ``[nz, ny, nx, ...]``."""
    nx, ny, nz = grid.resolution
    return values.reshape((nz, ny, nx) + values.shape[1:])


# --------------------------------------------------------------------------- generic 3D texture


def write_texture3d(volume: ProbeVolume, path: Path, options: ExportOptions) -> list[Path]:
    """A 3D texture per coefficient (RGB, radiance projections on the world axes) and the sidecar
    ``path`` (JSON: lattice, order, convention, files); any order."""
    grid, c, resampled = regular_lattice(volume, options.max_probes)
    enc = options.texture_encoding
    tex = _lattice_texture(c, grid)
    files = {f"c{i:02d}": companion(path, f"c{i:02d}", texture_suffix(enc)) for i in range(c.shape[1])}
    header = {"format": TEXTURE3D_FORMAT, "format_version": TEXTURE3D_VERSION, "lattice": lattice_header(grid),
              "convention": convention_header(SHPROBE, volume.order), "coefficient_frame": "world",
              "encoding": enc.value, "texture_layout": TEXTURE_LAYOUT[enc], "channels": "RGB",
              "files": {k: p.name for k, p in files.items()}, "source": source_header(volume, resampled)}
    outputs = [(path, json_writer(header))]
    outputs += [(p, texture_writer(tex[..., i, :], enc)) for i, p in enumerate(files.values())]
    return write_files(outputs)


def _read_texture(path: Path, encoding: TextureEncoding, shape: tuple[int, int, int]) -> np.ndarray:
    nx, ny, nz = shape
    if encoding is TextureEncoding.RAW:
        if not path.is_file():
            raise ShprobeFileError(path, "no such file")
        a = np.fromfile(path, dtype="<f4")
        if a.size != nx * ny * nz * 3:
            raise ShprobeFileError(path, f"holds {a.size} floats, expected {nx * ny * nz * 3}")
        return a.reshape(nz, ny, nx, 3).astype(np.float64)
    img = read_exr(path, allow_negative=True)
    if img.shape[:2] != (nz * ny, nx):
        raise ShprobeFileError(path, f"is {img.shape[1]} x {img.shape[0]} texels, expected {nx} x {nz * ny}")
    return img.reshape(nz, ny, nx, 3).astype(np.float64)


def import_texture3d(path: str | os.PathLike) -> ImportedProbes:
    """The probes of a :data:`TEXTURE3D_FORMAT` sidecar and its textures, with their lattice."""
    p = Path(path)
    doc = read_json_document(p)
    if doc.get("format") != TEXTURE3D_FORMAT or doc.get("format_version") != TEXTURE3D_VERSION:
        raise VolumeFormatError(p, f"is not a {TEXTURE3D_FORMAT} version {TEXTURE3D_VERSION} sidecar")
    try:
        lat = doc["lattice"]
        grid = ProbeGrid(lat["origin"], lat["spacing"], lat["resolution"], lat["rotation"])
        order = int(doc["convention"]["order"])
        encoding = TextureEncoding(doc["encoding"])
        names = [doc["files"][f"c{i:02d}"] for i in range((order + 1) ** 2)]
    except (KeyError, TypeError, ValueError, InvalidArgumentError) as exc:
        raise VolumeFormatError(p, f"sidecar incomplete or invalid ({exc})") from None
    textures = [_read_texture(p.with_name(name), encoding, grid.resolution) for name in names]
    c = np.stack(textures, axis=-2).reshape(grid.probe_count, len(names), 3)
    return ImportedProbes(grid.positions(), c, grid)


# --------------------------------------------------------------------------- Unity APV


def _encode_l1(l0: np.ndarray, l1: np.ndarray) -> np.ndarray:
    """``EncodeSH`` of ``DecodeSH.hlsl``: ``l1 / l0 / (2 * scale) + 0.5`` (0.5 where ``l0`` is 0)."""
    safe = np.where(l0 == 0.0, 1.0, l0)
    return np.where(l0 == 0.0, 0.5, l1 / safe / (2.0 * APV_L1_ENCODING_SCALE) + 0.5)


def _encode_l2(l0: np.ndarray, l2: np.ndarray) -> np.ndarray:
    """``EncodeSH_L2``'s normalisation: ``0.5 + l2 / scale / l0`` (0.5 where ``l0`` is 0)."""
    safe = np.where(l0 == 0.0, 1.0, l0)
    return np.where(l0 == 0.0, 0.5, 0.5 + l2 / APV_L2_ENCODING_SCALE / safe)


def apv_textures(unity_sh: np.ndarray, bands: ApvBands) -> dict[str, np.ndarray]:
    """APV's per-probe texels from Unity ``SphericalHarmonicsL2`` ``[P, K, 3]`` (K = 4 or 9): the packing
    of ``WriteToShaderCoeffsL0L1`` / ``WriteToShaderCoeffsL2`` (``ProbeGIBaking.Serialization.cs``) of the
    encoded SH that ``SampleAPV`` and ``APVSample.Decode`` (``ProbeVolume.hlsl``, ``DecodeSH.hlsl``) undo:
    L0 is ``sh[0]``, L1 per channel ``(sh[3], sh[1], sh[2])`` (x, y, z) and L2 ``(sh[4], sh[5], sh[6],
    sh[7])`` with ``sh[8]`` in the fourth texture, both normalised by L0."""
    l0 = unity_sh[:, 0, :]  # [P, 3] rgb
    l1 = _encode_l1(l0[:, None, :], unity_sh[:, [3, 1, 2], :])  # [P, xyz, rgb]
    out = {
        "L0_L1Rx": np.concatenate([l0, l1[:, 0:1, 0]], axis=1),
        "L1G_L1Ry": np.concatenate([l1[:, :, 1], l1[:, 1:2, 0]], axis=1),
        "L1B_L1Rz": np.concatenate([l1[:, :, 2], l1[:, 2:3, 0]], axis=1),
    }
    if bands is ApvBands.L2:
        l2 = _encode_l2(l0[:, None, :], unity_sh[:, 4:8, :])  # [P, 4, rgb]
        for channel in range(3):
            out[f"L2_{channel}"] = l2[:, :, channel]
        out["L2_3"] = _encode_l2(l0, unity_sh[:, 8, :])
    return out


def write_unity_apv(volume: ProbeVolume, path: Path, options: ExportOptions) -> list[Path]:
    """APV's runtime textures over the volume's lattice in Unity's frame (x negated, the lattice's x
    reversed to stay a rotation there), float32 and encoded as ``APVSample.Decode`` expects, and the
    header ``path``. APV itself keeps them in a brick pool with an index; this is the texel content,
    for a loader that fills the pool or samples the lattice directly. The L1 and L2 textures are 8-bit
    UNORM in APV: encoded values outside [0, 1] (counted in the header) would clip there."""
    grid, c, resampled = regular_lattice(volume, options.max_probes)
    order = 1 if options.apv_bands is ApvBands.L1 else 2
    target = f"Unity APV ({options.apv_bands.value.upper()})"
    unity_sh = convert(fit_order(c, order, truncate=options.truncate, target=target), UNITY)
    m = frame_matrix(Frame.Y_UP_LEFT)
    _, _, flipped = lattice_in_frame(grid, m)
    texels = apv_textures(unity_sh, options.apv_bands)
    enc = options.texture_encoding
    outputs, files, outside = [], {}, 0
    for name, values in texels.items():
        tex = _lattice_texture(values, grid)
        tex = tex[:, :, ::-1] if flipped else tex
        if name != "L0_L1Rx":
            outside += int(np.count_nonzero((values < 0.0) | (values > 1.0)))
        files[name] = companion(path, name, texture_suffix(enc))
        outputs.append((files[name], texture_writer(tex, enc)))
    header = {"format": "shprobe.unity_apv", "bands": options.apv_bands.value, "lattice": lattice_header(grid, m),
              "convention": convention_header(UNITY, order), "encoding": enc.value,
              "texture_layout": TEXTURE_LAYOUT[enc], "files": {k: p.name for k, p in files.items()},
              "decode": f"DecodeSH.hlsl: APV_L1_ENCODING_SCALE {APV_L1_ENCODING_SCALE}, APV_L2_ENCODING_SCALE "
                        f"{APV_L2_ENCODING_SCALE}, L2 z holds sh[6]", "encoded_texels_outside_unorm": outside,
              "source": source_header(volume, resampled)}
    return write_files([(path, json_writer(header))] + outputs)


# --------------------------------------------------------------------------- DDGI


def _irradiance_maps(volume: ProbeVolume, texels: int) -> np.ndarray:
    """Bordered octahedral maps ``[P, T + 2, T + 2, 3]`` of each probe's SH irradiance (W/m^2) at the
    texel centres, in the volume's frame (:mod:`shprobe.conventions`, octahedral maps)."""
    dirs = cv.octahedral_texel_directions(texels).reshape(-1, 3)
    c = volume.coefficients.astype(np.float64)  # [P, K, 3] -> one [K, P * 3] expansion
    e = sh.irradiance_f64(c.transpose(1, 0, 2).reshape(c.shape[1], -1), dirs)  # [T, P * 3]
    return cv.octahedral_add_border(e.reshape(-1, c.shape[0], 3).transpose(1, 0, 2).reshape(-1, texels, texels, 3))


def _visibility_maps(volume: ProbeVolume) -> tuple[np.ndarray, str]:
    """The volume's bordered maps of mean and mean squared distance ``[P, S + 2, S + 2, 2]`` and where
    they came from (the stored maps, or the order-1 SH moments along the texel centres)."""
    if volume.visibility_map is not None:
        return volume.visibility_map.astype(np.float64), "the volume's visibility maps"
    n = FALLBACK_VISIBILITY_TEXELS
    y1 = sh.eval_basis_f64(cv.octahedral_texel_directions(n).reshape(-1, 3), VISIBILITY_ORDER)
    moments = np.einsum("tk,pkm->ptm", y1, volume.visibility.astype(np.float64))
    return cv.octahedral_add_border(moments.reshape(-1, n, n, 2)), "the volume's order-1 SH distance moments"


def atlas(maps: np.ndarray, resolution: tuple[int, int, int]) -> np.ndarray:
    """Per-probe tiles ``[P, T, T, C]`` (shprobe's probe order) laid out as RTXGI's y-up texture array
    (``ProbeIndexing.hlsl``, ``DDGIGetProbeTexelCoords``: plane = y, tile column x, tile row z), the
    ``ny`` planes stacked top to bottom: ``[ny * nz * T, nx * T, C]``."""
    nx, ny, nz = resolution
    t, c = maps.shape[1], maps.shape[-1]
    tiles = maps.reshape(nz, ny, nx, t, t, c).transpose(1, 0, 3, 2, 4, 5)  # [y, z, row, x, col, C]
    return tiles.reshape(ny * nz * t, nx * t, c)


def _rgb(a: np.ndarray) -> np.ndarray:
    return np.concatenate([a, np.zeros(a.shape[:-1] + (3 - a.shape[-1],))], axis=-1) if a.shape[-1] < 3 else a


def write_ddgi(volume: ProbeVolume, path: Path, options: ExportOptions) -> list[Path]:
    """DDGI atlases (Majercik et al., JCGT 8(2), 2019; RTXGI's texture layout): irradiance, distance
    moments and probe data (RGB: the relocation offset over the spacing on the volume's axes, A: 1 for
    probes shprobe marked invalid), EXR, and the header ``path``."""
    if isinstance(volume.grid, AdaptiveGrid):
        raise InvalidArgumentError("format", "ddgi needs a uniform grid: an adaptive volume's visibility maps belong "
                                             "to its probes and cannot be resampled onto a lattice")
    grid = volume.grid
    irradiance = _irradiance_maps(volume, options.ddgi_irradiance_texels)
    distance, distance_source = _visibility_maps(volume)
    negative = int(np.count_nonzero(irradiance < 0.0))
    if options.ddgi_encoding is DdgiEncoding.RTXGI:
        irradiance = (np.maximum(irradiance, 0.0) / (2.0 * math.pi)) ** (1.0 / options.ddgi_gamma)
        distance = 0.5 * distance
    offsets = (volume.offsets.astype(np.float64) @ grid.rotation) / grid.spacing
    invalid = (volume.state == ProbeState.INVALID).astype(np.float64)[:, None]
    probe_data = np.concatenate([offsets, invalid], axis=1)[:, None, None, :]
    images = {"irradiance": _rgb(atlas(irradiance, grid.resolution)),
              "distance": _rgb(atlas(distance, grid.resolution)), "probe_data": atlas(probe_data, grid.resolution)}
    files = {k: companion(path, k, ".exr") for k in images}
    header = {
        "format": "shprobe.ddgi", "lattice": lattice_header(grid), "probe_counts": list(grid.resolution),
        "probe_index": "RTXGI y-up: x + nx * (z + nz * y); shprobe's own index is x + nx * (y + ny * z)",
        "atlas_layout": "plane y at rows y*nz*T .. (y+1)*nz*T-1, tile column x, tile row z (RTXGI y-up)",
        "octahedral": "volume frame, +z at the tile centre (Cigolle et al. 2014); tiles with a one-texel border",
        "irradiance_interior_texels": options.ddgi_irradiance_texels,
        "distance_interior_texels": distance.shape[1] - 2, "distance_source": distance_source,
        "encoding": options.ddgi_encoding.value, "irradiance_gamma": options.ddgi_gamma,
        "decode": ("E = 2 pi (t^(gamma/2))^2; distance = 2 * (r, g)" if options.ddgi_encoding is DdgiEncoding.RTXGI
                   else "E = t (W/m^2); distance = (r, g) (m, m^2)"),
        "negative_irradiance_texels_clamped": negative if options.ddgi_encoding is DdgiEncoding.RTXGI else 0,
        "files": {k: p.name for k, p in files.items()}, "source": source_header(volume),
    }
    outputs = [(path, json_writer(header))]
    outputs += [(files[k], image_writer(img)) for k, img in images.items()]
    return write_files(outputs)
