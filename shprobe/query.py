"""Querying a probe volume: blended irradiance at any point, numpy in and out.

:func:`irradiance` blends the eight probes around each point with DDGI's weights
(trilinear, probe validity, a smooth back-face weight and the Chebyshev visibility test on
the stored hit-distance moments; :class:`~shprobe.blend.BlendOptions` switches each and sets
the biases) and evaluates the blended SH at the normal. The weighting is spelled out in
:mod:`shprobe.kernels.interpolate`; :func:`blend_weights_f64` and :func:`irradiance_f64` are
its float64 numpy mirror. The device upload and the per-point launch live in :mod:`shprobe.launch`.

A volume that stores an irradiance encoding per probe (``volume.encoding``, :func:`shprobe.volume.encode_volume`)
is queried through it: the same corner weights, each corner's encoding decoded at the normal
(:func:`shprobe.kernels.encodings.volume_irradiance_kernel`), the corners' irradiance blended.
For the SH kinds this is the blend of the coefficients; for ZH3 and cap lights it is the natural
definition (their irradiance is not linear in the stored floats). :func:`irradiance_f64` mirrors it.

Oriented volumes: coefficients stay in the volume's frame and world normals are turned
into it (``grid.rotation.T @ n``) at query time; probe positions, offsets and the biases
are world space.

Inputs: ``points``, ``normals`` (and ``view_dirs``) ``[N, 3]`` numpy (any real dtype;
normals need not be unit) or Warp arrays. Numpy inputs are checked (shape, finiteness,
non-zero normals) and processed in chunks of ``chunk_size`` points, so any ``N`` fits in
memory; the result is ``[N, 3]`` float32 numpy. Contiguous float32 Warp arrays already on
the launch device (``vec3`` or ``[N, 3]``) are used uncopied: one small kernel checks them
where they lie (finite, non-zero normals; :func:`shprobe._arrays.check_device_array`), and
the result is a Warp ``vec3`` array on that device.

``view_dirs`` point from the surface **towards the viewer** (the outgoing direction
``wo``); the view bias moves the lookup point along them.
"""

from __future__ import annotations

import enum
import sys
import types
import warnings
from typing import Any

import numpy as np
import warp as wp

from . import conventions as cv
from . import sh
from ._arrays import DeviceLike, as_enum
from .adaptive import CORNER_OFFSETS, AdaptiveGrid, trilinear_weights
from .blend import DEFAULT_BLEND, DEFAULT_NORMAL_BIAS, DEFAULT_VIEW_BIAS, BlendOptions, blend_options
from .encodings import Encoding, cap_irradiance_f64, decoder_layout
from .errors import InvalidArgumentError
from .grid import ProbeGrid
from .kernels import encodings as kenc
from .kernels import interpolate as kint
from .launch import (DEFAULT_CHUNK_SIZE, DeviceVolume, VolumeLike, as_volume, check_chunk_size, check_out,
                     check_points, host_volume, launch_device, prepare_points, run_pointwise, upload)
from .volume import ProbeState, ProbeVolume

__all__ = [
    "QueryLayout",
    "irradiance",
    "irradiance_f64",
    "blend_weights_f64",
    "cell_corners_f64",
    "default_biases",
    "rotate_environment",
    # the launch layer's and the blend options' names, here as before
    "DeviceVolume",
    "upload",
    "as_volume",
    "check_points",
    "check_out",
    "prepare_points",
    "run_pointwise",
    "DEFAULT_NORMAL_BIAS",
    "DEFAULT_VIEW_BIAS",
    "DEFAULT_CHUNK_SIZE",
]


class QueryLayout(str, enum.Enum):
    """How the irradiance kernel reads an SH volume (the same blend either way, to float32 rounding)."""

    TABLES = "tables"
    """Per-cell corner tables and lobe-scaled coefficient rows, laid out for the CPU's 8-wide
    lanes (:func:`shprobe.kernels.interpolate.irradiance_kernel`); the CPU's default."""
    PROBES = "probes"
    """The per-probe arrays (:func:`shprobe.kernels.interpolate.probe_irradiance_kernel`); the
    CUDA default, where the tables measured 2.6x slower before their 16-byte loads."""


