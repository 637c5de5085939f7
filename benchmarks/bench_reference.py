"""Throughput of the Embree reference path tracer against raw Embree on the same rays.

The reference's irradiance estimate on the Cornell box is timed with one and with two
threads; every Embree query it makes (closest-hit and shadow rays) is recorded once and
replayed through raw ``EmbreeScene.run`` in the same batches on a pool of as many
threads. "Shaded rays per second" counts every Embree ray the reference casts, divided by
the reference's whole wall time (sampling, shading, MIS, statistics and Embree), so the
ratio to raw Embree is the fraction of Embree's throughput the numpy shading keeps
(the goal is at least half). The two are timed in alternation and the ratio is the median
of the pairs' ratios, so the drift of a shared machine falls on both sides alike.

    python -m benchmarks.bench_reference [--quick] [--json PATH] [--repeats N] [--threads 1 2]
"""

from __future__ import annotations

import statistics
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from typing import NamedTuple

import numpy as np

from shprobe import reference

from ._common import load_scene, standalone_main

#: Scenes timed by default: a tiny one (Embree at its fastest) and a 240k-triangle one.
SCENES = ["cornell_box", "box_field"]


def workload(scene, count: int, rng) -> tuple[np.ndarray, np.ndarray]:
    """Points on the ground (the lowest plane) of the scene's middle, facing up."""
    lo, hi = scene.bounds
    centre, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    half = np.minimum(half, 25.0)  # open scenes: where the geometry is
    x = rng.uniform(centre[0] - half[0], centre[0] + half[0], count)
    z = rng.uniform(centre[2] - half[2], centre[2] + half[2], count)
    return np.stack([x, np.full(count, lo[1]), z], 1), np.tile([0.0, 1.0, 0.0], (count, 1))


def _seconds(fn) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def _replay(embree, log, threads: int) -> None:
    def run(entry):
        kind, o, d, tmax = entry
        if kind == "intersect":
            embree.run(o, d, output=1)
        elif tmax is None:
            embree.run(o, d, query="OCCLUDED")
        else:
            embree.run(o, d, dists=tmax, query="OCCLUDED")

    if threads == 1:
        for entry in log:
            run(entry)
    else:
        with ThreadPoolExecutor(max_workers=threads) as pool:
            list(pool.map(run, log))


class Timing(NamedTuple):
    """One thread count's figures: median seconds of each side and the ratio raw / reference."""

    threads: int
    reference_s: float
    embree_s: float
    ratio: float
    """Median over the pairs of raw embreex time / reference time."""
    pair_ratios: list[float]


def _time_scene(scene, point_count: int, spp: int, thread_counts, repeats: int, rng) -> tuple[int, list[Timing]]:
    """Embree rays cast by one irradiance estimate, and one :class:`Timing` per thread count.

    The reference runs once untimed (warm-up) and once with its Embree queries logged; the
    log is replayed on raw embreex at each thread count, so both sides trace the same rays.
    The two are timed in alternation, ``repeats`` pairs, so a shared machine's drift hits
    both alike: the times are medians, and each pair gives one ratio raw / reference.
    """
    points, normals = workload(scene, point_count, rng)
    prepared = reference.prepare(scene)  # the BVH build is not what is timed
    # at least one chunk per thread (the full sizes give exactly the default chunk)
    chunk = min(reference.DEFAULT_CHUNK_SIZE, -(-point_count * spp // max(thread_counts)))

    def shade(th: int):
        return reference.irradiance(prepared, points, normals, spp=spp, seed=1, threads=th, chunk_size=chunk,
                                    progress=False)

    shade(1)  # warm-up
    with reference.ray_log() as log:
        est = shade(1)
    assert est.rays == sum(e[1].shape[0] for e in log)
    timings = []
    for th in thread_counts:
        _replay(prepared.embree, log, th)  # warm-up
        pairs = [(_seconds(lambda: shade(th)), _seconds(lambda: _replay(prepared.embree, log, th)))
                 for _ in range(repeats)]
        ratios = [raw / ref for ref, raw in pairs]
        timings.append(Timing(th, statistics.median(p[0] for p in pairs), statistics.median(p[1] for p in pairs),
                              statistics.median(ratios), ratios))
    return est.rays, timings


def run(*, quick: bool = False, device: str = "cpu", threads: list[int] | None = None, repeats: int | None = None,
        scenes=SCENES) -> list[dict]:
    """Records ``{"benchmark": "reference", "scene", "impl", "threads", "value" (Mray/s), ...}``.

    The reference's shaded rays/s (every Embree ray it casts over its whole wall time)
    beside raw embreex replaying the same queries on as many threads, with
    ``ratio_vs_embreex``. The reference runs on the CPU only, so ``device`` is ignored.
    """
    repeats = repeats or (1 if quick else 5)
    point_count, spp = (32, 32) if quick else (512, 512)
    thread_counts = list(threads or [1, 2])
    rng = np.random.default_rng(0)
    records = []
    for name in scenes:
        rays, timings = _time_scene(load_scene(name), point_count, spp, thread_counts, repeats, rng)
        common = {"benchmark": "reference", "scene": name, "points": point_count, "spp": spp, "rays": rays,
                  "unit": "Mray/s"}
        for t in timings:
            records.append({**common, "impl": "embreex replay", "threads": t.threads, "seconds": t.embree_s,
                            "value": rays / t.embree_s / 1e6})
            records.append({**common, "impl": "reference", "threads": t.threads, "seconds": t.reference_s,
                            "value": rays / t.reference_s / 1e6, "paths_per_s": point_count * spp / t.reference_s,
                            "ratio_vs_embreex": t.ratio, "pair_ratios": t.pair_ratios})
    return records


def main(argv=None) -> int:
    def add_options(p):
        p.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="thread counts to time (default 1 2)")
        p.add_argument("--scenes", nargs="+", default=SCENES, help=f"built-in scenes (default {' '.join(SCENES)})")

    return standalone_main(run, __doc__, argv, add_options=add_options, prog="python -m benchmarks.bench_reference",
                           options=lambda args: {"threads": args.threads, "scenes": args.scenes})


if __name__ == "__main__":
    sys.exit(main())
