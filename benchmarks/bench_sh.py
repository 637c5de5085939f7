"""Throughput of SH projection (samples/s) and irradiance evaluation (normals/s).

Warp kernels on the CPU with one and two threads (``launch_split``), or on CUDA, against
the float64 numpy reference, all in one run. Each figure is the median of repeats after
a warm-up call (kernel compilation excluded). Inputs are float32 Warp arrays already on
the device, so the Warp figures are the kernels plus their launch overhead, not host
copies.

    python -m benchmarks.bench_sh [--quick] [--device cpu|cuda] [--orders 2 4] [--json PATH]
"""

from __future__ import annotations

import sys

import numpy as np
import warp as wp

from shprobe import sh
from shprobe._arrays import resolve_device

from ._common import median_time, standalone_main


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
        t = median_time(lambda: projection_numpy(d, v, w, order), repeats, device=dev)
        rows.append(dict(stage="projection", order=order, impl="numpy float64", threads=1, count=samples,
                         seconds=t, per_second=samples / t))
        for threads in thread_options:
            t = median_time(lambda: sh.project_samples(d_w, v_w, w_w, order, threads=threads), repeats,
                            device=dev)
            rows.append(dict(stage="projection", order=order, impl=f"warp {dev.alias}",
                             threads=threads or 0, count=samples, seconds=t, per_second=samples / t))
        t = median_time(lambda: sh.irradiance_f64(coeffs, nrm), repeats, device=dev)
        rows.append(dict(stage="irradiance", order=order, impl="numpy float64", threads=1, count=normals,
                         seconds=t, per_second=normals / t))
        for threads in thread_options:
            t = median_time(lambda: sh.irradiance(coeffs, n_w, threads=threads), repeats, device=dev)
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


def main(argv=None) -> int:
    def add_options(p):
        p.add_argument("--orders", type=int, nargs="+", default=[2, 4], help="SH orders (default 2 4)")

    return standalone_main(run, __doc__, argv, add_options=add_options, prog="python -m benchmarks.bench_sh",
                           options=lambda args: {"orders": args.orders})


if __name__ == "__main__":
    sys.exit(main())
