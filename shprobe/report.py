"""Deprecated: the validation report lives in :mod:`shprobe.validation.report`; this module re-exports its
old names for one release, each access warning with a :class:`DeprecationWarning`."""

from __future__ import annotations

import warnings
from typing import Any

from .validation import figures, report

#: Old name -> the object, now in shprobe.validation.report.
_MOVED: dict[str, Any] = {"write_report": report.write_report, "FIGURES": figures.FIGURES,
                          "OPTIONAL_FIGURES": figures.OPTIONAL_FIGURES, "HEATMAP_MAX": figures.HEATMAP_MAX}
__all__ = sorted(_MOVED)


def __getattr__(name: str) -> Any:
    if name not in _MOVED:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    warnings.warn(f"shprobe.report.{name} is deprecated; use shprobe.validation.report.{name}", DeprecationWarning,
                  stacklevel=2)
    return _MOVED[name]


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_MOVED))
