"""Baked probe volumes and their ``.npz`` file format.

A :class:`ProbeVolume` holds, for every probe of a :class:`~shprobe.grid.ProbeGrid` or an
:class:`~shprobe.adaptive.AdaptiveGrid` (index order x fastest, of the lattice or of the
octree's finest lattice):

* ``coefficients`` ``[probe_count, coeff_count, 3]``: SH projections of incident radiance,
  ``L_lm = integral L(w) Y_lm(w) dw`` (:mod:`shprobe.conventions`; never pre-multiplied
  by the cosine lobe), expressed in the volume's frame (``grid.rotation``);
* ``standard_error`` of the same shape: the Monte Carlo standard error of each
  coefficient (spread of independent per-pass estimates; for invalid probes the mean of
  the errors of the neighbours they were filled from);
* ``sample_count`` ``[probe_count]``: rays traced from the probe;
* ``state`` ``[probe_count]`` (:class:`ProbeState`): valid, relocated, or invalid and
  filled by dilation from valid neighbours;
* ``offsets`` ``[probe_count, 3]``: world-space displacement from the lattice point to where
  the probe was baked (zero unless relocated);
* ``backface_fraction`` ``[probe_count]``: share of the probe's first rays that hit back faces;
* ``visibility_map`` ``[probe_count, N + 2, N + 2, 2]`` (or None): octahedral maps (volume
  frame, a one-texel fold border; :mod:`shprobe.conventions`) of the mean hit distance
  ``d(w)`` (``[..., 0]``) and its mean square (``[..., 1]``) about the baked position, as
  DDGI stores them: each texel the cosine-lobe-filtered mean over the rays around its
  centre, each miss counted as ``visibility_max_distance``. The blend's Chebyshev
  visibility test reads both, bilinearly;
* ``encoded`` ``[probe_count, floats]`` (or None): each probe's irradiance encoding
  (:mod:`shprobe.encodings`; ``encoding`` names its kind), derived from the probe's
  coefficients by :func:`encode_volume` and in the same (volume) frame. The irradiance query
  decodes it at each corner probe and blends the corners' irradiance; the coefficients stay
  and serve everything else (glossy shading, fitting, the reference comparisons);
* ``visibility`` ``[probe_count, 4, 2]``: order-1 SH projections of the same two moments,
  the visibility test's fallback for volumes without maps (files of format version 1, or
  bakes with ``visibility_map_size=0``). ``mean_distance`` and ``mean_square_distance``
  evaluate whichever the volume uses.

File format
-----------
One ``.npz`` (``numpy.savez_compressed``, no pickles) holding the arrays above under those
names plus ``metadata``, a 0-d unicode array of JSON: ``format`` ("shprobe.probe_volume"),
``format_version`` (3; version 2 files, which hold only uniform grids, and version 1 files, which
also have no ``visibility_map``, still load), ``conventions``, versions of shprobe and Warp, the grid
(a :class:`~shprobe.grid.ProbeGrid` or, ``"layout": "octree"``, an :class:`~shprobe.adaptive.AdaptiveGrid`
with its leaves), ``order``, the
bake settings, the scene fingerprint and ``encoding`` (None, or the kind, its floats per probe and how it
was derived; the ``encoded`` array is then present: optional, so the format version stays 3). An
older reader ignores the array and queries the coefficients. :meth:`ProbeVolume.load` checks all of it and
raises :class:`~shprobe.errors.VolumeFormatError` naming the file when anything is off.
"""

from __future__ import annotations

import enum
import hashlib
import json
import os
import zipfile
import zlib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import warp as wp

from . import conventions as cv
from . import sh
from ._arrays import as_enum
from ._io import atomic_path
from ._version import __version__
from .errors import InvalidArgumentError, VolumeFormatError
from .adaptive import AdaptiveGrid, grid_from_dict
from .encodings import (CapOptions, EncodeOptions, Encoding, EncodingKind, Radiance, encode_coefficients,
                        encode_sh_caps, param_count, source_order)
from .grid import ProbeGrid

