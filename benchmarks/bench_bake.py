"""Throughput of the whole Warp probe bake against embreex on the bake's ray mix.

For each scene (the Cornell box: 38 triangles; box_field: 240k triangles), at the RTXGI
sample sizes (:func:`.bench_trace.bake_grid`), the whole :func:`shprobe.bake` (relocation,
passes, accumulation, dilation) with 1 CPU thread, every core, and CUDA with ``--device
cuda``; reported as seconds, probe rays/s and path segments/s (every ray cast: probe rays,
bounces, shadow rays). The anchor is embreex on the bake's ray mix (:func:`embree_anchor`)
at the same thread count, measured in the same run; raw ray queries alone are
:mod:`.bench_trace`'s.

Median of ``--repeats`` timed runs after a warm-up (compilation and BVH builds are not
timed). ``--quick`` shrinks the workload; ``--json PATH`` writes the records.

    python -m benchmarks.bench_bake [--quick] [--device cpu|cuda] [--json PATH]
"""

from __future__ import annotations

import sys

from shprobe.bake import BakeRuntime, BakeSettings, bake
from shprobe._arrays import resolve_device

from ._common import EMBREE_THREADS, EmbreeScene, cpu_thread_counts, load_scene, median_time, standalone_main
from .bench_trace import bake_grid, make_rays, time_embree

SCENES = ["cornell_box", "box_field"]


def light_types(scene) -> int:
    """Light types the bake samples at every vertex (emitters, environment, sun): its shadow rays per vertex."""
    return int(len(scene.emitters) > 0) + int(scene.environment is not None) + int(scene.sun is not None)


def embree_anchor(scene, grid, threads: int, repeats: int, rays_per_probe: int = 64) -> dict:
    """embreex rays/s on the bake's ray mix at ``threads``: incoherent closest hits and shadow rays.

    Each path vertex of the bake casts one shadow ray per light type and one continuation,
    so the mix is ``L`` occluded queries (towards the sun) to one closest hit (cosine
    bounce rays), ``L`` = :func:`light_types`; the rate is ``1 / (f_c / r_c + f_s / r_s)``.
    """
    es = EmbreeScene(scene)
    rays = make_rays(scene, grid, rays_per_probe, es)
    n = rays["bounce"][0].shape[0]
    r_c = n / time_embree(es, "bounce", rays["bounce"], threads, repeats)
    r_s = n / time_embree(es, "shadow", rays["shadow"], threads, repeats)
    lights = light_types(scene)
    f_s = lights / (lights + 1.0)
    return {"closest_rays_per_s": r_c, "shadow_rays_per_s": r_s, "shadow_fraction": f_s,
            "rays_per_s": 1.0 / ((1.0 - f_s) / r_c + f_s / r_s)}


def run(*, quick: bool = False, device: str = "cpu", threads: list[int] | None = None, repeats: int | None = None,
        scenes=SCENES, bounces: int = 4, rays_per_probe: int | None = None) -> list[dict]:
    """Whole-bake records ``{"benchmark": "bake", "scene", "impl", "threads", "value" (Mseg/s), "unit", ...}``.

    RTXGI sample sizes: Cornell 9^3 probes and a 22^3 volume over box_field's boxes, 256
    rays per probe (``quick``: 3^3 / 4^3 probes, 16 rays). Warp on the CPU with one thread
    and every core (``threads`` overrides), and on CUDA with ``device="cuda"``. CPU records
    carry ``ratio_vs_embreex``: path segments/s over embreex's rays/s on the bake's ray mix
    (:func:`embree_anchor`) at the same thread count, measured in the same run; CUDA records
    carry it against embreex on two threads (``ratio_anchor`` names the anchor).
    """
    repeats = repeats or (1 if quick else 3)
    rays_per_probe = rays_per_probe or (16 if quick else 256)
    warp_threads = list(threads or cpu_thread_counts())
    configs = [("cpu", th) for th in warp_threads]
    if str(device).startswith("cuda"):
        configs.append((device, None))
    settings = BakeSettings(rays_per_probe=rays_per_probe, bounces=bounces)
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
                vols.append(bake(scene, grid, settings, runtime=BakeRuntime(device=dev, threads=th)))

            t = median_time(run_bake, repeats, device=dev)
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
    def add_options(p):
        p.add_argument("--scenes", nargs="+", default=SCENES, help=f"built-in scenes (default {' '.join(SCENES)})")
        p.add_argument("--rays", type=int, default=None, help="rays per probe of the bake (default 256; quick 16)")
        p.add_argument("--bounces", type=int, default=4, help="bounces of the bake (default 4)")

    return standalone_main(run, __doc__, argv, add_options=add_options, prog="python -m benchmarks.bench_bake",
                           options=lambda a: {"scenes": a.scenes, "rays_per_probe": a.rays, "bounces": a.bounces})


if __name__ == "__main__":
    sys.exit(main())
