"""Irradiance at the query points: the error's statistics and breakdowns, where it comes from, the light leak
through walls, and the uniform default grid beside an adaptive volume."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ... import conventions as cv
from ...adaptive import UNIFORM_DEFAULT_PROBES_LONGEST_AXIS
from ...camera import lit_and_dark_rooms
from ...grid import ProbeLayout
from ..result import Attribution
from ..settings import DISTANCE_BINS
from ..stats import (ChannelStats, ErrorStats, channel_stats, error_stats, luminance_stderr, reference_means,
                     relative_errors)
from ..volumes import CAGE_STATES, cage_states, default_grid
from .context import StudyContext

__all__ = ["IrradianceStudy", "irradiance_study", "attribution_study", "measured_bake_noise", "leak_study",
           "room_leak", "baseline_study"]


@dataclass
class IrradianceStudy:
    """The volume's irradiance error at the query points, whole and broken down."""

    total: ChannelStats
    by_kind: dict
    """``"surface"`` / ``"free"``: luminance :class:`ErrorStats`."""
    by_distance: list
    """``{lo, hi, stats}`` per bin of :data:`DISTANCE_BINS` (distance to the nearest surface / smallest spacing)."""
    by_validity: dict
    """Per :data:`CAGE_STATES` name: luminance stats of the points whose blended probes are in that state."""
    bake_noise: ErrorStats
    """The volume's relative bake standard error at the query points, as if it were the error."""
    bake_relative: np.ndarray
    """``[N]`` that relative standard error (luminance)."""
    denominators: np.ndarray
    """``[N]`` the relative errors' denominators (luminance)."""


def irradiance_study(ctx: StudyContext) -> IrradianceStudy:
    """Statistics of the volume's irradiance error at the query points, by kind of point, by distance to the
    nearest surface and by the states of the eight blended probes."""
    ref, query, eps = ctx.reference, ctx.query, ctx.settings.eps
    lum_p = cv.luminance(ctx.e_probe)
    total = channel_stats(ctx.e_probe, ctx.e_ref, ctx.e_ref_stderr, eps=eps, mean_ref=reference_means(ctx.e_ref))
    by_kind = {"surface": ref.stats(lum_p, query.on_surface), "free": ref.stats(lum_p, ~query.on_surface)}
    distance = query.surface_distance / float(np.min(ctx.volume.grid.spacing))
    by_distance = [{"lo": lo, "hi": hi, "stats": ref.stats(lum_p, (distance >= lo) & (distance < hi))}
                   for lo, hi in zip(DISTANCE_BINS[:-1], DISTANCE_BINS[1:])]
    cage = cage_states(ctx.volume, query.points, query.normals)
    by_validity = {name: ref.stats(lum_p, cage == k) for k, name in enumerate(CAGE_STATES)}
    _, den = relative_errors(lum_p, ref.value, eps=eps, mean_ref=ref.mean)
    bake_se = luminance_stderr(ctx.bake_stderr)
    bake_noise = error_stats(ref.value + bake_se, ref.value, None, eps=eps, mean_ref=ref.mean)
    return IrradianceStudy(total, by_kind, by_distance, by_validity, bake_noise, bake_se / den, den)


def measured_bake_noise(ctx: StudyContext, denominators: np.ndarray) -> float:
    """Half the mean squared relative difference between the volume and a rebake with another seed, at the
    query points (``denominators`` ``[N]``: :attr:`IrradianceStudy.denominators`)."""
    twin = ctx.bake(seed=ctx.settings.seed + 7919)
    e_twin = cv.luminance(ctx.irradiance(twin))
    return float(np.mean(((e_twin - cv.luminance(ctx.e_probe)) / denominators) ** 2) / 2.0)


def attribution_study(irr: IrradianceStudy, centre_parts: dict,
                      bake_noise_measured: float | None) -> tuple[Attribution, list[str]]:
    """The mean squared error split by cause, and the notes on how it was split.

    ``centre_parts``: ``sh_truncation`` and ``bake_bias`` measured at probe centres (empty without that study);
    they are capped to what the query points' noise leaves of the total.
    """
    lum = irr.total.luminance
    ms_total, ms_ref = lum.rms**2, lum.noise_rms**2
    ms_bake_prop = float(np.mean(irr.bake_relative**2))
    ms_bake = bake_noise_measured if bake_noise_measured is not None else ms_bake_prop
    raw_trunc, raw_bias = centre_parts.get("sh_truncation"), centre_parts.get("bake_bias")
    trunc, bias, notes = _fit_centre_parts(raw_trunc, raw_bias, max(0.0, ms_total - ms_ref - ms_bake), ms_total)
    rest = max(0.0, ms_total - ms_ref - ms_bake - (trunc or 0.0) - (bias or 0.0))
    parts = {"reference_noise": ms_ref, "bake_noise": ms_bake, "sh_truncation": trunc, "bake_bias": bias,
             "interpolation": rest}
    attribution = Attribution(
        total=ms_total, reference_noise=ms_ref, bake_noise=ms_bake, bake_noise_propagated=ms_bake_prop,
        bake_noise_measured=bake_noise_measured, sh_truncation=trunc, bake_bias=bias,
        sh_truncation_at_centres=raw_trunc, bake_bias_at_centres=raw_bias, interpolation=rest,
        share={k: (None if v is None else (v / ms_total if ms_total > 0 else 0.0)) for k, v in parts.items()},
        rms={k: (None if v is None else math.sqrt(v)) for k, v in parts.items()},
    )
    return attribution, notes


