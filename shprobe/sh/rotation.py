"""Zonal harmonics and rotations of SH expansions (conventions: :mod:`shprobe.sh`)."""

from __future__ import annotations

import math

import numpy as np
import warp as wp
from numpy.typing import ArrayLike

from .. import conventions as cv
from .._arrays import DeviceLike, check_array, check_directions, launch_split, to_warp
from ..errors import InvalidArgumentError
from ..kernels import sh as ksh
from .filters import per_coeff
from .projection import (SHArray, check_coeffs, check_order, device_for, eval_basis_f64, order_of, split_threads,
                            wants_warp)


# --------------------------------------------------------------------------- zonal harmonics


def _check_zonal(zonal, name: str) -> tuple[np.ndarray, int, bool]:
    z = check_array(name, zonal)
    if z.ndim not in (1, 2) or z.shape[0] < 1:
        raise InvalidArgumentError(name, f"must have shape [order+1] or [order+1, C], got {list(z.shape)}")
    flat = z.ndim == 1
    return (z[:, None] if flat else z), z.shape[0] - 1, flat


def zonal_rotate(zonal: ArrayLike, direction: ArrayLike) -> np.ndarray:
    """Coefficients of a zonal function turned so its axis (+z) points along ``direction``.

    ``zonal`` ``[order+1]`` (or ``[order+1, C]``) holds ``z_l``; returns
    ``c_lm = sqrt(4 pi / (2l+1)) z_l Y_lm(n)``, ``[(order+1)**2]`` (or ``[.., C]``), float64.
    """
    z, order, flat = _check_zonal(zonal, "zonal")
    n = check_directions("direction", np.reshape(check_array("direction", direction), (-1, 3)))
    if n.shape[0] != 1:
        raise InvalidArgumentError("direction", "must be one direction [3]")
    l = np.arange(order + 1)
    scale = np.sqrt(4.0 * np.pi / (2 * l + 1))[:, None] * z
    out = _per_coeff_2d(scale) * eval_basis_f64(n, order)[0][:, None]
    return out[:, 0] if flat else out


def _per_coeff_2d(band_values: np.ndarray) -> np.ndarray:
    return np.repeat(band_values, 2 * np.arange(band_values.shape[0]) + 1, axis=0)


def zonal_convolve(coeffs: ArrayLike, kernel: ArrayLike) -> np.ndarray:
    """Convolve an SH function with a zonal kernel: ``(f*h)_lm = sqrt(4 pi / (2l+1)) h_l f_lm``.

    ``coeffs`` ``[(order+1)**2, C]`` or ``[(order+1)**2]``; ``kernel`` ``[order+1]`` holds the
    kernel's zonal coefficients ``h_l`` (bands beyond it count as zero). Float64.
    """
    c, order, flat = check_coeffs(coeffs)
    h = check_array("kernel", kernel)
    if h.ndim != 1 or h.shape[0] < 1:
        raise InvalidArgumentError("kernel", f"must have shape [bands], got {list(h.shape)}")
    hz = np.zeros(order + 1)
    k = min(order + 1, h.shape[0])
    hz[:k] = h[:k]
    l = np.arange(order + 1)
    out = c * per_coeff(np.sqrt(4.0 * np.pi / (2 * l + 1)) * hz)[:, None]
    return out[:, 0] if flat else out


# --------------------------------------------------------------------------- rotation


def rotation_from_quaternion(q: ArrayLike) -> np.ndarray:
    """The 3x3 rotation of a unit quaternion ``q = (w, x, y, z)`` (scalar first; normalised here)."""
    qa = check_array("q", q, shape=(4,))
    norm = np.linalg.norm(qa)
    if norm < 1e-12:
        raise InvalidArgumentError("q", "is the zero quaternion")
    w, x, y, z = qa / norm
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def _check_rotation(R, name: str = "R") -> np.ndarray:
    a = check_array(name, R)
    if a.shape == (4,):
        return rotation_from_quaternion(a)
    if a.shape != (3, 3):
        raise InvalidArgumentError(name, f"must be a 3x3 rotation matrix or a quaternion [4], got shape {list(a.shape)}")
    err = np.abs(a @ a.T - np.eye(3)).max()
    if err > 1e-5:
        raise InvalidArgumentError(name, f"is not orthonormal (|R R^T - I| = {err:.3g})")
    det = np.linalg.det(a)
    if det < 0:
        raise InvalidArgumentError(name, f"is a reflection (det = {det:.6f}), not a rotation")
    return a


