"""benchmarks/RESULTS.md is what the records make of it: generated from benchmarks/results-*.json, the
latest run of each benchmark per machine, and it cannot drift from them."""

from __future__ import annotations

import importlib
import json

import pytest

from shprobe import cli
from shprobe.commands import bench as bench_cmd
from shprobe.errors import InvalidArgumentError, ShprobeFileError

results_table = bench_cmd.results_table()
common = importlib.import_module(f"{results_table.__package__}._common")

CPU = {"cpu_model": "Test CPU", "cpu_cores": 2, "gpu": None, "gpu_count": 0, "python": "3.11", "warp_lang": "1.0",
       "embreex": "4.4"}


def _record(benchmark: str, impl: str, value: float, **fields) -> dict:
    return {"benchmark": benchmark, "impl": impl, "threads": 1, "value": value, "unit": "Mpoint/s", **fields}


def _write_doc(folder, name: str, recorded: str, results: list[dict], *, quick: bool = False, machine=CPU):
    doc = {"machine": machine, "recorded": recorded, "quick": quick, "results": results}
    (folder / f"results-{name}.json").write_text(json.dumps(doc))


def test_committed_results_match_the_records():
    committed = (results_table.RECORDS_DIR / "RESULTS.md").read_text(encoding="utf-8")
    assert committed == results_table.render(results_table.load_documents(results_table.RECORDS_DIR)), (
        "benchmarks/RESULTS.md is out of date: run `python -m benchmarks.results_table`")


def test_every_committed_benchmark_has_a_heading_note():
    docs = results_table.load_documents(results_table.RECORDS_DIR)
    names = {r["benchmark"] for _, doc in docs for r in doc["results"]}
    assert names <= set(results_table.BENCHMARK_NOTES)


def test_latest_run_replaces_what_it_timed_again(tmp_path):
    first = [_record("query", "warp cpu", 1.0), _record("query", "numpy float64", 0.1), _record("bake", "warp cpu", 7.0)]
    _write_doc(tmp_path, "a", "2026-01-01T00:00:00+00:00", first)
    _write_doc(tmp_path, "b", "2026-01-02T00:00:00+00:00", [_record("query", "warp cpu", 2.0)])
    _write_doc(tmp_path, "c", "2026-01-03T00:00:00+00:00", [_record("query", "warp cpu", 99.0)], quick=True)
    table = results_table.latest_records(results_table.load_documents(tmp_path))
    (machine,) = table
    query = table[machine]["query"]
    assert query["warp cpu"][0] == "results-b.json" and query["warp cpu"][2][0]["value"] == 2.0  # quick runs ignored
    assert query["numpy float64"][0] == "results-a.json"
    assert table[machine]["bake"]["warp cpu"][0] == "results-a.json"
    text = results_table.render(results_table.load_documents(tmp_path))
    assert text.startswith(results_table.PREAMBLE) and "| query |  | warp cpu | 1 | 2 |" in text and "99" not in text


def test_machines_are_told_apart_by_gpu_or_cpu(tmp_path):
    gpu = {**CPU, "gpu": "Test GPU", "gpu_count": 1}
    _write_doc(tmp_path, "cpu", "2026-01-01T00:00:00+00:00", [_record("query", "warp cpu", 1.0)])
    _write_doc(tmp_path, "gpu", "2026-01-01T00:00:00+00:00", [_record("query", "warp cuda:0", 9.0)], machine=gpu)
    text = results_table.render(results_table.load_documents(tmp_path))
    assert text.index("## Test CPU, 2 cores") < text.index("## Test GPU (1 GPU)")


def test_bad_records_are_one_clear_error(tmp_path):
    with pytest.raises(InvalidArgumentError):
        results_table.render(results_table.load_documents(tmp_path))
    (tmp_path / "results-x.json").write_text("{not json")
    with pytest.raises(ShprobeFileError, match="results-x.json"):
        results_table.load_documents(tmp_path)
    (tmp_path / "results-x.json").write_text(json.dumps({"machine": CPU, "results": []}))
    with pytest.raises(ShprobeFileError, match="recorded"):
        results_table.load_documents(tmp_path)


def test_script_and_cli_write_the_table(tmp_path, capsys):
    _write_doc(tmp_path, "a", "2026-01-01T00:00:00+00:00", [_record("query", "warp cpu", 1.0)])
    out = tmp_path / "out.md"
    assert results_table.main(["--records", str(tmp_path), "--out", str(out)]) == 0
    assert results_table.main(["--records", str(tmp_path), "--out", str(out), "--check"]) == 0
    assert cli.main(["bench", "--table", "--records", str(tmp_path)]) == 0
    assert (tmp_path / "RESULTS.md").read_text() == out.read_text()
    out.write_text("stale\n")
    assert results_table.main(["--records", str(tmp_path), "--out", str(out), "--check"]) == 1
    capsys.readouterr()
    assert cli.main(["bench", "--table", "--records", str(tmp_path / "none")]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_record_documents_carry_machine_and_time(tmp_path):
    doc = common.record_document([_record("query", "warp cpu", 1.0)], quick=True, complete=True)
    assert set(doc) >= {"machine", "recorded", "quick", "results", "complete"} and doc["quick"] is True
    common.write_json(tmp_path / "d.json", doc)
    assert json.loads((tmp_path / "d.json").read_text()) == doc
