"""Argument checking, device resolution and launch helpers shared by the host API.

Numpy goes in and out; Warp arrays are accepted as they are (no copy when already on
the launch device). Every check raises :class:`InvalidArgumentError` naming the argument.
"""

from __future__ import annotations

import math
import os
import sys
from concurrent.futures import ThreadPoolExecutor
from enum import Enum
from typing import Any, Sequence, TypeVar, Union

import numpy as np
import warp as wp
from numpy.typing import DTypeLike

from .errors import DeviceError, InvalidArgumentError
from .kernels import checks

__all__ = [
    "DeviceLike",
    "resolve_device",
    "launch_device",
    "check_array",
    "check_directions",
    "device_vec3_view",
    "to_warp",
    "to_numpy",
    "cpu_thread_count",
    "launch_split",
]

#: What a ``device=`` argument takes: None (the CPU, or where the inputs lie), a name or a Warp device.
DeviceLike = Union[str, wp.Device, None]

_E = TypeVar("_E", bound=Enum)

_initialised = False


def _init() -> None:
    global _initialised
    if not _initialised:
        # Warp's banner and per-module compile lines are noise in a library; its warnings are
        # not. $SHPROBE_WARP_LOG (debug, info, warning, error) overrides; the CLI uses error.
        level = os.environ.get("SHPROBE_WARP_LOG", "warning").upper()
        wp.config.log_level = getattr(wp, f"LOG_{level}", wp.LOG_WARNING)
        if level == "ERROR":
            _init_without_native_warnings()
        else:
            wp.init()
        _initialised = True


def _init_without_native_warnings() -> None:
    """``wp.init()`` with stderr closed: Warp's native code prints the missing-CUDA-driver
    warning unconditionally, which only clutters a CPU machine's command line."""
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 2)
            wp.init()
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def resolve_device(device: DeviceLike = None) -> wp.context.Device:
    """A Warp device from ``None`` (CPU), a name (``"cpu"``, ``"cuda"``, ``"cuda:1"``) or a device."""
    _init()
    if device is None:
        device = "cpu"
    if isinstance(device, str) and device.startswith("cuda") and not wp.is_cuda_available():
        # asking Warp for a CUDA device without a driver prints native errors first
        raise DeviceError(f"device {device!r} is not available here (no CUDA driver or GPU)")
    try:
        return wp.get_device(device)
    except Exception as exc:  # Warp raises RuntimeError/ValueError for unknown devices
        raise DeviceError(f"device {device!r} is not available here ({exc})") from None


def is_warp_array(x: Any) -> bool:
    return isinstance(x, wp.array)


def launch_device(device: DeviceLike, *inputs: Any) -> wp.context.Device:
    """The Warp device of a call: ``device``, else that of the first Warp array among ``inputs``, else the CPU."""
    if device is None:
        for x in inputs:
            if is_warp_array(x):
                return resolve_device(x.device)
    return resolve_device(device)


#: Largest magnitude of a point or direction component: its square stays finite in float32.
FLOAT32_SAFE = 1.0e18


def as_enum(cls: type[_E], value: _E | str, name: str) -> _E:
    """``value`` as a member of the enum ``cls`` (a member, or its value, case-insensitive), or one clear
    :class:`InvalidArgumentError` naming the argument ``name`` and the choices."""
    try:
        return cls(value.value if isinstance(value, cls) else str(value).lower())
    except ValueError:
        raise InvalidArgumentError(name, f"must be one of {[m.value for m in cls]}, got {value!r}") from None


