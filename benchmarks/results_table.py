"""``benchmarks/RESULTS.md`` from the records: for each machine, the latest run of each benchmark.

Reads every ``results-*.json`` document of a folder (see :func:`._common.record_document`),
groups the records by machine (its GPU, else its CPU model and core count) and, for each
benchmark and implementation, keeps the records of the latest document (by ``recorded``)
that timed them. Documents of ``--quick`` runs hold no figures and are left out.

    python -m benchmarks.results_table [--records DIR] [--out PATH] [--check]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from shprobe.errors import InvalidArgumentError, ShprobeError, ShprobeFileError

from ._common import format_markdown, write_text

#: The folder of the committed records (and of RESULTS.md).
RECORDS_DIR = Path(__file__).resolve().parent

#: One line per benchmark, in the order the tables appear: what is timed and what its ratio is against.
BENCHMARK_NOTES = {
    "trace": "Raw rays: Warp's mesh queries and embreex on identical float32 rays; ratio at equal threads",
    "bake": "The whole bake, path segments/s; ratio against embreex on the bake's ray mix (`embreex ray mix`)",
    "fit": "The least-squares fit's seconds; ratio against the bake it fits",
    "sh_projection": "SH projection of samples; ratio against numpy float64",
    "sh_irradiance": "SH irradiance at normals; ratio against numpy float64",
    "query": "Irradiance queries of a 16^3 volume; ratio against numpy float64, or against the uniform layout",
    "query_shade": "Full shading (`shade`) after the DDGI query (no numpy counterpart)",
    "shade": "Full shading (`shade`) with every glossy model, timed in turns; ratio against the split sum",
    "reference": "The Embree reference's shaded rays/s; ratio against raw embreex replaying its queries",
    "cluster_bake": "The box_field bake on a local Dask cluster; ratio against one worker",
    "cluster_reference": "The reference on a local Dask cluster; ratio against one worker",
}

PREAMBLE = """\
# Benchmark results

Generated from the records `benchmarks/results-*.json` by `python -m benchmarks.results_table`
(or `shprobe bench --table`); do not edit by hand. To add figures, run the suite with
`--json benchmarks/results-NAME.json` (`python -m benchmarks --json ...`, or one benchmark:
`python -m benchmarks.bench_query --json ...`) and regenerate this file;
`tests/test_benchmarks_results.py` checks that it matches the records.

For each machine and each benchmark, the rows are the latest run that timed them. Every
figure is the median of its repeats after an untimed warm-up (Warp compilation, BVH builds);
`value` is in `unit`, `seconds` is one timed call, and a ratio is against its anchor timed
in the same run. What the figures mean for the design: `docs/performance.md`.
"""


def load_documents(folder: Path) -> list[tuple[str, dict]]:
    """``(file name, document)`` of every full-size ``results-*.json`` in ``folder``, oldest first."""
    docs = []
    for path in sorted(Path(folder).glob("results-*.json")):
        try:
            doc = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise ShprobeFileError(path, f"is not a readable record document ({exc})") from None
        for key in ("machine", "recorded", "results"):
            if key not in doc:
                raise ShprobeFileError(path, f"is not a record document: no {key!r}")
        if not doc.get("quick", False):
            docs.append((path.name, doc))
    return sorted(docs, key=lambda item: item[1]["recorded"])


def machine_key(machine: dict) -> str:
    """What makes two documents one machine: its GPU, else its CPU model and core count."""
    if machine.get("gpu"):
        return f"{machine['gpu']} ({machine.get('gpu_count') or 1} GPU)"
    return f"{machine.get('cpu_model')}, {machine.get('cpu_cores')} cores"


def latest_records(docs: list[tuple[str, dict]]) -> dict:
    """``{machine: {benchmark: {impl: (file name, machine, records)}}}``, each from the latest document."""
    out: dict = {}
    for name, doc in docs:  # oldest first: a later run replaces what it timed again
        groups: dict = {}
        for r in doc["results"]:
            groups.setdefault((r["benchmark"], r["impl"]), []).append(r)
        per_machine = out.setdefault(machine_key(doc["machine"]), {})
        for (benchmark, impl), records in groups.items():
            per_machine.setdefault(benchmark, {})[impl] = (name, doc["machine"], records)
    return out


def _machine_line(machines: list[dict]) -> str:
    m = max(machines, key=lambda m: sum(v is not None for v in m.values()))  # the most complete description
    cpu = f"{m.get('cpu_model') or 'CPU'}, {m.get('cpu_cores')} cores"
    host = f"{m['gpu']} on a host with {cpu}" if m.get("gpu") else f"{cpu}, no GPU"
    versions = ", ".join(f"{label} {m[key]}" for key, label in (("python", "Python"), ("warp_lang", "warp-lang"),
                                                                ("embreex", "embreex")) if m.get(key))
    return f"Machine: {host}; {versions}."


def _benchmark_order(names) -> list[str]:
    known = [b for b in BENCHMARK_NOTES if b in names]
    return known + sorted(set(names) - set(BENCHMARK_NOTES))


def render(docs: list[tuple[str, dict]]) -> str:
    """The whole of RESULTS.md for ``docs`` (as :func:`load_documents` gives them)."""
    if not docs:
        raise InvalidArgumentError("records", "no full-size results-*.json documents to tabulate")
    parts = [PREAMBLE]
    table = latest_records(docs)
    for key in sorted(table, key=lambda k: (" GPU)" in k, k)):
        benchmarks = table[key]
        machines = [m for per_impl in benchmarks.values() for _, m, _ in per_impl.values()]
        parts.append(f"## {key}\n\n{_machine_line(machines)}\n")
        for benchmark in _benchmark_order(benchmarks):
            per_impl = benchmarks[benchmark]
            files = sorted({name for name, _, _ in per_impl.values()})
            records = [r for _, _, rs in per_impl.values() for r in rs]
            note = BENCHMARK_NOTES.get(benchmark)
            source = ", ".join(f"`{f}`" for f in files)
            parts.append(f"### {benchmark}\n\n{note + '. ' if note else ''}From {source}.\n\n"
                         f"{format_markdown(records)}\n")
    return "\n".join(parts)


def write(folder: Path = RECORDS_DIR, out: Path | None = None) -> Path:
    """Write RESULTS.md (default: in ``folder``) from the records in ``folder``, atomically; the path written."""
    target = Path(out) if out is not None else Path(folder) / "RESULTS.md"
    write_text(target, render(load_documents(folder)))
    return target


def main(argv=None, prog: str = "python -m benchmarks.results_table") -> int:
    p = argparse.ArgumentParser(prog=prog, description=__doc__.splitlines()[0])
    p.add_argument("--records", type=Path, default=RECORDS_DIR, metavar="DIR",
                   help="the folder of results-*.json (default: the benchmarks folder)")
    p.add_argument("--out", type=Path, default=None, metavar="PATH", help="where to write (default DIR/RESULTS.md)")
    p.add_argument("--check", action="store_true", help="write nothing; exit 1 if the file differs from the records")
    args = p.parse_args(argv)
    try:
        if args.check:
            target = args.out or args.records / "RESULTS.md"
            current = target.read_text(encoding="utf-8") if target.is_file() else None
            if current != render(load_documents(args.records)):
                print(f"{target} is out of date: run {prog}", file=sys.stderr)
                return 1
            return 0
        print(f"wrote {write(args.records, args.out)}")
    except ShprobeError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
