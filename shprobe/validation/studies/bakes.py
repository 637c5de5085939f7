"""Studies that bake further volumes like the validated one: convergence in rays and spacing, and one
higher-order bake cut into encodings (by truncation and at their storage)."""

from __future__ import annotations

import time

import numpy as np

from ...grid import ProbeLayout
from ...sh import window_factors
from ...volume import ProbeVolume, encode_volume, encoding_min_order
from ..settings import ADAPTIVE, STORAGE_ENCODINGS
from ..volumes import default_grid, truncated_volume
from .context import StudyContext

__all__ = ["convergence_study", "encoding_study", "storage_study"]


def _convergence_row(ctx: StudyContext, volume: ProbeVolume, **row) -> dict:
    st, bake_rms = ctx.stats_and_bake_noise(volume)
    return {**row, "probes": volume.probe_count, "stats": st, "bake_noise_rms": bake_rms}


def convergence_study(ctx: StudyContext) -> dict:
    """The irradiance error of bakes with each of ``convergence_rays`` rays per probe (the volume's grid) and at
    each of ``convergence_spacing`` (uniform grids: the validated layout when uniform, else walls), at the same
    points against the same reference: ``{"rays": [...], "spacing": [...]}``."""
    s, volume = ctx.settings, ctx.volume
    out: dict = {"rays": [], "spacing": []}
    for rays in s.convergence_rays:
        v = volume if rays == ctx.base_rays else ctx.bake(rays=rays)
        out["rays"].append(_convergence_row(ctx, v, rays=rays))
    uniform_layout = ProbeLayout.WALLS if s.layout == ADAPTIVE else s.layout
    lo, hi = ctx.scene.bounds
    longest = float(np.max(hi - lo))
    for frac in s.convergence_spacing:
        g = default_grid(ctx.scene, spacing=frac * longest, layout=uniform_layout)
        v = volume if g == volume.grid else ctx.bake(g)
        out["spacing"].append(_convergence_row(ctx, v, fraction=frac, spacing=frac * longest))
    return out


def encoding_study(ctx: StudyContext) -> list:
    """One order-``encoding_order`` bake (:meth:`StudyContext.encoding_volume`) truncated to each order, plain and
    Lanczos-windowed at L2 and at the top order: ``{name, order, window, stats, bake_noise_rms}`` each."""
    eo = ctx.settings.encoding_order
    top = ctx.encoding_volume()
    variants = [("L1", 1, None), ("L2", 2, None), ("L2 windowed", 2, "lanczos")]
    variants += [(f"L{o}", o, None) for o in range(3, eo + 1)] + [(f"L{eo} windowed", eo, "lanczos")]
    out = []
    for name, order, win in variants:
        factors = None if win is None else window_factors(win, order)
        st, bake_rms = ctx.stats_and_bake_noise(truncated_volume(top, order, factors))
        out.append({"name": name, "order": order, "window": win, "stats": st, "bake_noise_rms": bake_rms})
    return out


def storage_study(ctx: StudyContext, source: ProbeVolume | None = None) -> list:
    """Irradiance error at the query points of each :data:`~shprobe.validation.settings.STORAGE_ENCODINGS` entry
    the order of ``source`` (default: the encoding bake, :meth:`StudyContext.encoding_volume`) allows, derived
    from its SH and queried through the encoded path (corners decoded, then blended):
    ``{name, kind, floats, stats, encode_seconds}`` each."""
    volume = ctx.encoding_volume() if source is None else source
    out = []
    for name, kind in STORAGE_ENCODINGS:
        if volume.order < encoding_min_order(kind):
            continue
        t0 = time.perf_counter()
        encoded = encode_volume(volume, kind)
        seconds = time.perf_counter() - t0
        st = ctx.reference.stats_rgb(ctx.irradiance(encoded))
        out.append({"name": name, "kind": kind, "floats": int(encoded.encoded.shape[1]), "stats": st,
                    "encode_seconds": round(seconds, 3)})
    return out
