"""Throughput of SH projection (samples/s) and irradiance evaluation (normals/s).

Warp kernels on the CPU with one and two threads (``launch_split``), or on CUDA, against
the float64 numpy reference, all in one run. Each figure is the median of repeats after
a warm-up call (kernel compilation excluded). Inputs are float32 Warp arrays already on
the device, so the Warp figures are the kernels plus their launch overhead, not host
copies.

    python benchmarks/bench_sh.py [--quick] [--device cpu|cuda] [--orders 2,4] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import warp as wp

from shprobe import sh
from shprobe._arrays import resolve_device
from shprobe._io import atomic_path
from shprobe.errors import ShprobeError


def median_time(fn, repeats: int) -> float:
    fn()  # warm-up: compiles and loads the kernel
    if hasattr(wp, "synchronize"):
        wp.synchronize()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        wp.synchronize()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def projection_numpy(d, v, w, order):
    return sh.eval_basis_f64(d, order).T @ (v * w[:, None])


def bench(device_name: str, orders: list[int], samples: int, normals: int, repeats: int) -> list[dict]:
    dev = resolve_device(device_name)
    rng = np.random.default_rng(0)
    d = rng.normal(size=(samples, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    v = rng.random((samples, 3))
    w = np.full(samples, 4 * np.pi / samples)
    nrm = rng.normal(size=(normals, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    d_w = wp.array(d.astype(np.float32), dtype=wp.vec3, device=dev)
    v_w = wp.array(v.astype(np.float32), dtype=wp.float32, device=dev)
    w_w = wp.array(w.astype(np.float32), dtype=wp.float32, device=dev)
    n_w = wp.array(nrm.astype(np.float32), dtype=wp.vec3, device=dev)
    thread_options = [None] if dev.is_cuda else [1, 2]
    rows = []
    for order in orders:
        coeffs = projection_numpy(d, v, w, order)
        t = median_time(lambda: projection_numpy(d, v, w, order), repeats)
        rows.append(dict(stage="projection", order=order, impl="numpy float64", threads=1, count=samples,
                         seconds=t, per_second=samples / t))
        for threads in thread_options:
            t = median_time(lambda: sh.project_samples(d_w, v_w, w_w, order, threads=threads), repeats)
            rows.append(dict(stage="projection", order=order, impl=f"warp {dev.alias}",
                             threads=threads or 0, count=samples, seconds=t, per_second=samples / t))
        t = median_time(lambda: sh.irradiance_f64(coeffs, nrm), repeats)
        rows.append(dict(stage="irradiance", order=order, impl="numpy float64", threads=1, count=normals,
                         seconds=t, per_second=normals / t))
        for threads in thread_options:
            t = median_time(lambda: sh.irradiance(coeffs, n_w, threads=threads), repeats)
            rows.append(dict(stage="irradiance", order=order, impl=f"warp {dev.alias}",
                             threads=threads or 0, count=normals, seconds=t, per_second=normals / t))
    return rows


def run(*, quick: bool = False, device: str = "cpu", threads: list[int] | None = None, repeats: int | None = None,
        orders=(2, 4)) -> list[dict]:
    """Records ``{"benchmark": "sh_projection" | "sh_irradiance", "impl", "threads", "value", "unit", ...}``.

    Warp on the CPU (one and two threads, or ``threads``) and, with ``device="cuda"``, on
    CUDA; each Warp record carries ``ratio_vs_numpy`` against the float64 numpy record of
    the same stage and order from the same run.
    """
    n = 20_000 if quick else 1_000_000
    repeats = repeats or (3 if quick else 7)
    rows = []
    devices = ["cpu"] + ([device] if str(device).startswith("cuda") else [])
    for k, dev in enumerate(devices):
        part = bench(dev, list(orders), n, n, repeats)
        if threads is not None and dev == "cpu":
            part = [r for r in part if r["impl"].startswith("numpy") or r["threads"] in threads]
        if k > 0:
            part = [r for r in part if not r["impl"].startswith("numpy")]
        rows += part
    base = {(r["stage"], r["order"]): r["per_second"] for r in rows if r["impl"].startswith("numpy")}
    records = []
    for r in rows:
        rec = {"benchmark": f"sh_{r['stage']}", "order": r["order"], "impl": r["impl"], "threads": r["threads"],
               "count": r["count"], "seconds": r["seconds"], "value": r["per_second"] / 1e6,
               "unit": "Msample/s" if r["stage"] == "projection" else "Mnormal/s"}
        if not r["impl"].startswith("numpy"):
            rec["ratio_vs_numpy"] = r["per_second"] / base[(r["stage"], r["order"])]
        records.append(rec)
    return records


def print_table(rows: list[dict]) -> None:
    base = {(r["stage"], r["order"]): r["per_second"] for r in rows if r["impl"].startswith("numpy")}
    print(f"{'stage':<11} {'order':>5} {'implementation':<16} {'threads':>7} {'count':>9} "
          f"{'median s':>10} {'items/s':>12} {'vs numpy':>9}")
    for r in rows:
        threads = "-" if r["threads"] == 0 else str(r["threads"])
        ratio = r["per_second"] / base[(r["stage"], r["order"])]
        print(f"{r['stage']:<11} {r['order']:>5} {r['impl']:<16} {threads:>7} {r['count']:>9} "
              f"{r['seconds']:>10.5f} {r['per_second']:>12.4g} {ratio:>8.2f}x")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--device", default="cpu", help="Warp device (cpu or cuda); default cpu")
    p.add_argument("--orders", default="2,4", help="comma-separated SH orders (default 2,4)")
    p.add_argument("--samples", type=int, default=1_000_000, help="projection samples (default 1e6)")
    p.add_argument("--normals", type=int, default=1_000_000, help="irradiance normals (default 1e6)")
    p.add_argument("--repeats", type=int, default=7, help="timed repeats after the warm-up (default 7)")
    p.add_argument("--quick", action="store_true", help="tiny sizes and 3 repeats (a smoke run)")
    p.add_argument("--json", type=Path, default=None, metavar="PATH", help="also write the results as JSON")
    args = p.parse_args(argv)
    if args.quick:
        args.samples, args.normals, args.repeats = 20_000, 20_000, 3
    orders = [int(o) for o in args.orders.split(",") if o.strip()]
    try:
        rows = bench(args.device, orders, args.samples, args.normals, args.repeats)
    except ShprobeError as exc:
        print(f"bench_sh: error: {exc}", file=sys.stderr)
        return 2
    print_table(rows)
    if args.json is not None:
        doc = {
            "benchmark": "bench_sh",
            "device": str(resolve_device(args.device)),
            "machine": platform.processor() or platform.machine(),
            "python": sys.version.split()[0],
            "warp": wp.__version__,
            "repeats": args.repeats,
            "rows": rows,
        }
        with atomic_path(args.json) as tmp:
            tmp.write_text(json.dumps(doc, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
