"""In-scene validation of a probe volume against the Embree reference.

:func:`validate` measures how well a :class:`~shprobe.volume.ProbeVolume` reproduces the
light of its scene, with :mod:`shprobe.reference` (the Embree path tracer, which shares no
light transport with the Warp bake) as the ground truth, and returns a
:class:`ValidationResult` (plain numbers, JSON-serialisable with :meth:`~ValidationResult.to_dict`).
:func:`write_report` turns it into ``report.md``, ``metrics.json`` and figures.

The package, lowest layer first: :mod:`.points` (seeded query points), :mod:`.settings`
(:class:`ValidateSettings`), :mod:`.stats` (relative-error statistics), :mod:`.volumes` (the bakes
and host-side views of a volume), :mod:`.result`, :mod:`.studies` (one function per study, each
taking a :class:`~shprobe.validation.studies.StudyContext`), :mod:`.report` (with :mod:`.figures`)
and :mod:`.run` (:func:`validate`).

What is measured
----------------
* **Query points**: area-weighted samples on the non-emissive surfaces (front side, moved
  ``surface_offset`` along the normal) and uniform samples in free space with random unit
  normals, kept as far from every surface. A point is dropped when it lies inside geometry (more than a quarter
  of 32 rays from it hit back faces) or within ``probe_clearance`` of a probe, so no point sits where
  the volume stores its data. Everything is seeded.
* **Irradiance** ``E_ref`` (with its standard error) from the reference and ``E_probe``
  from :func:`shprobe.query.irradiance`; the relative error
  ``|E_probe - E_ref| / max(E_ref, eps * mean(E_ref))`` and its statistics
  (:class:`ErrorStats`) in luminance and per channel, over all points and by kind, distance
  to the nearest surface, and validity of the eight probes around each point.
* **Noise**: the share of the squared error that the reference's own noise explains,
  ``mean((stderr / denominator)^2) / mean(relative error^2)``, and the mean ``|error|``
  that noise alone would give (``sqrt(2 / pi)`` times the mean relative standard error, the
  mean of a half-normal). The luminance standard error adds the channels' errors linearly
  (channels share their paths, so they are taken as fully correlated: an upper bound).
* **Where the error comes from** (:class:`Attribution`), as mean squared relative error:
  the reference's noise and the bake's noise (the volume's ``standard_error`` propagated
  through the blend weights and the irradiance transfer, coefficients taken as
  independent) at the query points; at a sample of probe centres, the **SH truncation**
  (reference irradiance for many normals against the order-L irradiance of
  :func:`shprobe.reference.probe_sh`) and the **bake's own error** (the volume's
  coefficients against the reference's, minus the noise of both: bias such as the bounce
  limit); **interpolation** is what remains of the total.
* **Leak** (scenes whose metadata name ``room_a`` and ``room_b`` boxes, as ``two_rooms``):
  ``(mean E_probe - mean E_ref)`` over the dark room's points as a fraction of the mean
  reference irradiance in the lit room (the room holding the emitters).
* **Glossy**: GGX specular of a metal (``base_color`` :data:`GLOSSY_F0`, metallic 1) at
  surface points seen from cosine-distributed view directions, :func:`shprobe.shade.shade`
  in every :class:`~shprobe.glossy.GlossyModel` against :func:`shprobe.reference.glossy`,
  per roughness, from the volume and from perfect probes at the points (the reference's
  own SH there, at the volume's order and 4, and at low roughness also at 6 and 8, plain
  and Lanczos-windowed).
* **Convergence**: the irradiance error of volumes baked with more rays per probe and with
  finer spacing, at the same points against the same reference.
* **Encodings**: one order-4 bake, truncated to L1..L4 and windowed (Lanczos), at the
  same points, and each per-probe encoding of :data:`STORAGE_ENCODINGS` at its storage.
"""

from __future__ import annotations

from ..points import QueryPoints, SamplePoints, nearest_surface_distance, query_points, sample_points
from .report import FIGURES, OPTIONAL_FIGURES, write_report
from .result import Attribution, Check, ValidationData, ValidationResult, accuracy_checks, full_run_figures
from .run import validate
from .settings import ADAPTIVE, DISTANCE_BINS, GLOSSY_F0, LAYOUTS, STORAGE_ENCODINGS, ValidateSettings
from .stats import (ChannelStats, ErrorStats, ReferenceLuminance, channel_stats, error_stats, luminance_stderr,
                    reference_means, relative_errors)
from .studies import StudyContext, leak_study
from .volumes import bake_irradiance_stderr, bake_volume, default_grid, truncated_volume

__all__ = [
    "validate",
    "ValidateSettings",
    "ValidationResult",
    "ValidationData",
    "Attribution",
    "Check",
    "ErrorStats",
    "ChannelStats",
    "ReferenceLuminance",
    "QueryPoints",
    "SamplePoints",
    "StudyContext",
    "query_points",
    "sample_points",
    "nearest_surface_distance",
    "relative_errors",
    "error_stats",
    "channel_stats",
    "luminance_stderr",
    "reference_means",
    "bake_irradiance_stderr",
    "bake_volume",
    "truncated_volume",
    "default_grid",
    "leak_study",
    "accuracy_checks",
    "full_run_figures",
    "write_report",
    "FIGURES",
    "OPTIONAL_FIGURES",
    "ADAPTIVE",
    "LAYOUTS",
    "GLOSSY_F0",
    "DISTANCE_BINS",
    "STORAGE_ENCODINGS",
]
