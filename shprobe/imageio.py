"""Reading and writing images: HDR lat-long maps and renders as OpenEXR, previews as PNG.

EXR goes through the OpenEXR Python bindings (any compression OpenEXR reads, half or
float channels, RGB or RGBA); PNG through Pillow. Images are ``[H, W, C]`` float32,
row 0 at the top (see :mod:`shprobe.conventions` for the lat-long mapping).
"""

from __future__ import annotations

import contextlib
import io
import os
import sys
import tempfile
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from ._io import atomic_path
from .errors import ImageError, InvalidArgumentError

__all__ = ["read_exr", "write_exr", "write_png", "tonemap", "NEGATIVE_TOLERANCE", "MAX_TEXEL"]

#: Negative texels down to ``-NEGATIVE_TOLERANCE * mean(image)`` are treated as lossy-codec
#: ringing and clamped to zero by :func:`read_exr`; anything more negative is an error.
NEGATIVE_TOLERANCE = 0.05

#: Largest texel magnitude :func:`read_exr` accepts: float32's largest value over 2^32, so that
#: sums over billions of texels or samples (projections, sampling tables, Monte Carlo
#: estimates) stay finite in float32. Real radiance is far below it (the sun's disc is about
#: 2e7 W/(sr m^2)).
MAX_TEXEL = float(np.finfo(np.float32).max) / 2.0**32


@contextlib.contextmanager
def _library_output():
    """Collect what a native library prints while the block runs (file descriptors 1 and 2, and
    Python's ``sys.stdout`` and ``sys.stderr``, which bindings print warnings to) instead of
    letting it reach the terminal. Yields a list that holds the collected text afterwards."""
    collected: list[str] = []
    saved: list[tuple[int, int]] = []
    sink = None
    try:
        sink = tempfile.TemporaryFile(mode="w+b")
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(Exception):
                stream.flush()
        for fd in (1, 2):
            try:
                saved.append((fd, os.dup(fd)))
                os.dup2(sink.fileno(), fd)
            except OSError:
                pass
    except OSError:
        pass
    py_out, py_err = io.StringIO(), io.StringIO()
    try:
        with contextlib.redirect_stdout(py_out), contextlib.redirect_stderr(py_err):
            yield collected
    finally:
        for fd, copy in reversed(saved):
            with contextlib.suppress(OSError):
                os.dup2(copy, fd)
            with contextlib.suppress(OSError):
                os.close(copy)
        native = b""
        if sink is not None:
            with contextlib.suppress(OSError):
                sink.seek(0)
                native = sink.read()
            sink.close()
        # the native library's own lines first: they carry its error code and the detail
        collected.append(native.decode("utf-8", "replace") + py_out.getvalue() + py_err.getvalue())


def _library_reason(text: str, path: Path, fallback: str) -> str:
    """The first line the library printed, without the file name it starts with, else ``fallback``."""
    for line in text.splitlines():
        line = line.strip()
        for prefix in (f"{path}: ", f"{path.name}: ", "Warning: "):
            if line.startswith(prefix):
                line = line[len(prefix):]
        if line:
            return line
    return fallback


def read_exr(path: str | os.PathLike, *, allow_negative: bool = False) -> np.ndarray:
    """Read an EXR image as ``[H, W, 3]`` float32 linear RGB (alpha is dropped).

    A single luminance channel (``Y``) is broadcast to RGB. Raises :class:`ImageError`
    for a missing file, a file that is not an EXR, a truncated or corrupt one (what the
    OpenEXR library prints about it goes into the message, not to the terminal), missing
    colour channels, or NaN, infinite, too large (beyond :data:`MAX_TEXEL`) or (unless
    ``allow_negative``) clearly negative texels; the slightly negative texels that lossy
    codecs produce are clamped to zero (see :data:`NEGATIVE_TOLERANCE`).
    """
    import OpenEXR

    p = Path(path)
    if not p.exists():
        raise ImageError(p, "no such file")
    if not p.is_file():
        raise ImageError(p, "not a regular file")
    printed: list[str] = []
    channels = None
    failure = None
    with _library_output() as printed:
        try:
            is_exr = OpenEXR.isOpenExrFile(str(p))
        except Exception:
            is_exr = False
        if is_exr:
            try:
                with OpenEXR.File(str(p), separate_channels=True) as f:
                    channels = {name: np.asarray(ch.pixels) for name, ch in f.channels().items()}
            except Exception as exc:
                failure = str(exc) or type(exc).__name__
    said = printed[0] if printed else ""
    if not is_exr:
        raise ImageError(p, "not an OpenEXR file")
    if failure is not None:
        raise ImageError(p, f"cannot read EXR, truncated or corrupt: {_library_reason(said, p, failure)}")
    if "exception" in said.lower() or "error" in said.lower():
        # the bindings report a failed pixel read as a printed warning and go on with what they have
        reason = _library_reason(said, p, "unreadable pixel data")
        raise ImageError(p, f"cannot read EXR, truncated or corrupt: {reason}")

    # Channel names may carry a layer prefix ("diffuse.R"); take the unprefixed ones first.
    def find(c: str):
        if c in channels:
            return channels[c]
        for name, px in channels.items():
            if name.rsplit(".", 1)[-1] == c:
                return px
        return None

    rgb = [find(c) for c in "RGB"]
    if any(c is None for c in rgb):
        y = find("Y")
        if y is None:
            raise ImageError(p, f"no R, G, B or Y channels (has {sorted(channels)})")
        rgb = [y, y, y]
    img = np.stack([np.asarray(c, dtype=np.float32) for c in rgb], axis=-1)
    if img.ndim != 3 or img.shape[0] == 0 or img.shape[1] == 0:
        raise ImageError(p, f"unexpected image shape {img.shape}")
    bad = ~np.isfinite(img)
    if bad.any():
        j, i, _ = np.argwhere(bad)[0]
        raise ImageError(p, f"{int(bad.any(axis=-1).sum())} texel(s) are NaN or infinite (first at row {j}, column {i})")
    huge = np.abs(img) > MAX_TEXEL
    if huge.any():
        j, i, _ = np.argwhere(huge)[0]
        worst = float(np.abs(img[j, i]).max())
        raise ImageError(p, f"{int(huge.any(axis=-1).sum())} texel(s) exceed {MAX_TEXEL:.3g} in magnitude, too large "
                            f"for float32 arithmetic (first at row {j}, column {i}: {worst:.3g})")
    if not allow_negative and (img < 0).any():
        # Lossy EXR codecs (DWA, B44) ring slightly below zero near sharp edges; such
        # texels are clamped. A negative texel beyond that tolerance is corrupt data.
        tolerance = NEGATIVE_TOLERANCE * max(float(img.mean(dtype=np.float64)), 1e-12)
        neg = img < -tolerance
        if neg.any():
            j, i, _ = np.argwhere(neg)[0]
            raise ImageError(
                p,
                f"{int(neg.any(axis=-1).sum())} texel(s) are negative beyond codec ringing "
                f"(first at row {j}, column {i}: {img[j, i].tolist()})",
            )
        np.maximum(img, 0.0, out=img)
    return np.ascontiguousarray(img)


