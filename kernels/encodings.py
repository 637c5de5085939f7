"""Irradiance encodings as Warp functions: the decoders of :mod:`shprobe.encodings`.

Every encoding of a light field is a flat float32 parameter vector (one row of a
``[set_count, param_count]`` array, so a probe volume can hold one row per probe); each
decoder here is a ``@wp.func (params: wp.array2d(dtype=float), row: int, n: wp.vec3) -> wp.vec3``
giving the RGB irradiance (W/m^2) on a surface of unit normal ``n``. The layouts (``c`` the
channel R, G, B; coefficients as in :mod:`shprobe.conventions`):

SH of order L (``sh_params_irradiance_func(L)``)
    ``params[3 k + c]`` = ``L_k`` of channel ``c``, ``k < (L+1)**2``.
ZH3, per-channel or luminance axis (``zh3_irradiance``, ``zh3_luminance_irradiance``)
    ``[0, 12)`` the L1 coefficients as above; ``params[12 + c]`` the zonal band-2 coefficient
    ``z_c`` about the axis, which is the direction of the channel's own L1 vector
    ``(L_11, L_1-1, L_10)`` or of its luminance. Irradiance adds ``A_2 z_c Y_20(a . n)``
    (T. Roughton, P.-P. Sloan, A. Silvennoinen, M. Iwanicki and P. Shirley, "ZH3: Quadratic
    Zonal Harmonics", Proc. ACM Comput. Graph. Interact. Tech. 7(1), I3D 2024).
ZH3 hallucinated (``zh3_hallucinate_irradiance``)
    the L1 coefficients only; ``z_c = L_00 r (0.08 + 0.6 r)``, ``r = |l1_c . a| / L_00``, about
    the luminance axis ``a`` (the same paper's hallucinated ZH3, with the curve fit of its
    reference shader).
L2 + caps (``l2_caps_irradiance_func(cap_count)``)
    ``[0, 27)`` the L2 coefficients of the residual as above; cap ``i`` at ``27 + 6 i``: its
    axis as octahedral coordinates (2, :mod:`shprobe.kernels.octahedral`), its half-angle in
    radians (1), its RGB radiance in W/(sr m^2) (3). A cap adds its exact irradiance,
    :func:`cap_irradiance`, horizon included.
"""

from __future__ import annotations

import functools

import warp as wp

from .blend_weights import corner_weights_func
from .interpolate import query_directions
from .lattice import VolumeData, vec8f
from .octahedral import octahedral_decode
from .sh import sh_irradiance_rgb_func, sh_vector_type

wp.set_module_options({"enable_backward": False})

__all__ = [
    "MAX_CAPS",
    "CAP_FLOATS",
    "L2_FLOATS",
    "ZH3_FLOATS",
    "cap_irradiance",
    "zh3_axis",
    "sh_params_irradiance_func",
    "zh3_irradiance",
    "zh3_luminance_irradiance",
    "zh3_hallucinate_irradiance",
    "l2_caps_irradiance_func",
    "irradiance_kernel",
    "volume_irradiance_kernel",
]

#: Most cap lights one L2 + caps encoding holds.
MAX_CAPS = 4
#: Floats per cap: octahedral axis (2), half-angle (1), RGB radiance (3).
CAP_FLOATS = 6
#: Floats of the L2 part (9 coefficients x RGB).
L2_FLOATS = 27
#: Floats of ZH3 (L1, 12, and one zonal coefficient per channel).
ZH3_FLOATS = 15

PI = wp.constant(3.14159265358979323846)
Y00 = wp.constant(0.28209479177387814)
Y1 = wp.constant(0.48860251190291992)
#: sqrt(5 / (16 pi)): Y_20 = Y20_SCALE (3 t^2 - 1).
Y20_SCALE = wp.constant(0.31539156525252005)
LUMINANCE = wp.constant(wp.vec3(0.2126, 0.7152, 0.0722))


@wp.func
def cap_irradiance(cos_theta: float, half_angle: float) -> float:
    """Irradiance of a uniform spherical cap of unit radiance and half-angle ``half_angle`` (< pi/2)
    whose axis makes angle ``theta`` with the normal, the part below the horizon excluded.

    Fully above the horizon ``pi sin^2(a) cos(theta)``; cut by it, the closed form of J. Snyder,
    "Area light sources for real-time graphics" (Microsoft Research MSR-TR-96-11, 1996), as
    written by S. Lagarde and C. de Rousiers, "Moving Frostbite to PBR" (2014), sec. 4.7.2.
    """
    s = wp.sin(half_angle)
    s2 = s * s
    if s2 <= 0.0:
        return 0.0
    if cos_theta * cos_theta > s2:
        return PI * s2 * wp.max(cos_theta, 0.0)
    sin_theta = wp.sqrt(wp.max(1.0 - cos_theta * cos_theta, 0.0))
    x = wp.cos(half_angle) / s
    y = wp.clamp(-x * cos_theta / sin_theta, -1.0, 1.0)
    sin_theta_sqrt_y = sin_theta * wp.sqrt(wp.max(1.0 - y * y, 0.0))
    return wp.max((cos_theta * wp.acos(y) - x * sin_theta_sqrt_y) * s2 + wp.atan2(sin_theta_sqrt_y, x), 0.0)


