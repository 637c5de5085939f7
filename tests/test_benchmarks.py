"""The benchmark suite at quick sizes: it runs end to end, its records hold together, the
JSON and the CLI work, and the traced rays really are the same work for Warp and embreex.

No figure is asserted against a speed (speed is shown in benchmarks/, never as a test).
"""

from __future__ import annotations

import json
import math
import statistics

import numpy as np
import pytest
import warp as wp

import shprobe
from shprobe import cli
from shprobe.commands import bench as bench_cmd

suite = bench_cmd._suite()


@pytest.fixture(scope="module")
def quick_doc(tmp_path_factory):
    """One quick run of every benchmark through ``shprobe bench --quick --json``."""
    path = tmp_path_factory.mktemp("bench") / "quick.json"
    rc = cli.main(["bench", "--quick", "--json", str(path)])
    assert rc == 0
    return json.loads(path.read_text())


def test_every_benchmark_runs_without_errors(quick_doc):
    assert quick_doc["errors"] == []
    names = {r["benchmark"] for r in quick_doc["results"]}
    assert {"trace", "bake", "fit", "sh_projection", "sh_irradiance", "query", "shade", "reference"} <= names


def test_shade_records_pair_with_the_split_sum(quick_doc):
    """Every shading record's ratio is its rate over the split sum's at the same order and threads."""
    rows = [r for r in quick_doc["results"] if r["benchmark"] == "shade"]
    base = {(r["order"], r["threads"]): r["value"] for r in rows if r["glossy_model"] == "split_sum"}
    assert {r["glossy_model"] for r in rows} == {m.value for m in shprobe.GlossyModel}
    for r in rows:
        assert r["ratio_vs_split_sum"] == pytest.approx(r["value"] / base[(r["order"], r["threads"])], rel=1e-9)


def test_machine_description(quick_doc):
    m = quick_doc["machine"]
    for key in ("cpu_model", "cpu_cores", "gpu", "warp_lang", "embreex"):
        assert key in m
    assert m["warp_lang"] == wp.__version__
    assert m["cpu_cores"] >= 1 and m["cpu_model"]


def test_records_are_complete_and_finite(quick_doc):
    for r in quick_doc["results"]:
        for key in ("benchmark", "impl", "threads", "value", "unit"):
            assert key in r, (key, r)
        assert math.isfinite(r["value"]) and r["value"] > 0.0, r
        if "seconds" in r:
            assert r["seconds"] > 0.0


def test_trace_ratios_pair_equal_thread_counts(quick_doc):
    """Every Warp CPU trace record at 1 or 2 threads carries its ratio to embreex at the same count."""
    trace = [r for r in quick_doc["results"] if r["benchmark"] == "trace"]
    embree = {(r["scene"], r["rays"], r["threads"]): r for r in trace if r["impl"] == "embreex"}
    warp_cpu = [r for r in trace if r["impl"].startswith("warp cpu")]
    assert {r["scene"] for r in warp_cpu} == {"cornell_box", "box_field"}
    assert {r["rays"] for r in warp_cpu} == {"probe", "bounce", "shadow"}
    paired = 0  # per BVH leaf size
    for r in warp_cpu:
        anchor = embree.get((r["scene"], r["rays"], r["threads"]))
        if anchor is None:
            assert "ratio_vs_embreex" not in r
            continue
        assert r["count"] == anchor["count"]
        assert r["ratio_vs_embreex"] == pytest.approx(r["value"] / anchor["value"], rel=1e-9)
        paired += 1
    assert paired >= 12  # 2 scenes x 3 ray kinds x BVH leaf sizes x threads 1 (and 2)


