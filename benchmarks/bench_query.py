"""Throughput of probe-volume irradiance queries (points/s) and shading, against numpy float64.

The Warp query kernel on the CPU with one thread and with every core (``launch_split``),
or on CUDA (``--device cuda``), and the float64 numpy reference
(:func:`shprobe.query.irradiance_f64`), all in one run. Two weightings: ``trilinear``
(every extra weight off) and ``ddgi`` (validity, back-face and Chebyshev visibility, with
view directions). Each figure is the median of repeats after a warm-up call (compilation
excluded). ``ddgi`` reads the visibility from 16x16 octahedral distance maps, what a bake
writes by default; ``ddgi-sh`` times the same weights from the order-1 SH moments (volumes
baked without maps, or files of format version 1), side by side. Warp inputs are float32
device arrays, so the figures are the kernel, its launch and the output allocation, not host
copies. On CUDA both kernel layouts are timed (``layout=``: :class:`~shprobe.query.QueryLayout`
per-probe arrays and per-cell tables). The volume is order 2 on
a 16^3 grid with random coefficients, states and distance moments; the points fill it
uniformly, in two orders: ``random`` (every thread's eight probes unrelated to its
neighbours': the worst case for caches and GPU gathers) and ``spatial`` (the same points
sorted by the Morton code of their lattice cell, as coherent as the pixels of a frame's
G-buffer or a mesh's vertices). Both run again on an adaptive volume
(:class:`~shprobe.adaptive.AdaptiveGrid`, ``layout`` "adaptive") over the same box with the
same order and at most as many probes (an octree of three levels refined round a sphere and
a floor, so a third of its probes are stitched), ``trilinear`` and ``ddgi``: the table's last
column is its throughput over the uniform volume's.

    python -m benchmarks.bench_query [--quick] [--device cpu|cuda] [--points N] [--json PATH]
"""

from __future__ import annotations

import dataclasses
import os
import sys
from types import SimpleNamespace

import numpy as np
import warp as wp

from shprobe import conventions as cv
from shprobe import query
from shprobe._arrays import resolve_device
from shprobe.blend import BlendOptions
from shprobe.adaptive import AdaptiveGrid, PlacementOptions
from shprobe.grid import ProbeGrid
from shprobe.query import QueryLayout
from shprobe.shade import shade
from shprobe.volume import ProbeVolume

from ._common import median_time, standalone_main

#: The blends timed, by name: every extra weight off, and DDGI's (the default) on maps and on SH moments.
WEIGHTINGS = {
    "trilinear": BlendOptions(validity=False, backface=False, visibility=False),
    "ddgi": BlendOptions(),
    "ddgi-sh": BlendOptions(),
}
#: Weightings timed on the volume without its visibility maps.
SH_MOMENTS = ("ddgi-sh",)
#: Texels per side of the benchmark volume's visibility maps (the bake's default).
MAP_SIZE = 16


#: Layouts timed: the uniform 16^3 grid and an adaptive octree over the same box with about as many probes.
LAYOUTS = ("uniform", "adaptive")
#: Weightings timed on the adaptive layout too.
ADAPTIVE_WEIGHTINGS = ("trilinear", "ddgi")


#: Probes per axis and spacing (metres) of the uniform benchmark volume.
RESOLUTION = 16
SPACING = 0.5


def make_volume(rng, resolution: int = RESOLUTION, order: int = 2, map_size: int = MAP_SIZE) -> ProbeVolume:
    """The uniform benchmark volume: ``resolution^3`` probes :data:`SPACING` apart, random contents."""
    grid = ProbeGrid(origin=(0, 0, 0), spacing=SPACING, resolution=(resolution,) * 3)
    return _random_volume(grid, rng, order, map_size)


