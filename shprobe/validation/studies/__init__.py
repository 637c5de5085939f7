"""The studies of a validation, one function each, every one taking a :class:`StudyContext`."""

from __future__ import annotations

from .bakes import convergence_study, encoding_study, storage_study
from .centres import probe_centre_study, serving_probes
from .context import StudyContext, blend_keywords, probe_irradiance
from .fit import fit_study
from .glossy import cosine_views, glossy_study, local_probes
from .images import image_study
from .irradiance import (IrradianceStudy, attribution_study, baseline_study, irradiance_study, leak_study,
                         measured_bake_noise, room_leak)

__all__ = [
    "StudyContext",
    "blend_keywords",
    "probe_irradiance",
    "IrradianceStudy",
    "irradiance_study",
    "attribution_study",
    "measured_bake_noise",
    "leak_study",
    "room_leak",
    "baseline_study",
    "probe_centre_study",
    "serving_probes",
    "glossy_study",
    "local_probes",
    "cosine_views",
    "fit_study",
    "convergence_study",
    "encoding_study",
    "storage_study",
    "image_study",
]
