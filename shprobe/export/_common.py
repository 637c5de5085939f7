"""What every exporter shares: its options, the volume's coefficients on the world axes, at points or
on a regular lattice, the lattice in a target's frame, and writing a set of files atomically."""

from __future__ import annotations

import contextlib
import enum
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
from numpy.typing import ArrayLike

from .. import sh
from .._version import __version__
from .._arrays import as_enum
from .._io import atomic_path
from ..adaptive import AdaptiveGrid, trilinear_weights
from ..convert import Convention
from ..errors import InvalidArgumentError, ShprobeFileError
from ..grid import ProbeGrid
from ..imageio import write_exr
from ..query import cell_corners_f64
from ..volume import ProbeVolume

__all__ = ["ExportFormat", "ApvBands", "TextureEncoding", "DdgiEncoding", "ExportOptions", "ImportedProbes"]

#: Points blended per step when the volume is sampled at many points (bounds the [N, 8, K, 3] gather).
SAMPLE_CHUNK = 1 << 15


class ExportFormat(str, enum.Enum):
    """The targets :func:`shprobe.export.export` writes."""

    THREEJS = "threejs"
    """three.js ``LightProbe`` JSON (``ObjectLoader`` format 4): one probe, or a ``Group`` of them."""
    GLTF_IBL = "gltf-ibl"
    """glTF ``EXT_lights_image_based`` light (its ``irradianceCoefficients``), a JSON fragment."""
    FILAMENT = "filament"
    """Filament's ``sh.txt``, as ``cmgen --sh-shader`` prints it."""
    GODOT = "godot"
    """Godot ``LightmapGIData`` probe data (points, 9 SH colours per probe, tetrahedra), JSON."""
    UNITY_PROBES = "unity-probes"
    """Unity light probes: positions and ``SphericalHarmonicsL2`` arrays, JSON."""
    UNITY_APV = "unity-apv"
    """Unity Adaptive Probe Volume textures (L0/L1, optionally L2) over a regular lattice."""
    DDGI = "ddgi"
    """DDGI octahedral irradiance and visibility atlases (EXR) with a JSON header."""
    TEXTURE3D = "texture3d"
    """A 3D texture per coefficient (RGB) with a JSON sidecar; :func:`import_texture3d` reads it."""


class ApvBands(str, enum.Enum):
    """Which APV texture set (``PROBE_VOLUMES_L1`` or ``PROBE_VOLUMES_L2`` in ``ProbeVolume.hlsl``)."""

    L1 = "l1"
    L2 = "l2"


class TextureEncoding(str, enum.Enum):
    """How 3D textures are stored."""

    EXR = "exr"
    """One float32 OpenEXR image per texture, the ``nz`` slices stacked top to bottom."""
    RAW = "raw"
    """Little-endian float32, x fastest then y then z, as ``Texture3D.SetPixels`` orders pixels."""


class DdgiEncoding(str, enum.Enum):
    """What the DDGI atlases hold."""

    RTXGI = "rtxgi"
    """As RTXGI's ``DDGIGetVolumeIrradiance`` reads them: irradiance texels ``(E / 2 pi)^(1 / gamma)``,
    distance texels half the mean distance and half its mean square."""
    LINEAR = "linear"
    """Irradiance in W/m^2 and the mean distance (m) and mean squared distance (m^2) as they are."""


@dataclass(frozen=True, kw_only=True)
class ExportOptions:
    """Options of :func:`shprobe.export.export`; each format reads the ones it names."""

    truncate: bool = False
    """Drop SH bands above what the format holds (9 coefficients; 4 for APV L1) instead of refusing.
    A volume of lower order is padded with zero bands either way."""
    point: tuple[float, float, float] | None = None
    """World position, metres, of the single probe written by ``threejs`` (without it: every probe),
    ``gltf-ibl`` and ``filament`` (without it: the centre of the probes' bounds): the trilinear blend of
    the probes around it."""
    apv_bands: ApvBands = ApvBands.L2
    """The APV texture set written by ``unity-apv``."""
    texture_encoding: TextureEncoding = TextureEncoding.EXR
    """How ``unity-apv`` and ``texture3d`` store their 3D textures."""
    ddgi_irradiance_texels: int = 6
    """Interior texels per side of each probe's octahedral irradiance map (``ddgi``; the map is stored
    with a one-texel border)."""
    ddgi_encoding: DdgiEncoding = DdgiEncoding.RTXGI
    """What the ``ddgi`` atlases hold."""
    ddgi_gamma: float = 5.0
    """Irradiance encoding exponent of :attr:`DdgiEncoding.RTXGI` (RTXGI's default
    ``probeIrradianceEncodingGamma``)."""
    max_probes: int = 1 << 22
    """Most lattice points an adaptive volume is resampled onto for a 3D-texture format."""

    def __post_init__(self):
        for name, kind in (("apv_bands", ApvBands), ("texture_encoding", TextureEncoding),
                           ("ddgi_encoding", DdgiEncoding)):
            object.__setattr__(self, name, as_enum(kind, getattr(self, name), name))
        if self.point is not None:
            p = np.asarray(self.point, dtype=np.float64)
            if p.shape != (3,) or not np.all(np.isfinite(p)):
                raise InvalidArgumentError("point", f"must be 3 finite numbers (metres), got {self.point!r}")
            object.__setattr__(self, "point", tuple(float(v) for v in p))
        texels = self.ddgi_irradiance_texels
        if isinstance(texels, bool) or not isinstance(texels, (int, np.integer)) or not 2 <= texels <= 256:
            raise InvalidArgumentError("ddgi_irradiance_texels", f"must be an integer in 2..256, got "
                                                                 f"{self.ddgi_irradiance_texels!r}")
        if not (np.isfinite(self.ddgi_gamma) and self.ddgi_gamma > 0.0):
            raise InvalidArgumentError("ddgi_gamma", f"must be positive, got {self.ddgi_gamma!r}")
        if not isinstance(self.max_probes, (int, np.integer)) or self.max_probes < 1:
            raise InvalidArgumentError("max_probes", f"must be a positive integer, got {self.max_probes!r}")


