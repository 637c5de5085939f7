"""Baking probe volumes with Warp: progressive passes, bricks, checkpoints, relocation, dilation.

:func:`bake` traces paths from every probe of a :class:`~shprobe.grid.ProbeGrid` with the
kernels of :mod:`shprobe.kernels.bake` and returns a :class:`~shprobe.volume.ProbeVolume`.
What the result depends on is a :class:`BakeSettings`, how the bake runs a :class:`BakeRuntime`.

Modules: :mod:`~shprobe.bake.settings` (the options), :mod:`~shprobe.bake.sky` (scene inputs),
:mod:`~shprobe.bake.tracer` (one device: relocation, passes, statistics),
:mod:`~shprobe.bake.bricks` (bricks here or on a cluster), :mod:`~shprobe.bake.checkpoint`,
:mod:`~shprobe.bake.assemble` (dilation, the volume) and :mod:`~shprobe.bake.api` (:func:`bake`).

How a bake runs
---------------
Probes are processed in **bricks** (contiguous index ranges). For each brick:

1. *Inside test and relocation* (scenes with geometry): ``relocation_rays`` first-hit rays
   per probe; a probe whose back-face fraction exceeds ``backface_threshold`` is inside
   geometry and is moved through the closest back face (DDGI), at most ``max_offset`` of a
   cell per axis, and tested again, up to ``relocation_iterations`` times. Probes still
   inside are :attr:`~shprobe.volume.ProbeState.INVALID`: not baked, filled at the end by
   dilation from valid neighbours (26-neighbourhood, growing one ring per round).
2. *Passes*: each pass traces ``rays_per_pass`` stratified rays per active probe (default
   ``rays_per_probe // 8``, at most 64)
   (spherical Fibonacci, randomly rotated per probe and pass), each a path traced on from
   its first hit and combined by MIS with one light sample per light type taken at the
   probe (:mod:`shprobe.kernels.bake`), and adds the pass's SH estimate to float64 sums of estimates and their squares. The coefficient is the mean
   over passes and its standard error ``sqrt(var_passes / passes)``. A probe stops after
   ``ceil(rays_per_probe / rays_per_pass)`` passes (the ray budget), or earlier, once at least
   ``min_passes`` are done, when every coefficient's standard error is at most
   ``target_error``.
3. With a ``checkpoint`` directory (:class:`BakeRuntime`) the brick's results are written there
   atomically; ``resume=True`` reloads finished bricks (any brick size) and bakes only the rest.

Every random number is keyed by (seed, probe, pass, ray, bounce) and every per-probe
reduction runs in a fixed order, so on the CPU the result is bitwise identical whatever
the thread count, brick size or interruption.
"""

from __future__ import annotations

from .api import bake
from .assemble import dilate
from .bricks import CPU_MAX_BRICK, CPU_MIN_BRICK, default_brick_size
from .checkpoint import CHECKPOINT_FORMAT, CHECKPOINT_VERSION
from .settings import (CPU_BVH_LEAF_SIZE, DEFAULT_VISIBILITY_MAP_SIZE, MAX_BAKE_ORDER, MAX_RAYS_PER_PROBE,
                       MAX_VISIBILITY_MAP_SIZE, VISIBILITY_LOBE_CUTOFF, BakeInterrupted, BakeProgress, BakeRuntime,
                       BakeSettings, DarkSceneWarning)
from .sky import as_scene, has_geometry, scene_fingerprint, sky_scene
from .tracer import ProbeTracer

__all__ = ["BakeSettings", "BakeRuntime", "BakeProgress", "BakeInterrupted", "DarkSceneWarning", "ProbeTracer",
           "bake", "dilate", "sky_scene", "as_scene", "has_geometry", "scene_fingerprint", "default_brick_size",
           "CPU_BVH_LEAF_SIZE", "CPU_MIN_BRICK", "CPU_MAX_BRICK", "CHECKPOINT_FORMAT", "CHECKPOINT_VERSION",
           "MAX_BAKE_ORDER", "MAX_RAYS_PER_PROBE", "DEFAULT_VISIBILITY_MAP_SIZE", "MAX_VISIBILITY_MAP_SIZE",
           "VISIBILITY_LOBE_CUTOFF"]