def test_bake_records_count_work(quick_doc):
    bakes = [r for r in quick_doc["results"] if r["benchmark"] == "bake" and r["impl"].startswith("warp")]
    assert {r["scene"] for r in bakes} == {"cornell_box", "box_field"}
    for r in bakes:
        assert r["probe_rays"] == r["probes"] * r["rays_per_probe"] or r["probe_rays"] < r["probes"] * r["rays_per_probe"]
        assert r["segments"] >= r["probe_rays"]
        assert r["value"] == pytest.approx(r["segments"] / r["seconds"] / 1e6, rel=1e-9)
        if r["threads"] in (1, 2):
            mix = [m for m in quick_doc["results"] if m["benchmark"] == "bake" and m["impl"] == "embreex ray mix"
                   and m["scene"] == r["scene"] and m["threads"] == r["threads"]]
            assert len(mix) == 1 and r["ratio_anchor"] == f"embreex x{r['threads']}"
            assert mix[0]["value"] == pytest.approx(r["embreex_mix_rays_per_s"] / 1e6, rel=1e-9)
            assert r["ratio_vs_embreex"] == pytest.approx(r["value"] * 1e6 / r["embreex_mix_rays_per_s"], rel=1e-9)


def test_fit_records_pair_with_their_bake(quick_doc):
    fits = [r for r in quick_doc["results"] if r["benchmark"] == "fit"]
    assert {r["scene"] for r in fits} == {"cornell_box", "two_rooms"}
    for r in fits:
        assert r["bake_seconds"] > 0 and r["ratio_vs_bake"] == pytest.approx(r["seconds"] / r["bake_seconds"])


def test_numpy_anchored_records(quick_doc):
    res = quick_doc["results"]
    for name, key in (("sh_projection", ("order",)), ("sh_irradiance", ("order",)), ("query", ("weights", "layout"))):
        base = {tuple(r.get(k) for k in key): r for r in res if r["benchmark"] == name and r["impl"] == "numpy float64"}
        warp_rows = [r for r in res if r["benchmark"] == name and r["impl"].startswith("warp")]
        assert base and warp_rows
        for r in warp_rows:
            anchor = base[tuple(r.get(k) for k in key)]
            assert r["ratio_vs_numpy"] == pytest.approx(r["value"] / anchor["value"], rel=1e-9)


def test_adaptive_query_records_pair_with_the_uniform_layout(quick_doc):
    res = [r for r in quick_doc["results"] if r["benchmark"] == "query"]
    adaptive = [r for r in res if r["layout"] == "adaptive" and r["impl"].startswith("warp")]
    assert {r["weights"] for r in adaptive} == {"trilinear", "ddgi"}
    for r in adaptive:
        (twin,) = [u for u in res if u["layout"] == "uniform" and all(u[k] == r[k] for k in
                                                                      ("weights", "points", "impl", "threads"))]
        assert r["ratio_vs_uniform"] == pytest.approx(r["value"] / twin["value"], rel=1e-9)


def test_reference_records_pair_with_raw_embree(quick_doc):
    ref = [r for r in quick_doc["results"] if r["benchmark"] == "reference"]
    raw = {(r["scene"], r["threads"]): r for r in ref if r["impl"] == "embreex replay"}
    shaded = [r for r in ref if r["impl"] == "reference"]
    assert len(shaded) == len(raw) >= 2
    for r in shaded:
        # timed in alternation: the ratio is the median over the pairs, each raw time / reference time
        assert r["ratio_vs_embreex"] == pytest.approx(statistics.median(r["pair_ratios"]), rel=1e-12)
        assert min(r["pair_ratios"]) > 0 and raw[(r["scene"], r["threads"])]["seconds"] > 0


def test_table_lists_every_record(quick_doc):
    table = suite.format_table(quick_doc["results"])
    assert len(table.splitlines()) == 1 + len(quick_doc["results"])


