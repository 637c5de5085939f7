"""The reference's real SH basis, to order 8, kept apart from :mod:`shprobe.sh` so that the reference
depends on no Warp code."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike
from scipy.special import sph_harm_y

from .options import _check_order

def sh_basis(dirs: ArrayLike, order: int) -> np.ndarray:
    """Real orthonormal SH ``[N, (order+1)**2]`` float64 of unit ``dirs [N, 3]`` (``order <= 8``).

    The basis of :mod:`shprobe.conventions` (no Condon-Shortley phase, polar axis z, index
    ``l*(l+1)+m``): bands 0..4 in the polynomial forms of Sloan's "Stupid SH Tricks", appendix
    A1; bands 5..8 from SciPy's complex harmonics (:func:`_real_band`). Kept separate from
    :mod:`shprobe.sh` so the reference depends on no Warp code.
    """
    order = _check_order(order)
    d = np.asarray(dirs, dtype=np.float64)
    x, y, z = d[:, 0], d[:, 1], d[:, 2]
    pi = np.pi
    cols = [np.full_like(x, 0.5 * np.sqrt(1.0 / pi))]
    if order >= 1:
        c1 = np.sqrt(3.0 / (4.0 * pi))
        cols += [c1 * y, c1 * z, c1 * x]
    if order >= 2:
        c2 = 0.5 * np.sqrt(15.0 / pi)
        cols += [c2 * x * y, c2 * y * z, 0.25 * np.sqrt(5.0 / pi) * (3.0 * z * z - 1.0), c2 * x * z,
                 0.25 * np.sqrt(15.0 / pi) * (x * x - y * y)]
    if order >= 3:
        a = 0.25 * np.sqrt(35.0 / (2.0 * pi))
        b = 0.5 * np.sqrt(105.0 / pi)
        c = 0.25 * np.sqrt(21.0 / (2.0 * pi))
        e = 0.25 * np.sqrt(7.0 / pi)
        cols += [a * y * (3.0 * x * x - y * y), b * x * y * z, c * y * (5.0 * z * z - 1.0),
                 e * z * (5.0 * z * z - 3.0), c * x * (5.0 * z * z - 1.0), 0.5 * b * z * (x * x - y * y),
                 a * x * (x * x - 3.0 * y * y)]
    if order >= 4:
        a = 0.75 * np.sqrt(35.0 / pi)
        b = 0.75 * np.sqrt(35.0 / (2.0 * pi))
        c = 0.75 * np.sqrt(5.0 / pi)
        e = 0.75 * np.sqrt(5.0 / (2.0 * pi))
        g = 3.0 / 16.0 * np.sqrt(1.0 / pi)
        x2, y2, z2 = x * x, y * y, z * z
        cols += [a * x * y * (x2 - y2), b * y * z * (3.0 * x2 - y2), c * x * y * (7.0 * z2 - 1.0),
                 e * y * z * (7.0 * z2 - 3.0), g * (35.0 * z2 * z2 - 30.0 * z2 + 3.0),
                 e * x * z * (7.0 * z2 - 3.0), 0.5 * c * (x2 - y2) * (7.0 * z2 - 1.0),
                 b * x * z * (x2 - 3.0 * y2), 0.25 * a * (x2 * (x2 - 3.0 * y2) - y2 * (3.0 * x2 - y2))]
    for l in range(5, order + 1):
        cols += list(_real_band(l, d))
    return np.stack(cols, axis=1)


def _real_band(l: int, d: np.ndarray) -> np.ndarray:
    """Band ``l`` ``[2l+1, N]`` of the real basis from ``scipy.special.sph_harm_y`` (which carries the
    Condon-Shortley phase): ``sqrt(2) (-1)^m Re Y_l^m`` for ``m > 0``, ``sqrt(2) (-1)^m Im Y_l^|m|`` for
    ``m < 0``, ``Y_l^0`` for ``m = 0``; polar angle from +z, azimuth from +x towards +y."""
    theta = np.arccos(np.clip(d[:, 2], -1.0, 1.0))
    phi = np.arctan2(d[:, 1], d[:, 0])
    out = np.empty((2 * l + 1, d.shape[0]))
    out[l] = sph_harm_y(l, 0, theta, phi).real
    for m in range(1, l + 1):
        y = sph_harm_y(l, m, theta, phi) * (np.sqrt(2.0) * (-1.0) ** m)
        out[l + m], out[l - m] = y.real, y.imag
    return out

