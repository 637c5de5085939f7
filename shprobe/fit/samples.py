"""Sample points of a fit and the SH the bake's kernels trace there."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Callable

import numpy as np

from .. import conventions as cv
from .._arrays import DeviceLike, resolve_device
from ..bake import CPU_BVH_LEAF_SIZE, BakeSettings, ProbeTracer, default_brick_size, has_geometry
from ..errors import FitError, InvalidArgumentError
from ..scene import Scene
from ..points import query_points
from ..volume import ProbeVolume
from .options import POINT_STREAM, TRACE_STREAM, FitOptions, stream_seed


@dataclass
class FitSamples:
    """Sample points and the SH traced there."""

    points: np.ndarray
    """``[S, 3]`` world positions, metres."""
    normals: np.ndarray
    """``[S, 3]`` unit normals (surface normal; random for free samples, unused)."""
    on_surface: np.ndarray
    """``[S]`` bool: a surface sample (else free space)."""
    coefficients: np.ndarray
    """``[S, K_t, 3]`` float32 traced radiance SH at the target order, the volume's frame."""
    standard_error: np.ndarray
    """``[S, K_t, 3]`` float32 standard error of each coefficient."""
    rays: int = 0
    """Rays traced from the samples in all."""
    kernel_load_s: float = 0.0



def samples_per_probe(volume: ProbeVolume, options: FitOptions) -> int:
    """``options.samples_per_probe``, or the count that traces ``ray_fraction`` of the bake's rays (at least 1)."""
    if options.samples_per_probe is not None:
        return options.samples_per_probe
    valid = volume.valid
    bake_rays = float(np.mean(volume.sample_count[valid])) if valid.any() else 0.0
    if not bake_rays > 0.0:
        bake_rays = float(volume.settings.get("rays_per_probe") or options.rays_per_sample)
    return max(1, int(round(options.ray_fraction * bake_rays / options.rays_per_sample)))


def _target_order(volume: ProbeVolume, options: FitOptions) -> int:
    return max(int(volume.order), options.target_order)


def _sample_settings(volume: ProbeVolume, options: FitOptions):
    """The bake settings of the sample tracing: the volume's, with the fit's rays, seed and bounces."""
    base = BakeSettings.from_dict(volume.settings) if volume.settings else BakeSettings()
    rays = options.rays_per_sample
    passes = max(2, -(-rays // 64))
    changes = dict(rays_per_probe=rays, rays_per_pass=-(-rays // passes), order=_target_order(volume, options),
                   target_error=None,
                   seed=stream_seed(options.seed, TRACE_STREAM))
    if options.bounces is not None:
        changes["bounces"] = options.bounces
    if "visibility_map_size" in {f.name for f in dataclasses.fields(BakeSettings)}:
        changes["visibility_map_size"] = 0  # the samples' distance maps are never used
    try:
        return dataclasses.replace(base, **changes)
    except InvalidArgumentError as exc:
        raise FitError(exc.argument, exc.problem) from None


def _sample_region(scene, volume: ProbeVolume, options: FitOptions) -> tuple[tuple, float]:
    """``((lo, hi), free_fraction)``: where samples go. The scene's bounds, cut to the lattice's box grown by a
    cell on every side (points farther out only see the border probes); a scene without geometry (a sky)
    has only free-space samples, in that box."""
    pos = volume.positions()
    margin = np.abs(volume.grid.rotation) @ volume.grid.spacing  # one cell along every local axis, in world
    lo, hi = pos.min(axis=0) - margin, pos.max(axis=0) + margin
    if not has_geometry(scene):
        return (lo, hi), 1.0
    s_lo, s_hi = scene.bounds
    return (np.maximum(lo, s_lo), np.minimum(hi, s_hi)), options.free_fraction


def trace_samples(scene: Scene, volume: ProbeVolume, options: FitOptions, *, device: DeviceLike = "cpu",
                  threads: int | None = None,
                  report: Callable[[str, float, float], None] | None = None) -> FitSamples:
    """Draw ``samples_per_probe x valid probes`` sample points and trace their SH with the bake's kernels."""
    report = report or (lambda stage, done, total: None)
    dev = resolve_device(device)
    count = samples_per_probe(volume, options) * int(np.count_nonzero(volume.valid))
    report("points", 0.0, 1.0)
    bounds, free_fraction = _sample_region(scene, volume, options)
    try:
        query = query_points(scene, count, seed=stream_seed(options.seed, POINT_STREAM),
                              free_fraction=free_fraction, bounds=bounds)
    except InvalidArgumentError as exc:
        raise FitError("samples", f"cannot place {count} sample points: {exc.argument}: {exc.problem}") from None
    settings = _sample_settings(volume, options)
    bvh = "lbvh" if dev.is_cuda else "sah"
    leaf = None if dev.is_cuda else CPU_BVH_LEAF_SIZE
    report("load", 0.0, 1.0)
    baker = ProbeTracer(scene, volume.grid, settings, dev, threads=threads, bvh_constructor=bvh, leaf_size=leaf)
    k = cv.coeff_count(settings.order)
    coeffs = np.zeros((count, k, 3), np.float32)
    stderr = np.zeros((count, k, 3), np.float32)
    brick = default_brick_size(count, dev)
    try:
        for start in range(0, count, brick):
            stop = min(count, start + brick)
            out = baker.brick(start, stop, lambda f, a=start, b=stop: report("trace", a + f * (b - a), count),
                              points=query.points[start:stop])
            coeffs[start:stop] = out["coefficients"]
            stderr[start:stop] = out["standard_error"]
        report("trace", count, count)
    finally:
        baker.close()
    return FitSamples(points=query.points, normals=query.normals, on_surface=query.on_surface.astype(bool),
                      coefficients=coeffs, standard_error=stderr, rays=int(baker.rays_traced),
                      kernel_load_s=float(baker.kernel_load_s))