def default_biases(volume: ProbeVolume | DeviceVolume, normal_bias: float | None, view_bias: float | None, *,
                   visibility: bool, has_view: bool) -> tuple[float, float]:
    """``(normal_bias, view_bias)`` in metres: the given values, else DDGI's defaults with visibility on (0 without).

    :meth:`shprobe.blend.BlendOptions.biases` for ``volume``'s smallest probe spacing.
    """
    blend = BlendOptions(normal_bias=normal_bias, view_bias=view_bias, visibility=visibility)
    return blend.biases(float(np.min(host_volume(volume).grid.spacing)), has_view=has_view)


#: The layout set through the deprecated ``shprobe.query.LAYOUT`` (None: the device's default).
_legacy_layout: str | None = None


class _QueryModule(types.ModuleType):
    """This module, with ``LAYOUT`` (the module global that chose the layout before ``irradiance(layout=...)``)
    kept one release as a deprecated alias: reading or setting it warns."""

    @property
    def LAYOUT(self) -> str | None:
        warnings.warn("shprobe.query.LAYOUT is deprecated; pass layout=QueryLayout... to irradiance()",
                      DeprecationWarning, stacklevel=2)
        return _legacy_layout

    @LAYOUT.setter
    def LAYOUT(self, value: str | None) -> None:
        warnings.warn("shprobe.query.LAYOUT is deprecated; pass layout=QueryLayout... to irradiance()",
                      DeprecationWarning, stacklevel=2)
        global _legacy_layout
        _legacy_layout = value


sys.modules[__name__].__class__ = _QueryModule


def _layout_for(layout: QueryLayout | str | None, dev: wp.Device) -> QueryLayout:
    """``layout`` checked, else one set through the deprecated ``LAYOUT``, else the device's default."""
    if layout is None:
        layout = _legacy_layout
    if layout is None:
        return QueryLayout.PROBES if dev.is_cuda else QueryLayout.TABLES
    return as_enum(QueryLayout, layout, "layout")


def _query_kernel(dv: DeviceVolume, blend: BlendOptions, layout: QueryLayout) -> tuple[Any, list]:
    """The irradiance kernel for ``dv``, ``blend`` and ``layout``, and the tables it reads after the volume."""
    octahedral = blend.visibility and dv.map_size > 0
    switches = (blend.validity, blend.backface, blend.visibility, octahedral, dv.octree)
    if dv.encoding is not None:  # per-probe encodings: decoded at each corner, the corners' irradiance blended
        kernel = kenc.volume_irradiance_kernel(*decoder_layout(dv.encoding, dv.encoded.shape[1]), *switches)
        return kernel, [dv.cells(blend.weighted), dv.encoded]
    if layout is QueryLayout.TABLES:
        return kint.irradiance_kernel(dv.order, *switches), [dv.cells(blend.weighted), dv.irradiance_coefficients()]
    return kint.probe_irradiance_kernel(dv.order), []


# --------------------------------------------------------------------------- public queries


