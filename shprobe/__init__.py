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
    FitError,
    ImageError,
    InvalidArgumentError,
    SceneError,
    ShprobeError,
    ShprobeFileError,
    VolumeFormatError,
)
from .imageio import read_exr, write_exr, write_png
from .loaders import load_scene
from .scene import EnvironmentLight, Material, Scene, Sun
from . import scenes
from .camera import Camera
from . import reference
from .grid import ProbeGrid, ProbeLayout
from .adaptive import AdaptiveGrid, PlacementOptions
from .volume import ProbeVolume, VolumeEncodeOptions, encode_volume
from .bake import BakeSettings, bake
from . import query
from .shade import GlossyModel, ShadeMode, shade
from .validate import ValidateSettings, ValidationResult, validate
from .fit import FitOptions, fit
from .validation.points import sample_points
from . import convert, encodings, export, glossy

__all__ = [
    "__version__",
    "conventions",
    "sh",
    "read_exr",
    "write_exr",
    "write_png",
    "Camera",
    "reference",
    "ShprobeError",
    "InvalidArgumentError",
    "ShprobeFileError",
    "ImageError",
    "SceneError",
    "VolumeFormatError",
    "DeviceError",
    "FitError",
    "load_scene",
    "Scene",
    "Material",
    "Sun",
    "EnvironmentLight",
    "scenes",
    "ProbeGrid",
    "AdaptiveGrid",
    "PlacementOptions",
    "ProbeLayout",
    "ProbeVolume",
    "encode_volume",
    "VolumeEncodeOptions",
    "BakeSettings",
    "bake",
    "query",
    "shade",
    "GlossyModel",
    "ShadeMode",
    "validate",
    "ValidateSettings",
    "ValidationResult",
    "fit",
    "FitOptions",
    "sample_points",
    "convert",
    "encodings",
    "export",
    "glossy",
]
