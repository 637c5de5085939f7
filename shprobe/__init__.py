"""shprobe: spherical-harmonic light probe volumes as NVIDIA Warp kernels.

Bake probe volumes for mesh scenes, query irradiance at any point, shade with diffuse SH
irradiance and glossy split-sum, and validate all of it against an Embree path tracer.
The conventions (frame, SH basis, lat-long mapping) are in :mod:`shprobe.conventions`.
"""

from __future__ import annotations

__version__ = "0.1.0"

from . import conventions, sh
from .errors import (
    DeviceError,
    ImageError,
    InvalidArgumentError,
    SceneError,
    ShprobeError,
    ShprobeFileError,
    VolumeFormatError,
)
from .imageio import read_exr, write_exr, write_png

__all__ = [
    "__version__",
    "conventions",
    "sh",
    "read_exr",
    "write_exr",
    "write_png",
    "ShprobeError",
    "InvalidArgumentError",
    "ShprobeFileError",
    "ImageError",
    "SceneError",
    "VolumeFormatError",
    "DeviceError",
]
