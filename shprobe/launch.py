"""The device-volume and per-point launch layer under the irradiance query, shading and rendering.

* :class:`DeviceVolume` / :func:`upload`: a :class:`~shprobe.volume.ProbeVolume` on one Warp
  device (cached per volume and device), giving the kernels' :class:`~shprobe.kernels.interpolate.VolumeData`
  for a set of :class:`~shprobe.blend.BlendOptions` (:meth:`DeviceVolume.blend_data`);
* :func:`as_volume` / :func:`host_volume`: what the public functions accept as a volume;
* :func:`launch_device`, :func:`check_chunk_size`, :func:`prepare_inputs` (each input named with
  its :class:`RowKind`; :func:`prepare_points` for points, normals and view directions) and
  :func:`check_out`: the device and the checked per-point inputs and outputs of a call;
* :func:`run_pointwise`: one per-point kernel over ``N`` points, device arrays as they lie or host
  arrays in chunks, split across CPU cores by :func:`shprobe._arrays.launch_split`.
"""

from __future__ import annotations

import enum
import os
from typing import Any, Sequence, Union

import numpy as np
import warp as wp

from . import conventions as cv
from ._arrays import (DeviceLike, check_array, check_device_array, device_vec3_view, is_warp_array, launch_device,
                      launch_split, resolve_device)
from .adaptive import CORNER_OFFSETS, AdaptiveGrid
from .blend import BlendOptions
from .errors import InvalidArgumentError
from .grid import ProbeGrid
from .kernels import interpolate as kint
from .sh import cosine_lobe_factors
from .volume import VISIBILITY_ORDER, ProbeState, ProbeVolume

__all__ = [
    "DeviceVolume",
    "VolumeLike",
    "upload",
    "as_volume",
    "host_volume",
    "launch_device",
    "check_chunk_size",
    "check_points",
    "RowKind",
    "prepare_inputs",
    "prepare_points",
    "check_colors",
    "check_fractions",
    "check_out",
    "run_pointwise",
    "DEFAULT_CHUNK_SIZE",
]

#: Points per launch for numpy inputs.
DEFAULT_CHUNK_SIZE = 1 << 22


# --------------------------------------------------------------------------- volume on a device