def make_adaptive_volume(rng, resolution: int = RESOLUTION, order: int = 2, map_size: int = MAP_SIZE) -> ProbeVolume:
    """An adaptive volume over the uniform one's box with at most as many probes: an octree refined round a
    sphere and a floor (three levels, 1.5 m to 0.375 m), random contents."""
    side = SPACING * (resolution - 1)
    u, v = np.meshgrid(np.linspace(0.0, np.pi, 24), np.linspace(0.0, 2.0 * np.pi, 48), indexing="ij")
    sphere = np.stack([np.sin(u) * np.cos(v), np.cos(u), np.sin(u) * np.sin(v)], -1).reshape(-1, 3) * 0.3 * side
    sphere += 0.5 * side
    rows, cols = 24, 48
    quads = [(i * cols + j, (i + 1) * cols + j, (i + 1) * cols + (j + 1) % cols, i * cols + (j + 1) % cols)
             for i in range(rows - 1) for j in range(cols)]
    tris = [(a, b, c) for a, b, c, d in quads] + [(a, c, d) for a, b, c, d in quads]
    box = np.array([[x, y, z] for x in (0, side) for y in (0, side) for z in (0, side)], dtype=np.float64)
    floor = np.array([[0, 0.1 * side, 0], [side, 0.1 * side, 0], [side, 0.1 * side, side], [0, 0.1 * side, side]])
    n_s = sphere.shape[0]
    positions = np.concatenate([sphere, floor, box])
    indices = np.array(tris + [(n_s, n_s + 1, n_s + 2), (n_s, n_s + 2, n_s + 3)])
    shape = SimpleNamespace(positions=positions, indices=indices, metadata={})
    grid = AdaptiveGrid.fit(shape, PlacementOptions(max_spacing=side / 5, min_spacing=side / 20,
                                                    probe_budget=resolution ** 3))
    return _random_volume(grid, rng, order, map_size)


def _random_volume(grid, rng, order: int, map_size: int) -> ProbeVolume:
    n, k = grid.probe_count, cv.coeff_count(order)
    coeffs = rng.normal(size=(n, k, 3)).astype(np.float32)
    coeffs[:, 0] += 4.0
    vis = np.zeros((n, 4, 2), np.float32)
    # hit distances scale with each probe's cell (its finest level's, on an adaptive grid), as in a bake
    scale = grid.level_spacing.max(axis=1)[grid.probe_level] / SPACING if isinstance(grid, AdaptiveGrid) else 1.0
    mean = rng.uniform(0.2, 1.0, n) * scale
    vis[:, 0, 0] = mean / 0.28209479177387814
    vis[:, 0, 1] = (mean**2 + 0.02) / 0.28209479177387814
    vis[:, 1:, 0] = rng.normal(size=(n, 3)) * 0.1
    dirs = cv.octahedral_texel_directions(map_size).reshape(-1, 3)
    map_mean = np.maximum(mean[:, None] + rng.normal(size=(n, 3)) @ dirs.T * 0.1, 0.05)
    maps = np.stack([map_mean, map_mean**2 + 0.02], axis=-1).reshape(n, map_size, map_size, 2)
    return ProbeVolume(grid=grid, order=order, coefficients=coeffs, standard_error=np.zeros_like(coeffs),
                       sample_count=np.full(n, 256, np.int64),
                       state=rng.choice([0, 1, 2], n, p=[0.8, 0.1, 0.1]).astype(np.uint8),
                       offsets=np.zeros((n, 3), np.float32), backface_fraction=np.zeros(n, np.float32),
                       visibility=vis, visibility_max_distance=2.0, visibility_map=cv.octahedral_add_border(maps))


#: Point orders timed (see the module docstring).
POINT_ORDERS = ("random", "spatial")


def spatial_order(vol: ProbeVolume, points: np.ndarray) -> np.ndarray:
    """Indices sorting ``points [N, 3]`` by the Morton code of their lattice cell (an adaptive volume's: of its
    finest lattice; ties keep their order)."""
    g = vol.grid
    lattice = g.to_local(points) / g.lattice_spacing if isinstance(g, AdaptiveGrid) else g.world_to_grid(points)
    cell = np.clip(np.floor(lattice), 0, 1023).astype(np.uint64)
    code = np.zeros(points.shape[0], np.uint64)
    for bit in range(10):
        for axis in range(3):
            code |= ((cell[:, axis] >> np.uint64(bit)) & np.uint64(1)) << np.uint64(3 * bit + axis)
    return np.argsort(code, kind="stable")


def numpy_reference(vol, points, normals, view, blend: BlendOptions, chunk: int = 50_000):
    for lo in range(0, points.shape[0], chunk):
        hi = lo + chunk
        query.irradiance_f64(vol, points[lo:hi], normals[lo:hi], view_dirs=view[lo:hi] if view is not None else None,
                             blend=blend)


