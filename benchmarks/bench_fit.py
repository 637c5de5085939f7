"""The least-squares fit's cost against the bake it fits, measured in the same run.

For each scene, at ``shprobe validate``'s configuration (its default grid, 1024 rays per
probe, 16 bounces, order 2; ``--quick``: a 3^3 grid, 64 rays, 2 bounces): the median time
of :func:`shprobe.bake` and of :func:`shprobe.fit` on that bake with its default options,
on the CPU with every core (and on CUDA with ``--device cuda``). The record's
``ratio_vs_bake`` is fit seconds over bake seconds: the fit's goal is at most 1.0x.

    python -m benchmarks.bench_fit [--quick] [--device cpu|cuda] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import warnings

from shprobe import ProbeGrid, bake, fit
from shprobe._arrays import resolve_device
from shprobe._io import atomic_path
from shprobe.fit import FitWarning
from shprobe.scenes import load
from shprobe.validate import default_grid

try:
    from ._common import median_time
except ImportError:  # pragma: no cover - run as a script
    from _common import median_time

SCENES = ("cornell_box", "two_rooms")


def _grid(scene, quick: bool) -> ProbeGrid:
    return ProbeGrid.fit(scene, resolution=(3, 3, 3)) if quick else default_grid(scene)


def run(*, quick: bool = False, device: str = "cpu", threads=None, repeats=None, scenes=SCENES) -> list[dict]:
    """Records ``{"benchmark": "fit", "scene", "impl", "threads", "seconds", "bake_seconds", "ratio_vs_bake"}``."""
    repeats = repeats or (1 if quick else 3)
    settings = dict(rays_per_probe=64, bounces=2) if quick else dict(rays_per_probe=1024, rays_per_pass=64, bounces=16)
    devices = ["cpu"] + ([device] if str(device).startswith("cuda") else [])
    records = []
    for name in scenes:
        scene = load(name)
        grid = _grid(scene, quick)
        for dev_name in devices:
            dev = resolve_device(dev_name)
            baked = []
            bake_s = median_time(lambda: baked.append(bake(scene, grid, device=dev, **settings)), repeats, device=dev)
            fitted = []
            with warnings.catch_warnings():  # a declined fit costs the same; the record says so
                warnings.simplefilter("ignore", FitWarning)
                fit_s = median_time(lambda: fitted.append(fit(scene, baked[-1], device=dev)), repeats, device=dev)
            holdout = fitted[-1].metadata["fit"].get("holdout") or {}
            records.append({"benchmark": "fit", "scene": name, "impl": f"warp {dev.alias}",
                            "declined": bool(holdout.get("declined", False)),
                            "threads": 0 if dev.is_cuda else os.cpu_count() or 1, "probes": grid.probe_count,
                            "seconds": fit_s, "bake_seconds": bake_s, "ratio_vs_bake": fit_s / bake_s,
                            "value": fit_s, "unit": "s"})
    return records


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--device", default="cpu", help="also time CUDA with --device cuda (default cpu)")
    p.add_argument("--repeats", type=int, default=None, help="timed repeats after the warm-up (default 3)")
    p.add_argument("--quick", action="store_true", help="small sizes and one repeat (a smoke run)")
    p.add_argument("--json", default=None, metavar="PATH", help="also write the records as JSON")
    args = p.parse_args(argv)
    records = run(quick=args.quick, device=args.device, repeats=args.repeats)
    for r in records:
        print(f"{r['scene']:<12} {r['impl']:<10} {r['probes']:>6} probes  bake {r['bake_seconds']:8.3f} s  "
              f"fit {r['seconds']:8.3f} s  fit / bake {r['ratio_vs_bake']:.2f}x")
    if args.json:
        with atomic_path(args.json) as tmp:
            tmp.write_text(json.dumps(records, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