__all__ = ["ProbeState", "ProbeVolume", "volume_scene_mismatch", "scene_name", "VolumeEncodeOptions", "encode_volume", "encoding_min_order", "VOLUME_CAPS",
           "FORMAT_NAME", "FORMAT_VERSION", "VISIBILITY_ORDER"]

FORMAT_NAME = "shprobe.probe_volume"
FORMAT_VERSION = 3
#: Format versions :meth:`ProbeVolume.load` reads (1: no visibility maps; 2: uniform grids only).
READABLE_VERSIONS = (1, 2, 3)
#: SH order of the stored hit-distance moments.
VISIBILITY_ORDER = 1

CONVENTIONS = {
    "frame": "right-handed, +y up, metres (glTF 2.0)",
    "sh_basis": "real orthonormal SH without Condon-Shortley phase on world x, y, z, polar axis z (Sloan 2008)",
    "sh_index": "l*(l+1)+m",
    "coefficients": "radiance projections L_lm = integral L(w) Y_lm(w) dw, linear Rec.709 RGB, no pi or cosine-lobe factors",
    "coefficient_frame": "the grid's frame: world direction w is looked up as grid.rotation.T @ w",
    "probe_order": "x fastest: index = i + nx * (j + ny * k)",
}


#: The probe order of an adaptive grid's volume (:mod:`shprobe.adaptive`).
OCTREE_PROBE_ORDER = "by finest-lattice coordinates (i, j, k) of the octree, x fastest"


class ProbeState(enum.IntEnum):
    """What the bake could do with a probe."""

    VALID = 0
    """Baked at its lattice point."""
    RELOCATED = 1
    """Found inside geometry, moved by ``offsets`` (at most 45% of a cell per axis) and baked there."""
    INVALID = 2
    """Inside geometry and could not be freed: its data are filled from valid neighbours."""


def _versions() -> dict:
    return {"shprobe": __version__, "warp": wp.__version__}


def write_npz(path: str | os.PathLike, arrays: dict[str, np.ndarray], metadata: dict, *, compress: bool = True) -> Path:
    """Write ``arrays`` and JSON ``metadata`` to ``path`` atomically."""
    payload = {k: np.ascontiguousarray(v) for k, v in arrays.items()}
    payload["metadata"] = np.array(json.dumps(metadata, sort_keys=True))
    with atomic_path(path, suffix=".npz") as tmp:
        with open(tmp, "wb") as f:
            (np.savez_compressed if compress else np.savez)(f, **payload)
    return Path(path)


def read_npz(path: str | os.PathLike, *, expect_format: str,
             expect_version: int | tuple[int, ...]) -> tuple[dict[str, np.ndarray], dict]:
    """Arrays and metadata of a file written by :func:`write_npz`, with format checks
    (``expect_version``: the version, or the versions, accepted)."""
    p = Path(path)
    if p.is_dir():
        raise VolumeFormatError(p, "is a directory, not a probe-volume file")
    if not p.is_file():
        raise VolumeFormatError(p, "no such file")
    if not zipfile.is_zipfile(p):
        # np.load would read a .npy array, or blame "pickled data" for any other bytes
        raise VolumeFormatError(p, "not a readable .npz file (not a zip archive: truncated, or a foreign file such as a .npy)")
    try:
        with np.load(p, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError, KeyError) as exc:
        raise VolumeFormatError(p, f"not a readable .npz file (truncated, corrupt or foreign: {exc})") from None
    odd = [k for k, v in arrays.items() if not isinstance(v, np.ndarray)]
    if odd:
        raise VolumeFormatError(p, f"not a readable .npz file (member {odd[0]!r} is not a numpy array)")
    if "metadata" not in arrays:
        raise VolumeFormatError(p, "has no 'metadata' entry; not a shprobe file")
    raw = arrays.pop("metadata")
    try:
        meta = json.loads(str(raw[()]))
    except (ValueError, TypeError, IndexError) as exc:
        raise VolumeFormatError(p, f"metadata is not JSON ({exc})") from None
    if not isinstance(meta, dict) or meta.get("format") != expect_format:
        got = meta.get("format") if isinstance(meta, dict) else None
        raise VolumeFormatError(p, f"is not a {expect_format} file (format {got!r})")
    versions = expect_version if isinstance(expect_version, tuple) else (expect_version,)
    if meta.get("format_version") not in versions:
        readable = " or ".join(str(v) for v in versions)
        raise VolumeFormatError(
            p, f"has format version {meta.get('format_version')!r}; this shprobe reads version {readable}"
        )
    return arrays, meta


