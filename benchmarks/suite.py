"""Every shprobe benchmark in one process: one table, one JSON document.

Figures (each beside its anchor, measured in the same run):

* ``trace``: raw tracing, Warp CPU (1 thread, every core) and embreex (1, 2 threads) on
  identical rays; Warp CUDA (lbvh, sah) with ``--device cuda`` (:mod:`.bench_trace`);
* ``bake``: the whole bake at the RTXGI sample sizes, seconds and path segments/s,
  against embreex on the bake's ray mix (:mod:`.bench_bake`);
* ``fit``: the least-squares fit's seconds against the bake it fits (:mod:`.bench_fit`);
* ``sh_projection`` / ``sh_irradiance``: against numpy float64 (:mod:`.bench_sh`);
* ``query``: probe-volume irradiance queries/s against numpy float64 (:mod:`.bench_query`);
* ``shade``: shading points/s of every glossy model against the split sum's (:mod:`.bench_shade`);
* ``reference``: the Embree reference's shaded rays/s against raw embreex (:mod:`.bench_reference`);
* ``distributed``: the bake and the reference on two workers of a local Dask cluster against one
  (:mod:`.bench_distributed`; no records without ``dask.distributed``).

Warm-up (Warp compilation, BVH builds) is never timed; every figure is a median of repeats.

    python -m benchmarks [--quick] [--device cpu|cuda] [--only trace bake ...] [--json PATH]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import traceback

import warp as wp

from shprobe._arrays import resolve_device
from shprobe.errors import InvalidArgumentError, ShprobeError

from . import bench_bake, bench_distributed, bench_fit, bench_query, bench_reference, bench_sh, bench_shade, bench_trace
from ._common import (QUICK_NOTE, add_run_arguments, check_repeats, format_markdown, format_table, record_document,
                      shown, write_json, write_text)

__all__ = ["BENCHMARKS", "RUNNERS", "format_markdown", "format_table", "main", "run", "run_from_args"]

#: Benchmark names in run order.
BENCHMARKS = ("trace", "bake", "fit", "sh", "query", "shade", "reference", "distributed")

RUNNERS = {
    "trace": bench_trace.run,
    "bake": bench_bake.run,
    "fit": bench_fit.run,
    "sh": bench_sh.run,
    "query": bench_query.run,
    "shade": bench_shade.run,
    "reference": bench_reference.run,
    "distributed": bench_distributed.run,
}


def run(*, quick: bool = False, device: str = "cpu", only=None, threads=None, repeats=None,
        log=print, on_progress=None) -> dict:
    """``{"machine": {...}, "results": [record, ...], "errors": [...]}`` for the chosen benchmarks.

    A benchmark that raises is recorded in ``errors`` (name and message) and the rest still run.
    ``on_progress(doc)``, when given, receives the document so far (``"complete": False``) after
    each benchmark, so a run cut short still leaves the figures it finished.
    """
    wp.config.quiet = True
    names = list(only or BENCHMARKS)
    for name in names:
        if name not in RUNNERS:
            raise InvalidArgumentError("only", f"unknown benchmark {name!r} (known: {', '.join(BENCHMARKS)})")
    results, errors, timing = [], [], {}
    for name in names:
        t0 = time.perf_counter()
        try:
            results += RUNNERS[name](quick=quick, device=device, threads=threads, repeats=repeats)
        except Exception as exc:  # noqa: BLE001 - one broken benchmark must not hide the others
            errors.append({"benchmark": name, "error": f"{type(exc).__name__}: {exc}",
                           "traceback": traceback.format_exc()})
            print(f"benchmarks: {name} failed: {type(exc).__name__}: {exc}", file=sys.stderr)
        timing[name] = time.perf_counter() - t0
        if log is not None:
            log(f"[{name}: {timing[name]:.1f} s]")
        if on_progress is not None and name != names[-1]:
            on_progress(_document(device, quick, timing, results, errors, complete=False))
    return _document(device, quick, timing, results, errors, complete=True)


def _document(device, quick, timing, results, errors, *, complete: bool) -> dict:
    return record_document(results, device=device, quick=quick, complete=complete, wall_seconds=dict(timing),
                           errors=list(errors))


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The suite's options (shared by ``python -m benchmarks`` and ``shprobe bench``)."""
    add_run_arguments(p)
    p.add_argument("--only", nargs="+", choices=BENCHMARKS, default=None, help="run only these benchmarks")
    p.add_argument("--markdown", metavar="PATH", help="also write the table as Markdown")


def run_from_args(args) -> int:
    """Run, print the table, write ``--json``; exit status 1 when a benchmark failed."""
    check_repeats(args.repeats)
    os.environ.setdefault("SHPROBE_WARP_LOG", "error")
    if args.device != "cpu":
        resolve_device(args.device)  # no such device: one clear error before any benchmark runs
    doc = run(quick=args.quick, device=args.device, only=args.only, repeats=args.repeats,
              on_progress=lambda partial: _write(args, partial))
    m = doc["machine"]
    print(f"\n{m['cpu_model']} ({m['cpu_cores']} cores), GPU {m['gpu'] or 'none'}, warp-lang {m['warp_lang']}, "
          f"embreex {m['embreex']}{', quick sizes' if args.quick else ''}")
    print(format_table(shown(doc["results"], quick=args.quick)))
    if args.quick:
        print(QUICK_NOTE)
    _write(args, doc)
    return 1 if doc["errors"] else 0


def _write(args, doc: dict) -> None:
    """``--json`` (every field) and ``--markdown``, each replaced atomically (also with a partial document)."""
    if args.json:
        write_json(args.json, doc)
    if getattr(args, "markdown", None):
        write_text(args.markdown, format_markdown(shown(doc["results"], quick=args.quick)) + "\n")


def main(argv=None, prog: str = "python -m benchmarks") -> int:
    p = argparse.ArgumentParser(prog=prog, description=__doc__.splitlines()[0])
    add_arguments(p)
    args = p.parse_args(argv)
    try:
        return run_from_args(args)
    except ShprobeError as exc:  # one line, no traceback
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
