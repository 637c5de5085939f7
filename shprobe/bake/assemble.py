"""The end of a bake: invalid probes filled from their neighbours (:func:`dilate`), an adaptive grid's
hanging probes stitched, and the :class:`~shprobe.volume.ProbeVolume` assembled."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..adaptive import AdaptiveGrid
from ..grid import ProbeGrid
from ..scene import Scene
from ..volume import ProbeState, ProbeVolume
from .settings import BakeSettings
from .sky import has_geometry
from .tracer import ray_scales

__all__ = ["dilate", "assemble_volume", "BakeRunInfo"]


@dataclass(frozen=True)
class BakeRunInfo:
    """How one call of the bake went, for the volume's metadata."""

    device: str
    """The device, or the workers' devices (comma separated)."""
    t0: float
    """``time.perf_counter()`` when the bake started."""
    kernel_load_s: float
    segments: int
    """Ray segments traced in this call (a resumed bake's earlier bricks not counted)."""
    resumed_probes: int
    workers: list[dict] | None = None
    """The cluster's workers and their bricks (None: baked in this process)."""


def dilate(grid: ProbeGrid | AdaptiveGrid, filled: np.ndarray, fields: dict[str, np.ndarray]) -> np.ndarray:
    """Fill probes where ``filled`` is False from filled neighbours, ring by ring, in place.

    Each round, every unfilled probe with at least one filled probe among its neighbours
    (the 26 lattice neighbours; on an :class:`~shprobe.adaptive.AdaptiveGrid`, the probes
    sharing a leaf with it) takes their mean (of every array in ``fields``, each
    ``[probe_count, ...]``) and counts as filled from the next round on. Returns the updated
    ``filled`` mask (still False only where no probe was ever filled).
    """
    filled = np.asarray(filled, dtype=bool).reshape(-1).copy()
    flat = {k: v.reshape(filled.shape[0], -1) for k, v in fields.items()}
    # Only the unfilled probes are visited (a handful in most volumes); each sum runs over their
    # neighbours in ascending index order in float64, so every run gives the same bits.
    while True:
        todo = np.nonzero(~filled)[0]
        if todo.size == 0:
            break
        nb = grid.neighbours(todo)  # [todo, K], -1 where there is none
        ok = (nb >= 0) & filled[np.maximum(nb, 0)]
        count = ok.sum(axis=1)
        grow = count > 0
        if not grow.any():
            break
        for k, v in flat.items():
            sums = np.zeros((todo.size, v.shape[1]), dtype=np.float64)
            for col in range(nb.shape[1]):
                sums += np.where(ok[:, col, None], v[np.maximum(nb[:, col], 0)].astype(np.float64), 0.0)
            v[todo[grow]] = (sums[grow] / count[grow][:, None]).astype(v.dtype)
        filled[todo[grow]] = True
    return filled


def assemble_volume(scene: Scene, grid: ProbeGrid | AdaptiveGrid, settings: BakeSettings, out: dict[str, np.ndarray],
                    fingerprint: str, run: BakeRunInfo) -> ProbeVolume:
    """The volume of the finished per-probe arrays ``out`` (each ``[probe_count, ...]``, dilated and stitched
    in place); ``run`` says how this call went, for the metadata."""
    valid = out["state"] != ProbeState.INVALID
    if not valid.all():
        # where no valid probe is left to fill from, zeros stay and the state says INVALID
        dilate(grid, valid, {k: out[k] for k in ("coefficients", "standard_error", "visibility", "visibility_map")
                             if k in out})
    if isinstance(grid, AdaptiveGrid):  # hanging probes take their coarser leaf's values
        out["coefficients"] = grid.stitch(out["coefficients"])
        out["standard_error"] = grid.stitch(out["standard_error"], squared=True)
    elapsed = time.perf_counter() - run.t0
    ray_epsilon, max_distance = ray_scales(scene, grid, settings)
    return ProbeVolume(
        grid=grid,
        order=settings.order,
        coefficients=out["coefficients"],
        standard_error=out["standard_error"],
        sample_count=out["sample_count"],
        state=out["state"],
        offsets=out["offsets"],
        backface_fraction=out["backface_fraction"],
        visibility=out["visibility"],
        visibility_map=out.get("visibility_map"),
        visibility_max_distance=max_distance,
        settings=settings.to_dict(),
        scene_fingerprint=fingerprint,
        metadata={
            "scene_name": getattr(scene, "name", ""),
            "device": run.device,
            "ray_epsilon": ray_epsilon,
            "pass_rays": settings.pass_rays,
            "pass_count": settings.pass_count,
            "segments_traced": int(out["segments"].sum()),
            "segments_traced_this_run": int(run.segments),
            "rays_traced": int(out["sample_count"].sum()),
            "bake_seconds_this_run": elapsed,
            "kernel_load_seconds": run.kernel_load_s,
            "resumed_probes": run.resumed_probes,
            "sky_only": not has_geometry(scene),
            **({} if run.workers is None else {"workers": run.workers}),
        },
    )
