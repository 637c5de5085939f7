"""Where a bake's time goes: BVH builds, BVH constructor and passes per launch, a large bake,
and a host profile (``cProfile``) of one bake.

    python -m benchmarks.profile_bake [--device cuda] [--scene box_field] [--large 44]

Each bake is timed whole (median of repeats, after an untimed warm-up) and reported as
path segments per second, as ``bench_bake`` does; ``docs/performance.md`` (the bake on
CUDA) says what it showed.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats

import warp as wp

from shprobe import ProbeGrid
from shprobe._arrays import resolve_device
from shprobe.bake import BakeRuntime, BakeSettings, bake

from ._common import load_scene, median_time
from .bench_trace import BENCH_LAYOUT, bake_grid


def _timed(fn, repeats: int, device):
    """(median seconds, the last call's result) of ``fn()``, as :func:`._common.median_time` times it."""
    results = []
    seconds = median_time(lambda: results.append(fn()), repeats, device=device)
    return seconds, results[-1]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--device", default="cpu", help="Warp device (default cpu)")
    p.add_argument("--scene", default="box_field", help="built-in scene (default box_field)")
    p.add_argument("--large", type=int, default=44, metavar="N", help="probes per axis of the large bake (0: skip)")
    p.add_argument("--repeats", type=int, default=2, help="timed repeats per figure (default 2)")
    args = p.parse_args(argv)
    wp.config.quiet = True
    dev = resolve_device(args.device)
    scene = load_scene(args.scene)
    grid = bake_grid(args.scene, scene, False)
    ctors = ("lbvh", "sah") if dev.is_cuda else ("sah",)
    print(f"{args.scene}: {grid.probe_count} probes x 256 rays on {dev}", flush=True)
    for ctor in ctors:
        t, _ = _timed(lambda: scene.to_warp(dev, bvh_constructor=ctor), args.repeats, dev)
        print(f"BVH build {ctor}: {t * 1e3:.1f} ms", flush=True)

    def run(g, ctor, ppl):
        return bake(scene, g, BakeSettings(rays_per_probe=256, bounces=4),
                    runtime=BakeRuntime(device=dev, bvh_constructor=ctor, passes_per_launch=ppl))

    for ctor in ctors:
        for ppl in (1, None):
            t, v = _timed(lambda: run(grid, ctor, ppl), args.repeats, dev)
            segs = v.metadata["segments_traced"]
            print(f"bake {ctor}, passes_per_launch={ppl}: {t * 1e3:.1f} ms, {segs} segments, "
                  f"{segs / t / 1e9:.3f} Gseg/s", flush=True)
    if args.large:
        big = ProbeGrid.fit(scene, resolution=(args.large,) * 3, layout=BENCH_LAYOUT)
        for ctor in ctors:
            t, v = _timed(lambda: run(big, ctor, None), 1, dev)
            segs = v.metadata["segments_traced"]
            print(f"bake {args.large}^3 {ctor}: {t * 1e3:.1f} ms, {segs} segments, {segs / t / 1e9:.3f} Gseg/s",
                  flush=True)
    prof = cProfile.Profile()
    prof.enable()
    run(grid, None, None)
    wp.synchronize()
    prof.disable()
    out = io.StringIO()
    pstats.Stats(prof, stream=out).sort_stats("tottime").print_stats(15)
    print(out.getvalue(), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
