"""Spherical harmonics: basis, projection, irradiance, zonal harmonics, rotation, windows.

The basis and the meaning of a coefficient are fixed in :mod:`shprobe.conventions`: real,
orthonormal, no Condon-Shortley phase, polynomials in world x, y, z, flat index
``l*(l+1) + m``, coefficients are plain projections ``L_lm = integral L(w) Y_lm(w) dw``.

Numpy goes in and out. Warp arrays are accepted: the kernel then runs on the array's
device unless ``device=`` says otherwise, and the result comes back as a float32 Warp
array on that device. Contiguous float32 Warp arrays already on the launch device
(directions as ``vec3`` or ``[N, 3]``) are used without a copy and therefore without the
host-side checks: directions must then be unit vectors and values finite. Kernels compute in float32; projections reduce per block into partial sums
that are added in a fixed order in float64, so a result is bit-identical run to run and
for any CPU thread count. Rotation matrices, windows and the other small host-side
computations are float64 numpy.

Shapes: ``coeff_count = (order+1)**2``; coefficients are ``[coeff_count, C]`` (or
``[coeff_count]`` for one channel); directions ``[N, 3]`` (normalised on inpu

The functions live in :mod:`shprobe.sh.projection` (basis, projection, argument checks),
:mod:`shprobe.sh.filters` (irradiance, windows) and :mod:`shprobe.sh.rotation` (zonal
harmonics, rotation); all are importable from here.
"""

from __future__ import annotations

from .filters import (AUTO_WINDOW_DIRECTIONS, WindowKind, WindowTarget, auto_window_cutoff, clamped_cosine_zonal,
                         cosine_lobe_factors, hann_window, irradiance, irradiance_f64, irradiance_matrix,
                         lanczos_window, window, window_factors)
from .projection import (MAX_ORDER, MAX_PROJECTION_CHANNELS, BasisMethod, check_order, eval_basis, eval_basis_f64,
                            fibonacci_sphere, order_of, project_latlong, project_samples)
from .rotation import rotate, rotation_from_quaternion, rotation_matrix, zonal_convolve, zonal_rotate

__all__ = [
    "MAX_ORDER",
    "MAX_PROJECTION_CHANNELS",
    "AUTO_WINDOW_DIRECTIONS",
    "WindowKind",
    "BasisMethod",
    "WindowTarget",
    "eval_basis",
    "eval_basis_f64",
    "project_samples",
    "project_latlong",
    "irradiance",
    "irradiance_f64",
    "cosine_lobe_factors",
    "clamped_cosine_zonal",
    "irradiance_matrix",
    "zonal_rotate",
    "zonal_convolve",
    "rotation_matrix",
    "rotation_from_quaternion",
    "rotate",
    "hann_window",
    "lanczos_window",
    "window_factors",
    "auto_window_cutoff",
    "window",
    "order_of",
    "fibonacci_sphere",
]

#: The old private name of :func:`shprobe.sh.projection.check_order` (kept for one release).
_check_order = check_order
