"""``shprobe bench``: the benchmark suite (Warp against embreex and numpy float64).

The suite is the ``benchmarks`` folder of the source tree, installed as
``shprobe.benchmarks``; from a source checkout whose package lacks it (an older editable
install) it is taken from the checkout's ``benchmarks`` folder.

``--quick`` runs tiny sizes to check that every benchmark works: there the timings are
dominated by launch overhead and timer noise, so the printed table (and ``--markdown``)
leaves the ratio column empty and says why; ``--json`` keeps every field.

``--table`` runs nothing: it writes ``RESULTS.md`` from the records ``results-*.json``
(:mod:`benchmarks.results_table`).
"""

from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path
from types import ModuleType

from ..errors import ShprobeError


def _suite():
    """The suite module: ``shprobe.benchmarks.suite``, else the source checkout's ``benchmarks.suite``."""
    try:
        return importlib.import_module("shprobe.benchmarks.suite")
    except ModuleNotFoundError as exc:
        if exc.name not in ("shprobe.benchmarks", "shprobe.benchmarks.suite"):
            raise
    root = Path(__file__).resolve().parents[2]
    if (root / "benchmarks" / "suite.py").is_file():
        if str(root) not in sys.path:
            sys.path.insert(0, str(root))
        module = importlib.import_module("benchmarks.suite")
        if Path(module.__file__).resolve().parent == root / "benchmarks":
            return module
    raise ShprobeError("the benchmark suite is not installed (shprobe.benchmarks) and no source checkout was found; "
                       "run it from a shprobe source tree with `python -m benchmarks`")


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("bench", help="run the benchmark suite and print its table",
                              description="Run every benchmark in one process (warm-up excluded, medians of "
                              "repeats) and print a table; --json writes the figures with the machine.")
    p.add_argument("--quick", action="store_true", help="tiny sizes (seconds)")
    p.add_argument("--device", default="cpu", help="cpu, or cuda to add CUDA records where a GPU exists")
    p.add_argument("--only", nargs="+", metavar="NAME", default=None,
                   help="run only these benchmarks (trace bake fit sh query shade reference distributed)")
    p.add_argument("--repeats", type=int, default=None, help="timed repeats per figure (median reported)")
    p.add_argument("--json", metavar="PATH", help="also write {machine, results} as JSON")
    p.add_argument("--markdown", metavar="PATH", help="also write the table as Markdown")
    p.add_argument("--table", action="store_true",
                   help="run nothing: write RESULTS.md from the records results-*.json (the latest run per machine)")
    p.add_argument("--records", metavar="DIR", default=None,
                   help="with --table: the folder of the records and of RESULTS.md (default: the suite's folder)")
    p.set_defaults(func=_run)


def results_table() -> ModuleType:
    """The module that writes ``RESULTS.md`` from the records, beside the suite."""
    return importlib.import_module(f"{_suite().__package__}.results_table")


def _run(args) -> int:
    if args.table:
        table = results_table()
        print(f"wrote {table.write(Path(args.records) if args.records else table.RECORDS_DIR)}")
        return 0
    return _suite().run_from_args(args)
