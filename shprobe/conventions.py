"""The conventions every part of shprobe follows, stated once.

Frame and units
---------------
World frame right-handed, **+y up**, lengths in metres, as glTF 2.0 (Khronos, glTF 2.0
specification, section 3.4 "Coordinate System and Units"). Radiance is linear RGB
(Rec. 709 primaries), in W/(sr m^2) per channel; irradiance in W/m^2.

Spherical harmonics
-------------------
Real, orthonormal spherical harmonics on the unit sphere,
``integral Y_lm(w) Y_l'm'(w) dw = delta_ll' delta_mm'``, **without** the
Condon-Shortley phase, written directly on world x, y, z, as in P.-P. Sloan,
"Stupid Spherical Harmonics (SH) Tricks" (GDC 2008, appendix A1) and R. Ramamoorthi and
P. Hanrahan, "An Efficient Representation for Irradiance Environment Maps" (SIGGRAPH 2001):

    Y(0, 0) = 0.282095
    Y(1,-1) = 0.488603 y      Y(1, 0) = 0.488603 z      Y(1, 1) = 0.488603 x
    Y(2,-2) = 1.092548 xy     Y(2,-1) = 1.092548 yz     Y(2, 0) = 0.315392 (3z^2 - 1)
    Y(2, 1) = 1.092548 xz     Y(2, 2) = 0.546274 (x^2 - y^2)

so the polar axis of the basis is world **z** and the azimuth is measured in the x-y
plane from +x towards +y (this is the textbook basis; it is independent of which axis is
"up" in the scene). Coefficients are stored flat at index ``l*(l+1) + m``;
``order`` L means bands 0..L, i.e. ``(L+1)**2`` coefficients.

A stored coefficient is the projection of radiance,
``L_lm = integral L(w) Y_lm(w) dw``; it is never pre-multiplied by pi or by the
cosine-lobe factors. Irradiance applies them: ``E(n) = sum_lm A_l L_lm Y_lm(n)`` with
``A_0 = pi``, ``A_1 = 2 pi / 3``, ``A_2 = pi / 4`` (Ramamoorthi & Hanrahan, eq. 8-9).

Rotation: ``rotate(coeffs, R)`` returns the coefficients of ``g(w) = f(R^T w)``, the
function turned by the 3x3 rotation R (J. Ivanic and K. Ruedenberg, J. Phys. Chem. 100
(1996) 6342, with the erratum in J. Phys. Chem. A 102 (1998) 9099).

Lat-long (equirectangular) images
---------------------------------
An ``[H, W, C]`` image, row 0 at the top. The texel in column ``i`` and row ``j`` has its
centre at ``u = (i + 0.5) / W``, ``v = (j + 0.5) / H``; ``u`` and ``v`` run over [0, 1].
With polar angle ``theta = pi v`` from +y and azimuth ``phi = 2 pi (u - 0.5)``:

    d = (sin(theta) sin(phi), cos(theta), -sin(theta) cos(phi))

* ``v = 0`` (top row) is straight up, +y; ``v = 1`` straight down, -y;
* the image centre ``u = 0.5, v = 0.5`` looks along **-z** (glTF's forward);
* ``u = 0.75`` is +x and ``u = 0.25`` is -x, so ``u`` runs from -z towards +x, the
  panorama seen from inside, unmirrored (a viewer facing -z with +y up has +x on the
  right); the seam ``u = 0 = 1`` is +z.

Texel ``(i, j)`` covers the exact solid angle
``(2 pi / W) (cos(pi j / H) - cos(pi (j + 1) / H))``; these sum to 4 pi.
Rotating an environment by ``rotation`` radians about +y turns every direction by
``R_y(rotation)`` (right-handed, counter-clockwise seen from above).

Octahedral maps
---------------
Per-probe direction maps (the hit-distance moments of the visibility test) use the
octahedral parametrisation of Z. H. Cigolle et al., "A Survey of Efficient Representations
for Independent Unit Vectors" (JCGT 3(2), 2014), as DDGI does (Majercik et al., JCGT 8(2),
2019), in the probe volume's frame with **z** as the pole:

    o = (x, y) / (|x| + |y| + |z|);   for z < 0:  o = (1 - |o_y|, 1 - |o_x|) * sign(o)

(``sign(0) = +1``), so ``o`` covers ``[-1, 1]^2``: the centre is +z, the four corners -z.
An ``N x N`` map ``[N, N, C]`` has texel ``[j, i]`` (row ``j`` along ``o_y``, column
``i`` along ``o_x``) centred at ``o = (2 (i + 0.5) / N - 1, 2 (j + 0.5) / N - 1)``. It is
stored with a one-texel border, ``[N + 2, N + 2, C]``, that repeats the texels across the
map's folds (each edge mirrored about its middle, each corner the opposite corner), so a
bilinear lookup at ``x = (o_x + 1) N / 2 + 0.5`` (and likewise ``y``) in the bordered map
never reads outside it and is continuous across the folds.

Everything here is float64 numpy; the Warp kernels mirror it in
:mod:`shprobe.kernels.latlong` and :mod:`shprobe.kernels.octahedral`, and
``tests/test_conventions.py`` pins both.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

__all__ = [
    "UP",
    "coeff_count",
    "sh_index",
    "sh_lm",
    "latlong_to_direction",
    "direction_to_latlong",
    "latlong_texel_directions",
    "latlong_texel_solid_angles",
    "rotation_y",
    "luminance",
    "LUMINANCE_WEIGHTS",
    "octahedral_encode",
    "octahedral_decode",
    "octahedral_texel_directions",
    "octahedral_add_border",
    "octahedral_sample",
]

UP = np.array([0.0, 1.0, 0.0])

#: Rec. 709 / sRGB relative luminance weights of linear RGB.
LUMINANCE_WEIGHTS = np.array([0.2126, 0.7152, 0.0722])


def coeff_count(order: int) -> int:
    """Number of coefficients of an SH expansion through band ``order``: ``(order+1)**2``."""
    return (int(order) + 1) ** 2


def sh_index(l: int, m: int) -> int:
    """Flat index of coefficient (l, m): ``l*(l+1) + m``."""
    if not -l <= m <= l:
        raise ValueError(f"m={m} outside [-{l}, {l}]")
    return l * (l + 1) + m


def sh_lm(index: int) -> tuple[int, int]:
    """Inverse of :func:`sh_index`: the (l, m) of a flat index."""
    l = int(np.floor(np.sqrt(index)))
    return l, index - l * (l + 1)


def latlong_to_direction(u: ArrayLike, v: ArrayLike) -> np.ndarray:
    """Unit directions ``[..., 3]`` of lat-long coordinates ``u, v`` in [0, 1]."""
    u = np.asarray(u, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    theta = np.pi * v
    phi = 2.0 * np.pi * (u - 0.5)
    st = np.sin(theta)
    return np.stack([st * np.sin(phi), np.cos(theta), -st * np.cos(phi)], axis=-1)


def direction_to_latlong(dirs: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Lat-long ``(u, v)`` in [0, 1] of directions ``[..., 3]`` (need not be unit)."""
    d = np.asarray(dirs, dtype=np.float64)
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    v = np.arccos(np.clip(d[..., 1], -1.0, 1.0)) / np.pi
    u = np.arctan2(d[..., 0], -d[..., 2]) / (2.0 * np.pi) + 0.5
    return np.mod(u, 1.0), v


