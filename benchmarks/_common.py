"""What the benchmarks share: timing, the machine description, Embree scenes, record
documents, their tables and the command line of a benchmark run on its own.

Every figure is the median of ``repeats`` timed calls after one untimed warm-up call
(Warp module compilation and loading, BVH builds), with the Warp device synchronised
inside the timed region.

A *record* is one figure: ``{"benchmark", "impl", "threads", "value", "unit", ...}`` with
an optional ``seconds`` and at most one ``ratio_vs_*`` against an anchor timed in the same
run. A *document* holds the records of one run with the machine that ran them (see
:func:`record_document`); ``benchmarks/results-*.json`` are such documents.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from datetime import datetime, timezone
from importlib.metadata import PackageNotFoundError, version
from typing import Callable, Iterable

import numpy as np
import warp as wp
from embreex import rtcore_scene as rtcs
from embreex.mesh_construction import TriangleMesh

from shprobe._io import atomic_path
from shprobe.errors import InvalidArgumentError, ShprobeError
from shprobe.scenes import load

#: embreex is always timed on one and two threads (the figures' anchors).
EMBREE_THREADS = (1, 2)


def median_time(fn: Callable[[], object], repeats: int, *, warmup: bool = True, device=None) -> float:
    """Median wall time of ``fn()`` over ``repeats`` calls (seconds), after a warm-up call.

    ``device``: the Warp device synchronised after each call (``None``: every device)."""

    def call():
        fn()
        if device is None:
            wp.synchronize()
        else:
            wp.synchronize_device(device)

    if warmup:
        call()
    times = []
    for _ in range(max(1, int(repeats))):
        t = time.perf_counter()
        call()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine_info(device: str = "cpu") -> dict:
    """CPU model and cores, GPU name (if any), Python, warp-lang and embreex versions."""
    try:
        embreex_version = version("embreex")
    except PackageNotFoundError:  # an absent embreex is reported, not fatal
        embreex_version = None
    gpus = []
    try:
        gpus = [d.name for d in wp.get_cuda_devices()]
    except Exception:  # noqa: BLE001 - no CUDA driver: a machine without a GPU
        pass
    return {
        "cpu_model": cpu_model(),
        "cpu_cores": os.cpu_count(),
        "gpu": gpus[0] if gpus else None,
        "gpu_count": len(gpus),
        "platform": platform.platform(),
        "python": sys.version.split()[0],
        "warp_lang": wp.__version__,
        "embreex": embreex_version,
        "device": str(device),
    }


def cpu_thread_counts() -> list[int]:
    """Warp CPU thread counts timed: one and every core."""
    return sorted({1, os.cpu_count() or 1})


_SCENES: dict = {}


def load_scene(name: str):
    """A built-in scene, built once per process (the benchmarks only read it)."""
    if name not in _SCENES:
        _SCENES[name] = load(name)
    return _SCENES[name]


class EmbreeScene:
    """A scene's triangles in an embreex scene, its BVH built on construction (never timed)."""

    def __init__(self, scene):
        self.scene = rtcs.EmbreeScene()
        TriangleMesh(self.scene, scene.positions.astype(np.float32), scene.indices.astype(np.int32))
        self.scene.run(np.zeros((1, 3), np.float32), np.array([[0.0, 1.0, 0.0]], np.float32))  # commit the BVH

    def closest(self, o: np.ndarray, d: np.ndarray) -> dict:
        """Closest hits of the rays ``o, d [N, 3] float32`` (``geomID`` -1 where a ray misses)."""
        return self.scene.run(o, d, output=1)

    def occluded(self, o: np.ndarray, d: np.ndarray, dists=None):
        """Any-hit queries: -1 where a ray reaches ``dists`` (default: infinity) unoccluded."""
        if dists is None:
            return self.scene.run(o, d, query="OCCLUDED")
        return self.scene.run(o, d, dists=dists, query="OCCLUDED")


# -- documents ---------------------------------------------------------------------------------


def record_document(results: Iterable[dict], *, device: str = "cpu", quick: bool = False, **fields) -> dict:
    """``{"machine", "recorded", "quick", "results", **fields}``: one run's records with the machine that ran
    them and the UTC time the document was made (``recorded``, ISO 8601; what orders runs of one machine)."""
    return {"machine": machine_info(device), "recorded": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "quick": bool(quick), **fields, "results": list(results)}


