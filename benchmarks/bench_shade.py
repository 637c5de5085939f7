"""Shading throughput of every glossy model, side by side in one run.

:func:`shprobe.shade` in ``full`` mode (diffuse + glossy) at random points, normals, views,
roughness and metalness in :mod:`.bench_query`'s random uniform volume (16^3 probes),
with the default blend (DDGI weights), for each :class:`~shprobe.glossy.GlossyModel` at SH
orders 2 and 4, on 1 and all CPU threads (and on CUDA when asked). Each record carries
``ratio_vs_split_sum``: its points/s over the split sum's at the same order, device and
threads, timed in the same run: the models take turns, one call each a round, and each figure
is the median of ``--repeats`` rounds after a warm-up (which also builds the model's tables
and loads its kernels).

    python -m benchmarks.bench_shade [--quick] [--device cuda] [--repeats N] [--json PATH]
"""

from __future__ import annotations

import sys

import numpy as np
import warp as wp

from shprobe import query
from shprobe._arrays import resolve_device
from shprobe.glossy import GlossyModel
from shprobe.shade import shade

from ._common import cpu_thread_counts, median_time, standalone_main
from .bench_query import RESOLUTION, SPACING, make_volume

#: SH orders timed (the first only at quick sizes).
ORDERS = (2, 4)


def _inputs(dev, count: int, rng) -> list:
    extent = SPACING * (RESOLUTION - 1)  # the volume's box
    points = rng.uniform(0.0, extent, size=(count, 3))
    normals = rng.normal(size=(count, 3))
    view = normals + rng.normal(size=(count, 3))
    vec = [wp.array(a.astype(np.float32), dtype=wp.vec3, device=dev) for a in (points, normals, view)]
    color = wp.array(np.full((count, 3), 0.7, np.float32), dtype=wp.vec3, device=dev)
    scalars = [wp.array(rng.uniform(size=count).astype(np.float32), dtype=wp.float32, device=dev) for _ in range(2)]
    return vec + [color] + scalars


def run(*, quick: bool = False, device: str = "cpu", threads=None, repeats: int | None = None) -> list[dict]:
    """Records ``{"benchmark": "shade", "glossy_model", "order", "impl", "threads", "count", "seconds",
    "value" (Mpoint/s), "unit", "ratio_vs_split_sum"}``."""
    repeats = repeats or (2 if quick else 7)
    devices = ["cpu"] + ([device] if str(device).startswith("cuda") else [])
    records = []
    for dev_name in devices:
        dev = resolve_device(dev_name)
        count = (20_000 if quick else 1_000_000) * (16 if dev.is_cuda else 1)
        thread_counts = [None] if dev.is_cuda else (threads or cpu_thread_counts())
        rng = np.random.default_rng(2)
        args = _inputs(dev, count, rng)
        for order in ORDERS[:1] if quick else ORDERS:
            volume = query.upload(make_volume(np.random.default_rng(1), order=order), dev)
            for th in thread_counts:
                calls = {m: (lambda m=m: shade(volume, *args, glossy_model=m, threads=th)) for m in GlossyModel}
                seconds = _interleaved_medians(calls, repeats, dev)
                base = count / seconds[GlossyModel.SPLIT_SUM]
                for model, sec in seconds.items():
                    records.append({"benchmark": "shade", "glossy_model": model.value, "order": order,
                                    "impl": f"warp {dev.alias}", "threads": th or 0, "count": count,
                                    "seconds": sec, "value": count / sec / 1e6, "unit": "Mpoint/s",
                                    "ratio_vs_split_sum": count / sec / base})
    return records


def _interleaved_medians(calls: dict, repeats: int, device) -> dict:
    """Median seconds of each call, timed in rounds (every call once a round, after one warm-up of each) so
    that a drifting machine slows all of them alike."""
    times = {k: [] for k in calls}
    for k, fn in calls.items():
        median_time(fn, 0, device=device)  # the warm-up: tables built, kernels loaded
    for _ in range(max(1, repeats)):
        for k, fn in calls.items():
            times[k].append(median_time(fn, 1, warmup=False, device=device))
    return {k: float(np.median(v)) for k, v in times.items()}


def main(argv=None) -> int:
    return standalone_main(run, __doc__, argv, prog="python -m benchmarks.bench_shade")


if __name__ == "__main__":
    sys.exit(main())