def latlong_texel_directions(height: int, width: int) -> np.ndarray:
    """Directions ``[height, width, 3]`` of the texel centres of a lat-long image."""
    u = (np.arange(width) + 0.5) / width
    v = (np.arange(height) + 0.5) / height
    uu, vv = np.meshgrid(u, v)
    return latlong_to_direction(uu, vv)


def latlong_texel_solid_angles(height: int, width: int) -> np.ndarray:
    """Exact solid angle ``[height]`` of one texel in each row (equal along a row)."""
    edges = np.cos(np.pi * np.arange(height + 1) / height)
    return (2.0 * np.pi / width) * (edges[:-1] - edges[1:])


def rotation_y(angle: float) -> np.ndarray:
    """Right-handed rotation by ``angle`` radians about +y, ``[3, 3]`` float64."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def luminance(rgb: ArrayLike) -> np.ndarray:
    """Relative luminance ``[...]`` of linear RGB ``[..., 3]``."""
    return np.asarray(rgb, dtype=np.float64) @ LUMINANCE_WEIGHTS


def _sign_not_zero(x: np.ndarray) -> np.ndarray:
    return np.where(x >= 0.0, 1.0, -1.0)


def octahedral_encode(dirs: ArrayLike) -> np.ndarray:
    """Octahedral coordinates ``[..., 2]`` in ``[-1, 1]^2`` of directions ``[..., 3]`` (need not be unit)."""
    d = np.asarray(dirs, dtype=np.float64)
    o = d[..., :2] / np.sum(np.abs(d), axis=-1, keepdims=True)
    folded = (1.0 - np.abs(o[..., ::-1])) * _sign_not_zero(o)
    return np.where(d[..., 2:3] < 0.0, folded, o)


def octahedral_decode(coords: ArrayLike) -> np.ndarray:
    """Unit directions ``[..., 3]`` of octahedral coordinates ``[..., 2]`` (inverse of :func:`octahedral_encode`)."""
    o = np.asarray(coords, dtype=np.float64)
    z = 1.0 - np.abs(o[..., 0]) - np.abs(o[..., 1])
    xy = np.where((z < 0.0)[..., None], (1.0 - np.abs(o[..., ::-1])) * _sign_not_zero(o), o)
    d = np.concatenate([xy, z[..., None]], axis=-1)
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def octahedral_texel_directions(size: int) -> np.ndarray:
    """Directions ``[size, size, 3]`` of the texel centres of an unbordered ``size x size`` map."""
    c = 2.0 * (np.arange(size) + 0.5) / size - 1.0
    ox, oy = np.meshgrid(c, c)  # [j, i]: row j along o_y, column i along o_x
    return octahedral_decode(np.stack([ox, oy], axis=-1))


def octahedral_add_border(maps: ArrayLike) -> np.ndarray:
    """Maps ``[..., N, N, C]`` with the one-texel fold border added: ``[..., N + 2, N + 2, C]``."""
    m = np.asarray(maps)
    n = m.shape[-2]
    out = np.empty(m.shape[:-3] + (n + 2, n + 2, m.shape[-1]), dtype=m.dtype)
    out[..., 1:-1, 1:-1, :] = m
    out[..., 0, 1:-1, :] = m[..., 0, ::-1, :]  # top row: the first row mirrored
    out[..., -1, 1:-1, :] = m[..., -1, ::-1, :]  # bottom row
    out[..., 1:-1, 0, :] = m[..., ::-1, 0, :]  # left column: the first column mirrored
    out[..., 1:-1, -1, :] = m[..., ::-1, -1, :]  # right column
    out[..., 0, 0, :] = m[..., -1, -1, :]  # corners: the opposite corner
    out[..., 0, -1, :] = m[..., -1, 0, :]
    out[..., -1, 0, :] = m[..., 0, -1, :]
    out[..., -1, -1, :] = m[..., 0, 0, :]
    return out


def octahedral_sample(maps: ArrayLike, index: ArrayLike, dirs: ArrayLike) -> np.ndarray:
    """Bilinear lookup ``[M, C]`` in bordered maps ``[P, N + 2, N + 2, C]``: map ``index[m]`` along ``dirs[m]``."""
    maps = np.asarray(maps, dtype=np.float64)
    n = maps.shape[-2] - 2
    o = octahedral_encode(dirs)
    x = (o[..., 0] + 1.0) * (0.5 * n) + 0.5
    y = (o[..., 1] + 1.0) * (0.5 * n) + 0.5
    x0 = np.clip(np.floor(x).astype(np.int64), 0, n)
    y0 = np.clip(np.floor(y).astype(np.int64), 0, n)
    fx, fy = (x - x0)[..., None], (y - y0)[..., None]
    p = np.asarray(index, dtype=np.int64)
    top = maps[p, y0, x0] * (1.0 - fx) + maps[p, y0, x0 + 1] * fx
    bottom = maps[p, y0 + 1, x0] * (1.0 - fx) + maps[p, y0 + 1, x0 + 1] * fx
    return top * (1.0 - fy) + bottom * fy
