"""Deprecated: the validation lives in :mod:`shprobe.validation`; this module re-exports its old names for
one release, each access warning with a :class:`DeprecationWarning`.

``shprobe.validate(...)`` (the package attribute) stays the validation function: this module can be called
like it, for when importing it by name replaces that attribute.
"""

from __future__ import annotations

import sys
import types
import warnings
from typing import Any

from . import validation
from .camera import default_camera
from .validation import studies
from .volume import volume_scene_mismatch


def _uniform_baseline(scene, volume, query, e_ref, e_ref_se, e_probe, s, rays: int, bounces: int, device) -> dict:
    """:func:`shprobe.validation.studies.baseline_study` with its context given piece by piece."""
    return studies.baseline_study(studies.StudyContext(
        scene=scene, prepared=None, volume=volume, query=query, e_ref=e_ref, e_ref_stderr=e_ref_se, e_probe=e_probe,
        settings=s, device=device, base_rays=rays, base_bounces=bounces))


def _storage_study(volume, query, e_ref, e_ref_se, s, device) -> list:
    """:func:`shprobe.validation.studies.storage_study` of ``volume``'s encodings."""
    rays = int(volume.sample_count.max()) if volume.probe_count else s.rays
    ctx = studies.StudyContext(scene=None, prepared=None, volume=volume, query=query, e_ref=e_ref,
                               e_ref_stderr=e_ref_se, e_probe=e_ref,  # not read by the storage study
                               settings=s, device=device, base_rays=rays, base_bounces=s.bounces)
    return studies.storage_study(ctx, volume)


#: Old name -> (its new place, the object).
_MOVED: dict[str, tuple[str, Any]] = {
    **{name: (f"shprobe.validation.{name}", getattr(validation, name)) for name in (
        "validate", "ValidateSettings", "ValidationResult", "ValidationData", "Attribution", "Check", "ErrorStats",
        "ChannelStats", "QueryPoints", "relative_errors", "error_stats", "channel_stats", "luminance_stderr",
        "nearest_surface_distance", "bake_irradiance_stderr", "default_grid", "leak_study", "full_run_figures",
        "GLOSSY_F0", "DISTANCE_BINS", "STORAGE_ENCODINGS", "ADAPTIVE", "LAYOUTS")},
    "sample_points": ("shprobe.validation.query_points", validation.query_points),
    "default_camera": ("shprobe.camera.default_camera", default_camera),
    "volume_scene_mismatch": ("shprobe.volume.volume_scene_mismatch", volume_scene_mismatch),
    "uniform_baseline": ("shprobe.validation.studies.baseline_study", _uniform_baseline),
    "storage_study": ("shprobe.validation.studies.storage_study", _storage_study),
}
__all__ = sorted(_MOVED)


def __getattr__(name: str) -> Any:
    try:
        new_place, value = _MOVED[name]
    except KeyError:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
    # shprobe/__init__ imports validate, ValidateSettings and ValidationResult from here: no warning for it
    if sys._getframe(1).f_globals.get("__name__") != "shprobe":
        warnings.warn(f"shprobe.validate.{name} is deprecated; use {new_place}", DeprecationWarning, stacklevel=2)
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_MOVED))


class _CallableModule(types.ModuleType):
    """This module, callable as :func:`shprobe.validation.validate`."""

    def __call__(self, *args, **kwargs):
        return validation.validate(*args, **kwargs)


sys.modules[__name__].__class__ = _CallableModule
