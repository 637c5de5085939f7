"""Raw ray tracing: Warp ``wp.mesh_query_ray`` against embreex on identical rays.

Rays per scene (``cornell_box``: 38 triangles; ``box_field``: 240k triangles), all float32
and identical for every implementation:

* ``probe``: from every probe of the bake grid (Cornell 9^3, box_field 22^3) along the
  same ``rays_per_probe`` spherical-Fibonacci grid directions (coherent per probe);
* ``bounce``: from those rays' hit points, offset along the facing normal, cosine
  distributed about it (the incoherent rays a path tracer spends most time on);
* ``shadow``: any-hit queries from the same points towards a fixed sun direction
  (``wp.mesh_query_ray_anyhit`` against Embree's ``OCCLUDED``).

Warp runs on the CPU with one thread and every core (``launch_split``), on the bake's CPU
BVH (SAH, :data:`shprobe.bake.CPU_BVH_LEAF_SIZE` triangles per leaf) and on Warp's default
leaf size of 4 beside it; embreex with one
and two threads (a pool of ``EmbreeScene.run`` calls on chunks, which release the GIL),
and with ``--device cuda`` Warp on CUDA with the ``lbvh`` and ``sah`` BVHs. Each record
of Warp on the CPU carries ``ratio_vs_embreex``: its rays/s over embreex's at the same
thread count, from the same run.

    python -m benchmarks.bench_trace [--quick] [--device cpu|cuda] [--json PATH]
"""

from __future__ import annotations

import sys
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import warp as wp

from shprobe import ProbeGrid
from shprobe._arrays import launch_split, resolve_device
from shprobe.bake import CPU_BVH_LEAF_SIZE
from shprobe.kernels import bake as kb

from ._common import EMBREE_THREADS, EmbreeScene, cpu_thread_counts, load_scene, median_time, standalone_main

SCENES = ("cornell_box", "box_field")
RAY_KINDS = ("probe", "bounce", "shadow")
#: ``wp.Mesh``'s leaf size for "sah" when none is given.
WARP_DEFAULT_LEAF_SIZE = 4
SUN_DIRECTION = np.array([0.3, 0.9, 0.2]) / np.linalg.norm([0.3, 0.9, 0.2])


#: Probe layout of the benchmark grids: cell centres, the layout of every figure in RESULTS.md.
BENCH_LAYOUT = "centres"


def bake_grid(scene_name: str, scene, quick: bool):
    """The bake benchmark's probe grid: Cornell 9^3, box_field 22^3 over its boxes (RTXGI sizes)."""
    if scene_name == "box_field":
        n = 4 if quick else 22
        return ProbeGrid.fit(((-100.0, 0.0, -100.0), (100.0, 12.0, 100.0)), resolution=(n, n, n), layout=BENCH_LAYOUT)
    n = 3 if quick else 9
    return ProbeGrid.fit(scene, resolution=(n, n, n), layout=BENCH_LAYOUT)


