"""The SH basis and projections onto it, with the argument checks every SH function shares
(conventions: :mod:`shprobe.sh`)."""

from __future__ import annotations

import math
import enum
from typing import Any, Union

import numpy as np
import warp as wp
from numpy.typing import ArrayLike

from .. import conventions as cv
from .._arrays import DeviceLike, as_enum, check_array, check_directions, is_warp_array, launch_split, resolve_device
from .._arrays import device_vec3_view as _device_vec3
from ..errors import InvalidArgumentError
from ..kernels import sh as ksh


#: What the SH functions take as arrays: anything numpy reads, or a Warp array (the result is then one too).
SHArray = Union[ArrayLike, wp.array]


class BasisMethod(str, enum.Enum):
    """How :func:`eval_basis` evaluates the basis."""

    AUTO = "auto"
    """The hard-coded polynomials up to order 3, the recurrence above."""
    FAST = "fast"
    """The hard-coded polynomials only (order <= 3)."""
    RECURRENCE = "recurrence"
    """The recurrence at every order."""


#: Highest SH order (band) the API accepts.
MAX_ORDER = ksh.MAX_ORDER
#: Most channels one projection call takes (its kernel keeps a [coeff_count, C] accumulator
#: per thread, specialised on C); project more by splitting the channels.
MAX_PROJECTION_CHANNELS = 16

# --------------------------------------------------------------------------- helpers


def check_order(order: Any, name: str = "order") -> int:
    """``order`` as an int in ``0..MAX_ORDER``, or one :class:`~shprobe.errors.InvalidArgumentError` naming ``name``."""
    if isinstance(order, (bool, np.bool_)) or not isinstance(order, (int, np.integer)):
        raise InvalidArgumentError(name, f"must be an integer, got {order!r}")
    order = int(order)
    if not 0 <= order <= MAX_ORDER:
        raise InvalidArgumentError(name, f"must be in 0..{MAX_ORDER}, got {order}")
    return order


def order_of(coeff_count: int, name: str = "coeffs") -> int:
    """The order of an expansion of ``coeff_count`` coefficients (a perfect square)."""
    order = int(round(math.sqrt(coeff_count))) - 1
    if order < 0 or (order + 1) ** 2 != coeff_count:
        raise InvalidArgumentError(name, f"axis 0 must hold (order+1)**2 coefficients, got {coeff_count}")
    if order > MAX_ORDER:
        raise InvalidArgumentError(name, f"order {order} exceeds the maximum {MAX_ORDER}")
    return order


def device_for(device: Any, *inputs: Any) -> wp.context.Device:
    """``device`` if given, else the device of the first Warp-array input, else the CPU."""
    if device is None:
        for x in inputs:
            if is_warp_array(x):
                return x.device
    return resolve_device(device)


def wants_warp(*inputs: Any) -> bool:
    """Whether any input is a Warp array (the result is then one too)."""
    return any(is_warp_array(x) for x in inputs)


def check_coeffs(coeffs: Any, name: str = "coeffs") -> tuple[np.ndarray, int, bool]:
    """Coefficients as float64 ``[coeff_count, C]``, their order, and whether the input was 1-D."""
    a = check_array(name, coeffs)
    if a.ndim not in (1, 2):
        raise InvalidArgumentError(name, f"must have shape [coeff_count] or [coeff_count, C], got {list(a.shape)}")
    flat = a.ndim == 1
    if flat:
        a = a[:, None]
    if a.shape[1] == 0:
        raise InvalidArgumentError(name, "has no channels")
    return a, order_of(a.shape[0], name), flat


def device_f32(x: Any, dev: wp.Device, ndim: int) -> wp.array | None:
    """``x`` itself, if it is a contiguous float32 Warp array of ``ndim`` axes on ``dev``."""
    if is_warp_array(x) and x.device == dev and x.is_contiguous and x.dtype == wp.float32 and x.ndim == ndim:
        return x
    return None


def dirs_to_device(name: str, x: Any, dev: wp.Device) -> wp.array:
    """Directions as a vec3 Warp array on ``dev``.

    A float32 Warp array already on ``dev`` is used as it is (no copy, and so no check:
    its rows must be unit vectors); anything else is checked and normalised on the host.
    """
    fast = _device_vec3(x, dev)
    if fast is not None:
        return fast
    return wp.array(check_directions(name, x, dtype=np.float32), dtype=wp.vec3, device=dev)


def split_threads(threads: int | None) -> dict:
    """The ``threads`` keyword of :func:`shprobe._arrays.launch_split` (none: its default)."""
    return {} if threads is None else {"threads": threads}