def irradiance(
    volume: VolumeLike,
    points: Any,
    normals: Any,
    *,
    view_dirs: Any = None,
    blend: BlendOptions = DEFAULT_BLEND,
    layout: QueryLayout | str | None = None,
    device: DeviceLike = None,
    threads: int | None = None,
    chunk_size: int = DEFAULT_CHUNK_SIZE,
    out: Any = None,
    **deprecated: Any,
) -> np.ndarray | wp.array:
    """Irradiance ``[N, 3]`` (W/m^2, float32) from ``volume`` at ``points`` ``[N, 3]`` facing ``normals`` ``[N, 3]``.

    ``volume``: a :class:`~shprobe.volume.ProbeVolume`, a :class:`~shprobe.launch.DeviceVolume` or
    a volume file. ``view_dirs`` ``[N, 3]`` (towards the viewer) enable the view bias.
    ``blend``: the biases and weights (:class:`~shprobe.blend.BlendOptions`; all weights on,
    DDGI's default biases). ``layout``: the kernel's :class:`QueryLayout` (default: tables on
    the CPU, probe arrays on CUDA; volumes with an encoding have one kernel). ``device``: the
    Warp device (default: that of Warp-array inputs, else the CPU); ``threads``: CPU launch
    threads (default every core); ``chunk_size``: points per launch for host inputs.
    ``out``: write the result there and return it (no new allocation): with Warp inputs a
    contiguous float32 Warp array on the device (``[N]`` vec3 or ``[N, 3]``), else a
    C-contiguous float32 numpy ``[N, 3]``. Repeated queries of the same size can reuse one.

    The blend keywords ``normal_bias``, ``view_bias``, ``validity``, ``backface`` and
    ``visibility`` still work, deprecated: they give the same result as ``blend=BlendOptions(...)``.
    """
    volume = as_volume(volume)
    blend = blend_options(blend, deprecated, "irradiance")
    chunk_size = check_chunk_size(chunk_size)
    dev = launch_device(device, points, normals, view_dirs)
    layout = _layout_for(layout, dev)
    count, arrays, has_view, warp_out = prepare_points(dev, points, normals, view_dirs)
    dest = None if out is None else check_out(out, count, dev, warp_out)
    dv = upload(volume, dev)
    data = dv.blend_data(blend, has_view=has_view)
    if count == 0:
        if dest is not None:
            return out
        return wp.empty(0, dtype=wp.vec3, device=dev) if warp_out else np.zeros((0, 3), np.float32)
    kernel, tables = _query_kernel(dv, blend, layout)
    (result,) = run_pointwise(kernel, dev, [data, *tables], arrays, [int(has_view)], count=count,
                              chunk_size=chunk_size, threads=threads, warp_out=warp_out,
                              out=None if dest is None else [dest])
    return result if dest is None else out


# --------------------------------------------------------------------------- float64 reference


def blend_weights_f64(volume: VolumeLike, points: Any, normals: Any, *, view_dirs: Any = None,
                      blend: BlendOptions = DEFAULT_BLEND, **deprecated: Any) -> tuple[np.ndarray, np.ndarray]:
    """Float64 numpy mirror of the blend: probe indices ``[N, 8]`` int64 and normalised weights ``[N, 8]``.

    ``blend`` as :func:`irradiance` (the old blend keywords work, deprecated).
    """
    blend = blend_options(blend, deprecated, "blend_weights_f64")
    vol = host_volume(as_volume(volume))
    p = check_points("points", points)
    n = check_points("normals", normals, p.shape[0], nonzero=True)
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    has_view = view_dirs is not None
    if has_view:
        wo = check_points("view_dirs", view_dirs, p.shape[0], nonzero=True)
        wo = wo / np.linalg.norm(wo, axis=1, keepdims=True)
    else:
        wo = np.zeros_like(p)
    nb, vb = blend.biases(float(np.min(vol.grid.spacing)), has_view=has_view)
    pb = p + nb * n + vb * wo
    idx, alpha = cell_corners_f64(vol.grid, pb)
    tri = trilinear_weights(alpha)
    shaped = blend.backface or blend.visibility
    if shaped:
        tri = np.maximum(tri, 1e-4)
    w = np.ones_like(tri)
    if blend.validity:
        v = (vol.state != ProbeState.INVALID)[idx]
        w = np.where(v.any(axis=1, keepdims=True) & ~v, 0.0, w)
    if shaped:
        x = vol.positions()[idx]  # [N, 8, 3]
        if blend.backface:
            w = w * _backface_f64(vol, x, p, n)
        if blend.visibility:
            w = w * _visibility_f64(vol, idx, x, pb)
        kept = w > 0
        w = np.maximum(w, 1e-6)
        w = np.where(w < 0.2, w ** 3 / 0.04, w)
        w = np.where(kept, w, 0.0)
    w = w * tri
    total = w.sum(axis=1, keepdims=True)
    w = np.where(total > 0, w / np.where(total > 0, total, 1.0), w)
    return idx, w


