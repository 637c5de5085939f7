"""What the command line says while it works: a note when Warp compiles kernels, and numbers
written to be read (:func:`number_text`, :func:`rgb_text`, :func:`percent_text`).

Warp compiles each kernel module the first time it is used and keeps the binary in its
kernel cache (``~/.cache/warp`` unless ``WARP_CACHE_PATH`` says otherwise); later runs load
it in milliseconds. A first run can spend a minute compiling before any output appears, so
:func:`announce_compiles` prints :data:`COMPILE_MESSAGE` on stderr once, at the moment Warp
starts compiling a module that is not in the cache. Loading a cached module prints nothing.
"""

from __future__ import annotations

import contextlib
import functools
import importlib
import math
import sys
import threading
from typing import Callable, Iterable, Iterator, SupportsFloat, TextIO

from tqdm import tqdm

__all__ = ["COMPILE_MESSAGE", "announce_compiles", "number_text", "rgb_text", "percent_text"]

COMPILE_MESSAGE = "compiling Warp kernels (first run only)..."

#: Functions of Warp's build module that run the compiler (one per backend); Warp calls them
#: only for a module whose binary is not in the kernel cache.
_COMPILER_ENTRY_POINTS = ("build_cpu", "build_cuda")


def _warp_build_module():
    """Warp's build module (``warp._src.build``; ``warp.build`` in older releases), or None."""
    for name in ("warp._src.build", "warp.build"):
        try:
            module = importlib.import_module(name)
        except ImportError:
            continue
        if any(callable(getattr(module, f, None)) for f in _COMPILER_ENTRY_POINTS):
            return module
    return None


@contextlib.contextmanager
def announce_compiles(stream: TextIO | None = None, *, write: Callable[[str], None] | None = None) -> Iterator[dict]:
    """While active, print :data:`COMPILE_MESSAGE` (to ``stream``, default stderr) the first time
    Warp compiles a kernel module.

    Yields a dict whose ``"compiled"`` entry counts the modules compiled inside the block.
    ``write`` replaces the printing (it receives the message). Where Warp's build functions are
    not found (a Warp release that moved them), nothing is printed and the count stays 0.
    Nested uses print once.
    """
    state = {"compiled": 0}
    module = _warp_build_module()
    if module is None:
        yield state
        return
    lock = threading.Lock()

    def say(message: str) -> None:
        if write is not None:
            write(message)
            return
        out = stream if stream is not None else sys.stderr
        tqdm.write(message, file=out)  # above any progress bar on the same stream
        out.flush()

    def wrap(original):
        if getattr(original, "_shprobe_announces", False):  # an outer block already announces
            return None

        @functools.wraps(original)
        def build(*args, **kwargs):
            with lock:
                state["compiled"] += 1
                first = state["compiled"] == 1
            if first:
                say(COMPILE_MESSAGE)
            return original(*args, **kwargs)

        build._shprobe_announces = True
        return build

    originals = {}
    for name in _COMPILER_ENTRY_POINTS:
        original = getattr(module, name, None)
        if callable(original):
            wrapped = wrap(original)
            if wrapped is not None:
                originals[name] = original
                setattr(module, name, wrapped)
    try:
        yield state
    finally:
        for name, original in originals.items():
            setattr(module, name, original)


def number_text(value: SupportsFloat, digits: int = 3) -> str:
    """``value`` to ``digits`` significant digits (``0.0123``, ``1.23e+05``; ``-`` for NaN)."""
    v = float(value)
    if math.isnan(v):
        return "-"
    if v == 0.0:
        return "0"
    return f"{v:.{digits}g}"


def rgb_text(values: Iterable[SupportsFloat], digits: int = 3) -> str:
    """An RGB triple as ``[0.123, 0.0456, 1.2]``, each to ``digits`` significant digits."""
    return "[" + ", ".join(number_text(v, digits) for v in values) + "]"


def percent_text(fraction: SupportsFloat, digits: int = 3) -> str:
    """A fraction as a percentage to ``digits`` significant digits (``12.3%``, ``0.0412%``)."""
    v = float(fraction)
    if not math.isfinite(v):
        return "-"
    return f"{number_text(100.0 * v, digits)}%"