def _take(p: Path, arrays: dict, name: str, shape: tuple, kind: str) -> np.ndarray:
    """``arrays[name]`` checked for shape, dtype kind ('f', 'i', 'u') and finiteness."""
    if name not in arrays:
        raise VolumeFormatError(p, f"missing array {name!r}")
    a = arrays[name]
    if a.shape != shape:
        raise VolumeFormatError(p, f"array {name!r} has shape {list(a.shape)}, expected {list(shape)}")
    allowed = ("f",) if kind == "f" else ("i", "u")
    if a.dtype.kind not in allowed:
        raise VolumeFormatError(p, f"array {name!r} has dtype {a.dtype}")
    if kind == "f" and not np.all(np.isfinite(a)):
        raise VolumeFormatError(p, f"array {name!r} holds {int(np.count_nonzero(~np.isfinite(a)))} NaN or infinite value(s)")
    return a


@dataclass(eq=False)
class ProbeVolume:
    """A baked SH probe volume (field shapes in the module docstring)."""

    grid: ProbeGrid | AdaptiveGrid
    order: int
    coefficients: np.ndarray
    """``[probe_count, coeff_count, 3]`` float32 radiance SH, volume frame."""
    standard_error: np.ndarray
    """``[probe_count, coeff_count, 3]`` float32 standard error of each coefficient."""
    sample_count: np.ndarray
    """``[probe_count]`` int64 rays traced per probe."""
    state: np.ndarray
    """``[probe_count]`` uint8 :class:`ProbeState`."""
    offsets: np.ndarray
    """``[probe_count, 3]`` float32 world displacement of the baked position, metres."""
    backface_fraction: np.ndarray
    """``[probe_count]`` float32 fraction of first rays hitting back faces (at the final position)."""
    visibility: np.ndarray
    """``[probe_count, 4, 2]`` float32 order-1 SH of hit distance and squared hit distance."""
    visibility_max_distance: float
    """Distance recorded for rays that miss (and the clamp of every hit distance), metres."""
    visibility_map: np.ndarray | None = None
    """``[probe_count, N + 2, N + 2, 2]`` float32 bordered octahedral maps of mean and mean
    squared hit distance, metres and square metres; None: the blend uses ``visibility``."""
    encoding: EncodingKind | None = None
    """The irradiance encoding the probes store in ``encoded`` (None: the query uses the coefficients)."""
    encoded: np.ndarray | None = None
    """``[probe_count, floats]`` float32 per-probe parameters of ``encoding``, volume frame
    (layouts in :mod:`shprobe.kernels.encodings`)."""
    settings: dict = field(default_factory=dict)
    """The bake settings (``BakeSettings`` as a dict)."""
    scene_fingerprint: str = ""
    """Hash identifying the baked scene."""
    metadata: dict = field(default_factory=dict)
    """Extra information (versions, timings) kept in the file."""

    def __getstate__(self) -> dict:
        # device uploads (shprobe.query keeps them on the volume) are neither picklable nor
        # shared with copies: a copy or an unpickled volume uploads afresh
        state = dict(self.__dict__)
        state.pop("_device_uploads", None)
        return state

    def __post_init__(self):
        n = self.grid.probe_count
        nc = cv.coeff_count(self.order)
        self.order = int(self.order)
        shapes = {
            "coefficients": ((n, nc, 3), np.float32),
            "standard_error": ((n, nc, 3), np.float32),
            "sample_count": ((n,), np.int64),
            "state": ((n,), np.uint8),
            "offsets": ((n, 3), np.float32),
            "backface_fraction": ((n,), np.float32),
            "visibility": ((n, cv.coeff_count(VISIBILITY_ORDER), 2), np.float32),
        }
        for name, (shape, dtype) in shapes.items():
            a = np.asarray(getattr(self, name))
            if a.shape != shape:
                raise InvalidArgumentError(name, f"must have shape {list(shape)}, got {list(a.shape)}")
            setattr(self, name, np.ascontiguousarray(a, dtype=dtype))
        self.visibility_max_distance = float(self.visibility_max_distance)
        if self.visibility_map is not None:
            m = np.asarray(self.visibility_map)
            if m.ndim != 4 or m.shape[0] != n or m.shape[1] != m.shape[2] or m.shape[1] < 4 or m.shape[3] != 2:
                raise InvalidArgumentError("visibility_map", f"must have shape [{n}, S, S, 2] with S >= 4, got {list(m.shape)}")
            self.visibility_map = np.ascontiguousarray(m, dtype=np.float32)
        self._check_encoding()

    def _check_encoding(self) -> None:
        if (self.encoding is None) != (self.encoded is None):
            raise InvalidArgumentError("encoded", "must be given with encoding, and only with it")
        if self.encoding is None:
            return
        self.encoding = as_enum(EncodingKind, self.encoding, "encoding")
        a = np.asarray(self.encoded)
        if a.ndim != 2 or a.shape[0] != self.probe_count:
            raise InvalidArgumentError("encoded", f"must have shape [{self.probe_count}, floats], got {list(a.shape)}")
        if self.probe_count:
            Encoding.from_array(self.encoding, a[0])  # checks the row length against the kind
        self.encoded = np.ascontiguousarray(a, dtype=np.float32)

    # -- views ----------------------------------------------------------------------

    @property
    def probe_count(self) -> int:
        return self.grid.probe_count

    @property
    def coeff_count(self) -> int:
        return cv.coeff_count(self.order)

    @property
    def visibility_map_size(self) -> int:
        """Texels per side of the visibility maps without their border; 0 when there are none."""
        return 0 if self.visibility_map is None else self.visibility_map.shape[1] - 2

    @property
    def valid(self) -> np.ndarray:
        """``[probe_count]`` bool: baked from its own rays (valid or relocated)."""
        return self.state != ProbeState.INVALID

    def positions(self) -> np.ndarray:
        """World positions where the probes were baked ``[probe_count, 3]`` (lattice + offsets)."""
        return self.grid.positions() + self.offsets.astype(np.float64)

    def _basis(self, dirs, order: int) -> np.ndarray:
        local = self.grid.directions_to_local(dirs)
        return np.asarray(sh.eval_basis_f64(local, order), dtype=np.float64)

    def radiance(self, probe: int, dirs: Any) -> np.ndarray:
        """SH reconstruction of probe ``probe``'s radiance along world directions ``[N, 3]`` -> ``[N, 3]``."""
        y = self._basis(dirs, self.order)
        return y @ self.coefficients[int(probe)].astype(np.float64)

    def distance_moments(self, probe: int, dirs: Any) -> np.ndarray:
        """Mean and mean squared hit distance ``[N, 2]`` of probe ``probe`` along world directions
        ``[N, 3]``: a bilinear lookup in its visibility map, else its order-1 SH moments."""
        if self.visibility_map is None:
            return self._basis(dirs, VISIBILITY_ORDER) @ self.visibility[int(probe)].astype(np.float64)
        local = self.grid.directions_to_local(dirs)
        index = np.full(local.shape[0], int(probe))
        return cv.octahedral_sample(self.visibility_map, index, local)

    def mean_distance(self, probe: int, dirs: Any) -> np.ndarray:
        """Reconstructed mean hit distance ``[N]`` along world directions ``[N, 3]``."""
        return self.distance_moments(probe, dirs)[:, 0]

    def mean_square_distance(self, probe: int, dirs: Any) -> np.ndarray:
        """Reconstructed mean squared hit distance ``[N]`` along world directions ``[N, 3]``."""
        return self.distance_moments(probe, dirs)[:, 1]

    # -- file -----------------------------------------------------------------------

    def _metadata(self) -> dict:
        return {
            "format": FORMAT_NAME,
            "format_version": FORMAT_VERSION,
            "conventions": {**CONVENTIONS, **({"probe_order": OCTREE_PROBE_ORDER}
                                              if isinstance(self.grid, AdaptiveGrid) else {})},
            "versions": _versions(),
            "grid": self.grid.to_dict(),
            "order": self.order,
            "coeff_count": self.coeff_count,
            "probe_count": self.probe_count,
            "visibility": {
                "encoding": ("octahedral maps of mean d and d^2, cosine-lobe filtered, one-texel fold border"
                             if self.visibility_map is not None else
                             "SH projections of d and d^2 (misses and hits clamped to max_distance)"),
                "order": VISIBILITY_ORDER,
                "map_size": self.visibility_map_size,
                "max_distance": self.visibility_max_distance,
            },
            "probe_states": {s.name.lower(): int(s) for s in ProbeState},
            "settings": self.settings,
            "scene_fingerprint": self.scene_fingerprint,
            "encoding": None if self.encoding is None else {
                "kind": self.encoding.value, "floats": int(self.encoded.shape[1]),
                "frame": "the grid's frame, as the coefficients"},
            "extra": self.metadata,
        }

    # ``ProbeVolume.irradiance(points, normals)``, deprecated for :func:`shprobe.irradiance`, is attached
    # by :mod:`shprobe.query` for one more release: the query layer is built on this module, and a method
    # here that called back up into it made the two import each other.

    def save(self, path: str | os.PathLike) -> Path:
        """Write the volume to ``path`` (``.npz``) atomically; returns the path."""
        arrays = {
            "coefficients": self.coefficients,
            "standard_error": self.standard_error,
            "sample_count": self.sample_count,
            "state": self.state,
            "offsets": self.offsets,
            "backface_fraction": self.backface_fraction,
            "visibility": self.visibility,
        }
        if self.visibility_map is not None:
            arrays["visibility_map"] = self.visibility_map
        if self.encoded is not None:
            arrays["encoded"] = self.encoded
        return write_npz(path, arrays, self._metadata())

    @classmethod
    def load(cls, path: str | os.PathLike) -> "ProbeVolume":
        """Read a volume written by :meth:`save`; :class:`VolumeFormatError` if the file is unusable."""
        p = Path(path)
        arrays, meta = read_npz(p, expect_format=FORMAT_NAME, expect_version=READABLE_VERSIONS)
        try:
            grid = grid_from_dict(meta["grid"])
            if meta["format_version"] < 3 and not isinstance(grid, ProbeGrid):
                raise ValueError("an adaptive grid in a file older than format version 3")
            order = int(meta["order"])
            vis = meta["visibility"]
            max_distance = float(vis["max_distance"])
            map_size = int(vis.get("map_size", 0)) if meta["format_version"] >= 2 else 0
            enc = meta.get("encoding")
            encoding = None if enc is None else EncodingKind(enc["kind"])
            enc_floats = None if enc is None else int(enc["floats"])
        except (KeyError, TypeError, ValueError, InvalidArgumentError) as exc:
            raise VolumeFormatError(p, f"metadata incomplete or invalid ({exc})") from None
        if not 0 <= order <= 16:
            raise VolumeFormatError(p, f"SH order {order} out of range")
        if not np.isfinite(max_distance) or max_distance <= 0.0:
            raise VolumeFormatError(p, f"visibility max_distance {max_distance} must be positive")
        n, nc = grid.probe_count, cv.coeff_count(order)
        if meta.get("probe_count", n) != n:
            raise VolumeFormatError(p, f"probe_count {meta.get('probe_count')} disagrees with the grid ({n})")
        coeffs = _take(p, arrays, "coefficients", (n, nc, 3), "f")
        stderr = _take(p, arrays, "standard_error", (n, nc, 3), "f")
        counts = _take(p, arrays, "sample_count", (n,), "i")
        state = _take(p, arrays, "state", (n,), "u")
        if np.any(state > max(ProbeState)):
            raise VolumeFormatError(p, "array 'state' holds unknown probe states")
        offsets = _take(p, arrays, "offsets", (n, 3), "f")
        backface = _take(p, arrays, "backface_fraction", (n,), "f")
        visibility = _take(p, arrays, "visibility", (n, cv.coeff_count(VISIBILITY_ORDER), 2), "f")
        if map_size < 0 or map_size == 1:
            raise VolumeFormatError(p, f"visibility map_size {map_size} is not 0 or at least 2")
        side = map_size + 2
        visibility_map = _take(p, arrays, "visibility_map", (n, side, side, 2), "f") if map_size else None
        encoded = None if encoding is None else _take(p, arrays, "encoded", (n, enc_floats), "f")
        try:
            return cls(
                grid=grid,
                order=order,
                coefficients=coeffs,
                standard_error=stderr,
                sample_count=counts,
                state=state,
                offsets=offsets,
                backface_fraction=backface,
                visibility=visibility,
                visibility_max_distance=max_distance,
                visibility_map=visibility_map,
                encoding=encoding,
                encoded=encoded,
                settings=dict(meta.get("settings") or {}),
                scene_fingerprint=str(meta.get("scene_fingerprint", "")),
                metadata=dict(meta.get("extra") or {}),
            )
        except InvalidArgumentError as exc:  # an encoded row of the wrong length for its kind
            raise VolumeFormatError(p, str(exc)) from None

    def __repr__(self) -> str:
        invalid = int(np.count_nonzero(self.state == ProbeState.INVALID))
        moved = int(np.count_nonzero(self.state == ProbeState.RELOCATED))
        return (
            f"ProbeVolume({self.probe_count} probes, order {self.order}, {self.grid!r}, "
            f"{moved} relocated, {invalid} invalid)"
        )


