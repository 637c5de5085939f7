""":func:`bake`: a probe volume of a scene on a grid, from :class:`BakeSettings` and :class:`BakeRuntime`."""

from __future__ import annotations

import dataclasses
import time
import warnings
from typing import Any

import numpy as np

from .._arrays import resolve_device
from ..adaptive import AdaptiveGrid
from ..errors import InvalidArgumentError
from ..grid import ProbeGrid
from ..scene import EnvironmentLight, Scene
from ..volume import ProbeVolume
from .assemble import BakeRunInfo, assemble_volume
from .bricks import BrickJob, BrickRun, bake_here, bake_on_cluster, brick_size_for
from .checkpoint import Checkpoint, bake_manifest, bricks_left, check_volume_fits, place_bricks, result_layout
from .settings import BakeRuntime, BakeSettings, DarkSceneWarning
from .sky import as_scene, scene_fingerprint

__all__ = ["bake"]

#: The settings keywords that ``bake`` took by name, where None meant "as ``settings`` says".
_NAMED_SETTINGS = ("rays_per_probe", "bounces", "order", "seed", "target_error")
_SETTING_FIELDS = frozenset(f.name for f in dataclasses.fields(BakeSettings))
_RUNTIME_FIELDS = frozenset(f.name for f in dataclasses.fields(BakeRuntime))


def bake(scene: Scene | EnvironmentLight, grid: ProbeGrid | AdaptiveGrid, settings: BakeSettings | None = None, *,
         runtime: BakeRuntime | None = None, **deprecated_options: Any) -> ProbeVolume:
    """Bake a probe volume of ``scene`` on ``grid``.

    ``scene`` is a :class:`~shprobe.scene.Scene` (or an
    :class:`~shprobe.scene.EnvironmentLight` for a sky-only bake, see :func:`shprobe.bake.sky_scene`).
    ``settings`` (default :class:`BakeSettings`) is everything the result depends on;
    ``runtime`` (default :class:`BakeRuntime`) is how the bake runs: the device, threads, bricks,
    checkpoint and resume, progress callback, BVH, and a Dask ``client`` whose cluster bakes the
    bricks as tasks (every worker on ``device`` or, with ``devices``, one device each; the result
    is the same bits as a bake in this process on the same kind of device, and
    ``metadata["workers"]`` names the workers and their bricks).

    Any :class:`BakeSettings` or :class:`BakeRuntime` field given as a keyword (``order=2``,
    ``device="cuda"``) still works for one release and overrides ``settings`` and ``runtime``;
    it warns with a :class:`DeprecationWarning`.

    Returns a :class:`~shprobe.volume.ProbeVolume`.
    """
    if not isinstance(grid, (ProbeGrid, AdaptiveGrid)):
        raise InvalidArgumentError("grid", f"must be a ProbeGrid or an AdaptiveGrid, got {type(grid).__name__}")
    scene = as_scene(scene)
    if getattr(scene, "is_dark", False):
        warnings.warn(scene.dark_scene_message(), DarkSceneWarning, stacklevel=2)
    settings = BakeSettings() if settings is None else settings
    runtime = BakeRuntime() if runtime is None else runtime
    if not isinstance(settings, BakeSettings):
        raise InvalidArgumentError("settings", f"must be a BakeSettings, got {type(settings).__name__}")
    if not isinstance(runtime, BakeRuntime):
        raise InvalidArgumentError("runtime", f"must be a BakeRuntime, got {type(runtime).__name__}")
    if deprecated_options:
        settings, runtime = _with_keywords(settings, runtime, deprecated_options)
    return _bake(scene, grid, settings, runtime)


def _with_keywords(settings: BakeSettings, runtime: BakeRuntime,
                   options: dict[str, Any]) -> tuple[BakeSettings, BakeRuntime]:
    """``settings`` and ``runtime`` with the former keyword options applied (they win), after a warning."""
    for name in options:
        if name not in _SETTING_FIELDS and name not in _RUNTIME_FIELDS:
            raise InvalidArgumentError(name, "is not a bake option")
    warnings.warn(f"bake(): the keyword option(s) {', '.join(sorted(options))} are deprecated; give "
                  f"settings=BakeSettings(...) and runtime=BakeRuntime(...)", DeprecationWarning, stacklevel=3)
    given = {k: v for k, v in options.items() if not (k in _NAMED_SETTINGS and v is None)}
    setting_values = {k: v for k, v in given.items() if k in _SETTING_FIELDS}
    runtime_values = {k: v for k, v in given.items() if k in _RUNTIME_FIELDS}
    if setting_values:
        settings = dataclasses.replace(settings, **setting_values)
    if runtime_values:
        runtime = dataclasses.replace(runtime, **runtime_values)
    return settings, runtime


def _bake(scene: Scene, grid: ProbeGrid | AdaptiveGrid, s: BakeSettings, runtime: BakeRuntime) -> ProbeVolume:
    """:func:`bake` of checked arguments."""
    client = runtime.client
    if client is None:
        dev = resolve_device(runtime.device)
        on_cuda, targets = dev.is_cuda, [str(dev)]
    else:  # the workers resolve their devices
        dev, targets = None, runtime.target_devices
        on_cuda = targets[0].startswith("cuda")
    job = BrickJob.plan(grid, s, runtime, on_cuda)
    n = grid.probe_count
    brick_size = brick_size_for(runtime, n, dev, on_cuda)
    fingerprint = scene_fingerprint(scene)
    check_volume_fits(n, s.coeff_count, s.visibility_map_size)
    ckpt, done_bricks = None, []
    if runtime.checkpoint is not None:
        manifest = bake_manifest(s.to_dict(), grid.to_dict(), fingerprint)
        ckpt, done_bricks = Checkpoint.open(runtime.checkpoint, manifest, resume=runtime.resume)

    t0 = time.perf_counter()
    out = {name: np.zeros((n, *tail), dtype)
           for name, (tail, dtype) in result_layout(s.coeff_count, s.visibility_map_size).items()}
    done = place_bricks(out, done_bricks, runtime.checkpoint)
    resumed = int(done.sum())
    run = BrickRun(out, ckpt, bricks_left(done, brick_size), resumed, runtime.progress, t0)
    workers = None
    if client is None:
        kernel_load_s, segments = bake_here(scene, job, dev, run, runtime.stop_after_bricks)
    else:
        kernel_load_s, segments, workers = bake_on_cluster(client, scene, fingerprint, job, targets, run,
                                                           runtime.stop_after_bricks)
    info = BakeRunInfo(device=", ".join(dict.fromkeys(targets)), t0=t0, kernel_load_s=kernel_load_s,
                       segments=segments, resumed_probes=resumed, workers=workers)
    volume = assemble_volume(scene, grid, s, out, fingerprint, info)
    if ckpt is not None and not runtime.keep_checkpoint:
        ckpt.remove()
    return volume
