"""``shprobe sh``: project an environment map onto spherical harmonics and report the error.

Prints the coefficients (a table, or JSON with the conventions named), optionally writes
the SH irradiance as a lat-long EXR, and reports the truncation error of the SH
irradiance against a float64 cosine convolution of the map. With ``--encoding NAME|all``
it measures the irradiance encodings of :mod:`shprobe.encodings` side by side instead.
"""

from __future__ import annotations

import argparse
import json
import math
import sys

import numpy as np

from .. import conventions as cv
from .. import encodings as enc
from .. import sh
from .._arrays import DeviceLike
from ..encodings import ERROR_NORMALS, REFERENCE_HEIGHT, REFERENCE_WIDTH
from ..envmap import load_latlong, projection_image
from ..errors import InvalidArgumentError
from ..imageio import write_exr
from ._progress import number_text, percent_text, rgb_text

#: What the error is measured against, as the JSON output names it.
REFERENCE_TEXT = ("float64 cosine convolution of the map, its texels gathered into "
                  f"{REFERENCE_WIDTH}x{REFERENCE_HEIGHT} lat-long cells, each a point light carrying the cell's "
                  "first moment; luminance")


def truncation_error(coeffs: np.ndarray, image: np.ndarray, *, device: DeviceLike = None) -> dict:
    """Mean and max of ``|E_sh - E| / mean(E)`` in luminance over :data:`ERROR_NORMALS` normals.

    ``E`` is :func:`shprobe.encodings.reference_irradiance` of ``image`` (a cell-moment convolution,
    right for a sun too, where a box-downsampled copy moves it by up to half a cell); ``E_sh`` the
    irradiance of ``coeffs``.
    """
    normals = sh.fibonacci_sphere(ERROR_NORMALS)
    e_ref = enc.reference_irradiance(image, normals)
    e_sh = np.asarray(sh.irradiance(coeffs, normals, device=device), dtype=np.float64)
    summary = enc.error_summary(e_sh, e_ref)
    return {"mean": summary["mean"], "max": summary["max"], "normals": ERROR_NORMALS, "reference": REFERENCE_TEXT,
            "min_irradiance_sh": summary["min_irradiance"]}


def _conventions() -> dict:
    return {
        "basis": "real orthonormal SH, no Condon-Shortley phase, polynomials in world x, y, z "
        "(Y(1,-1) = 0.488603 y, Y(1,0) = 0.488603 z, Y(1,1) = 0.488603 x)",
        "index": "l*(l+1) + m",
        "coefficients": "radiance projections L_lm = integral L(w) Y_lm(w) dw, not pre-scaled",
        "irradiance": "E(n) = sum A_l L_lm Y_lm(n), A_0 = pi, A_1 = 2 pi/3, A_2 = pi/4",
        "frame": "+y up, right-handed (glTF); lat-long centre looks along -z",
        "units": "linear RGB radiance, W/(sr m^2)",
    }