#: ``l2+caps`` of a volume by default: one light (the "L2 + 1 light" of 33 floats) with its first-moment
#: shape; the shape fit of :class:`~shprobe.encodings.CapOptions` costs about 0.5 s a probe.
VOLUME_CAPS = CapOptions(max_caps=1, fit_shapes=False, fit_normals=256)


@dataclass(frozen=True)
class VolumeEncodeOptions:
    """Options of :func:`encode_volume`."""

    encode: EncodeOptions = field(default_factory=lambda: EncodeOptions(caps=VOLUME_CAPS))
    """Each probe's encoding options (the window of ``l2-window``, the cap lights of ``l2+caps``)."""
    radiance_samples: int = 512
    """Directions (a spherical Fibonacci lattice, equal solid angles) on which ``l2+caps`` rebuilds each
    probe's radiance from its SH, clamped at zero; at least 64."""

    def __post_init__(self):
        if not isinstance(self.encode, EncodeOptions):
            raise InvalidArgumentError("encode", f"must be an EncodeOptions, got {type(self.encode).__name__}")
        n = self.radiance_samples
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 64:
            raise InvalidArgumentError("radiance_samples", f"must be an integer of at least 64, got {n!r}")


def encode_volume(volume: ProbeVolume, kind: EncodingKind | str, *,
                  options: VolumeEncodeOptions = VolumeEncodeOptions()) -> ProbeVolume:
    """A copy of ``volume`` whose probes also store the irradiance encoding ``kind`` (an
    :class:`~shprobe.encodings.EncodingKind` or its name), derived from each probe's coefficients.

    The SH kinds and ZH3 come from the coefficients alone (:func:`shprobe.encodings.encode_coefficients`;
    ``l4`` needs an order-4 volume, the others order 2, ``l1`` and ``zh3-hallucinate`` order 1).
    ``l2+caps`` needs the light itself: each probe's radiance is its SH reconstructed on
    ``options.radiance_samples`` directions and clamped at zero (:class:`~shprobe.encodings.Radiance`), so
    its caps can only hold what the volume's order resolves (nothing beyond L2 for an order-2 volume; bake
    at order 4 or more). A black probe keeps empty cap slots.
    """
    if not isinstance(volume, ProbeVolume):
        raise InvalidArgumentError("volume", f"must be a ProbeVolume, got {type(volume).__name__}")
    if not isinstance(options, VolumeEncodeOptions):
        raise InvalidArgumentError("options", f"must be a VolumeEncodeOptions, got {type(options).__name__}")
    kind = as_enum(EncodingKind, kind, "kind")
    if volume.order < encoding_min_order(kind):
        raise InvalidArgumentError("kind", f"{kind.value} needs a volume of order {encoding_min_order(kind)} or more, "
                                           f"got order {volume.order}")
    coeffs = volume.coefficients.astype(np.float64)
    if kind is EncodingKind.L2_CAPS:
        rows = _cap_rows(coeffs, volume.order, options)
    else:
        rows = [encode_coefficients(kind, c, options=options.encode).params for c in coeffs]
    encoded = np.stack(rows) if rows else np.zeros((0, _floats(kind, options)), np.float32)
    info = {"kind": kind.value, "source_order": volume.order, "radiance_samples": options.radiance_samples,
            "max_caps": options.encode.caps.max_caps, "window": options.encode.window.value}
    return replace(volume, encoding=kind, encoded=encoded, metadata={**volume.metadata, "encoding": info})


