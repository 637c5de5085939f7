"""The Warp light functions, by their stage name: the same functions as :mod:`shprobe.kernels.scene`.

They live beside :class:`~shprobe.kernels.scene.SceneData` (they read its fields); this
module only gathers them for ``from shprobe.kernels import lights``.
"""

from __future__ import annotations

from .scene import (  # noqa: F401
    DirectionSample,
    EmitterSample,
    cdf_fraction,
    cdf_search,
    cdf_search_row,
    emitter_pdf_area,
    emitter_sample,
    env_pdf,
    env_radiance,
    env_sample,
    in_sun_cone,
    sun_pdf,
    sun_radiance,
    sun_sample,
)
from .sampling import orthonormal_frame_b, orthonormal_frame_t

__all__ = [
    "DirectionSample",
    "EmitterSample",
    "env_radiance",
    "env_sample",
    "env_pdf",
    "sun_sample",
    "sun_pdf",
    "in_sun_cone",
    "sun_radiance",
    "emitter_sample",
    "emitter_pdf_area",
    "cdf_search",
    "cdf_search_row",
    "cdf_fraction",
    "orthonormal_frame_t",
    "orthonormal_frame_b",
]