@dataclass(frozen=True)
class ImportedProbes:
    """Probes read back from an exported file, in shprobe's conventions."""

    positions: np.ndarray
    """``[probe_count, 3]`` world positions, metres."""
    coefficients: np.ndarray
    """``[probe_count, coeff_count, 3]`` float64 radiance projections on the world axes."""
    grid: ProbeGrid | None = None
    """The regular lattice the probes lie on, in its index order (3D-texture imports)."""


# --------------------------------------------------------------------------- sampling the volume


def world_coefficients(volume: ProbeVolume) -> np.ndarray:
    """``[probe_count, K, 3]`` float64 coefficients on the world axes (turned out of the grid's frame)."""
    c = volume.coefficients.astype(np.float64)
    if not volume.grid.is_rotated:
        return c
    return np.einsum("ij,pjc->pic", sh.rotation_matrix(volume.grid.rotation, volume.order), c)


def _blend(grid, coefficients: np.ndarray, points: np.ndarray) -> np.ndarray:
    """The query's trilinear blend (no extra weights) of ``coefficients [P, K, 3]`` at ``points [N, 3]``."""
    out = np.empty((points.shape[0],) + coefficients.shape[1:])
    for start in range(0, points.shape[0], SAMPLE_CHUNK):
        idx, alpha = cell_corners_f64(grid, points[start:start + SAMPLE_CHUNK])
        out[start:start + SAMPLE_CHUNK] = np.einsum("nc,nckm->nkm", trilinear_weights(alpha), coefficients[idx])
    return out


def coefficients_at(volume: ProbeVolume, points: ArrayLike) -> np.ndarray:
    """``[N, K, 3]`` world-axis coefficients blended trilinearly at world ``points [N, 3]`` (metres)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    return _blend(volume.grid, world_coefficients(volume), p)


def bounds_centre(volume: ProbeVolume) -> np.ndarray:
    """``[3]`` the centre of the probes' lattice bounds, metres."""
    pos = volume.grid.positions()
    return 0.5 * (pos.min(axis=0) + pos.max(axis=0))


def regular_lattice(volume: ProbeVolume, max_probes: int) -> tuple[ProbeGrid, np.ndarray, bool]:
    """A regular lattice of the volume and its world-axis coefficients ``[P, K, 3]`` (x fastest), and
    whether it was resampled. A uniform grid is its own lattice. An adaptive grid is resampled onto the
    lattice of its finest leaves with the query's trilinear blend: within every leaf the blend is
    trilinear, so on stitched (seamless) grids the resampled lattice interpolates to the same values."""
    grid = volume.grid
    if not isinstance(grid, AdaptiveGrid):
        return grid, world_coefficients(volume), False
    step = grid.level_scale[int(grid.leaf_level.max())]
    resolution = grid.lattice // step + 1
    count = int(np.prod(resolution))
    if count > max_probes:
        raise InvalidArgumentError("volume", f"the adaptive volume's finest leaves need a {resolution.tolist()} "
                                             f"lattice ({count} probes) for a 3D texture, more than "
                                             f"max_probes={max_probes}")
    lattice = ProbeGrid(grid.origin, step * grid.lattice_spacing, tuple(int(v) for v in resolution), grid.rotation)
    return lattice, _blend(grid, world_coefficients(volume), lattice.positions()), True