def encoding_min_order(kind: EncodingKind | str) -> int:
    """The lowest volume order :func:`encode_volume` derives ``kind`` from."""
    return source_order(kind)


def _floats(kind: EncodingKind, options: VolumeEncodeOptions) -> int:
    return param_count(kind, options.encode.caps.max_caps)


def _cap_rows(coeffs: np.ndarray, order: int, options: VolumeEncodeOptions) -> list[np.ndarray]:
    """``l2+caps`` rows of probes' coefficients ``[probe_count, K, 3]`` (float64), from their clamped radiance."""
    dirs = sh.fibonacci_sphere(options.radiance_samples)
    weights = np.full(dirs.shape[0], 4.0 * np.pi / dirs.shape[0])
    basis = sh.eval_basis_f64(dirs, order)
    empty = np.zeros(_floats(EncodingKind.L2_CAPS, options) - param_count(EncodingKind.L2), np.float32)
    rows = []
    for c in coeffs:
        radiance = np.maximum(basis @ c, 0.0)  # SH ringing below zero is no light
        if not np.any(cv.luminance(radiance) > 0.0):
            rows.append(np.concatenate([c[:9].reshape(-1).astype(np.float32), empty]))
            continue
        light = Radiance.from_samples(dirs, radiance, weights, device="cpu")
        # the caps come from the clamped light, the L2 part from the probe's own SH (clamping adds power)
        rows.append(encode_sh_caps(c, light, options=options.encode).params)
    return rows