def _irradiance_map(irradiance_at, width: int) -> np.ndarray:
    """A lat-long ``[width // 2, width, C]`` map of ``irradiance_at(directions [N, 3]) -> [N, C]``."""
    height = max(1, width // 2)
    dirs = cv.latlong_texel_directions(height, width).reshape(-1, 3)
    e = np.asarray(irradiance_at(dirs), dtype=np.float32)
    return e.reshape(height, width, -1)


def run(args: argparse.Namespace) -> int:
    if args.irradiance_width < 2:
        raise InvalidArgumentError("--irradiance-width", f"must be at least 2, got {args.irradiance_width}")
    if args.encoding is not None:
        return _run_encodings(args)
    order = 2 if args.order is None else args.order
    if not 0 <= order <= sh.MAX_ORDER:
        raise InvalidArgumentError("--order", f"must be in 0..{sh.MAX_ORDER}, got {order}")
    image, name = load_latlong(args.envmap)
    # a map of few texels is projected from a copy with its texels repeated (the same light)
    fine = projection_image(image)
    coeffs = sh.project_latlong(fine, order, device=args.device)
    kind = sh.WindowKind(args.window)
    cutoff = None
    if kind is sh.WindowKind.AUTO:
        cutoff = sh.auto_window_cutoff(coeffs, target=sh.WindowTarget.IRRADIANCE)
        coeffs = sh.window(coeffs, sh.WindowKind.LANCZOS, cutoff=cutoff) if math.isfinite(cutoff) else coeffs
    elif kind is not sh.WindowKind.NONE:
        cutoff = float(order + 1)
        coeffs = sh.window(coeffs, kind)
    err = truncation_error(coeffs, fine, device=args.device)

    if args.irradiance_out:
        emap = _irradiance_map(lambda dirs: sh.irradiance(coeffs, dirs, device=args.device), args.irradiance_width)
        write_exr(args.irradiance_out, emap)

    window_info = {"kind": kind.value, "cutoff": None if cutoff is None or not math.isfinite(cutoff) else cutoff}
    if args.json:
        doc = {
            "source": name,
            "image_size": [int(image.shape[1]), int(image.shape[0])],
            "order": order,
            "window": window_info,
            "channels": ["R", "G", "B"][: coeffs.shape[1]] if coeffs.shape[1] <= 3 else None,
            "conventions": _conventions(),
            "coefficients": [
                {"l": l, "m": m, "index": cv.sh_index(l, m), "value": [float(v) for v in coeffs[cv.sh_index(l, m)]]}
                for l in range(order + 1) for m in range(-l, l + 1)
            ],
            "truncation_error": err,
        }
        if args.irradiance_out:
            doc["irradiance_out"] = str(args.irradiance_out)
        json.dump(doc, sys.stdout, indent=2)
        sys.stdout.write("\n")
        if args.irradiance_out:  # stdout holds only the JSON document
            print(f"wrote {args.irradiance_out}", file=sys.stderr)
        return 0

    out = sys.stdout
    out.write(f"{name}: {image.shape[1]}x{image.shape[0]} lat-long, SH order {order} ({cv.coeff_count(order)} coefficients)\n")
    if kind is sh.WindowKind.AUTO and window_info["cutoff"] is None:
        out.write("window: auto (none needed, the plain expansion is non-negative)\n")
    elif kind is not sh.WindowKind.NONE:
        out.write(f"window: {kind.value}, cutoff {cutoff:.4g} bands\n")
    out.write("radiance projections L_lm (real SH, no Condon-Shortley phase, +y up):\n")
    out.write(f"  {'l':>2} {'m':>3} {'index':>5} {'R':>12} {'G':>12} {'B':>12}\n")
    for l in range(order + 1):
        for m in range(-l, l + 1):
            k = cv.sh_index(l, m)
            vals = " ".join(f"{v:12.6g}" for v in coeffs[k])
            out.write(f"  {l:>2} {m:>3} {k:>5} {vals}\n")
    out.write(
        f"irradiance truncation error over {err['normals']} normals (|E_sh - E| / mean E, luminance): "
        f"mean {percent_text(err['mean'])}, max {percent_text(err['max'])}\n"
    )
    if err["min_irradiance_sh"] < 0:
        out.write(f"note: the SH irradiance goes negative (min {number_text(err['min_irradiance_sh'])} W/m^2); "
                  "try --window auto\n")
    if args.irradiance_out:
        out.write(f"wrote {args.irradiance_out}\n")
    return 0


def _encoding_kinds(name: str) -> list[enc.EncodingKind]:
    if name == "all":
        return list(enc.EncodingKind)
    try:
        return [enc.EncodingKind(name)]
    except ValueError:
        raise InvalidArgumentError("--encoding", f"must be all or one of {[k.value for k in enc.EncodingKind]}, "
                                   f"got {name!r}") from None


def _encoding_row(kind: enc.EncodingKind, light: enc.Radiance, normals: np.ndarray, e_ref: np.ndarray,
                  device) -> tuple[enc.Encoding, dict]:
    encoding = enc.encode(kind, light, device=device)
    err = enc.error_summary(np.asarray(encoding.irradiance(normals, device=device), dtype=np.float64), e_ref)
    axes, halves, radiance = encoding.caps()
    row = {"encoding": kind.value, "floats": encoding.floats, "floats_per_channel": encoding.floats_per_channel,
           "mean": err["mean"], "max": err["max"], "min_irradiance": err["min_irradiance"],
           "params": [float(v) for v in encoding.params]}
    if kind is enc.EncodingKind.L2_CAPS:
        row["caps"] = [{"direction": [float(v) for v in d], "half_angle_deg": math.degrees(float(a)),
                        "radiance": [float(v) for v in r]} for d, a, r in zip(axes, halves, radiance)]
    return encoding, row


def _run_encodings(args: argparse.Namespace) -> int:
    """``--encoding NAME|all``: every encoding's storage and irradiance error, one row each."""
    if args.order is not None or args.window != "none":
        raise InvalidArgumentError("--encoding", "measures whole encodings; leave out --order and --window")
    kinds = _encoding_kinds(args.encoding)
    if args.irradiance_out and len(kinds) != 1:
        raise InvalidArgumentError("--irradiance-out", "needs one encoding, not --encoding all")
    image, name = load_latlong(args.envmap)
    light = enc.Radiance.from_latlong(image, device=args.device)
    normals = sh.fibonacci_sphere(ERROR_NORMALS)
    e_ref = enc.reference_irradiance(light, normals)
    rows = []
    for kind in kinds:
        encoding, row = _encoding_row(kind, light, normals, e_ref, args.device)
        rows.append(row)  # with one kind, ``encoding`` is the one --irradiance-out writes
    if args.irradiance_out:
        write_exr(args.irradiance_out, _irradiance_map(lambda dirs: encoding.irradiance(dirs, device=args.device),
                                                       args.irradiance_width))
    if args.json:
        doc = {"source": name, "image_size": [int(image.shape[1]), int(image.shape[0])], "normals": ERROR_NORMALS,
               "error": "|E - E_ref| / mean(E_ref) in luminance", "reference": REFERENCE_TEXT,
               "conventions": _conventions(), "encodings": rows}
        if args.irradiance_out:
            doc["irradiance_out"] = str(args.irradiance_out)
        json.dump(doc, sys.stdout, indent=2)
        sys.stdout.write("\n")
        if args.irradiance_out:
            print(f"wrote {args.irradiance_out}", file=sys.stderr)
        return 0
    _write_encodings_table(sys.stdout, f"{name}: {image.shape[1]}x{image.shape[0]} lat-long", rows)
    if args.irradiance_out:
        sys.stdout.write(f"wrote {args.irradiance_out}\n")
    return 0


def _write_encodings_table(out, title: str, rows: list[dict]) -> None:
    """One line per encoding (floats, mean and max error), the caps of ``l2+caps`` under it."""
    out.write(f"{title}; irradiance error over {ERROR_NORMALS} normals (|E - E_ref| / mean E_ref, luminance)\n")
    out.write(f"  {'encoding':<16} {'floats':>6} {'per channel':>11} {'mean':>8} {'max':>8}\n")
    for row in rows:
        out.write(f"  {row['encoding']:<16} {row['floats']:>6} {row['floats_per_channel']:>11.4g} "
                  f"{percent_text(row['mean']):>8} {percent_text(row['max']):>8}\n")
        for cap in row.get("caps", []):
            out.write(f"    cap: direction {rgb_text(cap['direction'])}, "
                      f"half-angle {number_text(cap['half_angle_deg'])} deg, "
                      f"radiance {rgb_text(cap['radiance'])} W/(sr m^2)\n")
    out.write(f"E_ref: {REFERENCE_TEXT}\n")


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "sh",
        help="project an environment map onto spherical harmonics",
        description="Project a lat-long environment map (EXR, or the built-in procedural sky) onto "
        "real spherical harmonics, print the coefficients, and report how well the SH "
        "irradiance matches a float64 cosine convolution of the map; or, with --encoding, "
        "measure irradiance encodings (SH, ZH3, L2 with the brightest lights as caps) side by side.",
        epilog="Coefficients are radiance projections L_lm (not pre-multiplied by pi or A_l) in "
        "shprobe's convention: real orthonormal SH without the Condon-Shortley phase on world "
        "x, y, z, index l*(l+1)+m. The error is |E - E_ref| / mean(E_ref) in luminance "
        f"over {ERROR_NORMALS} spherical-Fibonacci normals, E_ref the convolution of the map's texels "
        f"gathered into {REFERENCE_WIDTH}x{REFERENCE_HEIGHT} cells, each a point light with the cell's "
        "first moment (exact wherever a cell is wholly above or below the horizon).",
    )
    p.add_argument("envmap", nargs="?", default=None, metavar="ENVMAP.exr",
                   help="lat-long environment map (OpenEXR); omit for the built-in procedural sky")
    p.add_argument("--order", type=int, default=None, metavar="N",
                   help=f"highest SH band, 0..{sh.MAX_ORDER} (default 2: 9 coefficients)")
    p.add_argument("--encoding", default=None, metavar="NAME",
                   help="instead of the coefficients, a table of irradiance encodings: all, or one of "
                   f"{', '.join(k.value for k in enc.EncodingKind)} (floats stored, mean and max error)")
    p.add_argument("--window", choices=[k.value for k in sh.WindowKind], default="none",
                   help="damp high bands against ringing: hann or lanczos with cutoff order+1, or auto "
                   "(the weakest Lanczos window that keeps the irradiance non-negative); default none")
    p.add_argument("--json", action="store_true", help="print JSON (coefficients, conventions, error) instead of a table")
    p.add_argument("--irradiance-out", metavar="E.exr", default=None,
                   help="write the SH (or the one --encoding's) irradiance E(n) (W/m^2) as a lat-long EXR")
    p.add_argument("--irradiance-width", type=int, default=256, metavar="W",
                   help="width of the irradiance map in texels (height W/2; default 256)")
    p.add_argument("--device", default="cpu", help="Warp device for the kernels (default cpu)")
    p.set_defaults(func=run)