def check_array(
    name: str,
    x: Any,
    *,
    ndim: int | None = None,
    shape: Sequence[int | None] | None = None,
    dtype: DTypeLike = np.float64,
    finite: bool = True,
    nonempty: bool = False,
    bounded: bool = False,
) -> np.ndarray:
    """``x`` as a numpy array of ``dtype``, checked for shape and finiteness (and, with
    ``nonempty``, for at least one element).

    ``shape`` entries that are ``None`` match any size. Warp arrays are copied to the host.
    ``bounded`` also refuses magnitudes above :data:`FLOAT32_SAFE` (points and rays that
    float32 kernels square).
    """
    if is_warp_array(x):
        x = x.numpy()
    try:
        a = np.asarray(x)
    except Exception as exc:
        raise InvalidArgumentError(name, f"not array-like ({exc})") from None
    if a.dtype == object or not (np.issubdtype(a.dtype, np.number) or a.dtype == bool):
        raise InvalidArgumentError(name, f"must be numeric, got dtype {a.dtype}")
    if a.dtype.kind in "bc" and np.dtype(dtype).kind not in "bc":  # no silent True -> 1.0 or dropped imaginary parts
        raise InvalidArgumentError(name, f"must be real numbers, got dtype {a.dtype}")
    if shape is not None:
        ndim = len(shape)
    if ndim is not None and a.ndim != ndim:
        want = "[" + ", ".join("N" if s is None else str(s) for s in shape) + "]" if shape else f"{ndim}-D"
        raise InvalidArgumentError(name, f"must have shape {want}, got {list(a.shape)}")
    if shape is not None:
        for axis, (got, want) in enumerate(zip(a.shape, shape)):
            if want is not None and got != want:
                raise InvalidArgumentError(
                    name, f"axis {axis} must have size {want}, got shape {list(a.shape)}"
                )
    if nonempty and a.size == 0:
        raise InvalidArgumentError(name, f"is empty (shape {list(a.shape)})")
    a = a.astype(dtype, copy=False)
    if finite and np.issubdtype(a.dtype, np.floating) and not np.all(np.isfinite(a)):
        bad = int(np.count_nonzero(~np.isfinite(a)))
        raise InvalidArgumentError(name, f"holds {bad} NaN or infinite value(s)")
    if bounded:
        big = float(np.abs(a).max(initial=0.0))
        if big > FLOAT32_SAFE:
            raise InvalidArgumentError(name, f"holds a value of magnitude {big:.3g}, beyond what float32 rays and "
                                       f"kernels can square (at most {FLOAT32_SAFE:.0e})")
    return a


def check_directions(name: str, x: Any, *, normalize: bool = True, dtype: DTypeLike = np.float64) -> np.ndarray:
    """``[N, 3]`` directions, finite and non-zero; unit length if ``normalize``."""
    d = check_array(name, x, shape=(None, 3), dtype=np.float64)
    with np.errstate(over="ignore"):  # an overflowing row is handled just below
        n = np.linalg.norm(d, axis=1)
    if not np.all(np.isfinite(n)):  # finite rows whose square overflows: scale by the largest component first
        big = np.abs(d).max(axis=1)
        n = big * np.linalg.norm(d / np.where(big > 0.0, big, 1.0)[:, None], axis=1)
    if np.any(n < 1e-12):
        raise InvalidArgumentError(name, f"holds {int(np.count_nonzero(n < 1e-12))} zero-length vector(s)")
    if normalize:
        d = d / n[:, None]
    return d.astype(dtype, copy=False)


def check_device_array(name: str, x: wp.array, *, nonzero: bool = False, lo: float = -math.inf,
                       hi: float = math.inf) -> wp.array:
    """``x`` (a float32 ``vec3`` or scalar Warp array) checked where it lies, as the host checks do:
    finite, rows of length at least 1e-12 with ``nonzero``, every value in ``[lo, hi]``. One
    small kernel and a 12-byte read-back; no copy of the data."""
    count = x.shape[0]
    if count == 0:
        return x
    counts = wp.zeros(3, dtype=wp.int32, device=x.device)
    lo32, hi32 = float(max(lo, -3.0e38)), float(min(hi, 3.0e38))
    if x.dtype == wp.vec3:
        wp.launch(checks.count_invalid_vec3, dim=count, inputs=[x, 1e-24 if nonzero else -1.0, lo32, hi32],
                  outputs=[counts], device=x.device)
    else:
        wp.launch(checks.count_invalid_scalar, dim=count, inputs=[x, lo32, hi32], outputs=[counts], device=x.device)
    bad_finite, bad_zero, bad_range = (int(c) for c in counts.numpy())
    if bad_finite:
        raise InvalidArgumentError(name, f"holds {bad_finite} NaN or infinite value(s)")
    if bad_zero:
        raise InvalidArgumentError(name, f"holds {bad_zero} zero-length vector(s)")
    if bad_range:
        want = "must be non-negative" if lo == 0.0 and hi == math.inf else f"must lie in [{lo}, {hi}]"
        raise InvalidArgumentError(name, f"{want} ({bad_range} row(s) outside)")
    return x


