"""Throughput of the Embree reference path tracer against raw Embree on the same rays.

The reference's irradiance estimate on the Cornell box is timed with one and with two
threads; every Embree query it makes (closest-hit and shadow rays) is recorded once and
replayed through raw ``EmbreeScene.run`` in the same batches on a pool of as many
threads. "Shaded rays per second" counts every Embree ray the reference casts, divided by
the reference's whole wall time (sampling, shading, MIS, statistics and Embree), so the
ratio to raw Embree is the fraction of Embree's throughput the numpy shading keeps
(the goal is at least half). The two are timed in alternation and the ratio is the median
of the pairs' ratios, so the drift of a shared machine falls on both sides alike.

    python -m benchmarks.bench_reference [--quick] [--json PATH] [--repeats N]

Also prints the Cornell-box irradiance at three points with their standard errors.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from typing import NamedTuple

import numpy as np

from shprobe import reference
from shprobe.scenes import load

#: Scenes timed by default: a tiny one (Embree at its fastest) and a 240k-triangle one.
SCENES = ["cornell_box", "box_field"]


def cornell_points(scene) -> dict:
    """Floor centre under the light, the tall block's top centre, the red wall's centre (with normals)."""
    p = scene.positions.astype(np.float64)[scene.indices]
    lights = scene.emitters.corners.reshape(-1, 3).mean(axis=0)
    lo, hi = scene.bounds
    flat = np.ptp(p[:, :, 1], axis=1) == 0.0
    h = p[:, 0, 1]
    tops = np.nonzero(flat & (h > lo[1] + 1e-3) & (h < hi[1] - 1e-3))[0]
    top = tops[h[tops] == h[tops].max()]
    red = [k for k, m in enumerate(scene.materials) if m.name == "red"]
    wall = np.nonzero(np.isin(scene.material_ids, red))[0]
    wall_centre = p[wall].reshape(-1, 3).mean(axis=0)
    wall_normal = scene.triangle_normals[wall[0]]
    if wall_normal @ (0.5 * (lo + hi) - wall_centre) < 0:  # face into the box
        wall_normal = -wall_normal
    return {
        "floor under the light": (np.array([lights[0], lo[1], lights[2]]), np.array([0.0, 1.0, 0.0])),
        "tall block top": (p[top].reshape(-1, 3).mean(axis=0), np.array([0.0, 1.0, 0.0])),
        "red wall": (wall_centre, wall_normal),
    }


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
    reference._ray_log = []
    try:
        est = shade(1)
        log = reference._ray_log
    finally:
        reference._ray_log = None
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
    try:
        from ._common import load_scene
    except ImportError:  # pragma: no cover - run as a script
        from _common import load_scene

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
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a small workload (seconds)")
    parser.add_argument("--repeats", type=int, default=None, help="timed repeats (median reported)")
    parser.add_argument("--json", metavar="PATH", help="also write the results as JSON")
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="thread counts to time (default 1 2)")
    parser.add_argument("--scenes", nargs="+", default=SCENES, help=f"built-in scenes to time (default {' '.join(SCENES)})")
    args = parser.parse_args(argv)
    repeats = args.repeats or (3 if args.quick else 5)
    point_count, spp = (256, 256) if args.quick else (512, 512)
    rng = np.random.default_rng(0)
    tables = []
    for name in args.scenes:
        scene = load(name)
        rays, timings = _time_scene(scene, point_count, spp, args.threads, repeats, rng)
        rows = [{
            "threads": t.threads,
            "reference_s": t.reference_s,
            "embree_s": t.embree_s,
            "reference_rays_per_s": rays / t.reference_s,
            "embree_rays_per_s": rays / t.embree_s,
            "paths_per_s": point_count * spp / t.reference_s,
            "ratio": t.ratio,
        } for t in timings]
        tables.append({"scene": name, "triangles": scene.triangle_count, "points": point_count, "spp": spp,
                       "rays": rays, "rows": rows})
        print(f"{name} ({scene.triangle_count} triangles): irradiance, {point_count} points x {spp} spp = "
              f"{point_count * spp} paths, {rays} Embree rays ({rays / (point_count * spp):.2f} per path), "
              f"median of {repeats}")
        print(f"{'threads':>7} {'reference Mray/s':>17} {'raw Embree Mray/s':>18} {'ratio':>6} {'paths/s':>10}")
        for r in rows:
            print(f"{r['threads']:>7} {r['reference_rays_per_s'] / 1e6:>17.3f} {r['embree_rays_per_s'] / 1e6:>18.3f} "
                  f"{r['ratio']:>6.2f} {r['paths_per_s']:>10.0f}")
        if len(rows) > 1:
            print(f"speed-up {rows[-1]['threads']} threads vs {rows[0]['threads']}: reference "
                  f"{rows[0]['reference_s'] / rows[-1]['reference_s']:.2f}x, "
                  f"raw Embree {rows[0]['embree_s'] / rows[-1]['embree_s']:.2f}x")
        print()

    cornell_spp = 20_000 if args.quick else 400_000
    cornell = load("cornell_box")
    named = cornell_points(cornell)
    p = np.array([v[0] for v in named.values()])
    n = np.array([v[1] for v in named.values()])
    t = time.perf_counter()
    e = reference.irradiance(cornell, p, n, spp=cornell_spp, seed=7, progress=None)
    t = time.perf_counter() - t
    print(f"\nCornell-box irradiance (W/m^2, RGB), {cornell_spp} spp, {t:.1f} s:")
    points_out = []
    for k, name in enumerate(named):
        rel = e.stderr[k] / e.mean[k]
        print(f"  {name:<22} {np.round(e.mean[k], 4).tolist()} +- {np.round(e.stderr[k], 4).tolist()} "
              f"(rel {np.round(rel * 100, 2).tolist()} %)")
        points_out.append({"name": name, "point": p[k].tolist(), "normal": n[k].tolist(),
                           "mean": e.mean[k].tolist(), "stderr": e.stderr[k].tolist()})

    if args.json:
        from shprobe._io import atomic_path

        result = {
            "benchmark": "reference",
            "machine": {"cpu_count": os.cpu_count(), "platform": platform.platform(), "python": sys.version.split()[0]},
            "repeats": repeats,
            "scenes": tables,
            "cornell_irradiance": {"spp": cornell_spp, "points": points_out},
        }
        with atomic_path(args.json) as tmp:
            tmp.write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
