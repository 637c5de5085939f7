"""Irradiance from radiance SH (the clamped-cosine convolution) and windows against ringing
(conventions: :mod:`shprobe.sh`)."""

from __future__ import annotations

import enum
import math

import numpy as np
import warp as wp
from numpy.typing import ArrayLike

from .._arrays import DeviceLike, as_enum, check_array, launch_split
from ..errors import InvalidArgumentError
from ..kernels import sh as ksh
from .projection import (SHArray, check_coeffs, check_order, device_for, dirs_to_device, eval_basis_f64,
                            fibonacci_sphere, split_threads, wants_warp)


class WindowKind(str, enum.Enum):
    """Windows that damp high bands against ringing (Gibbs oscillation)."""

    NONE = "none"
    """No windowing: the plain truncated expansion."""
    HANN = "hann"
    """``h_l = (1 + cos(pi l / w)) / 2`` for ``l < w``, else 0."""
    LANCZOS = "lanczos"
    """``h_l = sinc(l / w) = sin(pi l / w) / (pi l / w)`` for ``l < w``, else 0."""
    AUTO = "auto"
    """The Lanczos window with the largest cutoff ``w`` (the weakest damping) for which the
    reconstruction is non-negative over a dense direction set; no window when the plain
    expansion already is."""


class WindowTarget(str, enum.Enum):
    """What the automatic window keeps non-negative."""

    IRRADIANCE = "irradiance"
    """``E(n) = sum A_l h_l L_lm Y_lm(n)``, what diffuse shading uses."""
    RADIANCE = "radiance"
    """The reconstructed radiance ``sum h_l L_lm Y_lm(w)``."""


# --------------------------------------------------------------------------- irradiance


def cosine_lobe_factors(order: int) -> np.ndarray:
    """``A_l`` for ``l = 0..order`` ``[order+1]``: ``pi, 2pi/3, pi/4, 0, -pi/24, 0, pi/64, ...``.

    Any ``order`` >= 0 (not bounded by :data:`MAX_ORDER`).
    """
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or order < 0:
        raise InvalidArgumentError("order", f"must be a non-negative integer, got {order!r}")
    return np.array([ksh.cosine_lobe_factor(l) for l in range(int(order) + 1)])


def per_coeff(band_values: np.ndarray) -> np.ndarray:
    """Band values ``[order+1]`` repeated ``2l+1`` times ``[(order+1)**2]``."""
    return np.repeat(band_values, 2 * np.arange(band_values.shape[0]) + 1)


def clamped_cosine_zonal(order: int) -> np.ndarray:
    """Zonal coefficients ``z_l`` ``[order+1]`` of ``max(0, cos(theta))`` about +z.

    ``A_l = sqrt(4 pi / (2l + 1)) z_l``, so :func:`zonal_convolve` with it is the
    irradiance transfer.
    """
    a = cosine_lobe_factors(order)
    l = np.arange(a.shape[0])
    return a / np.sqrt(4.0 * np.pi / (2 * l + 1))


def irradiance(coeffs: SHArray, normals: SHArray, *, device: DeviceLike = None,
               threads: int | None = None) -> np.ndarray | wp.array:
    """Irradiance ``E(n) = sum_lm A_l L_lm Y_lm(n)`` ``[N, C]`` (float32) at normals ``[N, 3]``.

    ``coeffs`` ``[(order+1)**2, C]`` (or 1-D, giving ``[N]``) are radiance projections.
    One kernel thread per normal.
    """
    c, order, flat = check_coeffs(coeffs)
    dev = device_for(device, coeffs, normals)
    normals_w = dirs_to_device("normals", normals, dev)
    scaled = (c * per_coeff(cosine_lobe_factors(order))[:, None]).astype(np.float32)
    n = normals_w.shape[0]
    out = wp.empty((n, c.shape[1]), dtype=wp.float32, device=dev)
    launch_split(
        ksh.irradiance_kernel(order), n,
        [wp.array(scaled, dtype=wp.float32, device=dev), normals_w],
        [out], device=dev, **split_threads(threads),
    )
    if wants_warp(coeffs, normals):
        return out.reshape((n,)) if flat else out
    a = out.numpy()
    return a[:, 0] if flat else a