def fibonacci_sphere(count: int) -> np.ndarray:
    """``count`` near-uniform unit directions ``[count, 3]`` (spherical Fibonacci lattice), float64."""
    count = int(count)
    if count < 1:
        raise InvalidArgumentError("count", f"must be at least 1, got {count}")
    i = np.arange(count, dtype=np.float64) + 0.5
    z = 1.0 - 2.0 * i / count
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = np.pi * (3.0 - np.sqrt(5.0)) * i
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


# --------------------------------------------------------------------------- basis


def eval_basis(dirs: SHArray, order: int, *, device: DeviceLike = None, method: BasisMethod | str = "auto",
               threads: int | None = None) -> np.ndarray | wp.array:
    """SH basis values ``[N, (order+1)**2]`` (float32) at directions ``[N, 3]``.

    ``method``: a :class:`BasisMethod` or its name: ``"auto"`` (hard-coded polynomials up to
    order 3, recurrence above), ``"fast"`` (hard-coded only, order <= 3) or ``"recurrence"``.
    """
    order = check_order(order)
    method = as_enum(BasisMethod, method, "method")
    if method is BasisMethod.FAST and order > ksh.FAST_PATH_MAX_ORDER:
        raise InvalidArgumentError("method", f"the hard-coded basis stops at order {ksh.FAST_PATH_MAX_ORDER}")
    dev = device_for(device, dirs)
    dirs_w = dirs_to_device("dirs", dirs, dev)
    n = dirs_w.shape[0]
    out = wp.empty((n, cv.coeff_count(order)), dtype=wp.float32, device=dev)
    launch_split(ksh.eval_basis_kernel(order, method.value), n, [dirs_w], [out], device=dev, **split_threads(threads))
    return out if wants_warp(dirs) else out.numpy()


def eval_basis_f64(dirs: ArrayLike, order: int) -> np.ndarray:
    """Float64 numpy basis ``[N, (order+1)**2]`` by the same recurrence, for host-side work.

    Any order >= 0 (not bounded by :data:`MAX_ORDER`).
    """
    d = check_directions("dirs", dirs)
    order = int(order)
    x, y, z = d[:, 0], d[:, 1], d[:, 2]
    out = np.zeros((d.shape[0], (order + 1) ** 2))
    pmm = np.full(d.shape[0], 1.0 / math.sqrt(4.0 * math.pi))
    cm, sm = np.ones_like(x), np.zeros_like(x)
    for m in range(order + 1):
        if m > 0:
            pmm = pmm * math.sqrt((2 * m + 1) / (2 * m))
            cm, sm = x * cm - y * sm, x * sm + y * cm
        p2, p1 = None, pmm
        for l in range(m, order + 1):
            if l == m:
                p = pmm
            elif l == m + 1:
                p = math.sqrt(2 * m + 3) * z * pmm
            else:
                a = math.sqrt((4 * l * l - 1) / (l * l - m * m))
                b = math.sqrt(((l - 1) ** 2 - m * m) / (4 * (l - 1) ** 2 - 1))
                p = a * (z * p1 - b * p2)
            if l > m:
                p2, p1 = p1, p
            c = l * (l + 1)
            if m == 0:
                out[:, c] = p
            else:
                out[:, c + m] = math.sqrt(2.0) * p * cm
                out[:, c - m] = math.sqrt(2.0) * p * sm
    return out


# --------------------------------------------------------------------------- projection


#: Fewest projection blocks worth a CPU thread of their own (smaller launches stay on one).
_MIN_BLOCKS_PER_THREAD = 16


def _block(dev) -> int:
    return ksh.PROJECTION_BLOCK_CUDA if dev.is_cuda else ksh.PROJECTION_BLOCK