def lattice_in_frame(grid: ProbeGrid, matrix: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
    """The lattice's origin ``[3]`` and rotation ``[3, 3]`` (columns: local axes) in a frame whose
    coordinates are ``matrix @ w``, and whether local x runs backwards there (a reflection: the texture's
    x index ``i'`` is then ``nx - 1 - i`` so that its axes stay a rotation of the frame's)."""
    origin = matrix @ grid.origin
    rotation = matrix @ grid.rotation
    if np.linalg.det(matrix) > 0.0:
        return origin, rotation, False
    origin = origin + rotation[:, 0] * grid.spacing[0] * (grid.resolution[0] - 1)
    return origin, rotation * np.array([-1.0, 1.0, 1.0]), True


def lattice_header(grid: ProbeGrid, matrix: np.ndarray | None = None) -> dict:
    """JSON description of a lattice (in the frame of ``matrix``, default shprobe's world)."""
    origin, rotation, flipped = lattice_in_frame(grid, np.eye(3) if matrix is None else matrix)
    return {
        "origin": origin.tolist(),
        "spacing": grid.spacing.tolist(),
        "resolution": list(grid.resolution),
        "rotation": rotation.tolist(),
        "units": "metres; rotation rows are world x, y, z, its columns the lattice's local axes",
        "position": "origin + rotation @ (spacing * (i, j, k))",
        "index": "x fastest: i + nx * (j + ny * k)",
        "x_reversed_for_handedness": flipped,
    }


def convention_header(conv: Convention, order: int) -> dict:
    """JSON description of a :class:`~shprobe.convert.Convention` at ``order``."""
    return {
        "name": conv.name,
        "frame": conv.frame.value,
        "kind": conv.kind.value,
        "condon_shortley": conv.condon_shortley,
        "prescaled": conv.prescaled,
        "order": int(order),
        "coeff_count": (int(order) + 1) ** 2,
        "index": "l*(l+1)+m",
        "basis": "real SH on the frame's x, y, z (Sloan 2008, appendix A1; A2 with the Condon-Shortley phase)",
    }


def source_header(volume: ProbeVolume, resampled: bool = False) -> dict:
    """Where the export came from."""
    return {"generator": f"shprobe {__version__}", "volume_order": volume.order, "probe_count": volume.probe_count,
            "grid": volume.grid.describe(), "scene_fingerprint": volume.scene_fingerprint,
            "resampled_from_adaptive": bool(resampled)}


# --------------------------------------------------------------------------- files


def read_json_document(path: str | os.PathLike) -> dict:
    """The JSON object in ``path``; :class:`ShprobeFileError` naming it when it is missing or not JSON."""
    p = Path(path)
    if not p.is_file():
        raise ShprobeFileError(p, "no such file")
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise ShprobeFileError(p, f"not a readable JSON file ({exc})") from None
    if not isinstance(doc, dict):
        raise ShprobeFileError(p, "is not a JSON object")
    return doc


def companion(path: Path, part: str, suffix: str) -> Path:
    """The file ``<stem>.<part><suffix>`` beside ``path`` (a multi-file format's textures)."""
    return path.with_name(f"{path.stem}.{part}{suffix}")


def write_files(outputs: list[tuple[Path, Callable[[Path], None]]]) -> list[Path]:
    """Write each ``(path, writer)`` through a temporary file and rename them only once every one is
    written, the first (the header) last; on any error none of them is touched."""
    with contextlib.ExitStack() as stack:
        temps = [(stack.enter_context(atomic_path(p)), writer) for p, writer in outputs]
        for tmp, writer in temps:
            writer(tmp)
    return [p for p, _ in outputs]


def json_writer(document: dict) -> Callable[[Path], None]:
    return lambda tmp: tmp.write_text(json.dumps(document, indent=1, allow_nan=False) + "\n", encoding="utf-8")


def image_writer(image: np.ndarray) -> Callable[[Path], None]:
    """Writer of a float32 EXR image ``[H, W, 3|4]``."""
    return lambda tmp: write_exr(tmp, image)


def texture_writer(texture: np.ndarray, encoding: TextureEncoding) -> Callable[[Path], None]:
    """Writer of a 3D texture ``[nz, ny, nx, C]`` (C = 3 or 4): an EXR of the slices stacked top to bottom
    (row ``k * ny + j``, column ``i``) or raw float32 in that same x-fastest order."""
    t = np.ascontiguousarray(texture, dtype=np.float32)
    if encoding is TextureEncoding.RAW:
        return lambda tmp: tmp.write_bytes(t.astype("<f4").tobytes())
    nz, ny, nx, c = t.shape
    return image_writer(t.reshape(nz * ny, nx, c))


def texture_suffix(encoding: TextureEncoding) -> str:
    return ".bin" if encoding is TextureEncoding.RAW else ".exr"


TEXTURE_LAYOUT = {
    TextureEncoding.EXR: "float32 OpenEXR, slice k (z) at rows k*ny..k*ny+ny-1, row k*ny+j holds y index j, column i "
                         "x index i",
    TextureEncoding.RAW: "little-endian float32 [nz][ny][nx][channels], x fastest (Texture3D.SetPixels order)",
}