def irradiance_f64(coeffs: ArrayLike, normals: ArrayLike) -> np.ndarray:
    """Float64 numpy :func:`irradiance` (host reference; any order)."""
    a = check_array("coeffs", coeffs)
    flat = a.ndim == 1
    c = a[:, None] if flat else a
    order = int(round(math.sqrt(c.shape[0]))) - 1
    if (order + 1) ** 2 != c.shape[0]:
        raise InvalidArgumentError("coeffs", f"axis 0 must hold (order+1)**2 coefficients, got {c.shape[0]}")
    y = eval_basis_f64(normals, order)
    e = y @ (c * per_coeff(cosine_lobe_factors(order))[:, None])
    return e[:, 0] if flat else e


def irradiance_matrix(coeffs: ArrayLike) -> np.ndarray:
    """Ramamoorthi-Hanrahan matrix ``M`` with ``E(n) = n^T M n``, ``n = (x, y, z, 1)``.

    ``coeffs`` ``[9, C]`` (order 2) gives ``[C, 4, 4]``; ``[9]`` gives ``[4, 4]``. The
    constants are exact (``c1 = A_2 sqrt(15/(16 pi))`` = 0.429043, ``c2`` = 0.511664,
    ``c3`` = 0.743124 (printed 0.743125 by RH), ``c4`` = 0.886227, ``c5`` = 0.247708, RH eq. 12).
    """
    c, order, flat = check_coeffs(coeffs)
    if order != 2:
        raise InvalidArgumentError("coeffs", f"the irradiance matrix needs order 2 (9 coefficients), got order {order}")
    a0, a1, a2 = cosine_lobe_factors(2)
    k22 = math.sqrt(15.0 / (16.0 * math.pi))
    k20 = math.sqrt(5.0 / (16.0 * math.pi))
    c1 = a2 * k22
    c2 = a1 * math.sqrt(3.0 / (4.0 * math.pi)) / 2.0
    c3 = 3.0 * a2 * k20
    c4 = a0 / math.sqrt(4.0 * math.pi)
    c5 = a2 * k20
    L = c.T  # [C, 9]
    m = np.zeros((c.shape[1], 4, 4))
    m[:, 0, 0] = c1 * L[:, 8]
    m[:, 1, 1] = -c1 * L[:, 8]
    m[:, 2, 2] = c3 * L[:, 6]
    m[:, 3, 3] = c4 * L[:, 0] - c5 * L[:, 6]
    m[:, 0, 1] = m[:, 1, 0] = c1 * L[:, 4]
    m[:, 0, 2] = m[:, 2, 0] = c1 * L[:, 7]
    m[:, 1, 2] = m[:, 2, 1] = c1 * L[:, 5]
    m[:, 0, 3] = m[:, 3, 0] = c2 * L[:, 3]
    m[:, 1, 3] = m[:, 3, 1] = c2 * L[:, 1]
    m[:, 2, 3] = m[:, 3, 2] = c2 * L[:, 2]
    return m[0] if flat else m


# --------------------------------------------------------------------------- windows


def _check_cutoff(order: int, cutoff) -> float:
    w = float(order + 1) if cutoff is None else float(cutoff)
    if not np.isfinite(w) or w <= 0.0:
        raise InvalidArgumentError("cutoff", f"must be a positive band count, got {cutoff!r}")
    return w


def hann_window(order: int, cutoff: float | None = None) -> np.ndarray:
    """Hann window ``[order+1]``: ``(1 + cos(pi l / w)) / 2`` for ``l < w``, else 0; ``w`` defaults to ``order + 1``."""
    order = check_order(order)
    w = _check_cutoff(order, cutoff)
    l = np.arange(order + 1, dtype=np.float64)
    return np.where(l < w, 0.5 * (1.0 + np.cos(np.pi * l / w)), 0.0)


def lanczos_window(order: int, cutoff: float | None = None) -> np.ndarray:
    """Lanczos (sigma) window ``[order+1]``: ``sin(pi l / w) / (pi l / w)`` for ``l < w``, else 0; ``w`` defaults to ``order + 1``."""
    order = check_order(order)
    w = _check_cutoff(order, cutoff)
    l = np.arange(order + 1, dtype=np.float64)
    return np.where(l < w, np.sinc(l / w), 0.0)