def _reduce(partials: wp.array, dev, threads, flat: bool, as_warp: bool):
    """Sum the per-block partials ``[B, coeff_count, C]`` in a fixed order, level by level.

    Returns numpy float64 ``[coeff_count, C]``, or a float32 Warp array for Warp inputs.
    """
    out32 = None
    while partials.shape[0] > 1 or out32 is None:
        groups = -(-partials.shape[0] // ksh.REDUCE_GROUP)
        shape = (groups, partials.shape[1], partials.shape[2])
        out = wp.empty(shape, dtype=wp.float64, device=dev)
        out32 = wp.empty(shape, dtype=wp.float32, device=dev)
        launch_split(ksh.reduce_partials_kernel, groups * shape[1] * shape[2], [partials, ksh.REDUCE_GROUP],
                     [out, out32], device=dev, min_chunk=4096, **split_threads(threads))
        partials = out
    count, channels = partials.shape[1], partials.shape[2]
    if as_warp:
        return out32.reshape((count,)) if flat else out32.reshape((count, channels))
    a = partials.numpy()[0]
    return a[:, 0] if flat else a


def project_samples(dirs: SHArray, values: SHArray, weights: SHArray, order: int, *, device: DeviceLike = None,
                    threads: int | None = None) -> np.ndarray | wp.array:
    """Project weighted samples: ``L_lm = sum_s weights[s] values[s] Y_lm(dirs[s])``.

    ``dirs`` ``[N, 3]``, ``values`` ``[N, C]`` (or ``[N]``), ``weights`` ``[N]`` (for a Monte
    Carlo estimate, ``1 / (N pdf)``). Returns ``[(order+1)**2, C]`` float64 (``[(order+1)**2]``
    for 1-D ``values``; a float32 Warp array for Warp inputs).
    """
    order = check_order(order)
    dev = device_for(device, dirs, values, weights)
    dirs_w = dirs_to_device("dirs", dirs, dev)
    n = dirs_w.shape[0]
    values_w = device_f32(values, dev, 2)
    flat = False
    if values_w is None:
        v = check_array("values", values, dtype=np.float32)
        flat = v.ndim == 1
        if flat:
            v = v[:, None]
        if v.ndim != 2 or v.shape[0] != n:
            raise InvalidArgumentError(
                "values", f"must have shape [{n}] or [{n}, C] to match dirs, got {list(np.shape(values))}")
        values_w = wp.array(np.ascontiguousarray(v), dtype=wp.float32, device=dev)
    elif values_w.shape[0] != n:
        raise InvalidArgumentError("values", f"must have {n} rows to match dirs, got {list(values_w.shape)}")
    if not 1 <= values_w.shape[1] <= MAX_PROJECTION_CHANNELS:
        raise InvalidArgumentError("values", f"must have 1..{MAX_PROJECTION_CHANNELS} channels, got {values_w.shape[1]}")
    weights_w = device_f32(weights, dev, 1)
    if weights_w is None:
        weights_w = wp.array(check_array("weights", weights, shape=(n,), dtype=np.float32), dtype=wp.float32, device=dev)
    elif weights_w.shape[0] != n:
        raise InvalidArgumentError("weights", f"must have shape [{n}] to match dirs, got {list(weights_w.shape)}")
    channels = values_w.shape[1]
    block = _block(dev)
    blocks = max(1, -(-n // block))
    partials = wp.zeros((blocks, cv.coeff_count(order), channels), dtype=wp.float64, device=dev)
    kernel = ksh.project_samples_kernel(order, channels)
    launch_split(kernel, blocks, [dirs_w, values_w, weights_w, n, block], [partials], device=dev,
                 min_chunk=_MIN_BLOCKS_PER_THREAD, **split_threads(threads))
    return _reduce(partials, dev, threads, flat, wants_warp(dirs, values, weights))


def project_latlong(image: SHArray, order: int, *, device: DeviceLike = None,
                    threads: int | None = None) -> np.ndarray | wp.array:
    """Project a lat-long image ``[H, W, C]`` (or ``[H, W]``) of radiance, exact texel solid angles.

    ``L_lm = sum_texels L Y_lm(d_texel) dOmega_texel`` with the texel centres and solid
    angles of :mod:`shprobe.conventions`. Returns ``[(order+1)**2, C]`` float64 (1-D for a
    2-D image; a float32 Warp array for a Warp input).
    """
    order = check_order(order)
    dev = device_for(device, image)
    img_w = device_f32(image, dev, 3)
    flat = False
    if img_w is None:
        img = check_array("image", image, dtype=np.float32)
        flat = img.ndim == 2
        if flat:
            img = img[:, :, None]
        if img.ndim != 3:
            raise InvalidArgumentError("image", f"must have shape [H, W, C] or [H, W], got {list(np.shape(image))}")
        img_w = wp.array(np.ascontiguousarray(img), dtype=wp.float32, device=dev)
    h, w, channels = img_w.shape
    if h < 1 or w < 1 or channels < 1:
        raise InvalidArgumentError("image", f"has an empty axis, shape {list(img_w.shape)}")
    if channels > MAX_PROJECTION_CHANNELS:
        raise InvalidArgumentError("image", f"must have 1..{MAX_PROJECTION_CHANNELS} channels, got {channels}")
    block = _block(dev)
    blocks = max(1, -(-(h * w) // block))
    partials = wp.zeros((blocks, cv.coeff_count(order), channels), dtype=wp.float64, device=dev)
    launch_split(ksh.project_latlong_kernel(order, channels), blocks, [img_w, block], [partials], device=dev,
                 min_chunk=_MIN_BLOCKS_PER_THREAD, **split_threads(threads))
    return _reduce(partials, dev, threads, flat, wants_warp(image))