def bench(device_name: str, count: int, numpy_count: int, repeats: int, shade_too: bool, *,
          out_rows: bool = False) -> list[dict]:
    """Rows of the table; ``out_rows`` adds the Warp rows again with a reused ``out=`` array."""
    dev = resolve_device(device_name)
    rng = np.random.default_rng(0)
    vol = make_volume(rng)
    rows = []
    for layout in LAYOUTS:
        target = vol if layout == "uniform" else make_adaptive_volume(rng)
        rows += _bench_layout(dev, target, layout, count, numpy_count, repeats, shade_too and layout == "uniform",
                              out_rows=out_rows and layout == "uniform")
    return rows


def _bench_layout(dev, vol: ProbeVolume, layout_name: str, count: int, numpy_count: int, repeats: int,
                  shade_too: bool, *, out_rows: bool) -> list[dict]:
    """:func:`bench`'s rows of one volume, each tagged ``layout``; the points fill the uniform volume's box."""
    rng = np.random.default_rng(1)
    extent = np.full(3, SPACING * (RESOLUTION - 1))  # the uniform volume's box, either layout
    points = rng.uniform(0, 1, size=(count, 3)) * extent
    normals = rng.normal(size=(count, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    view = rng.normal(size=(count, 3))
    view /= np.linalg.norm(view, axis=1, keepdims=True)
    sets = {}
    for order in POINT_ORDERS:
        perm = spatial_order(vol, points) if order == "spatial" else slice(None)
        sets[order] = [wp.array(a[perm].astype(np.float32), dtype=wp.vec3, device=dev) for a in (points, normals, view)]
    p_w, n_w, v_w = sets["random"]
    dv = query.upload(vol, dev)
    sh_only = dataclasses.replace(vol, visibility_map=None)
    dv_sh = query.upload(sh_only, dev)
    threads = [None] if dev.is_cuda else sorted({1, os.cpu_count() or 1})
    # CUDA: both query layouts, since which is faster there is measured, not assumed
    layouts = (QueryLayout.PROBES, QueryLayout.TABLES) if dev.is_cuda else (None,)
    out = wp.empty(count, dtype=wp.vec3, device=dev)
    rows = []
    m = min(numpy_count, count)
    for name, blend in WEIGHTINGS.items():
        if layout_name != "uniform" and name not in ADAPTIVE_WEIGHTINGS:
            continue
        vd = view[:m] if name != "trilinear" else None
        host, target = (sh_only, dv_sh) if name in SH_MOMENTS else (vol, dv)
        t = median_time(lambda: numpy_reference(host, points[:m], normals[:m], vd, blend), max(1, repeats // 2),
                        device=dev)
        rows.append(dict(stage="irradiance", weights=name, impl="numpy float64", threads=1, count=m, seconds=t,
                         per_second=m / t, points="random", layout=layout_name))
        for order, (pw, nw, vw_all) in sets.items():
            vw = vw_all if name != "trilinear" else None
            for layout in layouts:
                for th in threads:
                    t = median_time(lambda: query.irradiance(target, pw, nw, view_dirs=vw, blend=blend, layout=layout,
                                                             threads=th), repeats, device=dev)
                    impl = f"warp {dev.alias}" if layout is None else f"warp {dev.alias} {layout.value}"
                    rows.append(dict(stage="irradiance", weights=name, impl=impl, threads=th or 0,
                                     count=count, seconds=t, per_second=count / t, points=order,
                                     layout=layout_name))
        for th in threads if out_rows else ():
            vw = v_w if name != "trilinear" else None
            t = median_time(lambda: query.irradiance(target, p_w, n_w, view_dirs=vw, threads=th, out=out, blend=blend),
                            repeats, device=dev)
            rows.append(dict(stage="irradiance", weights=name, impl=f"warp {dev.alias} out=", threads=th or 0,
                             count=count, seconds=t, per_second=count / t, points="random", layout=layout_name))
    if shade_too:
        color = wp.array(np.full((count, 3), 0.7, np.float32), dtype=wp.vec3, device=dev)
        rough = wp.array(rng.uniform(size=count).astype(np.float32), dtype=wp.float32, device=dev)
        metal = wp.array(rng.uniform(size=count).astype(np.float32), dtype=wp.float32, device=dev)
        for th in threads:
            t = median_time(lambda: shade(dv, p_w, n_w, v_w, color, rough, metal, threads=th), repeats, device=dev)
            rows.append(dict(stage="shade full", weights="ddgi", impl=f"warp {dev.alias}", threads=th or 0,
                             count=count, seconds=t, per_second=count / t, points="random", layout=layout_name))
    return rows


def uniform_ratios(rows: list[dict]) -> dict:
    """``{(weights, points, impl, threads): adaptive / uniform points/s}`` of the Warp rows timed on both layouts."""
    key = lambda r: (r["weights"], r["points"], r["impl"], r["threads"])  # noqa: E731
    uniform = {key(r): r["per_second"] for r in rows if r.get("layout") == "uniform" and r["stage"] == "irradiance"}
    return {key(r): r["per_second"] / uniform[key(r)] for r in rows
            if r.get("layout") == "adaptive" and not r["impl"].startswith("numpy") and key(r) in uniform}


def run(*, quick: bool = False, device: str = "cpu", threads=None, repeats=None, points: int | None = None,
        numpy_points: int | None = None, out_rows: bool = False) -> list[dict]:
    """Records ``{"benchmark": "query" | "query_shade", "weights", "points", "layout", "impl", "threads", ...}``.

    :func:`bench`'s rows on the CPU (and, with ``device="cuda"``, on CUDA) at ``points`` query points
    (default 4M; CUDA 64M); each Warp query record carries ``ratio_vs_numpy`` against the float64 numpy
    record of its weights and layout, and an adaptive one ``ratio_vs_uniform`` against the uniform
    layout's same row. ``threads`` keeps only those Warp CPU thread counts.
    """
    count = points or (20_000 if quick else 4_000_000)
    numpy_count = numpy_points or (5_000 if quick else 200_000)
    repeats = repeats or (2 if quick else 7)
    rows = bench("cpu", count, numpy_count, repeats, True, out_rows=out_rows)
    if str(device).startswith("cuda"):
        cuda_count = points or (100_000 if quick else 64_000_000)
        rows += [r for r in bench(device, cuda_count, numpy_count, repeats, True, out_rows=out_rows)
                 if not r["impl"].startswith("numpy")]
    if threads is not None:
        rows = [r for r in rows if r["impl"] != "warp cpu" or r["threads"] in threads]
    return as_records(rows)


def as_records(rows: list[dict]) -> list[dict]:
    """:func:`bench`'s rows as records (``value`` in Mpoint/s, with their ratios)."""
    base = {(r["weights"], r.get("layout", "uniform")): r["per_second"] for r in rows if r["impl"].startswith("numpy")}
    vs_uniform = uniform_ratios(rows)
    records = []
    for r in rows:
        rec = {"benchmark": "query" if r["stage"] == "irradiance" else "query_shade", "weights": r["weights"],
               "points": r.get("points", "random"), "layout": r.get("layout", "uniform"),
               "impl": r["impl"], "threads": r["threads"], "count": r["count"], "seconds": r["seconds"],
               "value": r["per_second"] / 1e6, "unit": "Mpoint/s"}
        if rec["benchmark"] == "query" and not r["impl"].startswith("numpy"):
            rec["ratio_vs_numpy"] = r["per_second"] / base[(rec["weights"], rec["layout"])]  # numpy's random order
            key = (r["weights"], rec["points"], r["impl"], r["threads"])
            if rec["layout"] == "adaptive" and key in vs_uniform:
                rec["ratio_vs_uniform"] = vs_uniform[key]  # the uniform layout's same row
        records.append(rec)
    return records


def main(argv=None) -> int:
    def add_options(p):
        p.add_argument("--points", type=int, default=None, help="query points (default 4e6 on the CPU, 64e6 on CUDA)")
        p.add_argument("--numpy-points", type=int, default=None, help="points of the numpy reference (default 2e5)")
        p.add_argument("--out-rows", action="store_true", help="also time the Warp rows with a reused out= array")

    return standalone_main(run, __doc__, argv, add_options=add_options, prog="python -m benchmarks.bench_query",
                           options=lambda a: {"points": a.points, "numpy_points": a.numpy_points,
                                              "out_rows": a.out_rows})


if __name__ == "__main__":
    sys.exit(main())
