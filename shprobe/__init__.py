"""shprobe: spherical-harmonic light probe volumes as NVIDIA Warp kernels.

Bake probe volumes for mesh scenes, query irradiance at any point, shade with diffuse SH
irradiance and glossy split-sum, and validate all of it against an Embree path tracer.
The conventions (frame, SH basis, lat-long mapping) are in :mod:`shprobe.conventions`.
"""

from __future__ import annotations

import importlib

from ._version import __version__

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
from .scene import EnvironmentLight, Material, Scene, Sun, load_scene
from . import scenes
from .camera import Camera
from . import reference
from .grid import ProbeGrid, ProbeLayout
from .adaptive import AdaptiveGrid, PlacementOptions
from .volume import ProbeVolume, VolumeEncodeOptions, encode_volume
from .bake import BakeRuntime, BakeSettings, bake
from .blend import BlendOptions
from . import query
from .query import QueryLayout, irradiance
from .shade import GlossyModel, ShadeMode, shade
from .validation import ValidateSettings, ValidationResult, validate
from .fit import FitOptions, fit
from .points import sample_points
from . import convert, encodings, export, glossy



def __getattr__(name: str):
    # shprobe.loaders, the deprecated alias module of shprobe.scene, stays an attribute for one release
    if name == "loaders":
        return importlib.import_module(f"{__name__}.loaders")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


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
    "BakeRuntime",
    "bake",
    "query",
    "irradiance",
    "BlendOptions",
    "QueryLayout",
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