def _ir_band(l: int, r1: np.ndarray, prev: np.ndarray) -> np.ndarray:
    """Band ``l`` rotation from band 1 ``r1`` and band ``l-1`` ``prev`` (Ivanic & Ruedenberg 1996/1998).

    Matrices are indexed ``[m + l, n + l]``. Uses the corrected ``V``/``W`` terms of the
    1998 erratum (the ``m = +-1`` cases carry ``sqrt(2)`` / ``(1 - delta)`` factors).
    """

    def r(i, j):  # band-1 element, centred indices -1..1
        return r1[i + 1, j + 1]

    def rp(a, b):  # band l-1 element, centred indices
        return prev[a + l - 1, b + l - 1]

    def P(i, a, b):
        if b == l:
            return r(i, 1) * rp(a, l - 1) - r(i, -1) * rp(a, -l + 1)
        if b == -l:
            return r(i, 1) * rp(a, -l + 1) + r(i, -1) * rp(a, l - 1)
        return r(i, 0) * rp(a, b)

    out = np.zeros((2 * l + 1, 2 * l + 1))
    for m in range(-l, l + 1):
        d = 1.0 if m == 0 else 0.0
        am = abs(m)
        for n in range(-l, l + 1):
            denom = 2 * l * (2 * l - 1) if abs(n) == l else (l + n) * (l - n)
            u = math.sqrt((l + m) * (l - m) / denom)
            v = 0.5 * math.sqrt((1 + d) * (l + am - 1) * (l + am) / denom) * (1 - 2 * d)
            w = -0.5 * math.sqrt((l - am - 1) * (l - am) / denom) * (1 - d)
            total = 0.0
            if u != 0.0:
                total += u * P(0, m, n)
            if v != 0.0:
                if m == 0:
                    vv = P(1, 1, n) + P(-1, -1, n)
                elif m > 0:
                    d1 = 1.0 if m == 1 else 0.0
                    vv = P(1, m - 1, n) * math.sqrt(1 + d1) - P(-1, -m + 1, n) * (1 - d1)
                else:
                    d1 = 1.0 if m == -1 else 0.0
                    vv = P(1, m + 1, n) * (1 - d1) + P(-1, -m - 1, n) * math.sqrt(1 + d1)
                total += v * vv
            if w != 0.0:
                if m > 0:
                    ww = P(1, m + 1, n) + P(-1, -m - 1, n)
                else:
                    ww = P(1, m - 1, n) - P(-1, -m + 1, n)
                total += w * ww
            out[m + l, n + l] = total
    return out


def rotation_matrix(R: ArrayLike, order: int) -> np.ndarray:
    """Block-diagonal SH rotation ``[(order+1)**2, (order+1)**2]`` (float64) of a 3x3 rotation or quaternion.

    ``rotation_matrix(R, order) @ coeffs`` are the coefficients of ``g(w) = f(R^T w)``.
    Built band by band with the Ivanic-Ruedenberg recurrence (with its erratum), in float64 on
    the host (it has no ``device=``); :func:`rotate` applies it on a device.
    """
    order = check_order(order)
    rot = _check_rotation(R)
    n = cv.coeff_count(order)
    out = np.zeros((n, n))
    out[0, 0] = 1.0
    if order == 0:
        return out
    # band 1 is R itself in the (y, z, x) order of m = -1, 0, 1
    perm = [1, 2, 0]
    band = rot[np.ix_(perm, perm)]
    r1 = band
    out[1:4, 1:4] = band
    for l in range(2, order + 1):
        band = _ir_band(l, r1, band)
        out[l * l:(l + 1) ** 2, l * l:(l + 1) ** 2] = band
    return out


def rotate(coeffs: SHArray, R: ArrayLike, *, device: DeviceLike = None,
           threads: int | None = None) -> np.ndarray | wp.array:
    """Coefficients of the function turned by ``R``: ``g(w) = f(R^T w)``.

    ``coeffs`` ``[coeff_count]``, ``[coeff_count, C]`` or ``[set_count, coeff_count, C]`` (many
    sets at once, one Warp launch); ``R`` a 3x3 rotation or a quaternion ``(w, x, y, z)``.
    Returns the same shape (float32; a Warp array for a Warp input).
    """
    as_warp = wants_warp(coeffs)
    dev = device_for(device, coeffs)
    if as_warp and coeffs.ndim == 3 and coeffs.dtype == wp.float32:
        order = order_of(coeffs.shape[1])
        c3 = to_warp(coeffs, wp.float32, dev)
        shape = tuple(coeffs.shape)
    else:
        a = check_array("coeffs", coeffs)
        if a.ndim not in (1, 2, 3):
            raise InvalidArgumentError("coeffs", f"must have shape [coeff_count], [coeff_count, C] or [set_count, coeff_count, C], got {list(a.shape)}")
        shape = a.shape
        a3 = a.reshape((1, a.shape[0], 1)) if a.ndim == 1 else (a[None] if a.ndim == 2 else a)
        order = order_of(a3.shape[1])
        if a3.shape[2] == 0 or a3.shape[0] == 0:
            raise InvalidArgumentError("coeffs", f"has an empty axis, shape {list(a.shape)}")
        c3 = wp.array(np.ascontiguousarray(a3, dtype=np.float32), dtype=wp.float32, device=dev)
    mat = wp.array(rotation_matrix(R, order).astype(np.float32), dtype=wp.float32, device=dev)
    out = wp.empty(c3.shape, dtype=wp.float32, device=dev)
    total = c3.shape[0] * c3.shape[1] * c3.shape[2]
    launch_split(ksh.rotate_kernel, total, [mat, c3], [out], device=dev, **split_threads(threads))
    if as_warp:
        return out.reshape(shape)
    return out.numpy().reshape(shape)