def write_exr(path: str | os.PathLike, image: ArrayLike, *, half: bool = False) -> Path:
    """Write ``[H, W, 3]`` (or ``[H, W, 4]``) linear image to an EXR file, atomically.

    ``half`` stores 16-bit floats. ZIP compression, lossless. A failed write (a full disk)
    raises :class:`ImageError` naming ``path`` and leaves it as it was.
    """
    import OpenEXR

    img = np.asarray(image, dtype=np.float32)
    if img.ndim != 3 or img.shape[2] not in (3, 4):
        raise InvalidArgumentError("image", f"must have shape [H, W, 3|4], got {list(img.shape)}")
    if half:
        img = img.astype(np.float16)
    names = "RGBA"[: img.shape[2]]
    channels = {c: np.ascontiguousarray(img[..., k]) for k, c in enumerate(names)}
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    target = Path(path)
    with atomic_path(target, suffix=".exr") as tmp:
        try:
            with _library_output():
                with OpenEXR.File(header, channels) as f:
                    f.write(str(tmp))
        except OSError:
            raise
        except Exception as exc:  # the bindings raise RuntimeError for a failed write (a full disk)
            reason = (str(exc) or type(exc).__name__).replace(f' "{tmp}"', "").replace(str(tmp), "the file").strip()
            raise ImageError(target, f"cannot write EXR ({reason})") from None
    return target


def tonemap(image: ArrayLike, *, exposure: float = 0.0, operator: str = "aces") -> np.ndarray:
    """Tone-map linear RGB to display sRGB in [0, 1].

    ``exposure`` in stops; ``operator`` one of ``"clamp"``, ``"reinhard"``, ``"aces"``
    (Narkowicz's fit of the ACES filmic curve). The sRGB transfer function is applied last.
    """
    exposure = float(exposure)
    if not -64.0 <= exposure <= 64.0:  # also rejects NaN
        raise InvalidArgumentError("exposure", f"must be a number of stops in [-64, 64], got {exposure}")
    x = np.asarray(image, dtype=np.float64)[..., :3] * (2.0 ** exposure)
    if operator == "clamp":
        y = x
    elif operator == "reinhard":
        y = x / (1.0 + x)
    elif operator == "aces":
        y = (x * (2.51 * x + 0.03)) / (x * (2.43 * x + 0.59) + 0.14)
    else:
        raise InvalidArgumentError("operator", f"must be clamp, reinhard or aces, got {operator!r}")
    y = np.clip(y, 0.0, 1.0)
    return np.where(y <= 0.0031308, 12.92 * y, 1.055 * np.power(y, 1.0 / 2.4) - 0.055)


def write_png(path: str | os.PathLike, image: ArrayLike, *, exposure: float = 0.0, operator: str = "aces") -> Path:
    """Write a tone-mapped 8-bit PNG of a linear ``[H, W, 3]`` image, atomically."""
    from PIL import Image

    srgb = tonemap(image, exposure=exposure, operator=operator)
    data = np.round(srgb * 255.0).astype(np.uint8)
    target = Path(path)
    with atomic_path(target, suffix=".png") as tmp:
        Image.fromarray(data, mode="RGB").save(tmp, format="PNG")
    return target
