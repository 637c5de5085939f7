"""Building CUDA kernels without a GPU: Warp's bundled NVRTC compiles a module to PTX."""

from __future__ import annotations

from pathlib import Path

import warp as wp


def can_build_cuda() -> bool:
    """Whether this Warp can build CUDA modules ahead of time (it has NVRTC; no GPU is needed)."""
    if not hasattr(wp, "compile_aot_module"):
        return False
    wp.init()
    try:
        from warp._src.context import runtime
    except ImportError:  # Warp releases before the _src layout
        from warp.context import runtime
    return getattr(runtime, "toolkit_version", None) is not None


def build_ptx(kernel, directory: Path, arch: int = 90) -> str:
    """The PTX of ``kernel``'s whole module, built for ``sm_<arch>``."""
    (ptx,) = wp.compile_aot_module(kernel.module, arch=arch, module_dir=directory, use_ptx=True)
    return Path(ptx).read_text()