def window_factors(kind: WindowKind | str, order: int, cutoff: float | None = None) -> np.ndarray:
    """Per-band factors ``[order+1]`` of a :class:`WindowKind` other than AUTO."""
    kind = as_enum(WindowKind, kind, "kind")
    if kind is WindowKind.NONE:
        return np.ones(check_order(order) + 1)
    if kind is WindowKind.HANN:
        return hann_window(order, cutoff)
    if kind is WindowKind.LANCZOS:
        return lanczos_window(order, cutoff)
    raise InvalidArgumentError("kind", "the auto window has no fixed factors; use auto_window_cutoff")


#: Directions on which the automatic window requires non-negativity.
AUTO_WINDOW_DIRECTIONS = 8192


def auto_window_cutoff(coeffs: ArrayLike, *, target: WindowTarget | str = WindowTarget.IRRADIANCE,
                       directions: int = AUTO_WINDOW_DIRECTIONS) -> float:
    """Largest Lanczos cutoff ``w`` for which every channel's reconstruction is non-negative.

    Like Filament's ``cmgen --sh-window auto`` (a bisection on the window's cutoff band,
    one cutoff shared by all channels so colours are not shifted), but for any order and
    with the minimum taken over ``directions`` spherical-Fibonacci directions. Returns
    ``inf`` when the plain expansion is already non-negative there. Raises
    :class:`InvalidArgumentError` when a channel's mean is negative (no window helps).
    """
    c, order, _ = check_coeffs(coeffs)
    try:
        target = WindowTarget(target.value if isinstance(target, WindowTarget) else str(target).lower())
    except ValueError:
        raise InvalidArgumentError("target", f"must be irradiance or radiance, got {target!r}") from None
    y = eval_basis_f64(fibonacci_sphere(directions), order)
    if target is WindowTarget.IRRADIANCE:
        y = y * per_coeff(cosine_lobe_factors(order))[None, :]
    if np.any(c[0] < 0.0):
        raise InvalidArgumentError("coeffs", "a channel has a negative mean (L_00 < 0); no window makes it non-negative")
    scale = np.maximum(np.abs(c).max(axis=0), 1e-300)

    def min_value(w: float) -> float:
        h = per_coeff(np.ones(order + 1) if not np.isfinite(w) else lanczos_window(order, w))
        return float(((y * h[None, :]) @ (c / scale)).min())

    if min_value(np.inf) >= 0.0:
        return math.inf
    lo = 1.0  # only band 0 survives: a non-negative constant
    hi = 4.0 * (order + 1) + 1.0
    while min_value(hi) >= 0.0:
        lo, hi = hi, 2.0 * hi
        if hi > 1e7:
            return lo
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if min_value(mid) >= 0.0:
            lo = mid
        else:
            hi = mid
        if hi - lo < 1e-6 * hi:
            break
    return lo


def window(coeffs: SHArray, kind: WindowKind | str = WindowKind.LANCZOS, *, cutoff: float | None = None,
           target: WindowTarget | str = WindowTarget.IRRADIANCE, device: DeviceLike = None) -> np.ndarray | wp.array:
    """Windowed coefficients (same shape): each band scaled by the window's ``h_l``.

    ``kind``: a :class:`WindowKind` or its name. ``cutoff`` (bands, default ``order + 1``)
    sets HANN and LANCZOS; AUTO chooses it with :func:`auto_window_cutoff` for ``target``.
    A few numbers per band, so it is computed in float64 on the host: numpy in gives float64
    numpy out (``device`` unused); a Warp array in gives a float32 Warp array on its device
    (or on ``device``).
    """
    as_warp = wants_warp(coeffs)
    dev = device_for(device, coeffs) if as_warp else None  # numpy in: no device is touched
    c, order, flat = check_coeffs(coeffs)
    kind = as_enum(WindowKind, kind, "kind")
    if kind is WindowKind.AUTO:
        if cutoff is not None:
            raise InvalidArgumentError("cutoff", "the auto window chooses its own cutoff")
        w = auto_window_cutoff(c, target=target)
        h = np.ones(order + 1) if not np.isfinite(w) else lanczos_window(order, w)
    else:
        h = window_factors(kind, order, cutoff)
    out = c * per_coeff(h)[:, None]
    out = out[:, 0] if flat else out
    if as_warp:
        return wp.array(np.ascontiguousarray(out, dtype=np.float32), dtype=wp.float32, device=dev)
    return out