def fibonacci_directions(count: int) -> np.ndarray:
    """``[count, 3]`` float64 spherical Fibonacci directions (the same grid for every probe)."""
    i = np.arange(count, dtype=np.float64)
    z = 1.0 - (2.0 * i + 1.0) / count
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = 2.0 * np.pi * np.mod(i * 0.6180339887498949, 1.0)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def make_rays(scene, grid, rays_per_probe: int, embree: EmbreeScene, seed: int = 0) -> dict:
    """``{kind: (origins [N, 3] float32, directions [N, 3] float32)}`` for :data:`RAY_KINDS`."""
    rng = np.random.default_rng(seed)
    dirs = fibonacci_directions(rays_per_probe)
    probes = grid.positions()
    o = np.repeat(probes, rays_per_probe, axis=0).astype(np.float32)
    d = np.tile(dirs, (probes.shape[0], 1)).astype(np.float32)
    res = embree.closest(o, d)
    hit = res["geomID"] >= 0
    t = res["tfar"][hit].astype(np.float64)
    x = o[hit].astype(np.float64) + d[hit].astype(np.float64) * t[:, None]
    ng = np.asarray(scene.triangle_normals, dtype=np.float64)[res["primID"][hit]]
    ng = np.where((np.einsum("ij,ij->i", ng, d[hit]) > 0)[:, None], -ng, ng)
    u = rng.uniform(size=(x.shape[0], 2))
    r, phi = np.sqrt(u[:, 0]), 2 * np.pi * u[:, 1]
    local = np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(1 - u[:, 0])], 1)
    helper = np.where(np.abs(ng[:, :1]) > 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    tt = np.cross(helper, ng)
    tt /= np.linalg.norm(tt, axis=1, keepdims=True)
    bb = np.cross(ng, tt)
    wi = local[:, :1] * tt + local[:, 1:2] * bb + local[:, 2:] * ng
    eps = 1e-4 * float(np.linalg.norm(np.ptp(scene.positions, axis=0)))
    xo = (x + ng * eps).astype(np.float32)
    sun = np.broadcast_to(SUN_DIRECTION, xo.shape).astype(np.float32)
    return {"probe": (o, d), "bounce": (xo, wi.astype(np.float32)), "shadow": (xo, np.ascontiguousarray(sun))}


def time_embree(embree: EmbreeScene, kind: str, rays, threads: int, repeats: int) -> float:
    o, d = rays
    query = embree.occluded if kind == "shadow" else embree.closest
    if threads == 1:
        return median_time(lambda: query(o, d), repeats)
    bounds = np.linspace(0, o.shape[0], 4 * threads + 1).astype(int)
    parts = [(o[a:b], d[a:b]) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]
    with ThreadPoolExecutor(max_workers=threads) as pool:
        return median_time(lambda: list(pool.map(lambda p: query(*p), parts)), repeats)


def time_warp(mesh_id, kind: str, rays, device, threads, repeats: int) -> float:
    n = rays[0].shape[0]
    o = wp.array(rays[0], dtype=wp.vec3, device=device)
    d = wp.array(rays[1], dtype=wp.vec3, device=device)
    if kind == "shadow":
        occ = wp.empty(n, dtype=wp.int32, device=device)

        def run():
            launch_split(kb.cast_shadow_rays_kernel, n, [mesh_id, o, d, 1.0e30], [occ], device=device, threads=threads)
    else:
        t_out = wp.empty(n, dtype=float, device=device)
        f_out = wp.empty(n, dtype=wp.int32, device=device)

        def run():
            launch_split(kb.cast_rays_kernel, n, [mesh_id, o, d], [t_out, f_out], device=device, threads=threads)

    return median_time(run, repeats, device=device)


def run(*, quick: bool = False, device: str = "cpu", threads: list[int] | None = None, repeats: int | None = None,
        scenes=SCENES, rays_per_probe: int | None = None) -> list[dict]:
    """Records ``{"benchmark": "trace", "scene", "rays", "impl", "threads", "value", "unit": "Mray/s", ...}``.

    ``device="cuda"`` adds Warp CUDA records (lbvh and sah) to the CPU ones. ``threads``:
    Warp CPU thread counts (default one and every core); embreex always runs on 1 and 2.
    """
    repeats = repeats or (2 if quick else 5)
    rays_per_probe = rays_per_probe or (16 if quick else 256)
    warp_threads = list(threads or cpu_thread_counts())
    cuda = resolve_device(device) if str(device).startswith("cuda") else None
    cpu = resolve_device("cpu")
    records = []
    for name in scenes:
        scene = load_scene(name)
        grid = bake_grid(name, scene, quick)
        embree = EmbreeScene(scene)
        rays = make_rays(scene, grid, rays_per_probe, embree)
        # the bake's CPU BVH, and Warp's default leaf size beside it
        cpu_leaves = sorted({CPU_BVH_LEAF_SIZE, WARP_DEFAULT_LEAF_SIZE})
        meshes = {("cpu", f"sah/leaf{leaf}"): scene.to_warp(cpu, bvh_constructor="sah", leaf_size=leaf)
                  for leaf in cpu_leaves}
        if cuda is not None:
            for ctor in ("lbvh", "sah"):
                meshes[("cuda", ctor)] = scene.to_warp(cuda, bvh_constructor=ctor)
        for kind in RAY_KINDS:
            n = rays[kind][0].shape[0]
            common = {"benchmark": "trace", "scene": name, "rays": kind, "count": n, "unit": "Mray/s",
                      "probes": grid.probe_count, "rays_per_probe": rays_per_probe}
            embree_rate = {}
            for th in EMBREE_THREADS:
                t = time_embree(embree, kind, rays[kind], th, repeats)
                embree_rate[th] = n / t
                records.append({**common, "impl": "embreex", "threads": th, "seconds": t, "value": n / t / 1e6})
            for leaf in cpu_leaves:
                for th in warp_threads:
                    t = time_warp(meshes[("cpu", f"sah/leaf{leaf}")].mesh.id, kind, rays[kind], cpu, th, repeats)
                    rec = {**common, "impl": f"warp cpu sah/leaf{leaf}", "threads": th, "seconds": t,
                           "value": n / t / 1e6, "leaf_size": leaf, "bake_bvh": leaf == CPU_BVH_LEAF_SIZE}
                    if th in embree_rate:
                        rec["ratio_vs_embreex"] = (n / t) / embree_rate[th]
                    records.append(rec)
            for (dev_name, ctor), ws in meshes.items():
                if dev_name != "cuda":
                    continue
                t = time_warp(ws.mesh.id, kind, rays[kind], cuda, None, repeats)
                top = max(embree_rate)
                records.append({**common, "impl": f"warp cuda {ctor}", "threads": 0, "seconds": t,
                                "value": n / t / 1e6, "ratio_vs_embreex": (n / t) / embree_rate[top],
                                "ratio_anchor": f"embreex x{top}"})
        del meshes
    return records


def main(argv=None) -> int:
    def add_options(p):
        p.add_argument("--scenes", nargs="+", default=list(SCENES), help="built-in scenes")
        p.add_argument("--rays", type=int, default=None, help="rays per probe (default 256; quick 16)")

    return standalone_main(run, __doc__, argv, add_options=add_options, prog="python -m benchmarks.bench_trace",
                           options=lambda args: {"scenes": args.scenes, "rays_per_probe": args.rays})


if __name__ == "__main__":
    sys.exit(main())