def test_traced_rays_agree_between_warp_and_embree():
    """The trace benchmark's rays give the same hits in Warp and embreex (it times identical work)."""
    from shprobe._arrays import launch_split, resolve_device
    from shprobe.kernels import bake as kb

    bt = suite.bench_trace
    scene = bt.load_scene("cornell_box")
    grid = bt.bake_grid("cornell_box", scene, quick=True)
    es = bt.EmbreeScene(scene)
    rays = bt.make_rays(scene, grid, 32, es)
    cpu = resolve_device("cpu")
    ws = scene.to_warp(cpu)
    for kind in ("probe", "bounce"):
        o, d = rays[kind]
        n = o.shape[0]
        t_w = wp.empty(n, dtype=float, device=cpu)
        f_w = wp.empty(n, dtype=wp.int32, device=cpu)
        launch_split(kb.cast_rays_kernel, n, [ws.mesh.id, wp.array(o, dtype=wp.vec3), wp.array(d, dtype=wp.vec3)],
                     [t_w, f_w], device=cpu, threads=2)
        ref = es.closest(o, d)
        hit_e = ref["geomID"] >= 0
        hit_w = f_w.numpy() >= 0
        assert np.mean(hit_e == hit_w) > 0.99  # the odd ray grazing an edge may differ
        both = hit_e & hit_w
        assert np.median(np.abs(t_w.numpy()[both] - ref["tfar"][both])) < 1e-5
    o, d = rays["shadow"]
    occ = wp.empty(o.shape[0], dtype=wp.int32, device=cpu)
    launch_split(kb.cast_shadow_rays_kernel, o.shape[0], [ws.mesh.id, wp.array(o, dtype=wp.vec3),
                 wp.array(d, dtype=wp.vec3), 1.0e30], [occ], device=cpu)
    occluded_e = np.asarray(es.occluded(o, d)) != -1  # embreex: -1 where unoccluded
    assert np.mean((occ.numpy() == 1) == occluded_e) > 0.99


def test_unknown_benchmark_is_one_line_error(capsys):
    rc = cli.main(["bench", "--only", "nope"])
    err = capsys.readouterr().err
    assert rc == 2
    assert "nope" in err and len(err.strip().splitlines()) == 1


def test_bad_repeats_is_one_line_error(capsys):
    rc = cli.main(["bench", "--quick", "--only", "sh", "--repeats", "0"])
    err = capsys.readouterr().err
    assert rc == 2 and "repeats" in err and len(err.strip().splitlines()) == 1


def test_markdown_table(tmp_path, capsys):
    path = tmp_path / "table.md"
    rc = cli.main(["bench", "--quick", "--only", "sh", "--repeats", "1", "--markdown", str(path)])
    capsys.readouterr()
    assert rc == 0
    lines = path.read_text().splitlines()
    assert lines[0].startswith("| benchmark |")
    rows = [line for line in lines[2:] if line.startswith("| sh_")]
    assert len(rows) == len(lines) - 2 >= 6  # numpy and Warp rows for projection and irradiance


def test_missing_cuda_device_is_one_line_error(capsys):
    if wp.get_cuda_device_count() > 0:
        pytest.skip("a CUDA device is present")
    rc = cli.main(["bench", "--quick", "--only", "sh", "--device", "cuda"])
    err = capsys.readouterr().err
    lines = [line for line in err.strip().splitlines() if line.startswith("shprobe bench")]
    assert rc == 2 and len(lines) == 1 and "cuda" in lines[0]


def test_partial_document_after_each_benchmark():
    """A run cut short keeps what it finished: after each benchmark but the last, the document so far."""
    partial = []
    doc = suite.run(quick=True, only=["sh", "query"], repeats=1, log=None, on_progress=partial.append)
    assert len(partial) == 1 and partial[0]["complete"] is False and doc["complete"] is True
    assert {r["benchmark"] for r in partial[0]["results"]} == {"sh_projection", "sh_irradiance"}
    assert partial[0]["results"] == doc["results"][:len(partial[0]["results"])]
    assert set(partial[0]["wall_seconds"]) == {"sh"} and set(doc["wall_seconds"]) == {"sh", "query"}


def test_spatial_order_is_a_permutation_grouping_each_cell():
    bench_query = suite.bench_query
    rng = np.random.default_rng(3)
    vol = bench_query.make_volume(rng, resolution=5)
    points = rng.uniform(0, 2.0, size=(5000, 3))
    perm = bench_query.spatial_order(vol, points)
    assert np.array_equal(np.sort(perm), np.arange(points.shape[0]))
    cells = np.floor(vol.grid.world_to_grid(points[perm])).astype(int)
    cell_id = cells[:, 0] + 8 * (cells[:, 1] + 8 * cells[:, 2])
    changes = np.count_nonzero(np.diff(cell_id))
    assert changes == np.unique(cell_id).size - 1  # each cell's points form one run
