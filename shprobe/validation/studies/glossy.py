"""GGX specular of a metal, shaded from the volume and from perfect local probes, against the reference."""

from __future__ import annotations

import numpy as np

from ... import reference
from ...grid import ProbeGrid
from ...scene import orthonormal_frame
from ...shade import GlossyModel, shade
from ...sh import WindowKind, window_factors
from ...volume import ProbeVolume
from ..settings import GLOSSY_F0, ValidateSettings
from ..stats import ReferenceLuminance
from ..volumes import truncated_volume
from .context import StudyContext

__all__ = ["glossy_study", "local_probes", "cosine_views"]


def cosine_views(n: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Unit view directions ``[N, 3]`` cosine-distributed about the unit normals ``n`` ``[N, 3]``."""
    u = rng.uniform(size=(n.shape[0], 2))
    r, phi = np.sqrt(u[:, 0]), 2.0 * np.pi * u[:, 1]
    local = np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(np.maximum(0.0, 1.0 - u[:, 0]))], axis=1)
    t, b = orthonormal_frame(n)
    wo = local[:, :1] * t + local[:, 1:2] * b + local[:, 2:] * n
    return wo / np.linalg.norm(wo, axis=1, keepdims=True)


def local_probes(prepared: reference.PreparedScene, p: np.ndarray, volume: ProbeVolume,
                 s: ValidateSettings) -> list[tuple[str, ProbeVolume, float]]:
    """Perfect probes at the glossy points ``p`` ``[N, 3]``: ``(source name, volume, highest roughness to shade
    it at)``.

    The reference's own SH at each point, in a row of probes one metre apart, each looked up exactly
    at its lattice point with plain trilinear weights, gives each point its own probe through the
    unchanged :func:`~shprobe.shade.shade`. Orders beyond 4 come with a Lanczos-windowed twin.
    """
    extra = sorted(set(s.glossy_orders) - {4})
    top = max([4, volume.order, *extra])
    sh = reference.probe_sh(prepared, p, order=top, spp=s.glossy_sh_spp, seed=s.seed + 250, progress=False)
    count = p.shape[0]
    grid = ProbeGrid(origin=(0.0, 0.0, 0.0), spacing=1.0, resolution=(count, 1, 1))
    plans = [(f"local SH L{o}", o, None, 1.0) for o in sorted({min(volume.order, 4), 4})]
    plans += [(f"local SH L{o}", o, None, s.glossy_low_roughness) for o in extra]
    plans += [(f"local SH L{o} lanczos", o, WindowKind.LANCZOS, s.glossy_low_roughness) for o in [4, *extra]
              if extra]
    perfect = ProbeVolume(grid=grid, order=top, coefficients=sh.mean, standard_error=sh.stderr,
                          sample_count=np.full(count, s.glossy_sh_spp), state=np.zeros(count, np.uint8),
                          offsets=np.zeros((count, 3)), backface_fraction=np.zeros(count),
                          visibility=np.zeros((count, 4, 2)), visibility_max_distance=1.0)
    return [(name, truncated_volume(perfect, order, None if win is None else window_factors(win, order)), max_rough)
            for name, order, win, max_rough in plans]


def glossy_study(ctx: StudyContext) -> list:
    """Rows ``{roughness, model, source, stats}``: every glossy model from the volume and from perfect local
    probes (:func:`local_probes`), against :func:`shprobe.reference.glossy` at surface points with
    cosine-distributed views (a metal of reflectance :data:`~shprobe.validation.settings.GLOSSY_F0`)."""
    s, query = ctx.settings, ctx.query
    surf = np.nonzero(query.on_surface)[0][: s.glossy_points]
    if surf.size == 0:
        return []
    p, n = query.points[surf], query.normals[surf]
    wo = cosine_views(n, ctx.rng(2))
    f0 = np.asarray(GLOSSY_F0, np.float64)
    local = local_probes(ctx.prepared, p, ctx.volume, s) if s.glossy_local else []
    # each local probe sits at its own lattice point, one metre apart along x
    lattice = np.stack([np.arange(surf.size, dtype=np.float64), np.zeros(surf.size), np.zeros(surf.size)], axis=1)
    rows = []
    for k, rough in enumerate(s.roughness):
        ref = reference.glossy(ctx.prepared, p, n, wo, roughness=rough, f0=f0, spp=s.glossy_spp,
                               seed=s.seed + 200 + k, progress=False)
        ref_lum = ReferenceLuminance.of(ref.mean, ref.stderr, s.eps)
        runs = [("volume", ctx.volume, p, ctx.blend())]
        runs += [(name, v, lattice, ctx.blend(exact=True)) for name, v, top in local if rough <= top]
        for model in GlossyModel:
            for source, v, where, blend in runs:
                out = np.asarray(shade(v, where, n, wo, f0, rough, 1.0, mode="glossy", glossy_model=model, **blend),
                                 np.float64)
                rows.append({"roughness": rough, "model": model.value, "source": source,
                             "stats": ref_lum.stats_rgb(out)})
    return rows
