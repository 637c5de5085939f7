"""The volume before and after a least-squares fit (:func:`shprobe.fit.fit`), at the same query points."""

from __future__ import annotations

import time
import warnings

import numpy as np

from ...fit import FitOptions, FitWarning, fit
from ...volume import ProbeVolume
from .context import StudyContext

__all__ = ["fit_study"]


def fit_study(ctx: StudyContext) -> tuple[dict, tuple[ProbeVolume, np.ndarray]]:
    """Unfitted and fitted luminance error at the same query points: ``(study dict, (fitted volume, E [N, 3]))``.

    The fit draws its samples and rays from its own seed streams (the settings' ``seed``), never these points.
    """
    t0 = time.perf_counter()
    with warnings.catch_warnings():  # a declined fit is reported in the study, not as a warning
        warnings.simplefilter("ignore", FitWarning)
        fitted = fit(ctx.scene, ctx.volume, options=FitOptions(seed=ctx.settings.seed), device=ctx.device)
    seconds = time.perf_counter() - t0
    e_fit = ctx.irradiance(fitted)
    meta = fitted.metadata["fit"]
    holdout = meta.get("holdout") or {}
    study = {"unfitted": ctx.reference.by_kind(ctx.e_probe, ctx.query.on_surface),
             "fitted": ctx.reference.by_kind(e_fit, ctx.query.on_surface), "fit_seconds": seconds,
             "bake_seconds": ctx.volume.metadata.get("bake_seconds_this_run"), "samples": meta["samples"],
             "iterations": meta["iterations"], "options": meta["options"],
             "declined": bool(holdout.get("declined", False)),
             "declined_reason": holdout.get("reason") if meta.get("holdout") else None,
             "points_note": "the fit's samples come from its own seed streams, never these query points"}
    return study, (fitted, e_fit)