def fingerprint_arrays(parts: list[Any]) -> str:
    """A SHA-256 hex digest of numpy arrays / JSON-able values, in order."""
    h = hashlib.sha256()
    for part in parts:
        if isinstance(part, np.ndarray):
            a = np.ascontiguousarray(part)
            h.update(str(a.dtype).encode())
            h.update(str(a.shape).encode())
            h.update(a.tobytes())
        else:
            h.update(json.dumps(part, sort_keys=True, default=str).encode())
        h.update(b"|")
    return h.hexdigest()


def scene_name(scene: Any) -> str:
    """A scene's name for messages: its own, its built-in name, else ``(unnamed)``."""
    return getattr(scene, "name", "") or scene.metadata.get("builtin", "") or "(unnamed)"


def volume_scene_mismatch(volume: ProbeVolume, scene: Any, fingerprint: str | None = None) -> str | None:
    """Why ``volume`` was not baked for ``scene`` (the scene fingerprints differ), else None.

    ``fingerprint``: the scene's, when already computed. A volume recording no fingerprint is
    taken to belong to the scene (:func:`shprobe.validate` warns about it).
    """
    fingerprint = scene.fingerprint() if fingerprint is None else fingerprint
    if volume.scene_fingerprint and volume.scene_fingerprint != fingerprint:
        return (f"was baked for another scene (fingerprint {volume.scene_fingerprint[:12]}..., "
                f"scene {scene_name(scene)} has {fingerprint[:12]}...)")
    return None