@wp.func
def zh3_axis(l1: wp.vec3) -> wp.vec3:
    """The zonal axis of an L1 vector ``(L_11, L_1-1, L_10)`` (world x, y, z); +z where it is zero."""
    length2 = wp.dot(l1, l1)
    if length2 > 0.0:
        return l1 / wp.sqrt(length2)
    return wp.vec3(0.0, 0.0, 1.0)


@wp.func
def _l1_vector(params: wp.array2d(dtype=float), row: int, c: int) -> wp.vec3:
    """Channel ``c``'s L1 coefficients as the world vector ``(L_11, L_1-1, L_10)``."""
    return wp.vec3(params[row, 9 + c], params[row, 3 + c], params[row, 6 + c])


@wp.func
def _zh3_channel(l0: float, l1: wp.vec3, zonal: float, axis: wp.vec3, n: wp.vec3) -> float:
    """``A_0 L_00 Y_00 + A_1 sum L_1m Y_1m(n) + A_2 z Y_20(a . n)`` for one channel."""
    t = wp.dot(axis, n)
    return PI * Y00 * l0 + (2.0 * PI / 3.0) * Y1 * wp.dot(l1, n) + 0.25 * PI * zonal * Y20_SCALE * (3.0 * t * t - 1.0)


@wp.func
def zh3_irradiance(params: wp.array2d(dtype=float), row: int, n: wp.vec3) -> wp.vec3:
    """ZH3 with each channel's zonal axis along its own L1 vector."""
    e = wp.vec3()
    for c in range(3):
        l1 = _l1_vector(params, row, c)
        e[c] = _zh3_channel(params[row, c], l1, params[row, 12 + c], zh3_axis(l1), n)
    return e


@wp.func
def _luminance_axis(params: wp.array2d(dtype=float), row: int) -> wp.vec3:
    l1 = wp.vec3()
    for c in range(3):
        l1 += LUMINANCE[c] * _l1_vector(params, row, c)
    return zh3_axis(l1)


@wp.func
def zh3_luminance_irradiance(params: wp.array2d(dtype=float), row: int, n: wp.vec3) -> wp.vec3:
    """ZH3 with one zonal axis for all channels, along the luminance of L1 (no colour fringes)."""
    axis = _luminance_axis(params, row)
    e = wp.vec3()
    for c in range(3):
        e[c] = _zh3_channel(params[row, c], _l1_vector(params, row, c), params[row, 12 + c], axis, n)
    return e


@wp.func
def zh3_hallucinate_irradiance(params: wp.array2d(dtype=float), row: int, n: wp.vec3) -> wp.vec3:
    """ZH3 from L1 alone: the zonal coefficient guessed from how directional each channel is."""
    axis = _luminance_axis(params, row)
    e = wp.vec3()
    for c in range(3):
        l0 = params[row, c]
        l1 = _l1_vector(params, row, c)
        zonal = float(0.0)
        if l0 > 0.0:
            ratio = wp.abs(wp.dot(l1, axis)) / l0
            zonal = l0 * ratio * (0.08 + 0.6 * ratio)
        e[c] = _zh3_channel(l0, l1, zonal, axis, n)
    return e


@functools.lru_cache(maxsize=None)
def sh_params_irradiance_func(order: int):
    """``@wp.func (params, row, n) -> vec3``: irradiance of RGB SH coefficients stored ``[3 k + c]``."""
    order = int(order)
    vec_t = sh_vector_type(order)
    rgb = sh_irradiance_rgb_func(order)
    COUNT = (order + 1) ** 2

    def sh_params_irradiance(params: wp.array2d(dtype=float), row: int, n: wp.vec3) -> wp.vec3:
        r = vec_t()
        g = vec_t()
        b = vec_t()
        for k in range(wp.static(COUNT)):
            r[k] = params[row, 3 * k]
            g[k] = params[row, 3 * k + 1]
            b[k] = params[row, 3 * k + 2]
        return rgb(r, g, b, n)

    return wp.func(sh_params_irradiance, module="unique", name=f"enc_sh_params_irradiance_o{order}")


