"""``shprobe bench``: the benchmark suite (Warp against embreex and numpy float64).

The suite is the ``benchmarks`` folder of the source tree, installed as
``shprobe.benchmarks``; from a source checkout whose package lacks it (an older editable
install) it is taken from the checkout's ``benchmarks`` folder.

``--quick`` runs tiny sizes to check that every benchmark works: there the timings are
dominated by launch overhead and timer noise, so the printed table (and ``--markdown``)
leaves the ratio column empty and says why; ``--json`` keeps every field.
"""

from __future__ import annotations

import importlib
import json
import sys
from pathlib import Path

from ..errors import ShprobeError


def _suite():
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


def register(subparsers) -> None:
    p = subparsers.add_parser("bench", help="run the benchmark suite and print its table",
                              description="Run every benchmark in one process (warm-up excluded, medians of "
                              "repeats) and print a table; --json writes the figures with the machine.")
    p.add_argument("--quick", action="store_true", help="tiny sizes (seconds)")
    p.add_argument("--device", default="cpu", help="cpu, or cuda to add CUDA records where a GPU exists")
    p.add_argument("--only", nargs="+", metavar="NAME", default=None,
                   help="run only these benchmarks (trace bake sh query reference)")
    p.add_argument("--repeats", type=int, default=None, help="timed repeats per figure (median reported)")
    p.add_argument("--json", metavar="PATH", help="also write {machine, results} as JSON")
    p.add_argument("--markdown", metavar="PATH", help="also write the table as Markdown")
    p.set_defaults(func=_run)


#: Printed under the table of a ``--quick`` run.
QUICK_NOTE = ("note: --quick sizes only check that the benchmarks run; their timings are launch overhead and "
              "timer noise, so no ratio is shown (run without --quick for figures to compare)")


def _without_ratios(records: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if not k.startswith("ratio_")} for r in records]


def _write(suite, args, doc: dict) -> None:
    """``--json`` (every field) and ``--markdown`` (without ratios at quick sizes), each atomically."""
    from .._io import atomic_path

    if args.json:
        with atomic_path(args.json) as tmp:
            tmp.write_text(json.dumps(doc, indent=2) + "\n")
    if getattr(args, "markdown", None):
        records = _without_ratios(doc["results"]) if args.quick else doc["results"]
        with atomic_path(args.markdown) as tmp:
            tmp.write_text(suite.format_markdown(records) + "\n")


def _run(args) -> int:
    suite = _suite()
    if not args.quick:
        return suite.run_from_args(args)
    # the suite's own runner, with the table of a quick run printed without ratios
    if args.repeats is not None and args.repeats < 1:
        from ..errors import InvalidArgumentError

        raise InvalidArgumentError("repeats", f"must be at least 1, got {args.repeats}")
    if args.device != "cpu":
        from .._arrays import resolve_device

        resolve_device(args.device)  # no such device: one clear error before any benchmark runs
    doc = suite.run(quick=True, device=args.device, only=args.only, repeats=args.repeats,
                    on_progress=lambda partial: _write(suite, args, partial))
    m = doc["machine"]
    print(f"\n{m['cpu_model']} ({m['cpu_cores']} cores), GPU {m['gpu'] or 'none'}, warp-lang {m['warp_lang']}, "
          f"embreex {m['embreex']}, quick sizes")
    print(suite.format_table(_without_ratios(doc["results"])))
    print(QUICK_NOTE)
    _write(suite, args, doc)
    return 1 if doc["errors"] else 0
