"""Throughput of the Warp probe bake, and Warp's bare ray queries against Embree on the same rays.

For each scene (the Cornell box: 38 triangles; box_field: 240k triangles):

* **bake**: the whole :func:`shprobe.bake` (relocation, passes, accumulation, dilation)
  with 1 CPU thread, every core, and CUDA with ``--device cuda``; reported as seconds,
  probe rays/s and path segments/s (every ray cast: probe rays, bounces, shadow rays).
* **first-hit rays**: the probes' first rays (origins at the probes, stratified random
  directions) and the first-bounce rays (from their hit points, cosine-distributed: the
  incoherent case), each cast with a bare ``wp.mesh_query_ray`` kernel and with embreex's
  ``EmbreeScene.run(..., output=1)`` on one, two and every core's threads, so the ratio
  Warp/Embree at equal thread count comes from the same run.

Median of ``--repeats`` timed runs after a warm-up (compilation and BVH builds are not
timed). ``--quick`` shrinks the workload; ``--json PATH`` writes the numbers.

    python -m benchmarks.bench_bake [--quick] [--device cpu|cuda] [--json PATH]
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

import numpy as np
import warp as wp

from shprobe import ProbeGrid, bake
from shprobe._arrays import launch_split, resolve_device
from shprobe.scenes import load

try:
    from .bench_trace import BENCH_LAYOUT
except ImportError:  # pragma: no cover - run as a script
    from bench_trace import BENCH_LAYOUT

SCENES = ["cornell_box", "box_field"]


def _median(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def grid_for(scene, name: str, quick: bool) -> ProbeGrid:
    if name == "cornell_box":
        n = 6 if quick else 8
        return ProbeGrid.fit(scene, resolution=(n, n, n), layout=BENCH_LAYOUT)
    # box_field: a block of the field, 1.5 m and 4.5 m above the ground
    n = 8 if quick else 16
    return ProbeGrid(origin=(-24.0, 1.5, -24.0), spacing=(48.0 / (n - 1), 3.0, 48.0 / (n - 1)), resolution=(n, 2, n))


def first_rays(scene, grid: ProbeGrid, rays_per_probe: int, rng) -> tuple[tuple, tuple]:
    """(probe rays, first-bounce rays) as (origins [N, 3] float32, directions [N, 3] float32)."""
    from embreex import rtcore_scene as rtcs
    from embreex.mesh_construction import TriangleMesh

    n = grid.probe_count * rays_per_probe
    origins = np.repeat(grid.positions(), rays_per_probe, axis=0).astype(np.float32)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d = d.astype(np.float32)
    es = rtcs.EmbreeScene()
    TriangleMesh(es, scene.positions.astype(np.float32), scene.indices.astype(np.int32))
    res = es.run(origins, d, output=1)
    hit = res["geomID"] >= 0
    t = res["tfar"][hit].astype(np.float64)
    x = origins[hit].astype(np.float64) + d[hit] * t[:, None]
    ng = scene.triangle_normals[res["primID"][hit]]
    ng = np.where((np.einsum("ij,ij->i", ng, d[hit]) > 0)[:, None], -ng, ng)
    # cosine-distributed about the facing normal
    u = rng.uniform(size=(x.shape[0], 2))
    r, phi = np.sqrt(u[:, 0]), 2 * np.pi * u[:, 1]
    local = np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(1 - u[:, 0])], 1)
    helper = np.where(np.abs(ng[:, :1]) > 0.9, [[0.0, 1.0, 0.0]], [[1.0, 0.0, 0.0]])
    tt = np.cross(helper, ng)
    tt /= np.linalg.norm(tt, axis=1, keepdims=True)
    bb = np.cross(ng, tt)
    wi = local[:, :1] * tt + local[:, 1:2] * bb + local[:, 2:] * ng
    eps = 1e-4 * float(np.linalg.norm(np.ptp(scene.positions, axis=0)))
    o2 = (x + ng * eps).astype(np.float32)
    return (origins, d), (o2, wi.astype(np.float32))


def time_embree(scene, rays, threads: int, repeats: int) -> float:
    from embreex import rtcore_scene as rtcs
    from embreex.mesh_construction import TriangleMesh

    es = rtcs.EmbreeScene()
    TriangleMesh(es, scene.positions.astype(np.float32), scene.indices.astype(np.int32))
    es.run(np.zeros((1, 3), np.float32), np.array([[0.0, 1.0, 0.0]], np.float32))  # commit
    o, d = rays
    chunks = max(threads, 1) * 4
    bounds = np.linspace(0, o.shape[0], chunks + 1).astype(int)
    parts = [(o[a:b], d[a:b]) for a, b in zip(bounds[:-1], bounds[1:])]

    def run():
        if threads == 1:
            es.run(o, d, output=1)
        else:
            with ThreadPoolExecutor(max_workers=threads) as pool:
                list(pool.map(lambda p: es.run(p[0], p[1], output=1), parts))

    return _median(run, repeats)


def time_warp_rays(scene, rays, device, threads, repeats: int) -> float:
    from shprobe.kernels import bake as kb

    ws = scene.to_warp(device, bvh_constructor="lbvh" if device.is_cuda else "sah")
    o = wp.array(rays[0], dtype=wp.vec3, device=device)
    d = wp.array(rays[1], dtype=wp.vec3, device=device)
    n = rays[0].shape[0]
    t_out = wp.empty(n, dtype=float, device=device)
    f_out = wp.empty(n, dtype=wp.int32, device=device)

    def run():
        launch_split(kb.cast_rays_kernel, n, [ws.mesh.id, o, d], [t_out, f_out], device=device, threads=threads)
        wp.synchronize_device(device)

    return _median(run, repeats)


def light_types(scene) -> int:
    """Light types the bake samples at every vertex (emitters, environment, sun): its shadow rays per vertex."""
    return int(len(scene.emitters) > 0) + int(scene.environment is not None) + int(scene.sun is not None)


def embree_anchor(scene, grid, threads: int, repeats: int, rays_per_probe: int = 64) -> dict:
    """embreex rays/s on the bake's ray mix at ``threads``: incoherent closest hits and shadow rays.

    Each path vertex of the bake casts one shadow ray per light type and one continuation,
    so the mix is ``L`` occluded queries (towards the sun) to one closest hit (cosine
    bounce rays), ``L`` = :func:`light_types`; the rate is ``1 / (f_c / r_c + f_s / r_s)``.
    """
    try:
        from . import bench_trace as bt
    except ImportError:  # pragma: no cover - run as a script
        import bench_trace as bt

    es = bt._Embree(scene)
    rays = bt.make_rays(scene, grid, rays_per_probe, es)
    n = rays["bounce"][0].shape[0]
    r_c = n / bt.time_embree(es, "bounce", rays["bounce"], threads, repeats)
    r_s = n / bt.time_embree(es, "shadow", rays["shadow"], threads, repeats)
    lights = light_types(scene)
    f_s = lights / (lights + 1.0)
    return {"closest_rays_per_s": r_c, "shadow_rays_per_s": r_s, "shadow_fraction": f_s,
            "rays_per_s": 1.0 / ((1.0 - f_s) / r_c + f_s / r_s)}


def run(*, quick: bool = False, device: str = "cpu", threads: list[int] | None = None, repeats: int | None = None,
        scenes=SCENES, bounces: int = 4) -> list[dict]:
    """Whole-bake records ``{"benchmark": "bake", "scene", "impl", "threads", "value" (Mseg/s), "unit", ...}``.

    RTXGI sample sizes: Cornell 9^3 probes and a 22^3 volume over box_field's boxes, 256
    rays per probe (``quick``: 3^3 / 4^3 probes, 16 rays). Warp on the CPU with one thread
    and every core (``threads`` overrides), and on CUDA with ``device="cuda"``. CPU records
    carry ``ratio_vs_embreex``: path segments/s over embreex's rays/s on the bake's ray mix
    (:func:`embree_anchor`) at the same thread count, measured in the same run; CUDA records
    carry it against embreex on two threads (``ratio_anchor`` names the anchor).
    """
    try:
        from .bench_trace import bake_grid
        from ._common import EMBREE_THREADS, cpu_thread_counts, load_scene
    except ImportError:  # pragma: no cover
        from bench_trace import bake_grid
        from _common import EMBREE_THREADS, cpu_thread_counts, load_scene

    repeats = repeats or (1 if quick else 3)
    rays_per_probe = 16 if quick else 256
    warp_threads = list(threads or cpu_thread_counts())
    configs = [("cpu", th) for th in warp_threads]
    if str(device).startswith("cuda"):
        configs.append((device, None))
    records = []
    for name in scenes:
        scene = load_scene(name)
        grid = bake_grid(name, scene, quick)
        anchors = {th: embree_anchor(scene, grid, th, repeats, rays_per_probe=8 if quick else 64)
                   for th in EMBREE_THREADS}
        for dev_name, th in configs:
            dev = resolve_device(dev_name)
            vols = []

            def run_bake():
                vols.append(bake(scene, grid, rays_per_probe=rays_per_probe, bounces=bounces, device=dev, threads=th))

            t = _median(run_bake, repeats)
            v = vols[-1]
            rays = int(v.metadata["rays_traced"])
            segs = int(v.metadata["segments_traced"])
            rec = {"benchmark": "bake", "scene": name, "impl": f"warp {dev.alias}", "threads": th or 0,
                   "probes": grid.probe_count, "rays_per_probe": rays_per_probe, "bounces": bounces,
                   "seconds": t, "probe_rays": rays, "segments": segs, "probe_rays_per_s": rays / t,
                   "value": segs / t / 1e6, "unit": "Mseg/s"}
            anchor = th if th in anchors else (max(anchors) if dev.is_cuda else None)
            if anchor is not None:
                rec["embreex_mix_rays_per_s"] = anchors[anchor]["rays_per_s"]
                rec["ratio_vs_embreex"] = (segs / t) / anchors[anchor]["rays_per_s"]
                rec["ratio_anchor"] = f"embreex x{anchor}"
            records.append(rec)
        for th, a in anchors.items():
            records.append({"benchmark": "bake", "scene": name, "impl": "embreex ray mix", "threads": th,
                            "value": a["rays_per_s"] / 1e6, "unit": "Mray/s",
                            "shadow_fraction": a["shadow_fraction"],
                            "closest_rays_per_s": a["closest_rays_per_s"], "shadow_rays_per_s": a["shadow_rays_per_s"]})
    return records


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a small workload (seconds)")
    parser.add_argument("--repeats", type=int, default=None, help="timed repeats (median reported)")
    parser.add_argument("--json", metavar="PATH", help="also write the results as JSON")
    parser.add_argument("--device", default="cpu", help="cpu (1 thread and every core) or cuda")
    parser.add_argument("--scenes", nargs="+", default=SCENES, help=f"built-in scenes (default {' '.join(SCENES)})")
    parser.add_argument("--rays", type=int, default=None, help="rays per probe of the bake (default 256; quick 128)")
    parser.add_argument("--bounces", type=int, default=4, help="bounces of the bake (default 4)")
    args = parser.parse_args(argv)
    repeats = args.repeats or (3 if args.quick else 5)
    rays_per_probe = args.rays or (128 if args.quick else 256)
    device = resolve_device(args.device)
    cores = os.cpu_count() or 1
    thread_counts = sorted({1, min(2, cores), cores})
    warp_threads = [None] if device.is_cuda else thread_counts
    rng = np.random.default_rng(0)
    results = []
    for name in args.scenes:
        scene = load(name)
        grid = grid_for(scene, name, args.quick)
        print(f"{name}: {scene.triangle_count} triangles, {grid.probe_count} probes {grid.resolution}, "
              f"{rays_per_probe} rays/probe, {args.bounces} bounces, median of {repeats}")
        rows = []
        for threads in warp_threads:
            vols = []

            def run_bake():
                vols.append(bake(scene, grid, rays_per_probe=rays_per_probe, bounces=args.bounces, device=device,
                                 threads=threads))

            t = _median(run_bake, repeats)
            v = vols[-1]
            rays = int(v.metadata["rays_traced"])
            segs = int(v.metadata["segments_traced"])
            label = "cuda" if device.is_cuda else f"cpu x{threads}"
            rows.append({"device": label, "threads": threads, "bake_s": t, "probe_rays": rays, "segments": segs,
                         "probe_rays_per_s": rays / t, "segments_per_s": segs / t})
        print(f"  {'bake on':<10} {'seconds':>8} {'probe Mray/s':>13} {'Mseg/s':>8} {'seg/ray':>8}")
        for r in rows:
            print(f"  {r['device']:<10} {r['bake_s']:>8.3f} {r['probe_rays_per_s'] / 1e6:>13.3f} "
                  f"{r['segments_per_s'] / 1e6:>8.3f} {r['segments'] / r['probe_rays']:>8.2f}")

        probe_rays, bounce_rays = first_rays(scene, grid, rays_per_probe, rng)
        ray_rows = []
        for kind, rays in (("probe rays", probe_rays), ("first-bounce rays", bounce_rays)):
            n = rays[0].shape[0]
            row = {"rays": kind, "count": n}
            for threads in thread_counts:
                row[f"embree_x{threads}_rays_per_s"] = n / time_embree(scene, rays, threads, repeats)
            for threads in warp_threads:
                key = "warp_cuda_rays_per_s" if device.is_cuda else f"warp_x{threads}_rays_per_s"
                row[key] = n / time_warp_rays(scene, rays, device, threads, repeats)
            ray_rows.append(row)
        print(f"  {'closest hit':<18} {'rays':>8} " + " ".join(f"{k.replace('_rays_per_s', ''):>11}" for k in ray_rows[0]
                                                          if k.endswith("_per_s")) + "   (Mray/s)")
        for row in ray_rows:
            vals = " ".join(f"{row[k] / 1e6:>11.3f}" for k in row if k.endswith("_per_s"))
            print(f"  {row['rays']:<18} {row['count']:>8} {vals}")
            if not device.is_cuda:
                ratios = ", ".join(f"{t} thread(s) {row[f'warp_x{t}_rays_per_s'] / row[f'embree_x{t}_rays_per_s']:.2f}"
                                   for t in thread_counts)
                print(f"    Warp/Embree at equal threads: {ratios}")
            else:
                t = thread_counts[-1]
                print(f"    Warp CUDA / Embree x{t}: {row['warp_cuda_rays_per_s'] / row[f'embree_x{t}_rays_per_s']:.2f}")
        print()
        results.append({"scene": name, "triangles": scene.triangle_count, "probes": grid.probe_count,
                        "rays_per_probe": rays_per_probe, "bounces": args.bounces, "bake": rows, "first_hit": ray_rows})

    if args.json:
        from shprobe._io import atomic_path

        out = {
            "benchmark": "bake",
            "machine": {"cpu_count": cores, "platform": platform.platform(), "python": sys.version.split()[0],
                        "device": str(device), "warp": wp.__version__},
            "repeats": repeats,
            "scenes": results,
        }
        with atomic_path(args.json) as tmp:
            tmp.write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
