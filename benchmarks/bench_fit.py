"""The least-squares fit's cost against the bake it fits, measured in the same run.

For each scene, at ``shprobe validate``'s configuration (its default grid, 1024 rays per
probe, 16 bounces, order 2; ``--quick``: a 3^3 grid, 64 rays, 2 bounces): the median time
of :func:`shprobe.bake` and of :func:`shprobe.fit` on that bake with its default options,
on the CPU with every core (and on CUDA with ``--device cuda``). The record's
``ratio_vs_bake`` is fit seconds over bake seconds: the fit's goal is at most 1.0x.

    python -m benchmarks.bench_fit [--quick] [--device cpu|cuda] [--json PATH]
"""

from __future__ import annotations

import os
import sys
import warnings

from shprobe import ProbeGrid, fit
from shprobe._arrays import resolve_device
from shprobe.bake import BakeRuntime, BakeSettings, bake
from shprobe.fit import FitWarning
from shprobe.validation import default_grid

from ._common import load_scene, median_time, standalone_main

SCENES = ("cornell_box", "two_rooms")


def _grid(scene, quick: bool) -> ProbeGrid:
    return ProbeGrid.fit(scene, resolution=(3, 3, 3)) if quick else default_grid(scene)


def run(*, quick: bool = False, device: str = "cpu", threads=None, repeats=None, scenes=SCENES) -> list[dict]:
    """Records ``{"benchmark": "fit", "scene", "impl", "threads", "seconds", "bake_seconds", "ratio_vs_bake"}``."""
    repeats = repeats or (1 if quick else 3)
    settings = (BakeSettings(rays_per_probe=64, bounces=2) if quick else
                BakeSettings(rays_per_probe=1024, rays_per_pass=64, bounces=16))
    devices = ["cpu"] + ([device] if str(device).startswith("cuda") else [])
    records = []
    for name in scenes:
        scene = load_scene(name)
        grid = _grid(scene, quick)
        for dev_name in devices:
            dev = resolve_device(dev_name)
            baked, runtime = [], BakeRuntime(device=dev)
            bake_s = median_time(lambda: baked.append(bake(scene, grid, settings, runtime=runtime)), repeats,
                                 device=dev)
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


def main(argv=None) -> int:
    return standalone_main(run, __doc__, argv, prog="python -m benchmarks.bench_fit")


if __name__ == "__main__":
    sys.exit(main())