def device_vec3_view(x: Any, device: wp.context.Device) -> wp.array | None:
    """``x`` as a vec3 array without a copy, if it is a contiguous float32 Warp array on
    ``device`` (``[N]`` vec3 or ``[N, 3]`` float32); else None."""
    if not is_warp_array(x) or x.device != device or not x.is_contiguous:
        return None
    if x.dtype == wp.vec3 and x.ndim == 1:
        return x
    if x.dtype == wp.float32 and x.ndim == 2 and x.shape[1] == 3:
        return x.view(wp.vec3)
    return None


def to_warp(x: Any, dtype: Any, device: wp.context.Device) -> wp.array:
    """A Warp array of ``dtype`` on ``device``; a matching Warp array passes through uncopied."""
    if is_warp_array(x):
        if x.device == device and x.dtype == dtype:
            return x
        x = x.numpy()
    return wp.array(np.ascontiguousarray(x), dtype=dtype, device=device)


def to_numpy(x: Any) -> np.ndarray:
    return x.numpy() if is_warp_array(x) else np.asarray(x)


def cpu_thread_count(threads: int | None = None) -> int:
    """Threads for CPU launches: ``threads``, else ``$SHPROBE_THREADS``, else every core."""
    if threads is None:
        env = os.environ.get("SHPROBE_THREADS")
        threads = int(env) if env else (os.cpu_count() or 1)
    if isinstance(threads, bool) or not isinstance(threads, (int, np.integer)):
        raise InvalidArgumentError("threads", f"must be an integer, got {threads!r}")
    if threads < 1:
        raise InvalidArgumentError("threads", f"must be at least 1, got {threads}")
    return int(threads)


def launch_split(
    kernel: wp.Kernel,
    dim: int,
    inputs: Sequence[Any],
    outputs: Sequence[Any] = (),
    *,
    device: wp.context.Device,
    threads: int | None = None,
    min_chunk: int = 1024,
) -> None:
    """Launch a 1-D ``kernel`` over ``dim`` threads, split across CPU cores.

    The kernel's first argument must be ``base: int`` and its thread index
    ``base + wp.tid()``, so every split computes exactly the same values for each index
    as a single launch. A Warp CPU launch runs on one thread and releases the GIL, so a
    thread pool of launches uses every core. On CUDA it is one launch.
    """
    if dim <= 0:
        return
    n_threads = 1 if device.is_cuda else cpu_thread_count(threads)
    n_chunks = max(1, min(n_threads, dim // max(1, min_chunk)))
    if n_chunks == 1:
        wp.launch(kernel, dim=dim, inputs=[0, *inputs], outputs=list(outputs), device=device)
        return
    # Compile before fanning out, so the threads never race on the module build.
    wp.load_module(kernel.module, device=device)
    bounds = np.linspace(0, dim, n_chunks + 1).astype(np.int64)

    def run(k: int) -> None:
        lo, hi = int(bounds[k]), int(bounds[k + 1])
        wp.launch(kernel, dim=hi - lo, inputs=[lo, *inputs], outputs=list(outputs), device=device)

    list(_pool(n_chunks).map(run, range(n_chunks)))


_pools: dict[int, ThreadPoolExecutor] = {}


def _pool(workers: int) -> ThreadPoolExecutor:
    """A long-lived pool per size: starting threads per launch costs milliseconds."""
    pool = _pools.get(workers)
    if pool is None:
        pool = _pools.setdefault(workers, ThreadPoolExecutor(max_workers=workers, thread_name_prefix="shprobe-launch"))
    return pool
