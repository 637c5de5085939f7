"""How a bake's bricks are run: in this process, in order, or as tasks on a Dask cluster
(:mod:`shprobe.distributed`), each stored in the volume's arrays and the checkpoint as it is done."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
import warp as wp

from .._arrays import resolve_device
from ..adaptive import AdaptiveGrid
from ..scene.device import BvhConstructor, WarpScene, upload_scene
from ..distributed import WorkerContext, run_tasks, task_target
from ..grid import ProbeGrid
from ..scene import Scene
from .checkpoint import Checkpoint
from .settings import CPU_BVH_LEAF_SIZE, BakeInterrupted, BakeProgress, BakeRuntime, BakeSettings
from .tracer import ProbeTracer

__all__ = ["BrickJob", "BrickRun", "bake_here", "bake_on_cluster", "brick_on_worker", "default_brick_size"]

#: CPU bricks hold at least this many probes: every brick and pass ends in a join of the
#: launch threads, so small bricks leave cores idle (a 729-probe Cornell bake on 2 threads
#: ran 2x faster as one brick than as 64-probe bricks; docs/performance.md).
CPU_MIN_BRICK = 4096
#: ... and at most this many (about 110 MB of per-ray buffers at 64 rays per pass).
CPU_MAX_BRICK = 16384


def default_brick_size(probe_count: int, device: wp.Device) -> int:
    """Probes per brick of a bake in this process on ``device``."""
    if device.is_cuda:
        return max(65536, -(-probe_count // 16))
    return int(min(max(CPU_MIN_BRICK, -(-probe_count // 16)), CPU_MAX_BRICK))


def cluster_brick_size(probe_count: int, tasks: int, on_cuda: bool) -> int:
    """Default probes per brick on a cluster: ``tasks`` bricks (several per worker, so that they end
    together), on the CPU at most :data:`CPU_MAX_BRICK` (its buffers' memory)."""
    size = -(-probe_count // max(1, tasks))
    return size if on_cuda else min(size, CPU_MAX_BRICK)


@dataclass(frozen=True)
class BrickJob:
    """What every brick of one bake shares: the grid, the settings and the runtime options that
    never change the result (sent once to each worker of a cluster)."""

    grid: ProbeGrid | AdaptiveGrid
    settings: BakeSettings
    threads: int | None
    bvh_constructor: BvhConstructor
    leaf_size: int | None
    passes_per_launch: int | None

    @classmethod
    def plan(cls, grid: ProbeGrid | AdaptiveGrid, settings: BakeSettings, runtime: BakeRuntime,
             on_cuda: bool) -> "BrickJob":
        """The job of ``runtime``, its BVH defaults filled in for the device kind."""
        bvh = runtime.bvh_constructor or (BvhConstructor.LBVH if on_cuda else BvhConstructor.SAH)
        leaf_size = runtime.leaf_size if runtime.leaf_size is not None or on_cuda else CPU_BVH_LEAF_SIZE
        return cls(grid, settings, runtime.threads, bvh, leaf_size, runtime.passes_per_launch)

    def tracer(self, scene: Scene, device: wp.Device, warp_scene: WarpScene | None = None) -> ProbeTracer:
        return ProbeTracer(scene, self.grid, self.settings, device, threads=self.threads,
                           bvh_constructor=self.bvh_constructor, leaf_size=self.leaf_size,
                           passes_per_launch=self.passes_per_launch, warp_scene=warp_scene)


class BrickRun:
    """The bricks one call bakes and where their results go: the volume's arrays ``out`` (each
    ``[probe_count, ...]``), the checkpoint, the progress callback."""

    def __init__(self, out: dict[str, np.ndarray], ckpt: Checkpoint | None, todo: list[tuple[int, int]],
                 resumed: int, progress: Callable[[BakeProgress], None] | None, t0: float):
        self.out, self.ckpt, self.todo, self.progress, self.t0 = out, ckpt, todo, progress, t0
        self.probe_count = next(iter(out.values())).shape[0]
        self.finished_probes = float(resumed)
        self.bricks_done = 0

    def store(self, start: int, stop: int, result: dict) -> None:
        for k in self.out:
            self.out[k][start:stop] = result[k]
        if self.ckpt is not None:
            self.ckpt.write_brick(start, stop, result)
        self.finished_probes += stop - start
        self.bricks_done += 1

    def report(self, probes_in_flight: float, rays: int, segments: int, kernel_load_s: float) -> None:
        if self.progress is not None:
            self.progress(BakeProgress(
                probes_done=self.finished_probes + probes_in_flight,
                probe_count=self.probe_count,
                bricks_done=self.bricks_done,
                brick_count=len(self.todo),
                rays_traced=rays,
                segments_traced=segments,
                elapsed_s=time.perf_counter() - self.t0,
                kernel_load_s=kernel_load_s,
            ))


def interrupted(bricks: int) -> BakeInterrupted:
    return BakeInterrupted(f"stopped after {bricks} brick(s) as asked; resume from the checkpoint")


def bake_here(scene: Scene, job: BrickJob, device: wp.Device, run: BrickRun,
              stop_after_bricks: int | None) -> tuple[float, int]:
    """Bake ``run``'s bricks in this process, in order: ``(kernel load seconds, segments traced)``."""
    tracer = job.tracer(scene, device)
    tracer.live_stats = run.progress is not None
    try:
        for bi, (start, stop) in enumerate(run.todo):
            if stop_after_bricks is not None and bi >= stop_after_bricks:
                raise interrupted(bi)

            def report(fraction: float, start=start, stop=stop) -> None:
                run.report(fraction * (stop - start), tracer.rays_traced, tracer.segments_live, tracer.kernel_load_s)

            run.store(start, stop, tracer.brick(start, stop, report))
            report(0.0)
    finally:
        tracer.close()
    return tracer.kernel_load_s, tracer.segments_traced


def brick_on_worker(scene: Scene, worker: WorkerContext, job: BrickJob, start: int, stop: int) -> tuple[dict, float]:
    """Brick ``start .. stop-1`` on a cluster worker (:func:`shprobe.distributed.run_tasks`): the
    arrays of :meth:`ProbeTracer.brick` and the seconds spent loading kernels. The worker uploads the
    scene to its device (builds the BVH) once and keeps it for its later bricks."""
    dev = resolve_device(worker.device)
    warp_scene = worker.cached(("warp", dev.alias, job.bvh_constructor.value, job.leaf_size), lambda: upload_scene(
        scene, dev, bvh_constructor=job.bvh_constructor, leaf_size=job.leaf_size))
    tracer = job.tracer(scene, dev, warp_scene)
    try:
        return tracer.brick(start, stop, lambda fraction: None), tracer.kernel_load_s
    finally:
        tracer.close()


def bake_on_cluster(client: Any, scene: Scene, fingerprint: str, job: BrickJob, devices: list[str], run: BrickRun,
                    stop_after_bricks: int | None) -> tuple[float, int, list[dict]]:
    """Bake ``run``'s bricks as tasks on ``client``'s cluster (:mod:`shprobe.distributed`), storing each as it
    arrives: ``(kernel load seconds, the slowest worker's; segments traced; the workers' rows)``."""
    bricks = run.todo if stop_after_bricks is None else run.todo[:stop_after_bricks]  # the ones a local bake does
    totals = {"rays": 0, "segments": 0, "load": 0.0}

    def on_result(i: int, value: tuple[dict, float]) -> None:
        result, load_s = value
        run.store(*bricks[i], result)
        totals["rays"] += int(result["sample_count"].sum())
        totals["segments"] += int(result["segments"].sum())
        totals["load"] = max(totals["load"], load_s)
        run.report(0.0, totals["rays"], totals["segments"], totals["load"])

    workers = run_tasks(client, scene, fingerprint, brick_on_worker, job, bricks, on_result,
                        devices=devices) if bricks else []
    if len(bricks) < len(run.todo):
        raise interrupted(len(bricks))
    return totals["load"], totals["segments"], workers


def brick_size_for(runtime: BakeRuntime, probe_count: int, device: wp.Device | None, on_cuda: bool) -> int:
    """``runtime.brick_size``, or the default for this process's ``device`` or for the cluster."""
    if runtime.brick_size is not None:
        return runtime.brick_size
    if runtime.client is None:
        return default_brick_size(probe_count, device)
    return cluster_brick_size(probe_count, task_target(runtime.client, cuda=on_cuda), on_cuda)
