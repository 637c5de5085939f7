"""The reference's estimator: chunks of samples on a thread pool (or a cluster's workers), per-point
mean and variance.

Each query point gets ``spp`` independent samples (paths); sample ``s`` of point ``p`` has global
index ``p * spp + s``. Chunks are fixed ranges of ``chunk_size`` global indices, each estimated
independently and combined in chunk order (Chan et al.'s pairwise update), so the result is
bit-identical across thread counts and, on a cluster (:mod:`shprobe.distributed`), across workers.
"""

from __future__ import annotations

import contextlib
import functools
import sys
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Callable, Iterator

import numpy as np
from tqdm import tqdm

from .._arrays import cpu_thread_count
from ..distributed import check_client, run_tasks, task_target
from ..scene import Scene
from .options import _Run
from .prepared import PreparedScene, prepare
from .rng import _path_keys
from .tracer import _Tracer


def _progress_bar(progress: bool | None, total: int, desc: str):
    enabled = sys.stderr.isatty() if progress is None else bool(progress)
    return tqdm(total=total, desc=desc, unit="path", unit_scale=True, disable=not enabled, leave=False)


def _tracer(run: _Run, scene: Scene | PreparedScene) -> _Tracer:
    return _Tracer(prepare(scene), max_depth=run.max_depth, rr_depth=run.rr_depth, strategy=run.strategy)


def _chunk_moments(sample_fn, run: _Run, total: int, c: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Chunk ``c`` (global sample indices ``c * chunk_size ..``, below ``total``) of ``sample_fn(points, keys)
    -> [M, width]``: its points ``[K]``, their sample counts ``[K]``, means and summed squared deviations
    ``[K, width]``."""
    lo, hi = c * run.chunk_size, min(total, (c + 1) * run.chunk_size)
    ids = np.arange(lo, hi, dtype=np.int64)
    points = ids // run.spp
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):  # guarded cases (dist = 0, ...)
        values = np.asarray(sample_fn(points, _path_keys(run.seed, ids)), dtype=np.float64)
    starts = np.concatenate([[0], np.nonzero(np.diff(points))[0] + 1])
    n = np.diff(np.concatenate([starts, [ids.size]])).astype(np.float64)
    mu = np.add.reduceat(values, starts, axis=0) / n[:, None]
    local = np.repeat(np.arange(starts.size), n.astype(np.int64))
    dev = np.add.reduceat((values - mu[local]) ** 2, starts, axis=0)
    return points[starts], n, mu, dev


def _chunk_results(sample_fn, run: _Run, total: int, chunks: range, threads: int | None) -> Iterator[tuple]:
    """:func:`_chunk_moments` of ``chunks``, in order, computed on a pool of ``threads`` (default every core)."""
    work = functools.partial(_chunk_moments, sample_fn, run, total)
    n_threads = min(cpu_thread_count(threads), len(chunks))
    if n_threads <= 1:
        yield from map(work, chunks)
        return
    pool = ThreadPoolExecutor(max_workers=n_threads)
    try:
        yield from pool.map(work, chunks)
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


class _Moments:
    """Per-point sample counts, means and summed squared deviations ``[point_count, width]``, merged
    chunk by chunk in chunk order by Chan et al.'s pairwise update."""

    def __init__(self, point_count: int, width: int):
        self.count = np.zeros(point_count)
        self.mean = np.zeros((point_count, width))
        self.m2 = np.zeros((point_count, width))

    def add(self, pts: np.ndarray, n_b: np.ndarray, mu_b: np.ndarray, m2_b: np.ndarray) -> None:
        n_a = self.count[pts]
        n_ab = n_a + n_b
        delta = mu_b - self.mean[pts]
        self.mean[pts] += delta * (n_b / n_ab)[:, None]
        self.m2[pts] += m2_b + delta**2 * (n_a * n_b / n_ab)[:, None]
        self.count[pts] = n_ab

    def stderr(self, spp: int) -> np.ndarray:
        if spp < 2:
            return np.full_like(self.mean, np.nan)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.sqrt(np.maximum(self.m2, 0.0) / ((self.count - 1.0) * self.count)[:, None])


def _estimate(scene: Scene | PreparedScene, run: _Run, point_count: int, width: int, sampler, *, threads: int | None,
              progress: bool | None, desc: str, client=None) -> tuple[np.ndarray, np.ndarray, int]:
    """Mean and standard error ``[point_count, width]`` of ``sampler(tracer)(points, keys) -> [M, width]``,
    and the Embree rays cast.

    Sample ``s`` of point ``p`` has global index ``p * spp + s``; chunks are fixed ranges of
    ``chunk_size`` global indices, each estimated independently and combined in order
    (Chan et al.'s pairwise update), so the thread count never changes the result, nor, with
    ``client``, the cluster's workers, which run batches of the same chunks as tasks.
    ``sampler`` is a picklable module-level function (or a partial of one) of the tracer.
    """
    total = point_count * run.spp
    n_chunks = -(-total // run.chunk_size)
    moments = _Moments(point_count, width)
    if client is not None:
        check_client(client)
    with _progress_bar(progress, total, desc) as bar:
        if client is not None:
            rays = _estimate_on_cluster(client, scene, _ChunkJob(run, sampler, total, threads), n_chunks, moments, bar)
        else:
            tracer = _tracer(run, scene)
            with contextlib.closing(_chunk_results(sampler(tracer), run, total, range(n_chunks), threads)) as results:
                for c, stats in enumerate(results):
                    moments.add(*stats)
                    bar.update(run.chunk_paths(total, c, c + 1))
            rays = tracer.rays
    return moments.mean, moments.stderr(run.spp), rays


@dataclass(frozen=True)
class _ChunkJob:
    """What every task of an estimate on a cluster shares (sent once to each worker)."""

    run: _Run
    sampler: Callable
    total: int
    threads: int | None


def _chunks_on_worker(scene: Scene, worker, job: _ChunkJob, first: int, stop: int) -> tuple[list, int]:
    """Chunks ``first .. stop-1`` on a cluster worker (:func:`shprobe.distributed.run_tasks`): their
    :func:`_chunk_moments` and the rays cast. The worker builds the scene's Embree BVH once and keeps it."""
    tracer = _tracer(job.run, worker.cached(("embree",), lambda: PreparedScene(scene)))
    with contextlib.closing(_chunk_results(job.sampler(tracer), job.run, job.total, range(first, stop),
                                           job.threads)) as results:
        return list(results), tracer.rays


def _estimate_on_cluster(client, scene: Scene | PreparedScene, job: _ChunkJob, n_chunks: int, moments: _Moments,
                         bar) -> int:
    """Batches of chunks as tasks on ``client``'s cluster, merged into ``moments`` in chunk order as
    they arrive: the rays cast."""
    source = scene.scene if isinstance(scene, PreparedScene) else scene
    per_task = -(-n_chunks // task_target(client))
    batches = [(c, min(c + per_task, n_chunks)) for c in range(0, n_chunks, per_task)]
    arrived: dict[int, list] = {}
    state = {"next": 0, "rays": 0}

    def on_result(i: int, value: tuple[list, int]) -> None:
        arrived[i], rays = value
        state["rays"] += rays
        while state["next"] in arrived:  # merge in chunk order: the same sums as one process
            for stats in arrived.pop(state["next"]):
                moments.add(*stats)
            state["next"] += 1
        bar.update(job.run.chunk_paths(job.total, *batches[i]))

    run_tasks(client, source, scene.fingerprint(), _chunks_on_worker, job, batches, on_result, devices=["cpu"])
    return state["rays"]