def write_text(path, text: str) -> None:
    """Write ``text`` to ``path`` (UTF-8), replacing the file atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def write_json(path, doc: dict) -> None:
    """Write ``doc`` to ``path`` as indented JSON, replacing the file atomically."""
    write_text(path, json.dumps(doc, indent=2) + "\n")


# -- tables ------------------------------------------------------------------------------------

#: A record's ratio keys, in the order a record's one ratio is looked for, with how the cell reads.
RATIO_FORMATS = (
    ("ratio_vs_embreex", "{:.2f}x embreex"),
    ("ratio_vs_uniform", "{:.2f}x uniform"),
    ("ratio_vs_numpy", "{:.1f}x numpy"),
    ("ratio_vs_bake", "{:.2f}x the bake"),
    ("ratio_vs_split_sum", "{:.2f}x split sum"),
    ("ratio_vs_one_worker", "{:.2f}x 1 worker"),
)


#: Printed under the table of a ``--quick`` run, whose ratio column is left empty.
QUICK_NOTE = ("note: --quick sizes only check that the benchmarks run; their timings are launch overhead and "
              "timer noise, so no ratio is shown (run without --quick for figures to compare)")


def shown(records: list[dict], *, quick: bool) -> list[dict]:
    """The records as tables show them: at quick sizes without their ratios (see :data:`QUICK_NOTE`)."""
    if not quick:
        return records
    return [{k: v for k, v in r.items() if not k.startswith("ratio_")} for r in records]


def case_label(r: dict) -> str:
    """The case a record times, in words: scene, ray kind, order, weights, model, layout, point order."""
    parts = [r.get("scene"), r.get("rays") if isinstance(r.get("rays"), str) else None]
    if "order" in r:
        parts.append(f"order {r['order']}")
    parts += [r.get("weights"), r.get("glossy_model")]
    if r.get("layout", "uniform") != "uniform":
        parts.append(r["layout"])
    if r.get("points", "random") != "random":
        parts.append(f"{r['points']} points")
    return " ".join(str(p) for p in parts if p)


def _cells(r: dict) -> tuple[str, str, str]:
    """The threads, seconds and ratio cells of one record, as both tables show them."""
    ratio = next((fmt.format(r[key]) for key, fmt in RATIO_FORMATS if key in r), "")
    threads = "-" if not r.get("threads") else str(r["threads"])
    seconds = f"{r['seconds']:.4f}" if "seconds" in r else ""
    return threads, seconds, ratio


def format_table(records: list[dict]) -> str:
    """The records as a fixed-width text table, one line each under a header."""
    lines = [f"{'benchmark':<17} {'case':<22} {'implementation':<18} {'threads':>7} {'value':>10} {'unit':<10} "
             f"{'seconds':>9} {'ratio':>14}"]
    for r in records:
        th, sec, ratio = _cells(r)
        lines.append(f"{r['benchmark']:<17} {case_label(r):<22} {r['impl']:<18} {th:>7} {r['value']:>10.4g} "
                     f"{r['unit']:<10} {sec:>9} {ratio:>14}")
    return "\n".join(lines)


def format_markdown(records: list[dict]) -> str:
    """The records as a Markdown table (what ``benchmarks/RESULTS.md`` holds)."""
    lines = ["| benchmark | case | implementation | threads | value | unit | seconds | ratio |",
             "|---|---|---|---:|---:|---|---:|---:|"]
    for r in records:
        th, sec, ratio = _cells(r)
        lines.append(f"| {r['benchmark']} | {case_label(r)} | {r['impl']} | {th} | {r['value']:.4g} | {r['unit']} "
                     f"| {sec} | {ratio} |")
    return "\n".join(lines)


# -- command line ------------------------------------------------------------------------------


def add_run_arguments(p: argparse.ArgumentParser) -> None:
    """``--quick``, ``--device``, ``--repeats`` and ``--json``: the options every benchmark run takes."""
    p.add_argument("--quick", action="store_true", help="tiny sizes (seconds; a smoke run, not figures)")
    p.add_argument("--device", default="cpu", help="cpu, or cuda to add CUDA records where a GPU exists")
    p.add_argument("--repeats", type=int, default=None, help="timed repeats per figure (median reported)")
    p.add_argument("--json", metavar="PATH", help="also write the records and the machine as JSON")


def check_repeats(repeats: int | None) -> None:
    if repeats is not None and repeats < 1:
        raise InvalidArgumentError("repeats", f"must be at least 1, got {repeats}")


def standalone_main(run: Callable[..., list[dict]], description: str, argv=None, *,
                    add_options: Callable[[argparse.ArgumentParser], None] | None = None,
                    options: Callable[[argparse.Namespace], dict] | None = None, prog: str | None = None) -> int:
    """``main`` of one benchmark module: parse, ``run(quick, device, repeats, **options(args))``, print the
    table, write ``--json`` (a :func:`record_document`). Bad input is one line on stderr and exit status 2."""
    p = argparse.ArgumentParser(prog=prog, description=description.splitlines()[0])
    add_run_arguments(p)
    if add_options is not None:
        add_options(p)
    args = p.parse_args(argv)
    wp.config.quiet = True
    try:
        check_repeats(args.repeats)
        records = run(quick=args.quick, device=args.device, repeats=args.repeats,
                      **(options(args) if options is not None else {}))
        print(format_table(shown(records, quick=args.quick)))
        if args.quick:
            print(QUICK_NOTE)
        if args.json:
            write_json(args.json, record_document(records, device=args.device, quick=args.quick))
    except ShprobeError as exc:
        print(f"{p.prog}: error: {exc}", file=sys.stderr)
        return 2
    return 0
