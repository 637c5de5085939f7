"""Scaling over the workers of a local Dask cluster: the bake and the Embree reference.

Local clusters (:func:`shprobe.distributed.local_cluster`) of one and of two worker processes
(one CPU thread each) run the box_field bake (22^3 probes, 256 rays, 4 bounces, as :mod:`.bench_bake`)
and the reference's irradiance at ground points of box_field and the Cornell box (as
:mod:`.bench_reference`; 1M and 2M paths). The bake's bricks are the same on both (a 16th of
the probes each); the reference's batches are its defaults. An untimed first call on each
cluster warms every worker (its first task loads Warp's kernels and builds the scene's BVH,
which it keeps), then one call is timed. The worker counts take turns, a new cluster each round
(one worker, two workers, one worker, ...), so that a machine whose speed drifts over the
minutes slows both alike; each figure is the median of ``--repeats`` rounds' wall time, as a
user's call pays it. Each record carries ``ratio_vs_one_worker``, the one-worker seconds over
its own (the speed-up: 2 is perfect on two workers), ``round_ratios``, each round's own
speed-up (their spread is the host's noise), ``identical``, whether its result has the
one-worker result's bits, and ``worker_busy``, the share of the workers' wall time spent in
tasks (Dask's task stream: the rest is the cluster's overhead and workers waiting on the last
task). The same call in this process on one thread is recorded beside them, and, as the
anchor of what the host gives two processes with no cluster at all, each reference case split
in two halves of its points on a pool of one and of two plain spawned processes, timed in the
same rounds (``processes, N``).

    python -m benchmarks.bench_distributed [--quick] [--repeats N] [--json PATH]
"""

from __future__ import annotations

import concurrent.futures
import multiprocessing
import sys
import time

import numpy as np

from shprobe import reference
from shprobe.bake import BakeRuntime, BakeSettings, bake
from shprobe.distributed import DistributedUnavailableError, connect, require

from ._common import load_scene, median_time, standalone_main
from .bench_reference import workload
from .bench_trace import bake_grid

#: Worker counts timed, in turns, each on a cluster of its own.
WORKER_COUNTS = (1, 2)
#: Bricks of the timed bakes (whatever the worker count).
BAKE_BRICKS = 16


