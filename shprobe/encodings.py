"""Irradiance encodings of a distant light field, side by side, and the bright lights taken out of the SH.

An encoding stores a light field (a lat-long map, or radiance samples) as a flat float32
parameter vector and gives back the irradiance ``E(n)`` on a surface of normal ``n``. The
kinds (:class:`EncodingKind`), with the floats they store for RGB:

``l1``, ``l2``, ``l3``, ``l4`` (12, 27, 48, 75)
    The SH projection through band L (:mod:`shprobe.sh`). ``l3`` gives exactly the irradiance
    of ``l2`` (``A_3 = 0``); ``l4`` is a reference.
``l2-window`` (27)
    L2 with the window of :attr:`EncodeOptions.window` (auto: the weakest Lanczos window that
    keeps the irradiance non-negative, none where it already is).
``zh3``, ``zh3-lum`` (15)
    L1 plus one zonal band-2 coefficient per channel about the L1 axis (the channel's own, or
    the luminance's, which keeps colours from fringing), the least-squares fit of the L2 band:
    ``z = sqrt(4 pi / 5) sum_m L_2m Y_2m(a)`` (T. Roughton et al., "ZH3: Quadratic Zonal
    Harmonics", I3D 2024).
``zh3-hallucinate`` (12)
    L1 only; the decoder guesses the zonal coefficient from L1 (the same paper).
``l2+caps`` (27 + 6 k)
    k = :attr:`CapOptions.max_caps` (at most 4) cap slots, each a uniform spherical cap light:
    axis (2 floats, octahedral), half-angle (1), RGB radiance (3); plus the L2 projection of
    what the caps leave.

Layouts and the Warp decoders are in :mod:`shprobe.kernels.encodings`.

Cap lights (``l2+caps``). Candidates are the texels (samples) whose luminance exceeds
:attr:`CapOptions.threshold` times the map's mean radiance, ``(luminous power) / (4 pi)``, so
at most ``1 / threshold`` of the sphere can qualify. Greedily, the brightest free candidate
seeds a cluster of every free candidate within :attr:`CapOptions.cluster_radius` of it; the
``max_caps`` clusters of most power are kept, and while slots are left the kept cluster least
like a point (the largest ``P - |m|``, its power ``P = sum L w`` less the length of its first
moment ``m = sum L w d``) is cut in two across its principal axis. So a map with any candidate
fills every slot (two suns close together, or a long strip light, get a cap each or several),
and one without keeps plain L2. Each cluster starts as the uniform cap with its first moment:
axis along ``m`` and ``cos(a) = 2 |m| / P - 1``, which matches the cluster's irradiance wherever
it lies wholly above the horizon. The axes and half-angles are then fitted by least squares
(:func:`scipy.optimize.least_squares`) so that the caps hold what L2 cannot: over
:attr:`CapOptions.fit_normals` normals, the part of the reference irradiance outside bands
0..2 is matched by the caps' own part outside those bands, with non-negative radiances solved
exactly for each shape (:func:`scipy.optimize.nnls`; a cap left at zero frees its slot). The L2
coefficients stored are the map's projection less the caps' (closed-form zonal) projection, so
the residual needs no hole filled and caps and residual keep the map's power exactly.

The reference (:func:`reference_irradiance`) is a float64 cosine convolution of the light
with its samples gathered into :data:`REFERENCE_WIDTH` x :data:`REFERENCE_HEIGHT` lat-long
cells, each cell a point light carrying the cell's first moment ``sum L w d``: exact for every
normal that sees a cell wholly or not at all. A plain box average of each cell (which keeps the
power but moves it to the cell's centre) misplaces a sun by up to half a cell, 1.4 degrees.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np
import scipy.optimize
import warp as wp
from numpy.typing import ArrayLike

from . import conventions as cv
from . import sh
from ._arrays import DeviceLike, as_enum, check_array, check_directions, launch_split, resolve_device
from .envmap import projection_image
from .errors import InvalidArgumentError
from .kernels import encodings as kenc

__all__ = ["EncodingKind", "CapOptions", "EncodeOptions", "Radiance", "Encoding", "encode", "encode_coefficients",
           "encode_sh_caps", "decoder_layout", "irradiance", "param_count", "find_clusters", "moment_cap",
           "reference_irradiance", "error_summary", "cap_irradiance_f64", "cap_coefficients", "MAX_CAPS",
           "ERROR_NORMALS", "REFERENCE_WIDTH", "REFERENCE_HEIGHT", "CANDIDATE_FLOOR"]

MAX_CAPS = kenc.MAX_CAPS
#: Normals on which errors are measured (spherical Fibonacci lattice).
ERROR_NORMALS = 1000
#: Lat-long cells of the reference convolution.
REFERENCE_WIDTH, REFERENCE_HEIGHT = 128, 64
#: Samples brighter than this multiple of the mean radiance are kept as cap candidates; a
#: :attr:`CapOptions.threshold` must not be lower.
CANDIDATE_FLOOR = 2.0
#: Highest SH band a :class:`Radiance` keeps (what ``l4`` needs).
_PROJECTION_ORDER = 4
#: A fixed turn of the fitting normals, so that they are not the error normals.
_FIT_ROTATION = (0.3, 0.5, -0.2, 0.7)


class EncodingKind(str, enum.Enum):
    """The irradiance encodings; the table in the module docstring gives their storage."""

    L1 = "l1"
    ZH3_HALLUCINATE = "zh3-hallucinate"
    ZH3 = "zh3"
    ZH3_LUMINANCE = "zh3-lum"
    L2 = "l2"
    L2_WINDOW = "l2-window"
    L3 = "l3"
    L4 = "l4"
    L2_CAPS = "l2+caps"


_SH_ORDERS = {EncodingKind.L1: 1, EncodingKind.L2: 2, EncodingKind.L2_WINDOW: 2, EncodingKind.L3: 3,
              EncodingKind.L4: 4}


def source_order(kind: EncodingKind | str) -> int:
    """The SH order ``kind`` is derived from (its bands, or the L2 that ZH3 fits; L1 for the hallucinated ZH3)."""
    kind = as_enum(EncodingKind, kind, "kind")
    return _SH_ORDERS.get(kind, 1 if kind is EncodingKind.ZH3_HALLUCINATE else 2)


_ZH3_LAYOUTS = {EncodingKind.ZH3: "zh3", EncodingKind.ZH3_LUMINANCE: "zh3-lum",
                EncodingKind.ZH3_HALLUCINATE: "zh3-hallucinate"}


@dataclass(frozen=True)
class CapOptions:
    """How ``l2+caps`` finds and fits its cap lights."""

    max_caps: int = MAX_CAPS
    """Cap slots stored (0..4), 6 floats each; slots without a light hold zeros."""
    threshold: float = 8.0
    """A sample is a candidate when its luminance exceeds this multiple of the mean radiance
    (dimensionless, at least :data:`CANDIDATE_FLOOR`)."""
    cluster_radius: float = math.radians(25.0)
    """Angular radius of a cluster about its brightest candidate, radians."""
    min_half_angle: float = math.radians(0.25)
    """Smallest half-angle a fitted cap may take, radians (about the sun's angular radius, 0.27 degrees;
    a smaller cap's irradiance differs only within that angle of its horizon)."""
    max_half_angle: float = math.radians(60.0)
    """Largest half-angle a fitted cap may take, radians (below pi/2)."""
    fit_normals: int = 3000
    """Normals on which the caps are fitted (a turned Fibonacci lattice), at least 100."""
    split_clusters: bool = True
    """Fill spare slots by cutting clusters in two (module docstring)."""
    fit_shapes: bool = True
    """Fit the caps' axes and half-angles; False keeps the first-moment caps (radiances are fitted either way)."""

    def __post_init__(self):
        for name in ("threshold", "cluster_radius", "min_half_angle", "max_half_angle"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
                raise InvalidArgumentError(name, f"must be a number, got {value!r}")
        if isinstance(self.max_caps, bool) or not isinstance(self.max_caps, (int, np.integer)) \
                or not 0 <= self.max_caps <= MAX_CAPS:
            raise InvalidArgumentError("max_caps", f"must be an integer in 0..{MAX_CAPS}, got {self.max_caps!r}")
        if not CANDIDATE_FLOOR <= float(self.threshold) < math.inf:
            raise InvalidArgumentError("threshold", f"must be at least {CANDIDATE_FLOOR}, got {self.threshold!r}")
        if not 0.0 < float(self.cluster_radius) <= math.pi:
            raise InvalidArgumentError("cluster_radius", f"must be in (0, pi] radians, got {self.cluster_radius!r}")
        if not 0.0 < float(self.min_half_angle) <= float(self.max_half_angle) < math.pi / 2:
            raise InvalidArgumentError("min_half_angle", "need 0 < min_half_angle <= max_half_angle < pi/2, got "
                                       f"{self.min_half_angle!r}, {self.max_half_angle!r}")
        if isinstance(self.fit_normals, bool) or not isinstance(self.fit_normals, (int, np.integer)) \
                or self.fit_normals < 100:
            raise InvalidArgumentError("fit_normals", f"must be an integer of at least 100, got {self.fit_normals!r}")


@dataclass(frozen=True)
class EncodeOptions:
    """Options of :func:`encode`."""

    caps: CapOptions = field(default_factory=CapOptions)
    """Cap lights of ``l2+caps``."""
    window: sh.WindowKind = sh.WindowKind.AUTO
    """The window of ``l2-window`` (cutoff ``order + 1`` for hann and lanczos)."""

    def __post_init__(self):
        if not isinstance(self.caps, CapOptions):
            raise InvalidArgumentError("caps", f"must be a CapOptions, got {type(self.caps).__name__}")
        try:
            object.__setattr__(self, "window", sh.WindowKind(self.window))
        except ValueError:
            raise InvalidArgumentError("window", f"must be one of {[k.value for k in sh.WindowKind]}, "
                                       f"got {self.window!r}") from None


# --------------------------------------------------------------------------- the light field


def _cells(dirs: np.ndarray) -> np.ndarray:
    """Reference cell ``[N]`` (row-major 64 x 128 lat-long) of unit directions ``[N, 3]``."""
    u, v = cv.direction_to_latlong(dirs)
    i = np.minimum((u * REFERENCE_WIDTH).astype(np.int64), REFERENCE_WIDTH - 1)
    j = np.minimum((v * REFERENCE_HEIGHT).astype(np.int64), REFERENCE_HEIGHT - 1)
    return j * REFERENCE_WIDTH + i


def _moments(dirs: np.ndarray, values: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Per cell and channel ``sum L w d`` ``[cells, 3, 3]`` of samples: ``dirs [N, 3]``, ``values [N, 3]``,
    ``weights [N]``."""
    cells = _cells(dirs)
    lw = values * weights[:, None]
    out = np.empty((REFERENCE_HEIGHT * REFERENCE_WIDTH, 3, 3))
    for c in range(3):
        for x in range(3):
            out[:, c, x] = np.bincount(cells, weights=lw[:, c] * dirs[:, x], minlength=out.shape[0])
    return out


def _check_latlong(image) -> np.ndarray:
    """``image`` as a float64 RGB lat-long map ``[H, W, 3]``, texels repeated to the projection size."""
    img = check_array("image", image, dtype=np.float64)
    if img.ndim != 3 or img.shape[2] != 3 or img.shape[0] < 1 or img.shape[1] < 1:
        raise InvalidArgumentError("image", f"must be an RGB lat-long image [H, W, 3], got {list(img.shape)}")
    return projection_image(img)


def _texel_bands(image: np.ndarray):
    """The texels of a lat-long ``[H, W, 3]`` map as samples ``(dirs [n, 3], values [n, 3], solid angles [n])``,
    a band of rows at a time (which bounds the memory of big maps)."""
    h, w = image.shape[:2]
    sa = cv.latlong_texel_solid_angles(h, w)
    rows = max(1, (1 << 18) // w)
    uu = (np.arange(w) + 0.5) / w
    for j0 in range(0, h, rows):
        band = slice(j0, min(h, j0 + rows))
        dirs = cv.latlong_to_direction(*np.meshgrid(uu, (np.arange(h)[band] + 0.5) / h)).reshape(-1, 3)
        yield dirs, image[band].reshape(-1, 3), np.repeat(sa[band], w)


@dataclass(frozen=True, eq=False)
class Radiance:
    """A distant light field reduced to what the encoders need, float64.

    Build it with :meth:`from_latlong` or :meth:`from_samples` and pass it to :func:`encode` (or
    give :func:`encode` the map itself) so several encodings share one projection.
    """

    coeffs: np.ndarray
    """SH projection through band 4, ``[25, 3]``."""
    moments: np.ndarray
    """First moments ``sum L w d`` per reference cell and channel, ``[cells, 3, 3]``."""
    power: np.ndarray
    """``sum L w`` per channel, ``[3]``: the radiance integrated over the sphere, W/m^2."""
    candidate_dirs: np.ndarray
    """Unit directions ``[M, 3]`` of the samples brighter than :data:`CANDIDATE_FLOOR` x the mean radiance."""
    candidate_values: np.ndarray
    """Their RGB radiance ``[M, 3]``, W/(sr m^2)."""
    candidate_weights: np.ndarray
    """Their solid angles ``[M]``, sr."""

    @property
    def mean_luminance(self) -> float:
        """Mean radiance in luminance, ``(luminous power) / (4 pi)``."""
        return float(cv.luminance(self.power)) / (4.0 * math.pi)

    @classmethod
    def from_latlong(cls, image: ArrayLike, *, device: DeviceLike = None) -> "Radiance":
        """From a lat-long RGB image ``[H, W, 3]`` of radiance (maps smaller than 64 x 128 are first
        repeated, :func:`shprobe.envmap.projection_image`)."""
        fine = _check_latlong(image)
        coeffs = np.asarray(sh.project_latlong(fine, _PROJECTION_ORDER, device=device), dtype=np.float64)
        return cls._gather(coeffs, list(_texel_bands(fine)), "image")

    @classmethod
    def from_samples(cls, dirs: ArrayLike, values: ArrayLike, weights: ArrayLike, *,
                     device: DeviceLike = None) -> "Radiance":
        """From radiance samples: directions ``[N, 3]``, RGB radiance ``[N, 3]`` and the solid angle each
        stands for ``[N]`` (for Monte Carlo samples ``1 / (N pdf)``)."""
        d = check_directions("dirs", dirs)
        v = check_array("values", values, shape=(d.shape[0], 3))
        wt = check_array("weights", weights, shape=(d.shape[0],))
        if np.any(wt < 0.0):
            raise InvalidArgumentError("weights", "must be non-negative solid angles")
        coeffs = np.asarray(sh.project_samples(d, v, wt, _PROJECTION_ORDER, device=device), dtype=np.float64)
        return cls._gather(coeffs, [(d, v, wt)], "values")

    @classmethod
    def _gather(cls, coeffs: np.ndarray, parts: list, name: str) -> "Radiance":
        """From the projection and the samples ``[(dirs, values, weights), ...]`` (``name`` the input's, for errors)."""
        if any(np.any(v < 0.0) for _, v, _ in parts):
            raise InvalidArgumentError(name, "radiance must be non-negative")
        power = sum(np.einsum("nc,n->c", v, wt) for _, v, wt in parts)
        mean = float(cv.luminance(power)) / (4.0 * math.pi)
        if not mean > 0.0:
            raise InvalidArgumentError(name, "is black: its mean radiance is zero")
        moments = sum(_moments(d, v, wt) for d, v, wt in parts)
        bright = [cv.luminance(v) > CANDIDATE_FLOOR * mean for _, v, _ in parts]
        dirs, values, weights = (np.concatenate([part[i][b] for part, b in zip(parts, bright)]) for i in range(3))
        return cls(coeffs, moments, power, dirs, values, weights)


def _moment_irradiance(moments: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """``E_c(n) = sum_cells max(0, n . m_c)`` ``[N, 3]`` of non-negative cell moments ``[cells, 3, 3]``."""
    out = np.empty((normals.shape[0], 3))
    live = np.any(moments != 0.0, axis=(1, 2))
    m = moments[live]
    for c in range(3):
        out[:, c] = np.maximum(normals @ m[:, c, :].T, 0.0).sum(axis=1)
    return out


def reference_irradiance(light: Radiance | ArrayLike, normals: ArrayLike) -> np.ndarray:
    """Float64 reference irradiance ``[N, 3]`` at unit normals ``[N, 3]`` of a :class:`Radiance` or a
    lat-long image ``[H, W, 3]``: the cell-moment convolution of the module docstring."""
    n = check_directions("normals", normals)
    if isinstance(light, Radiance):
        return _moment_irradiance(light.moments, n)
    parts = list(_texel_bands(_check_latlong(light)))
    if any(np.any(v < 0.0) for _, v, _ in parts):
        raise InvalidArgumentError("image", "radiance must be non-negative")
    return _moment_irradiance(sum(_moments(*part) for part in parts), n)


def error_summary(e: ArrayLike, e_ref: ArrayLike) -> dict:
    """Mean and max of ``|E - E_ref| / mean(E_ref)`` in luminance, and the least ``E``, of RGB
    irradiance ``[N, 3]`` against a reference ``[N, 3]``."""
    lum, lum_ref = cv.luminance(e), cv.luminance(e_ref)
    mean_ref = float(lum_ref.mean())
    if not mean_ref > 0.0:
        raise InvalidArgumentError("envmap", "is black: its mean irradiance is zero")
    rel = np.abs(lum - lum_ref) / mean_ref
    return {"mean": float(rel.mean()), "max": float(rel.max()), "min_irradiance": float(lum.min())}


# --------------------------------------------------------------------------- caps, float64


def cap_irradiance_f64(cos_theta: ArrayLike, half_angle: ArrayLike) -> np.ndarray:
    """Float64 :func:`shprobe.kernels.encodings.cap_irradiance`: the irradiance of a uniform cap of unit
    radiance, half-angle ``half_angle`` (radians, < pi/2), at angle ``acos(cos_theta)`` from the normal."""
    ct, a = np.broadcast_arrays(np.clip(np.atleast_1d(np.asarray(cos_theta, dtype=np.float64)), -1.0, 1.0),
                                np.asarray(half_angle, dtype=np.float64))
    shape = np.broadcast_shapes(np.shape(cos_theta), np.shape(half_angle))
    s2 = np.sin(a) ** 2
    out = np.pi * s2 * np.maximum(ct, 0.0)
    cut = (ct * ct <= s2) & (s2 > 0.0)  # the cap crosses the horizon: Snyder's closed form
    c, ac, sc2 = ct[cut], a[cut], s2[cut]
    st = np.sqrt(np.maximum(1.0 - c * c, 0.0))
    x = np.cos(ac) / np.sin(ac)
    y = np.clip(-x * c / st, -1.0, 1.0)
    sty = st * np.sqrt(np.maximum(1.0 - y * y, 0.0))
    out[cut] = np.maximum((c * np.arccos(y) - x * sty) * sc2 + np.arctan2(sty, x), 0.0)
    return out.reshape(shape)


def _cap_zonal(half_angle: float) -> np.ndarray:
    """Zonal coefficients ``z_l`` ``[3]`` of a unit-radiance cap about +z:
    ``2 pi sqrt((2l+1)/(4 pi)) integral_{cos a}^1 P_l(t) dt``, in forms without cancellation."""
    s2 = math.sin(half_angle) ** 2
    integrals = np.array([2.0 * math.sin(0.5 * half_angle) ** 2, 0.5 * s2, 0.5 * math.cos(half_angle) * s2])
    l = np.arange(3)
    return 2.0 * math.pi * np.sqrt((2 * l + 1) / (4.0 * math.pi)) * integrals


def cap_coefficients(direction: ArrayLike, half_angle: float) -> np.ndarray:
    """L2 coefficients ``[9]`` of a uniform cap of unit radiance about ``direction [3]``, half-angle in radians."""
    return sh.zonal_rotate(_cap_zonal(float(half_angle)), direction)


def _cap_high_band(cos_theta: np.ndarray, half_angle: float) -> np.ndarray:
    """A unit cap's irradiance less that of its L2 projection (what L2 cannot hold), at ``cos_theta [N]``."""
    z = _cap_zonal(half_angle)
    a = sh.cosine_lobe_factors(2)
    t = cos_theta
    legendre = np.stack([np.ones_like(t), t, 0.5 * (3.0 * t * t - 1.0)], axis=-1)
    l2 = legendre @ (a * z * np.sqrt((2 * np.arange(3) + 1) / (4.0 * math.pi)))
    return cap_irradiance_f64(t, half_angle) - l2


# --------------------------------------------------------------------------- finding and fitting caps


def find_clusters(rad: Radiance, opts: CapOptions = CapOptions()) -> list[np.ndarray]:
    """The compact bright regions the caps start from (module docstring): for each, the indices of its
    samples into ``rad.candidate_*``; at most ``opts.max_caps`` of them, ranked by power before any split."""
    lum = cv.luminance(rad.candidate_values)
    keep = np.flatnonzero(lum > opts.threshold * rad.mean_luminance)
    keep = keep[np.argsort(-lum[keep], kind="stable")]
    dirs = rad.candidate_dirs[keep]
    free = np.ones(keep.size, dtype=bool)
    cos_radius = math.cos(opts.cluster_radius)
    found = []
    for seed in range(keep.size):
        if free[seed]:
            members = free & (dirs @ dirs[seed] >= cos_radius)
            free &= ~members
            found.append(keep[members])
    power = [float(lum[c] @ rad.candidate_weights[c]) for c in found]
    order = sorted(range(len(found)), key=lambda i: -power[i])
    found = [found[i] for i in order[:opts.max_caps]]
    while opts.split_clusters and 0 < len(found) < opts.max_caps:  # spare slots: split the least point-like
        spread = [_spread(rad, c) for c in found]
        worst = int(np.argmax(spread))
        if not spread[worst] > 0.0:
            break
        found[worst:worst + 1] = _split(rad, found[worst])
    return found


def _spread(rad: Radiance, members: np.ndarray) -> float:
    """``P - |m|``: a cluster's luminous power less its first moment's length (zero for a point)."""
    if members.size < 2:
        return 0.0
    p = cv.luminance(rad.candidate_values[members]) * rad.candidate_weights[members]
    return float(p.sum() - np.linalg.norm(p @ rad.candidate_dirs[members]))


def _split(rad: Radiance, members: np.ndarray) -> list[np.ndarray]:
    """A cluster cut in two across its widest axis (the principal axis of its power about its mean direction)."""
    p = cv.luminance(rad.candidate_values[members]) * rad.candidate_weights[members]
    d = rad.candidate_dirs[members]
    centre = p @ d
    offsets = d - d @ (centre / np.linalg.norm(centre))[:, None] * (centre / np.linalg.norm(centre))
    _, vectors = np.linalg.eigh((offsets * p[:, None]).T @ offsets)
    side = offsets @ vectors[:, -1] > 0.0
    return [members[side], members[~side]] if side.any() and not side.all() else [members]


def moment_cap(rad: Radiance, members: np.ndarray, opts: CapOptions = CapOptions()) -> tuple[np.ndarray, float]:
    """The uniform cap ``(axis [3], half-angle in radians)`` with a cluster's luminous power and first moment
    (``members`` index ``rad.candidate_*``), its half-angle kept within the options' bounds."""
    p = cv.luminance(rad.candidate_values[members]) * rad.candidate_weights[members]
    m = p @ rad.candidate_dirs[members]
    ratio = np.linalg.norm(m) / p.sum()  # (1 + cos a) / 2 for a uniform cap
    a = math.acos(float(np.clip(2.0 * ratio - 1.0, -1.0, 1.0)))
    return m / np.linalg.norm(m), float(np.clip(a, opts.min_half_angle, opts.max_half_angle))


def _tangents(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    helper = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    t = np.cross(d, helper)
    t /= np.linalg.norm(t)
    return t, np.cross(d, t)


def _shapes(x: np.ndarray, starts: list) -> tuple[np.ndarray, np.ndarray]:
    """Axes ``[k, 3]`` and half-angles ``[k]`` of fit variables ``x`` (tangent offsets, log half-angle per cap)."""
    axes = []
    for i, (d0, (t, b)) in enumerate(starts):
        v = d0 + x[3 * i] * t + x[3 * i + 1] * b
        axes.append(v / np.linalg.norm(v))
    return np.array(axes).reshape(-1, 3), np.exp(x[2::3])


def _radiances(columns: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Non-negative per-channel radiances ``[k, 3]`` best matching ``target [N, 3]`` with ``columns [N, k]``."""
    return np.stack([scipy.optimize.nnls(columns, target[:, c])[0] for c in range(3)], axis=-1)


def _fit_caps(rad: Radiance, opts: CapOptions) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Axes ``[k, 3]``, half-angles ``[k]`` and radiances ``[k, 3]`` of the fitted caps (module docstring)."""
    clusters = find_clusters(rad, opts)
    if not clusters:
        return np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3))
    caps = [moment_cap(rad, c, opts) for c in clusters]
    normals = sh.fibonacci_sphere(opts.fit_normals) @ sh.rotation_from_quaternion(_FIT_ROTATION).T
    e_ref = _moment_irradiance(rad.moments, normals)
    target = e_ref - sh.irradiance_f64(rad.coeffs[:9], normals)
    scale = float(cv.luminance(e_ref).mean())
    starts = [(d, _tangents(d)) for d, _ in caps]

    def columns(x):
        axes, halves = _shapes(x, starts)
        return np.stack([_cap_high_band(normals @ d, a) for d, a in zip(axes, halves)], axis=-1)

    def residual(x):
        g = columns(x)
        return cv.luminance(target - g @ _radiances(g, target)) / scale

    x = np.zeros(3 * len(caps))
    x[2::3] = np.log([a for _, a in caps])
    if opts.fit_shapes:
        lo = np.full(x.size, -np.inf)
        hi = np.full(x.size, np.inf)
        lo[2::3], hi[2::3] = math.log(opts.min_half_angle), math.log(opts.max_half_angle)
        x = scipy.optimize.least_squares(residual, x, bounds=(lo, hi), x_scale=np.tile([0.05, 0.05, 0.5], len(caps)),
                                         tr_solver="lsmr", ftol=1e-6, max_nfev=50 * x.size).x
    axes, halves = _shapes(x, starts)
    return axes, halves, _radiances(columns(x), target)


# --------------------------------------------------------------------------- encoding


def param_count(kind: EncodingKind | str, max_caps: int = MAX_CAPS) -> int:
    """Floats of one RGB encoding of ``kind`` (``max_caps`` cap slots for ``l2+caps``)."""
    kind = as_enum(EncodingKind, kind, "kind")
    if kind in _SH_ORDERS:
        return 3 * cv.coeff_count(_SH_ORDERS[kind])
    if kind is EncodingKind.ZH3_HALLUCINATE:
        return 12
    if kind in _ZH3_LAYOUTS:
        return kenc.ZH3_FLOATS
    return kenc.L2_FLOATS + kenc.CAP_FLOATS * int(max_caps)


def _zh3_axes(l1_xyz: np.ndarray, luminance_axis: bool) -> np.ndarray:
    """Zonal axes ``[3 channels, 3]`` of L1 vectors ``[3 channels, 3]`` (+z for a zero vector), as the decoder."""
    vecs = np.repeat((cv.LUMINANCE_WEIGHTS @ l1_xyz)[None], 3, axis=0) if luminance_axis else l1_xyz
    norm = np.linalg.norm(vecs, axis=1, keepdims=True)
    return np.where(norm > 0.0, vecs / np.where(norm > 0.0, norm, 1.0), np.array([0.0, 0.0, 1.0]))


def _l1_xyz(coeffs: np.ndarray) -> np.ndarray:
    """Per channel the world vector ``(L_11, L_1-1, L_10)``, ``[3 channels, 3]``, of coefficients ``[>=4, 3]``."""
    return coeffs[[3, 1, 2], :].T


def _zh3_params(coeffs: np.ndarray, kind: EncodingKind) -> np.ndarray:
    """ZH3 floats: L1 ``[12]`` then (but for the hallucinated kind) the zonal coefficients ``[3]``."""
    l1 = coeffs[:4].astype(np.float32).astype(np.float64)  # the axis the decoder will see
    if kind is EncodingKind.ZH3_HALLUCINATE:
        return l1.reshape(-1)
    axes = _zh3_axes(_l1_xyz(l1), kind is EncodingKind.ZH3_LUMINANCE)
    y2 = sh.eval_basis_f64(axes, 2)[:, 4:9]  # [channel, m]
    zonal = math.sqrt(4.0 * math.pi / 5.0) * np.einsum("cm,mc->c", y2, coeffs[4:9])
    return np.concatenate([l1.reshape(-1), zonal])


def _caps_params(rad: Radiance, opts: CapOptions, base: np.ndarray | None = None) -> np.ndarray:
    """``l2+caps`` floats: the L2 residual ``[27]`` (of ``base [>=9, 3]``, default the light's) then ``max_caps``
    slots of 6."""
    axes, halves, radiance = _fit_caps(rad, opts)
    slots = np.zeros((opts.max_caps, kenc.CAP_FLOATS))
    residual = (rad.coeffs if base is None else base)[:9].astype(np.float64)
    for i, (d, a, value) in enumerate(zip(axes, halves, radiance)):
        if not np.any(value > 0.0):
            continue  # a cluster the fit found no use for: the slot stays empty
        slots[i] = np.concatenate([cv.octahedral_encode(d), [a], value]).astype(np.float32)
        # the residual subtracts the cap as stored, so caps + residual keep the map's power
        stored_axis = cv.octahedral_decode(slots[i, :2])
        residual -= cap_coefficients(stored_axis, slots[i, 2])[:, None] * slots[i, 3:][None, :]
    return np.concatenate([residual.reshape(-1), slots.reshape(-1)])


def encode(kind: EncodingKind | str, light: Radiance | ArrayLike, *, options: EncodeOptions = EncodeOptions(),
           device: DeviceLike = None) -> "Encoding":
    """Encode ``light`` (a lat-long RGB image ``[H, W, 3]`` or a :class:`Radiance`) as ``kind``.

    ``device`` runs the SH projection (a Warp kernel) when ``light`` is an image; the rest is float64.
    """
    kind = as_enum(EncodingKind, kind, "kind")
    if not isinstance(options, EncodeOptions):
        raise InvalidArgumentError("options", f"must be an EncodeOptions, got {type(options).__name__}")
    rad = light if isinstance(light, Radiance) else Radiance.from_latlong(light, device=device)
    if kind is EncodingKind.L2_CAPS:
        return Encoding(kind, _caps_params(rad, options.caps).astype(np.float32))
    return encode_coefficients(kind, rad.coeffs, options=options)


def encode_sh_caps(coeffs: ArrayLike, light: Radiance, *, options: EncodeOptions = EncodeOptions()) -> "Encoding":
    """``l2+caps`` of RGB SH coefficients ``[>=9, 3]``: the caps found and fitted on ``light`` (say the SH's own
    radiance clamped at zero) and subtracted from the coefficients' L2, which so keeps the SH's power."""
    c = check_array("coeffs", coeffs, dtype=np.float64, shape=(None, 3))
    if c.shape[0] < 9 or not isinstance(light, Radiance):
        raise InvalidArgumentError("coeffs", f"needs RGB SH [>= 9, 3] and a Radiance, got {list(c.shape)}")
    return Encoding(EncodingKind.L2_CAPS, _caps_params(light, options.caps, c).astype(np.float32))


def encode_coefficients(kind: EncodingKind | str, coeffs: ArrayLike, *,
                        options: EncodeOptions = EncodeOptions()) -> "Encoding":
    """Encode radiance SH coefficients ``[(L+1)**2, 3]`` as one of the kinds derived from SH alone (all but
    ``l2+caps``, which needs the light itself); ``L`` at least the kind's order (2 for ZH3)."""
    kind = as_enum(EncodingKind, kind, "kind")
    c = check_array("coeffs", coeffs, dtype=np.float64)
    need = cv.coeff_count(source_order(kind))
    if kind is EncodingKind.L2_CAPS or c.ndim != 2 or c.shape[1] != 3 or c.shape[0] < need:
        raise InvalidArgumentError("coeffs", f"{kind.value} is encoded from RGB SH [>= {need}, 3] (l2+caps from the "
                                   f"light), got {list(c.shape)}")
    if kind in _SH_ORDERS:
        params = c[:need]
        if kind is EncodingKind.L2_WINDOW:
            params = sh.window(params, options.window, target=sh.WindowTarget.IRRADIANCE)
    else:
        params = _zh3_params(c, kind)
    return Encoding(kind, np.asarray(params, np.float64).reshape(-1).astype(np.float32))


@dataclass(frozen=True, eq=False)
class Encoding:
    """One RGB encoding: its kind and flat float32 parameters ``[param_count]`` (layouts in
    :mod:`shprobe.kernels.encodings`)."""

    kind: EncodingKind
    """What the parameters mean."""
    params: np.ndarray
    """The stored floats, ``[param_count]`` float32."""

    @classmethod
    def from_array(cls, kind: EncodingKind | str, params: ArrayLike) -> "Encoding":
        """An encoding from its stored floats (``to_array``'s output), checked against ``kind``'s layout."""
        kind = as_enum(EncodingKind, kind, "kind")
        p = check_array("params", params, ndim=1).astype(np.float32)
        valid = [param_count(kind, k) for k in range(MAX_CAPS + 1)] if kind is EncodingKind.L2_CAPS \
            else [param_count(kind)]
        if p.shape[0] not in valid:
            raise InvalidArgumentError("params", f"{kind.value} stores {' or '.join(map(str, valid))} floats, "
                                       f"got {p.shape[0]}")
        return cls(kind, p)

    def to_array(self) -> np.ndarray:
        """The stored floats, a float32 copy ``[param_count]``."""
        return self.params.copy()

    @property
    def floats(self) -> int:
        """Floats stored for RGB."""
        return int(self.params.shape[0])

    @property
    def floats_per_channel(self) -> float:
        """Floats stored per colour channel (RGB floats / 3)."""
        return self.floats / 3.0

    @property
    def cap_count(self) -> int:
        """Cap slots (``l2+caps``; 0 for the others)."""
        return (self.floats - kenc.L2_FLOATS) // kenc.CAP_FLOATS if self.kind is EncodingKind.L2_CAPS else 0

    def caps(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The cap lights in use: axes ``[k, 3]``, half-angles ``[k]`` (radians), RGB radiances ``[k, 3]``
        (none for the kinds without caps)."""
        start = kenc.L2_FLOATS if self.kind is EncodingKind.L2_CAPS else self.floats
        slots = self.params[start:].astype(np.float64).reshape(-1, kenc.CAP_FLOATS)
        used = slots[np.any(slots[:, 3:] != 0.0, axis=1)]
        return cv.octahedral_decode(used[:, :2]).reshape(-1, 3), used[:, 2], used[:, 3:]

    def sh_coefficients(self) -> np.ndarray:
        """The SH part as RGB coefficients ``[(L+1)**2, 3]``, float64: the SH itself, ZH3 expanded to L2
        (its zonal lobe turned to its axis), the residual of ``l2+caps``."""
        p = self.params.astype(np.float64)
        if self.kind in _SH_ORDERS or self.kind is EncodingKind.L2_CAPS:
            count = 9 if self.kind is EncodingKind.L2_CAPS else cv.coeff_count(_SH_ORDERS[self.kind])
            return p[:3 * count].reshape(count, 3)
        l1 = p[:12].reshape(4, 3)
        axes = _zh3_axes(_l1_xyz(l1), self.kind is not EncodingKind.ZH3)
        if self.kind is EncodingKind.ZH3_HALLUCINATE:
            with np.errstate(divide="ignore", invalid="ignore"):
                ratio = np.where(l1[0] > 0.0, np.abs(np.einsum("cx,cx->c", _l1_xyz(l1), axes)) / l1[0], 0.0)
            zonal = l1[0] * ratio * (0.08 + 0.6 * ratio)
        else:
            zonal = p[12:15]
        out = np.zeros((9, 3))
        out[:4] = l1
        for c in range(3):
            out[:, c] += sh.zonal_rotate(np.array([0.0, 0.0, zonal[c]]), axes[c])
        return out

    def irradiance_f64(self, normals: ArrayLike) -> np.ndarray:
        """Float64 numpy irradiance ``[N, 3]`` (W/m^2) at normals ``[N, 3]``, from the stored floats."""
        n = check_directions("normals", normals)
        e = sh.irradiance_f64(self.sh_coefficients(), n)
        for d, a, value in zip(*self.caps()):
            e += cap_irradiance_f64(n @ d, a)[:, None] * value[None, :]
        return e

    def irradiance(self, normals: ArrayLike, *, device: DeviceLike = None) -> np.ndarray:
        """Irradiance ``[N, 3]`` (float32, W/m^2) at normals ``[N, 3]`` by the Warp decoder."""
        return irradiance(self.kind, self.params, normals, device=device)


def decoder_layout(kind: EncodingKind | str, count: int) -> tuple[str, int]:
    """``(layout, arg)`` of :func:`shprobe.kernels.encodings.irradiance_kernel` for ``count`` floats of ``kind``."""
    kind = as_enum(EncodingKind, kind, "kind")
    if kind in _SH_ORDERS:
        return "sh", _SH_ORDERS[kind]
    if kind in _ZH3_LAYOUTS:
        return _ZH3_LAYOUTS[kind], 0
    return "caps", (count - kenc.L2_FLOATS) // kenc.CAP_FLOATS


def irradiance(kind: EncodingKind | str, params: ArrayLike, normals: ArrayLike, *, sets: ArrayLike | None = None,
               device: DeviceLike = None) -> np.ndarray:
    """Irradiance ``[N, 3]`` (float32) at normals ``[N, 3]`` of encodings ``params`` ``[S, P]`` (or one, ``[P]``)
    of ``kind``; normal ``i`` decodes row ``sets[i]`` (``[N]`` int; default all row 0). One Warp thread per normal."""
    kind = as_enum(EncodingKind, kind, "kind")
    p = check_array("params", params, dtype=np.float32)
    p = p[None] if p.ndim == 1 else p
    if p.ndim != 2:
        raise InvalidArgumentError("params", f"must have shape [P] or [S, P], got {list(np.shape(params))}")
    Encoding.from_array(kind, p[0])  # checks the length
    n = check_directions("normals", normals, dtype=np.float32)
    rows = np.zeros(n.shape[0], dtype=np.int32) if sets is None else check_array("sets", sets, shape=(n.shape[0],))
    if np.any(rows != np.round(rows)) or np.any(rows < 0) or np.any(rows >= p.shape[0]):
        raise InvalidArgumentError("sets", f"must hold row indices in 0..{p.shape[0] - 1}")
    dev = resolve_device(device)
    out = wp.empty(n.shape[0], dtype=wp.vec3, device=dev)
    inputs = [wp.array(p, dtype=wp.float32, device=dev), wp.array(rows.astype(np.int32), dtype=wp.int32, device=dev),
              wp.array(n, dtype=wp.vec3, device=dev)]
    launch_split(kenc.irradiance_kernel(*decoder_layout(kind, p.shape[1])), n.shape[0], inputs, [out], device=dev)
    return out.numpy().reshape(-1, 3)