@functools.lru_cache(maxsize=None)
def l2_caps_irradiance_func(cap_count: int):
    """``@wp.func (params, row, n) -> vec3``: the L2 residual plus ``cap_count`` cap lights."""
    cap_count = int(cap_count)
    if not 0 <= cap_count <= MAX_CAPS:
        raise ValueError(f"cap_count must be in 0..{MAX_CAPS}, got {cap_count}")
    l2 = sh_params_irradiance_func(2)
    CAPS = cap_count

    def l2_caps_irradiance(params: wp.array2d(dtype=float), row: int, n: wp.vec3) -> wp.vec3:
        e = l2(params, row, n)
        for i in range(wp.static(CAPS)):
            at = L2_FLOATS + CAP_FLOATS * i
            axis = octahedral_decode(wp.vec2(params[row, at], params[row, at + 1]))
            u = cap_irradiance(wp.dot(axis, n), params[row, at + 2])
            e += u * wp.vec3(params[row, at + 3], params[row, at + 4], params[row, at + 5])
        return e

    return wp.func(l2_caps_irradiance, module="unique", name=f"enc_l2_caps_irradiance_{cap_count}")


def _decoder(layout: str, arg: int):
    if layout == "sh":
        return sh_params_irradiance_func(arg)
    if layout == "caps":
        return l2_caps_irradiance_func(arg)
    return {"zh3": zh3_irradiance, "zh3-lum": zh3_luminance_irradiance,
            "zh3-hallucinate": zh3_hallucinate_irradiance}[layout]


@functools.lru_cache(maxsize=None)
def irradiance_kernel(layout: str, arg: int = 0):
    """Kernel ``(base, params [S, P], sets [N] int32, normals [N] vec3) -> (out [N] vec3)``: one thread per
    normal, decoding row ``sets[i]``. ``layout``: ``"sh"`` (``arg`` the order), ``"caps"`` (``arg`` the
    cap count), ``"zh3"``, ``"zh3-lum"`` or ``"zh3-hallucinate"``."""
    decode = _decoder(layout, arg)

    def encoding_irradiance(
        base: int,
        params: wp.array2d(dtype=float),
        sets: wp.array(dtype=wp.int32),
        normals: wp.array(dtype=wp.vec3),
        out: wp.array(dtype=wp.vec3),
    ):
        i = base + wp.tid()
        out[i] = decode(params, sets[i], normals[i])

    return wp.kernel(encoding_irradiance, module="unique", enable_backward=False,
                     name=f"enc_irradiance_{layout.replace('-', '_')}_{arg}")


@functools.lru_cache(maxsize=None)
def volume_irradiance_kernel(layout: str, arg: int, validity: bool = True, backface: bool = True,
                             visibility: bool = True, octahedral: bool = False, octree: bool = False):
    """Kernel ``(base, vol, cells, params [probe_count, P], points [N] vec3, normals [N] vec3, view_dirs [N or 1]
    vec3, has_view) -> (out [N] vec3)``: the irradiance query of a volume whose probes store an encoding.

    The eight corner probes are weighted as :func:`shprobe.kernels.interpolate.irradiance_kernel` weights
    them (:func:`~shprobe.kernels.interpolate.corner_weights_func`, the same switches); each corner's
    encoding (row = probe index, volume frame) is decoded at the normal turned into the volume's frame,
    and the corners' irradiance is blended with those weights: ``E(n) = sum_c w_c E_c(R^T n)``. For the
    linear (SH) layouts this equals blending the coefficients first.
    """
    decode = _decoder(layout, arg)
    weights = corner_weights_func(validity, backface, visibility, octahedral, octree)

    def encoded_volume_irradiance(
        base: int,
        vol: VolumeData,
        cells: wp.array(dtype=vec8f),
        params: wp.array2d(dtype=float),
        points: wp.array(dtype=wp.vec3),
        normals: wp.array(dtype=wp.vec3),
        view_dirs: wp.array(dtype=wp.vec3),
        has_view: int,
        out: wp.array(dtype=wp.vec3),
    ):
        i = base + wp.tid()
        nl, wo = query_directions(vol, normals, view_dirs, has_view, i)
        idx, w = weights(vol, cells, points[i], nl, wo)
        e = wp.vec3(0.0)
        for c in range(8):
            if w[c] > 0.0:  # a zero weight adds nothing: skip its decode
                e += decode(params, idx[c], nl) * w[c]
        out[i] = e

    tag = f"v{int(bool(validity))}b{int(bool(backface))}s{int(bool(visibility))}o{int(bool(octahedral))}"
    tag += f"t{int(bool(octree))}"
    return wp.kernel(encoded_volume_irradiance, module="unique", enable_backward=False,
                     name=f"query_encoded_{layout.replace('-', '_')}_{arg}_{tag}")