def _backface_f64(vol: ProbeVolume, x: np.ndarray, p: np.ndarray, n: np.ndarray) -> np.ndarray:
    """The back-face weight ``[N, 8]`` of corner probes at ``x [N, 8, 3]`` for points ``p`` with unit normals ``n``."""
    to_probe = x - p[:, None, :]
    length = np.linalg.norm(to_probe, axis=2)
    # kernels.interpolate.COINCIDENT_CELLS of the lattice the kernels index
    near = 1e-4 * float(np.min(vol.grid.lattice_spacing))
    cos_t = np.where(length > near, np.einsum("nck,nk->nc", to_probe, n) / np.where(length > near, length, 1.0), 1.0)
    wrap = 0.5 * (cos_t + 1.0)
    return wrap * wrap + 0.2


def _visibility_f64(vol: ProbeVolume, idx: np.ndarray, x: np.ndarray, pb: np.ndarray) -> np.ndarray:
    """Chebyshev's visibility factor ``[N, 8]`` of corner probes ``idx`` at ``x [N, 8, 3]`` for biased points ``pb``."""
    to_point = pb[:, None, :] - x
    r = np.linalg.norm(to_point, axis=2)
    d = to_point / np.where(r > 0, r, 1.0)[..., None]
    moments = _distance_moments_f64(vol, idx, d @ vol.grid.rotation, r)  # rows: R^T d
    mean, mean2 = moments[..., 0], moments[..., 1]
    variance = np.abs(mean * mean - mean2)
    dev = r - mean
    den = variance + dev * dev
    cheb = np.where(den > 0, variance / np.where(den > 0, den, 1.0), 0.0) ** 3
    cheb = np.where((r > 0) & (r > mean), cheb, 1.0)
    return np.maximum(0.05, cheb)


def cell_corners_f64(grid: ProbeGrid | AdaptiveGrid, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The eight corner probes ``[N, 8]`` of the cell (uniform) or leaf (octree) around each world point
    ``[N, 3]`` and the point's fractions in it ``[N, 3]`` (clamped: points outside take the border's)."""
    if isinstance(grid, AdaptiveGrid):
        leaf, alpha = grid.locate(grid.to_local(points))
        return grid.leaf_probes[leaf], alpha
    res = np.asarray(grid.resolution)
    g = np.clip(grid.world_to_grid(points), 0.0, res - 1)
    base = np.minimum(np.floor(g).astype(np.int64), np.maximum(res - 2, 0))
    coords = np.minimum(base[:, None, :] + CORNER_OFFSETS[None], res - 1)  # [N, 8, 3]
    return coords[..., 0] + res[0] * (coords[..., 1] + res[1] * coords[..., 2]), g - base


def _distance_moments_f64(vol: ProbeVolume, idx: np.ndarray, local: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Mean and mean squared hit distance ``[N, 8, 2]`` of probes ``idx [N, 8]`` along unit
    volume-frame directions ``local [N, 8, 3]`` (at distances ``r [N, 8]``; none is looked up at 0)."""
    if vol.visibility_map is None:
        y = np.stack([np.full(r.shape, 0.28209479177387814), 0.48860251190291992 * local[..., 1],
                      0.48860251190291992 * local[..., 2], 0.48860251190291992 * local[..., 0]], axis=-1)
        return np.einsum("nck,nckm->ncm", y, vol.visibility[idx].astype(np.float64))
    away = (r > 0)[..., None]
    dirs = np.where(away, local, np.array([0.0, 0.0, 1.0]))
    moments = cv.octahedral_sample(vol.visibility_map, idx.reshape(-1), dirs.reshape(-1, 3))
    return np.where(away, moments.reshape(*idx.shape, 2), 0.0)