def _cases(quick: bool) -> list[dict]:
    """What is timed: records' fields plus ``call(client) -> result`` (``client`` None: in this process),
    ``work(result)`` (segments or Embree rays, per ``unit``) and ``bits(result)`` (the arrays compared)."""
    cases = []
    bake_scene = "cornell_box" if quick else "box_field"
    scene = load_scene(bake_scene)
    grid = bake_grid(bake_scene, scene, quick)
    brick = -(-grid.probe_count // BAKE_BRICKS)
    settings = BakeSettings(rays_per_probe=16 if quick else 256, bounces=4)

    def run_bake(client, scene=scene, grid=grid):
        return bake(scene, grid, settings, runtime=BakeRuntime(threads=1, brick_size=brick, client=client))

    cases.append({"benchmark": "cluster_bake", "scene": bake_scene, "probes": grid.probe_count,
                  "rays_per_probe": settings.rays_per_probe, "call": run_bake, "unit": "Mseg/s",
                  "work": lambda v: int(v.metadata["segments_traced"]),
                  "bits": lambda v: (v.coefficients, v.standard_error, v.visibility, v.visibility_map)})
    # full sizes: 8 and 16 chunks of the default 2**17 paths, a few seconds per worker each
    sizes = {"cornell_box": (32, 32)} if quick else {"box_field": (1024, 1024), "cornell_box": (2048, 1024)}
    for name, (point_count, spp) in sizes.items():
        prepared = reference.prepare(load_scene(name))  # this process builds its BVH once, as a worker does
        points, normals = workload(prepared.scene, point_count, np.random.default_rng(0))

        def run_reference(client, prepared=prepared, points=points, normals=normals, spp=spp):
            return reference.irradiance(prepared, points, normals, spp=spp, seed=1, threads=1, progress=False,
                                        client=client)

        cases.append({"benchmark": "cluster_reference", "scene": name, "query_points": point_count, "spp": spp,
                      "call": run_reference, "unit": "Mray/s", "work": lambda e: int(e.rays),
                      "bits": lambda e: (e.mean, e.stderr), "halves": (name, point_count, spp)})
    return cases


#: Per plain worker process of the anchor: the prepared scene and points of each reference case.
_HALF_INPUTS: dict[tuple, tuple] = {}


def _reference_half(name: str, point_count: int, spp: int, half: int) -> int:
    """The reference at one half of a case's points, in a plain worker process (the anchor): its rays."""
    if (name, point_count) not in _HALF_INPUTS:
        prepared = reference.prepare(load_scene(name))
        points, normals = workload(prepared.scene, point_count, np.random.default_rng(0))
        _HALF_INPUTS[name, point_count] = prepared, points, normals
    prepared, points, normals = _HALF_INPUTS[name, point_count]
    part = slice(0, point_count // 2) if half == 0 else slice(point_count // 2, None)
    return int(reference.irradiance(prepared, points[part], normals[part], spp=spp, seed=1, threads=1,
                                    progress=False).rays)


def _process_round(cases: list[dict], workers: int) -> list[tuple | None]:
    """The anchor's round: each reference case's two halves on a new pool of ``workers`` plain
    processes (spawned, one thread each), after an untimed pass that loads every process; per case
    ``(seconds, rays)``, None for a case without halves."""
    context = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(workers, mp_context=context) as pool:
        timed = []
        for case in cases:
            if "halves" not in case:
                timed.append(None)
                continue
            list(pool.map(_reference_half, *zip(*[(*case["halves"], h % 2) for h in range(2 * workers)])))
            t0 = time.perf_counter()
            rays = sum(pool.map(_reference_half, *zip(*[(*case["halves"], h) for h in (0, 1)])))
            timed.append((time.perf_counter() - t0, rays))
        return timed


def _record(case: dict, impl: str, workers: int, seconds: float, result) -> dict:
    rec = {k: v for k, v in case.items() if k not in ("call", "work", "bits", "halves")}
    work = case["work"](result)
    rec.update({"impl": impl, "workers": workers, "threads": workers, "seconds": seconds, "work": work,
                "value": work / seconds / 1e6})
    return rec


def _timed_call(case: dict, client, workers: int) -> tuple[float, object, float]:
    """One call of ``case`` on ``client``'s cluster: its wall seconds, its result, and the share of the
    workers' wall time spent computing tasks (from Dask's task stream)."""
    import distributed  # the optional extra: run() checks it is there

    with distributed.get_task_stream(client) as stream:
        t0 = time.perf_counter()
        result = case["call"](client)
        seconds = time.perf_counter() - t0
    computing = sum(part["stop"] - part["start"] for task in stream.data for part in task["startstops"]
                    if part["action"] == "compute")
    return seconds, result, computing / (workers * seconds)


def _cluster_round(cases: list[dict], workers: int) -> list[tuple]:
    """One round on a new cluster of ``workers``: per case an untimed call that warms every worker,
    then one timed call (:func:`_timed_call`)."""
    with connect(workers=workers, threads=1) as client:
        timed = []
        for case in cases:
            case["call"](client)
            timed.append(_timed_call(case, client, workers))
        return timed


def _anchor_records(cases: list[dict], plain: dict[int, list]) -> list[dict]:
    """Records of the anchor: the reference's halves on plain processes, ``ratio_vs_one_worker``
    against one process doing both (what the host gives two processes, with no cluster)."""
    records = []
    for k, case in enumerate(cases):
        if "halves" not in case:
            continue
        base = None
        for workers, rounds in plain.items():
            seconds = float(np.median([r[k][0] for r in rounds]))
            base = seconds if base is None else base
            rec = {key: v for key, v in case.items() if key not in ("call", "work", "bits", "halves")}
            rays = rounds[-1][k][1]
            rec.update({"impl": f"processes, {workers}", "workers": workers, "threads": workers, "seconds": seconds,
                        "work": rays, "value": rays / seconds / 1e6, "ratio_vs_one_worker": base / seconds,
                        "round_ratios": _round_ratios([r[k][0] for r in next(iter(plain.values()))],
                                                      [r[k][0] for r in rounds])})
            records.append(rec)
    return records


def _round_ratios(base: list[float], seconds: list[float]) -> list[float]:
    """Each round's own speed-up (its one-worker seconds over its seconds), in round order: their
    spread is the host's noise, which the medians of the records smooth."""
    return [round(b / s, 4) for b, s in zip(base, seconds)]


def _on_clusters(cases: list[dict], worker_counts, repeats: int) -> list[dict]:
    """The cluster records: ``repeats`` rounds, each timing every worker count in turn on a cluster
    of its own (one client at a time), so that a drift in the machine's speed slows them alike."""
    runs = {w: [] for w in worker_counts}
    plain = {w: [] for w in worker_counts}
    for _ in range(repeats):
        for workers in worker_counts:
            runs[workers].append(_cluster_round(cases, workers))
            plain[workers].append(_process_round(cases, workers))
    records = _anchor_records(cases, plain)
    for k, case in enumerate(cases):
        base_seconds = base = None
        for workers, rounds in runs.items():
            timed = [r[k] for r in rounds]
            seconds = float(np.median([t[0] for t in timed]))
            result = timed[-1][1]
            if base is None:
                base_seconds, base = seconds, result
            rec = _record(case, f"dask, {workers} worker{'s' if workers > 1 else ''}", workers, seconds, result)
            rec["identical"] = all(np.array_equal(a, b) for a, b in zip(case["bits"](result), case["bits"](base)))
            rec["ratio_vs_one_worker"] = base_seconds / seconds
            rec["round_ratios"] = _round_ratios([r[k][0] for r in next(iter(runs.values()))], [t[0] for t in timed])
            rec["worker_busy"] = float(np.median([t[2] for t in timed]))
            records.append(rec)
    return records


def run(*, quick: bool = False, device: str = "cpu", threads=None, repeats: int | None = None,
        worker_counts=WORKER_COUNTS) -> list[dict]:
    """Records ``{"benchmark": "cluster_bake" | "cluster_reference", "scene", "impl", "workers",
    "threads", "seconds", "value", "unit", "ratio_vs_one_worker", "round_ratios", "identical", "worker_busy",
    ...}``.

    CPU workers only (``device`` is ignored: one GPU per worker needs as many GPUs); without
    ``dask.distributed`` installed there are no records.
    """
    try:
        require()
    except DistributedUnavailableError:
        return []
    repeats = repeats or (1 if quick else 3)
    cases = _cases(quick)
    records = []
    for case in cases:
        results = []
        seconds = median_time(lambda: results.append(case["call"](None)), repeats)
        records.append(_record(case, "one process", 1, seconds, results[-1]))
    return records + _on_clusters(cases, worker_counts, repeats)


def main(argv=None) -> int:
    prog = "python -m benchmarks.bench_distributed"
    try:
        require()
    except DistributedUnavailableError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    return standalone_main(run, __doc__, argv, prog=prog)


if __name__ == "__main__":
    raise SystemExit(main())
