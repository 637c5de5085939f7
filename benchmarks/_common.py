"""Timing and machine description shared by the benchmarks.

Every figure is the median of ``repeats`` timed calls after one untimed warm-up call
(Warp module compilation and loading, BVH builds), with the Warp device synchronised
inside the timed region.
"""

from __future__ import annotations

import os
import platform
import statistics
import sys
import time


def median_time(fn, repeats: int, *, warmup: bool = True, device=None) -> float:
    """Median wall time of ``fn()`` over ``repeats`` calls (seconds), after a warm-up call."""
    import warp as wp

    def call():
        fn()
        if device is not None:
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
    import warp as wp

    try:
        from importlib.metadata import version

        embreex_version = version("embreex")
    except Exception:  # noqa: BLE001 - an absent embreex is reported, not fatal
        embreex_version = None
    gpus = []
    try:
        gpus = [d.name for d in wp.get_cuda_devices()]
    except Exception:  # noqa: BLE001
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


#: embreex is always timed on one and two threads (the figures' anchors).
EMBREE_THREADS = (1, 2)


_SCENES: dict = {}


def load_scene(name: str):
    """A built-in scene, built once per process (the benchmarks only read it)."""
    if name not in _SCENES:
        from shprobe.scenes import load

        _SCENES[name] = load(name)
    return _SCENES[name]