def irradiance_f64(volume: VolumeLike, points: Any, normals: Any, *, view_dirs: Any = None,
                   blend: BlendOptions = DEFAULT_BLEND, **deprecated: Any) -> np.ndarray:
    """Float64 numpy :func:`irradiance` ``[N, 3]`` (the same ``view_dirs`` and ``blend``; the old blend keywords
    work, deprecated)."""
    blend = blend_options(blend, deprecated, "irradiance_f64")
    vol = host_volume(as_volume(volume))
    idx, w = blend_weights_f64(vol, points, normals, view_dirs=view_dirs, blend=blend)
    n = check_points("normals", normals, nonzero=True)
    local = vol.grid.directions_to_local(n / np.linalg.norm(n, axis=1, keepdims=True))
    if vol.encoding is not None:
        return np.einsum("nc,ncm->nm", w, encoded_corner_irradiance_f64(vol, idx, local))
    lobe = np.repeat(sh.cosine_lobe_factors(vol.order), 2 * np.arange(vol.order + 1) + 1)
    y = sh.eval_basis_f64(local, vol.order) * lobe  # [N, K]
    coeffs = vol.coefficients.astype(np.float64)
    per_probe = np.einsum("nk,nckm->ncm", y, coeffs[idx])  # [N, 8, 3]
    return np.einsum("nc,ncm->nm", w, per_probe)


def encoded_corner_irradiance_f64(vol: ProbeVolume, idx: np.ndarray, local: np.ndarray) -> np.ndarray:
    """Float64 irradiance ``[N, 8, 3]`` of the encodings of probes ``idx [N, 8]`` at unit volume-frame normals
    ``local [N, 3]``: each probe's encoding as its SH part (:meth:`shprobe.encodings.Encoding.sh_coefficients`)
    plus its cap lights."""
    probes, where = np.unique(idx, return_inverse=True)
    where = where.reshape(idx.shape)
    coeffs = np.stack([Encoding(vol.encoding, vol.encoded[p]).sh_coefficients() for p in probes])  # [U, K, 3]
    order = sh.order_of(coeffs.shape[1])
    lobe = np.repeat(sh.cosine_lobe_factors(order), 2 * np.arange(order + 1) + 1)
    e = np.einsum("nk,nckm->ncm", sh.eval_basis_f64(local, order) * lobe, coeffs[where])
    caps = Encoding(vol.encoding, vol.encoded[0]).cap_count
    width = kenc.CAP_FLOATS
    start = vol.encoded.shape[1] - width * caps
    slots = vol.encoded[probes, start:].astype(np.float64).reshape(len(probes), caps, width)
    for j in range(caps):
        axes = cv.octahedral_decode(slots[:, j, :2])[where]  # [N, 8, 3]
        cos_t = np.einsum("nck,nk->nc", axes, local)
        e += cap_irradiance_f64(cos_t, slots[where, j, 2])[..., None] * slots[where, j, 3:]
    return e


# --------------------------------------------------------------------------- environment


def rotate_environment(coeffs: Any, angle: float, *, device: DeviceLike = None) -> np.ndarray:
    """SH coefficients of an environment turned by ``angle`` radians about +y (run-time sky rotation).

    ``coeffs`` ``[coeff_count, C]`` radiance projections; equals projecting the rotated map
    (``EnvironmentLight(rotation=angle)``), see :func:`shprobe.conventions.rotation_y`.
    """
    try:
        angle = float(angle)
    except (TypeError, ValueError):
        raise InvalidArgumentError("angle", f"must be a number of radians, got {angle!r}") from None
    if not np.isfinite(angle):
        raise InvalidArgumentError("angle", f"must be finite, got {angle}")
    return sh.rotate(coeffs, cv.rotation_y(angle), device=device)


# --------------------------------------------------------------------------- deprecated


def _volume_irradiance(self: ProbeVolume, points: Any, normals: Any, **options: Any) -> np.ndarray:
    """Deprecated: :func:`shprobe.irradiance` (``shprobe.query.irradiance(volume, points, normals, ...)``).
    Removed in the next release."""
    warnings.warn("ProbeVolume.irradiance(points, normals) is deprecated; use shprobe.irradiance(volume, points, "
                  "normals)", DeprecationWarning, stacklevel=2)
    return irradiance(self, points, normals, **options)


# the former method of the volume, attached here because this layer is built on shprobe.volume
ProbeVolume.irradiance = _volume_irradiance