class DeviceVolume:
    """A :class:`~shprobe.volume.ProbeVolume` uploaded to one Warp device.

    :meth:`blend_data` gives the :class:`shprobe.kernels.interpolate.VolumeData` struct to pass
    to kernels for a set of :class:`~shprobe.blend.BlendOptions` (:meth:`data` takes the biases
    and switches as they are). Built by :func:`upload`; reuse it for many calls (the query,
    shading and render functions accept it in place of a volume).

    The irradiance query also reads two tables derived from the uploaded arrays on its first
    use: :meth:`cells` (384 bytes per lattice cell; only with an extra weight on) and
    :meth:`irradiance_coefficients` (``4 * 3 * coeff_count`` bytes per probe, rounded up to 32).
    """

    def __init__(self, volume: ProbeVolume, device: DeviceLike):
        dev = resolve_device(device)
        self.volume = volume
        self.device = dev
        self.order = int(volume.order)
        grid = volume.grid
        n = volume.probe_count
        world = volume.positions()
        self.probe_positions = wp.array(world.astype(np.float32), dtype=wp.vec3, device=dev)
        local = (world - grid.origin) @ grid.rotation  # rows: R^T (x - origin)
        self.probe_local = wp.array(local.astype(np.float32), dtype=wp.vec3, device=dev)
        self.probe_valid = wp.array((volume.state != ProbeState.INVALID).astype(np.int32), dtype=wp.int32, device=dev)
        coeffs = np.ascontiguousarray(volume.coefficients, dtype=np.float32)
        self.coefficients = wp.array(coeffs.reshape(n, volume.coeff_count, 3), dtype=wp.vec3, device=dev)
        vis = np.ascontiguousarray(volume.visibility, dtype=np.float32)
        self.visibility = wp.array(vis.reshape(n, cv.coeff_count(VISIBILITY_ORDER), 2), dtype=wp.vec2, device=dev)
        self.map_size = volume.visibility_map_size
        if self.map_size:
            maps = np.ascontiguousarray(volume.visibility_map, dtype=np.float32).reshape(-1, 2)
        else:
            maps = np.zeros((1, 2), np.float32)  # the kernels read no map when map_size is 0
        self.visibility_map = wp.array(maps, dtype=wp.vec2, device=dev)
        nearest = volume.visibility_map[:, 1:-1, 1:-1, 0].min(axis=(1, 2)) if self.map_size else np.zeros(1)
        self.map_nearest = wp.array(nearest.astype(np.float32), dtype=float, device=dev)
        self.to_local = wp.mat33(*grid.rotation.T.astype(np.float32).reshape(-1))
        self.origin = wp.vec3(*grid.origin.astype(np.float32))
        self.inv_spacing = wp.vec3(*(1.0 / grid.lattice_spacing).astype(np.float32))
        self.octree = isinstance(grid, AdaptiveGrid)
        self._upload_layout(grid)
        self.encoding = volume.encoding
        self.encoded = None if volume.encoding is None else wp.array(volume.encoded, dtype=wp.float32, device=dev)
        self.all_invalid = not bool(np.any(volume.state != ProbeState.INVALID))
        self._cells = None
        self._irradiance_coeffs = None
        self._no_cells = None

    def _upload_layout(self, grid: ProbeGrid | AdaptiveGrid) -> None:
        """The lattice's resolution, or the octree's indirection grid and leaves (one-entry placeholders
        for the layout not used: the kernels read only the fields of the volume's layout)."""
        dev = self.device
        if self.octree:
            self.resolution = wp.vec3i(1, 1, 1)
            self.lookup_res = wp.vec3i(*(int(v) for v in grid.lattice))
            self.leaf_of_cell = wp.array(grid.leaf_of_cell.astype(np.int32), dtype=wp.int32, device=dev)
            size = grid.level_scale[grid.leaf_level] * grid.lattice_spacing
            self.leaf_origin = wp.array((grid.leaf_origin * grid.lattice_spacing).astype(np.float32), dtype=wp.vec3,
                                        device=dev)
            self.leaf_inv_size = wp.array((1.0 / size).astype(np.float32), dtype=wp.vec3, device=dev)
            self.leaf_probes = wp.array(grid.leaf_probes.astype(np.int32), dtype=kint.vec8i, device=dev)
        else:
            self.resolution = wp.vec3i(*grid.resolution)
            self.lookup_res = wp.vec3i(1, 1, 1)
            self.leaf_of_cell = wp.zeros(1, dtype=wp.int32, device=dev)
            self.leaf_origin = wp.zeros(1, dtype=wp.vec3, device=dev)
            self.leaf_inv_size = wp.zeros(1, dtype=wp.vec3, device=dev)
            self.leaf_probes = wp.zeros(1, dtype=kint.vec8i, device=dev)

    def corner_probes(self) -> np.ndarray:
        """``[cell_count, 8]`` int64 the corner probes of every lattice cell (uniform) or leaf (octree),
        in the order of the ``cells`` table."""
        if self.octree:
            return self.volume.grid.leaf_probes.astype(np.int64)
        res = np.array([self.resolution[0], self.resolution[1], self.resolution[2]], dtype=np.int64)
        cres = np.maximum(res - 1, 1)
        c = np.arange(int(np.prod(cres)), dtype=np.int64)
        corner = np.stack([c % cres[0], (c // cres[0]) % cres[1], c // (cres[0] * cres[1])], axis=1)
        coords = np.minimum(corner[:, None, :] + CORNER_OFFSETS[None], res - 1)  # [cells, 8, 3]
        return coords[..., 0] + res[0] * (coords[..., 1] + res[1] * coords[..., 2])

    # Tables of the irradiance query (kernels.interpolate.irradiance_kernel), built on first use
    # from the arrays uploaded above, so they match them even if the host volume changed since.

    def cells(self, needed: bool = True) -> wp.array:
        """The corner table ``[cell_count * CELL_FIELDS]`` vec8f (see :data:`~shprobe.kernels.interpolate.CELL_FIELDS`).

        ``needed=False`` (every extra weight off): a one-row placeholder, nothing is built.
        """
        if not needed:
            if self._no_cells is None:
                self._no_cells = wp.zeros(1, dtype=kint.vec8f, device=self.device)
            return self._no_cells
        if self._cells is None:
            idx = self.corner_probes()
            table = np.empty((idx.shape[0], kint.CELL_FIELDS, 8), np.float32)
            table[:, 0:3] = self.probe_local.numpy()[idx].transpose(0, 2, 1)
            valid = self.probe_valid.numpy()[idx]
            table[:, 3] = np.where(valid.any(axis=1, keepdims=True), valid, 1)
            vis = self.visibility.numpy()[idx]  # [cells, 8, 4, 2]
            table[:, 4:8] = vis[..., 0].transpose(0, 2, 1)
            table[:, 8:12] = vis[..., 1].transpose(0, 2, 1)
            if self.map_size:  # the octahedral kernels read the corners' nearest map distance instead
                table[:, 4] = self.map_nearest.numpy()[idx]
            self._cells = wp.array(table.reshape(-1, 8), dtype=kint.vec8f, device=self.device)
        return self._cells

    def irradiance_coefficients(self) -> wp.array:
        """``[probe_count]`` :func:`~shprobe.kernels.interpolate.irradiance_vector_type` rows: ``A_l L_lm``."""
        if self._irradiance_coeffs is None:
            order = self.order
            lobe = np.repeat(cosine_lobe_factors(order), 2 * np.arange(order + 1) + 1)
            coeffs = self.coefficients.numpy().astype(np.float64) * lobe[None, :, None]
            vec_t = kint.irradiance_vector_type(order)
            rows = np.zeros((coeffs.shape[0], vec_t._length_), np.float32)
            rows[:, :coeffs[0].size] = coeffs.reshape(coeffs.shape[0], -1)
            self._irradiance_coeffs = wp.array(rows, dtype=vec_t, device=self.device)
        return self._irradiance_coeffs

    def data(self, *, normal_bias: float = 0.0, view_bias: float = 0.0, validity: bool = True,
             backface: bool = True, visibility: bool = True) -> kint.VolumeData:
        """The kernels' struct with the biases (metres) and weight switches given as they are."""
        d = kint.VolumeData()
        d.to_local = self.to_local
        d.origin = self.origin
        d.inv_spacing = self.inv_spacing
        d.resolution = self.resolution
        d.probe_positions = self.probe_positions
        d.probe_local = self.probe_local
        d.probe_valid = self.probe_valid
        d.coefficients = self.coefficients
        d.visibility = self.visibility
        d.visibility_map = self.visibility_map
        d.map_size = int(self.map_size)
        d.map_nearest = self.map_nearest
        d.normal_bias = float(normal_bias)
        d.view_bias = float(view_bias)
        d.use_validity = int(bool(validity))
        d.use_backface = int(bool(backface))
        d.use_visibility = int(bool(visibility))
        d.octree = int(self.octree)
        d.lookup_res = self.lookup_res
        d.leaf_of_cell = self.leaf_of_cell
        d.leaf_origin = self.leaf_origin
        d.leaf_inv_size = self.leaf_inv_size
        d.leaf_probes = self.leaf_probes
        return d

    def blend_data(self, blend: BlendOptions, *, has_view: bool) -> kint.VolumeData:
        """The kernels' struct for ``blend``, its default biases resolved for this volume
        (:meth:`shprobe.blend.BlendOptions.biases`; the view bias only with view directions)."""
        nb, vb = blend.biases(self.smallest_spacing, has_view=has_view)
        return self.data(normal_bias=nb, view_bias=vb, validity=blend.validity, backface=blend.backface,
                         visibility=blend.visibility)

    @property
    def smallest_spacing(self) -> float:
        """The smallest probe spacing of the volume's grid, metres (the scale of the default biases)."""
        return float(np.min(self.volume.grid.spacing))

    def __repr__(self) -> str:
        return f"DeviceVolume({self.volume!r}, device={self.device})"


#: What the public functions take as a volume: one in memory, its upload, or a volume file.
VolumeLike = Union[ProbeVolume, DeviceVolume, str, os.PathLike]


def _upload_cache(volume: ProbeVolume) -> dict:
    """The volume's uploads by device, kept on the volume itself so they die with it (a cached
    DeviceVolume refers to its volume, which a weak-keyed table would keep alive for ever)."""
    cache = volume.__dict__.get("_device_uploads")
    if cache is None:
        cache = volume.__dict__["_device_uploads"] = {}
    return cache


def _fingerprint(volume: ProbeVolume) -> tuple:
    # The arrays themselves, compared by identity: assigning a new array re-uploads, editing one
    # in place does not. Held (not their ids) so a freed array's id reused by a new one cannot match.
    return (volume.grid, volume.order, volume.coefficients, volume.offsets, volume.state, volume.visibility,
            volume.visibility_map, volume.encoding, volume.encoded)


def _same_fingerprint(a: tuple, b: tuple) -> bool:
    return len(a) == len(b) and all(x is y or (isinstance(x, (int, np.integer)) and x == y) for x, y in zip(a, b))


def as_volume(volume: VolumeLike, name: str = "volume") -> ProbeVolume | DeviceVolume:
    """A ProbeVolume or DeviceVolume as given, or the volume loaded from a path."""
    if isinstance(volume, (ProbeVolume, DeviceVolume)):
        return volume
    if isinstance(volume, (str, os.PathLike)):
        return ProbeVolume.load(volume)
    raise InvalidArgumentError(name, f"must be a ProbeVolume, a DeviceVolume or a path, got {type(volume).__name__}")


def upload(volume: VolumeLike, device: DeviceLike = None) -> DeviceVolume:
    """The volume on ``device`` (cached per volume and device until its arrays are replaced)."""
    volume = as_volume(volume)
    dev = resolve_device(device)
    if isinstance(volume, DeviceVolume):
        return volume if volume.device == dev else upload(volume.volume, dev)
    per_volume = _upload_cache(volume)
    key = _fingerprint(volume)
    hit = per_volume.get(str(dev))
    if hit is not None and _same_fingerprint(hit[0], key):
        return hit[1]
    dv = DeviceVolume(volume, dev)
    per_volume[str(dev)] = (key, dv)
    return dv


def host_volume(volume: ProbeVolume | DeviceVolume) -> ProbeVolume:
    """The host :class:`~shprobe.volume.ProbeVolume` of a volume or of its upload."""
    return volume.volume if isinstance(volume, DeviceVolume) else volume


# --------------------------------------------------------------------------- per-point inputs and launches


def check_points(name: str, x: Any, count: int | None = None, *, nonzero: bool = False) -> np.ndarray:
    """``[N, 3]`` real, finite float64 (a host copy of a Warp array); ``nonzero`` refuses zero rows."""
    a = check_array(name, x, shape=(None, 3), bounded=True)  # a Warp array is copied to the host there
    if count is not None and a.shape[0] != count:
        raise InvalidArgumentError(name, f"must have {count} rows to match points, got {a.shape[0]}")
    if nonzero:
        zero = np.einsum("ij,ij->i", a, a) < 1e-24  # |row| < 1e-12 without the [N, 3] temporaries of norm()
        if zero.any():
            raise InvalidArgumentError(name, f"holds {int(zero.sum())} zero-length vector(s) (first at row {int(np.argmax(zero))})")
    return a


def check_chunk_size(chunk_size: int) -> int:
    """``chunk_size`` (points per launch for host inputs) checked: a positive integer."""
    if isinstance(chunk_size, bool) or not isinstance(chunk_size, (int, np.integer)) or chunk_size < 1:
        raise InvalidArgumentError("chunk_size", f"must be a positive integer, got {chunk_size!r}")
    return int(chunk_size)


def run_pointwise(kernel: wp.Kernel, dev: wp.context.Device, fixed_inputs_before: Sequence[Any],
                  arrays: dict[str, tuple[Any, Any]], fixed_inputs_after: Sequence[Any], *, count: int,
                  out_dtype: Any = wp.vec3, outputs: int = 1, chunk_size: int = DEFAULT_CHUNK_SIZE,
                  threads: int | None = None, warp_out: bool = False, out: list | None = None) -> list:
    """Launch a per-point kernel over device or host arrays, chunked for host inputs.

    ``arrays`` maps names to ``[N, ...]`` host numpy arrays (already checked, float32-ready)
    or device Warp arrays with their Warp dtype as ``(array, dtype)``. The kernel takes
    ``(base, *fixed_inputs_before, *arrays, *fixed_inputs_after, *outs)``. ``out``: one
    checked destination per output (see :func:`check_out`) instead of fresh arrays. Returns the
    ``outputs`` results: ``[N]`` Warp arrays of ``out_dtype`` (``warp_out``) or float32 numpy ``[N, width]``.

    On the CPU, float32 host chunks are passed to the kernel without a copy and the kernel
    writes straight into the numpy results.
    """
    split = {} if threads is None else {"threads": threads}
    if warp_out:
        ws = [a for a, _ in arrays.values()]
        outs = list(out) if out is not None else [wp.empty(count, dtype=out_dtype, device=dev) for _ in range(outputs)]
        launch_split(kernel, count, [*fixed_inputs_before, *ws, *fixed_inputs_after], outs, device=dev, **split)
        return outs
    width = int(getattr(out_dtype, "_length_", 1))
    results = list(out) if out is not None else [np.empty((count, width), dtype=np.float32) for _ in range(outputs)]
    host = dev.is_cpu

    def to_device(a: np.ndarray, dtype) -> wp.array:
        a = np.ascontiguousarray(a, dtype=np.float32)
        return wp.array(a, dtype=dtype, device=dev, copy=not host)

    for lo in range(0, count, chunk_size):
        hi = min(count, lo + chunk_size)
        ws = []
        for a, dtype in arrays.values():
            if is_warp_array(a):
                ws.append(a[lo:hi] if a.shape[0] == count else a)
            else:
                ws.append(to_device(a[lo:hi] if a.shape[0] == count else a, dtype))
        if host:  # the results' rows lo:hi are contiguous float32: the kernel fills them in place
            outs = [wp.array(r[lo:hi], dtype=out_dtype, device=dev, copy=False) for r in results]
        else:
            outs = [wp.empty(hi - lo, dtype=out_dtype, device=dev) for _ in results]
        launch_split(kernel, hi - lo, [*fixed_inputs_before, *ws, *fixed_inputs_after], outs, device=dev, **split)
        if not host:
            for r, o in zip(results, outs):
                r[lo:hi] = o.numpy().reshape(hi - lo, -1)
    return results


def check_out(out: Any, count: int, dev: wp.context.Device, warp_out: bool, width: int = 3,
              name: str = "out") -> wp.array | np.ndarray:
    """A caller's destination for ``count`` results: with Warp inputs, a contiguous float32
    Warp array (``[N]`` vec3 or ``[N, 3]``) on the launch device, returned as a vec3 view;
    with host inputs, a C-contiguous float32 numpy array ``[N, 3]``."""
    if warp_out:
        view = device_vec3_view(out, dev) if width == 3 else None
        if view is None:
            raise InvalidArgumentError(name, f"must be a contiguous float32 Warp array ([N] vec3 or [N, 3]) on {dev} "
                                             "when the inputs are Warp arrays")
        rows = view.shape[0]
    else:
        if not isinstance(out, np.ndarray) or out.dtype != np.float32 or out.ndim != 2 or out.shape[1] != width \
                or not out.flags.c_contiguous or not out.flags.writeable:
            raise InvalidArgumentError(name, f"must be a writeable C-contiguous float32 numpy array [N, {width}] "
                                             "when the inputs are host arrays")
        view, rows = out, out.shape[0]
    if rows != count:
        raise InvalidArgumentError(name, f"must have {count} rows to match points, got {rows}")
    return view


class RowKind(enum.Enum):
    """What one row of a per-point input is, and so how it is checked (:func:`prepare_inputs`)."""

    POSITION = "position"
    """A point ``[3]``, metres: finite and within float32's squaring range."""
    DIRECTION = "direction"
    """A direction ``[3]``, not necessarily unit: as a position, and not of zero length."""
    COLOR = "color"
    """A linear RGB colour ``[3]``, non-negative; one host ``[3]`` serves every point."""
    FRACTION = "fraction"
    """A number in ``[0, 1]`` (roughness, metallic); one host scalar serves every point."""


#: The Warp row type of each kind, and the keywords of its check where a Warp array lies.
_DEVICE_ROWS = {RowKind.POSITION: (wp.vec3, {}), RowKind.DIRECTION: (wp.vec3, {"nonzero": True}),
                RowKind.COLOR: (wp.vec3, {"lo": 0.0}), RowKind.FRACTION: (wp.float32, {"lo": 0.0, "hi": 1.0})}


def _device_rows(x: Any, kind: RowKind, dev: wp.context.Device) -> wp.array | None:
    """``x`` as the kind's Warp rows without a copy, if it is a contiguous float32 Warp array on ``dev``."""
    if _DEVICE_ROWS[kind][0] is wp.vec3:
        return device_vec3_view(x, dev)
    if is_warp_array(x) and x.device == dev and x.dtype == wp.float32 and x.ndim == 1:
        return x
    return None


def check_fractions(name: str, value: Any, count: int, *, lo: float = 0.0, hi: float = 1.0) -> np.ndarray:
    """A scalar or ``[count]`` in ``[lo, hi]`` as float64 ``[count]``."""
    a = check_array(name, value)
    if a.ndim == 0:
        a = np.full(count, float(a))
    if a.shape != (count,):
        raise InvalidArgumentError(name, f"must be a scalar or have shape [{count}], got {list(a.shape)}")
    if np.any(a < lo) or np.any(a > hi):
        raise InvalidArgumentError(name, f"must lie in [{lo}, {hi}]")
    return a


def check_colors(name: str, value: Any, count: int) -> np.ndarray:
    """``[3]`` or ``[count, 3]`` non-negative linear RGB as C-contiguous float64 ``[count, 3]``."""
    a = check_array(name, value)
    if a.shape == (3,):
        a = np.broadcast_to(a, (count, 3))
    if a.shape != (count, 3):
        raise InvalidArgumentError(name, f"must have shape [3] or [{count}, 3], got {list(a.shape)}")
    if np.any(a < 0):
        raise InvalidArgumentError(name, "must be non-negative")
    return np.ascontiguousarray(a)


def _host_rows(name: str, value: Any, kind: RowKind, count: int | None) -> np.ndarray:
    if kind is RowKind.COLOR:
        return check_colors(name, value, count)
    if kind is RowKind.FRACTION:
        return check_fractions(name, value, count)
    return check_points(name, value, count, nonzero=kind is RowKind.DIRECTION)


def prepare_inputs(dev: wp.context.Device, inputs: dict[str, tuple[Any, RowKind]]) -> tuple[int, dict, bool]:
    """Checked per-point inputs for :func:`run_pointwise`: ``(count, arrays, warp_out)``.

    ``inputs`` maps names to ``(value, kind)``, the first a :attr:`RowKind.POSITION` whose rows
    set the count. When every value is a contiguous float32 Warp array on ``dev`` they are checked
    where they lie and pass through uncopied (``warp_out``); else each is checked on the host.
    """
    kinds = {name: kind for name, (_, kind) in inputs.items()}
    rows = {name: _device_rows(value, kinds[name], dev) for name, (value, _) in inputs.items()}
    if all(r is not None for r in rows.values()):
        count = next(iter(rows.values())).shape[0]
        for name, r in rows.items():
            if r.shape[0] != count:
                raise InvalidArgumentError(name, f"must have {count} rows to match points, got {r.shape[0]}")
        for name, r in rows.items():
            check_device_array(name, r, **_DEVICE_ROWS[kinds[name]][1])
        return count, {name: (r, _DEVICE_ROWS[kinds[name]][0]) for name, r in rows.items()}, True
    arrays, count = {}, None
    for name, (value, kind) in inputs.items():
        arrays[name] = (_host_rows(name, value, kind, count), _DEVICE_ROWS[kind][0])
        count = arrays[name][0].shape[0] if count is None else count
    return count, arrays, False


def prepare_points(dev: wp.context.Device, points: Any, normals: Any, view_dirs: Any) -> tuple[int, dict, bool, bool]:
    """Checked points, normals and optional view directions: ``(count, arrays, has_view, warp_out)``
    (:func:`prepare_inputs`; without view directions a one-row placeholder stands in for them)."""
    inputs = {"points": (points, RowKind.POSITION), "normals": (normals, RowKind.DIRECTION)}
    if view_dirs is not None:
        inputs["view_dirs"] = (view_dirs, RowKind.DIRECTION)
    count, arrays, warp_out = prepare_inputs(dev, inputs)
    if view_dirs is None:
        placeholder = wp.zeros(1, dtype=wp.vec3, device=dev) if warp_out else np.zeros((1, 3))
        arrays["view_dirs"] = (placeholder, wp.vec3)
    return count, arrays, view_dirs is not None, warp_out
