"""``shprobe query``: irradiance of a baked probe volume at points read from ``.npy`` files.

Reads ``--points`` and ``--normals`` (``[N, 3]`` arrays, optional ``--view-dirs``), blends
the volume's probes as :func:`shprobe.query.irradiance` does (through the volume's per-probe
irradiance encoding when it stores one, unless ``--sh``) and writes ``[N, 3]`` float32
irradiance (W/m^2) to ``-o`` atomically: on any error nothing is written.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np

from ..blend import add_blend_arguments, blend_from_args
from ..errors import InvalidArgumentError, ShprobeFileError
from ..query import irradiance
from ..volume import ProbeVolume
from .._io import atomic_path
from ._progress import rgb_text


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "query",
        help="irradiance of a probe volume at points (.npy in, .npy out)",
        description="Blend a baked probe volume's SH at points facing normals and write the irradiance.",
    )
    p.add_argument("volume", metavar="VOLUME", help="a baked probe volume (.npz)")
    p.add_argument("--points", required=True, metavar="P.npy", help="[N, 3] world positions, metres")
    p.add_argument("--normals", required=True, metavar="N.npy", help="[N, 3] surface normals (need not be unit)")
    p.add_argument("--view-dirs", metavar="V.npy", help="[N, 3] directions towards the viewer (enables the view bias)")
    p.add_argument("-o", "--output", required=True, metavar="E.npy", help="[N, 3] float32 irradiance, W/m^2")
    add_blend_arguments(p)
    p.add_argument("--sh", action="store_true",
                   help="blend the SH coefficients even when the volume stores an irradiance encoding")
    p.add_argument("--device", default="cpu", metavar="cpu|cuda", help="Warp device (default cpu)")
    p.add_argument("--threads", type=int, default=None, metavar="T", help="CPU threads (default: every core)")
    p.set_defaults(func=run)


def _load_npy(path: str, option: str) -> np.ndarray:
    p = Path(path)
    if not p.is_file():
        raise ShprobeFileError(p, f"no such file (given to {option})")
    try:
        a = np.load(p, allow_pickle=False)
    except (OSError, ValueError, EOFError) as exc:
        raise ShprobeFileError(p, f"not a readable .npy array ({exc})") from None
    if not isinstance(a, np.ndarray):
        raise ShprobeFileError(p, "holds several arrays (.npz); give a single-array .npy")
    return a


def run(args: argparse.Namespace) -> int:
    blend = blend_from_args(args)  # a bad bias names its flag before any file is read
    volume = ProbeVolume.load(args.volume)
    if args.sh and volume.encoding is not None:
        volume = dataclasses.replace(volume, encoding=None, encoded=None)
    arrays = {}
    for option, attr in (("--points", "points"), ("--normals", "normals"), ("--view-dirs", "view_dirs")):
        path = getattr(args, attr)
        arrays[attr] = None if path is None else _load_npy(path, option)
    try:
        e = irradiance(volume, arrays["points"], arrays["normals"], view_dirs=arrays["view_dirs"], blend=blend,
                       device=args.device, threads=args.threads)
    except InvalidArgumentError as exc:
        files = {"points": "--points", "normals": "--normals", "view_dirs": "--view-dirs"}
        if exc.argument in files:  # the option and the file it named
            raise InvalidArgumentError(f"{files[exc.argument]} {getattr(args, exc.argument)}", exc.problem) from None
        if exc.argument == "threads":
            raise InvalidArgumentError("--threads", exc.problem) from None
        raise
    out = Path(args.output)
    with atomic_path(out, suffix=".npy") as tmp:
        with open(tmp, "wb") as f:
            np.save(f, np.asarray(e, dtype=np.float32))
    mean = f"{rgb_text(np.asarray(e, dtype=np.float64).mean(axis=0))} W/m^2" if e.shape[0] else "-"
    source = "" if volume.encoding is None else f" (from its {volume.encoding.value} encoding)"
    print(f"wrote {out}: {e.shape[0]} points, mean irradiance {mean}{source}")
    return 0