def _fit_centre_parts(trunc: float | None, bias: float | None, room: float,
                      ms_total: float) -> tuple[float | None, float | None, list[str]]:
    """The probe centres' truncation and bias scaled down to ``room`` (what the noise leaves) when they exceed it."""
    if (trunc or 0.0) + (bias or 0.0) <= room:
        return trunc, bias, []
    # the centres' parts do not transfer: they are capped to what the query points leave unexplained
    scale = room / ((trunc or 0.0) + (bias or 0.0))
    scaled_trunc = None if trunc is None else trunc * scale
    scaled_bias = None if bias is None else bias * scale
    if room > 0.0:
        note = (f"the parts measured at probe centres (SH truncation {trunc or 0.0:.3g}, bake bias "
                f"{bias or 0.0:.3g}) exceed what the noise leaves of the total at the query points ({room:.3g} of "
                f"{ms_total:.3g}): the centres see sharper light than the points they serve (e.g. probes beside an "
                "emitter), so they are scaled down to fit and interpolation is shown as 0; read them as upper bounds")
    else:
        note = ("the reference's and the bake's noise explain the whole error at the query points; the parts "
                "measured at probe centres are shown as 0")
    return scaled_trunc, scaled_bias, [note]


def leak_study(points: np.ndarray, lum_p: np.ndarray, lum_r: np.ndarray, lum_se: np.ndarray, pairs: list,
               stats: Callable[[np.ndarray], ErrorStats | None]) -> dict | None:
    """Light leaking through the walls of ``pairs`` (:func:`shprobe.camera.lit_and_dark_rooms`): each dark-room
    point's excess ``(E_probe - E_ref)`` over its lit room's mean reference irradiance, averaged over every
    pair's dark points (pairs without points in both rooms are left out). ``points`` ``[N, 3]``; ``lum_p``,
    ``lum_r``, ``lum_se`` ``[N]``: probe and reference luminance and its standard error; ``stats(mask)`` gives the
    luminance stats of a boolean ``[N]`` subset."""
    lit_all = np.zeros(points.shape[0], bool)
    dark_all = np.zeros(points.shape[0], bool)
    excess, noise, used = [], [], []
    for (lit_lo, lit_hi), (dark_lo, dark_hi) in pairs:
        in_lit = np.all((points >= lit_lo) & (points <= lit_hi), axis=1)
        in_dark = np.all((points >= dark_lo) & (points <= dark_hi), axis=1)
        if not (in_lit.any() and in_dark.any()):
            continue
        lit_ref = float(lum_r[in_lit].mean())
        excess.append((lum_p[in_dark] - lum_r[in_dark]) / lit_ref)
        noise.append(lum_se[in_dark] / lit_ref)
        used.append([[lit_lo.tolist(), lit_hi.tolist()], [dark_lo.tolist(), dark_hi.tolist()]])
        lit_all |= in_lit
        dark_all |= in_dark
    if not excess:
        return None
    ex, se = np.concatenate(excess), np.concatenate(noise)
    one = len(used) == 1
    return {
        "lit_room": used[0][0] if one else f"{len(used)} lit rooms", "dark_room": used[0][1] if one else
        f"{len(used)} dark rooms (the scene's leak_pairs)", "pairs": used,
        "lit_points": int(lit_all.sum()), "dark_points": int(ex.size),
        "lit_mean_ref": float(lum_r[lit_all].mean()), "dark_mean_ref": float(lum_r[dark_all].mean()),
        "dark_mean_probe": float(lum_p[dark_all].mean()), "leak": float(ex.mean()),
        "leak_stderr": float(np.sqrt(np.sum(se ** 2)) / ex.size), "leak_p95": float(np.percentile(ex, 95)),
        "dark_stats": stats(dark_all), "lit_stats": stats(lit_all),
    }


def room_leak(ctx: StudyContext, e_probe: np.ndarray | None = None, *, with_stats: bool = True) -> dict | None:
    """:func:`leak_study` of the volume (or of irradiance ``e_probe`` ``[N, 3]`` at the query points) in a scene
    whose metadata names lit and dark rooms; None in other scenes and when no pair has points in both rooms.
    Without ``with_stats`` the rooms' stats are left None."""
    pairs = lit_and_dark_rooms(ctx.scene)
    if not pairs:
        return None
    lum_p = cv.luminance(ctx.e_probe if e_probe is None else e_probe)
    ref = ctx.reference
    stats = (lambda mask: ref.stats(lum_p, mask)) if with_stats else (lambda mask: None)
    return leak_study(ctx.query.points, lum_p, ref.value, ref.stderr, pairs, stats)


def baseline_study(ctx: StudyContext) -> dict:
    """The uniform default grid (``shprobe bake --layout walls``: the longest extent / 8) baked like the volume
    and measured at the same points: ``{grid, probe_count, uniform, volume, median_ratio, probe_ratio}``,
    ``uniform`` and ``volume`` each ``{all, surface, free}`` luminance :class:`ErrorStats` (and ``leak``,
    :func:`leak_study`'s, where the scene names rooms)."""
    grid = default_grid(ctx.scene, spacing_fraction=1.0 / UNIFORM_DEFAULT_PROBES_LONGEST_AXIS,
                        layout=ProbeLayout.WALLS)
    uniform = ctx.bake(grid)
    out: dict = {"grid": grid.describe(), "probe_count": grid.probe_count}
    e_uniform = ctx.irradiance(uniform)
    for name, e in (("uniform", e_uniform), ("volume", ctx.e_probe)):  # the volume's, already queried
        out[name] = ctx.reference.by_kind(e, ctx.query.on_surface)
        leak = room_leak(ctx, e, with_stats=False)
        if leak is not None:
            out[name]["leak"] = leak["leak"]
    adaptive_median = out["volume"]["all"].median
    out["median_ratio"] = out["uniform"]["all"].median / adaptive_median if adaptive_median > 0 else None
    out["probe_ratio"] = ctx.volume.probe_count / grid.probe_count
    return out
