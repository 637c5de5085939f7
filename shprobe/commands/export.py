"""``shprobe export``: write a baked probe volume in an engine's format (:mod:`shprobe.export`).

``shprobe export V.npz --format F -o OUT`` writes OUT (and, for the texture formats, its textures
beside it as ``<stem>.<part>.exr``) atomically: on any error nothing is written. A volume of a higher
order than a 9-coefficient format holds is refused unless ``--truncate``.
"""

from __future__ import annotations

import argparse

from shprobe.errors import InvalidArgumentError
from shprobe.export import ApvBands, DdgiEncoding, ExportFormat, ExportOptions, TextureEncoding, export
from shprobe.volume import ProbeVolume


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "export",
        help="write a probe volume for an engine (three.js, glTF, Filament, Godot, Unity, DDGI, 3D textures)",
        description="Convert a baked volume's SH into an engine's convention and write it in that engine's format.",
    )
    p.add_argument("volume", metavar="VOLUME", help="a baked probe volume (.npz)")
    p.add_argument("--format", required=True, choices=[f.value for f in ExportFormat], metavar="FORMAT",
                   help="one of: " + ", ".join(f.value for f in ExportFormat))
    p.add_argument("-o", "--output", required=True, metavar="OUT",
                   help="the file to write (the header of the multi-file formats, whose textures go beside it)")
    p.add_argument("--truncate", action="store_true",
                   help="drop SH bands above what the format holds instead of refusing the volume")
    p.add_argument("--at", nargs=3, type=float, default=None, metavar=("X", "Y", "Z"),
                   help="world point, metres, of the single probe (threejs, gltf-ibl, filament); "
                        "default: every probe (threejs) or the centre of the probes' bounds")
    p.add_argument("--apv-bands", choices=[b.value for b in ApvBands], default=ApvBands.L2.value,
                   help="APV texture set of unity-apv (default l2)")
    p.add_argument("--raw", action="store_true",
                   help="3D textures (unity-apv, texture3d) as raw little-endian float32 instead of EXR")
    p.add_argument("--ddgi-texels", type=int, default=6, metavar="N",
                   help="interior texels per side of each probe's DDGI irradiance map (default 6)")
    p.add_argument("--ddgi-encoding", choices=[e.value for e in DdgiEncoding], default=DdgiEncoding.RTXGI.value,
                   help="what the DDGI atlases hold: rtxgi (as RTXGI decodes them, the default) or linear")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    flags = {"point": "--at", "ddgi_irradiance_texels": "--ddgi-texels"}
    try:
        options = ExportOptions(truncate=args.truncate, point=None if args.at is None else tuple(args.at),
                                apv_bands=args.apv_bands, ddgi_irradiance_texels=args.ddgi_texels,
                                ddgi_encoding=args.ddgi_encoding,
                                texture_encoding=TextureEncoding.RAW if args.raw else TextureEncoding.EXR)
    except InvalidArgumentError as exc:
        if exc.argument in flags:
            raise InvalidArgumentError(flags[exc.argument], exc.problem) from None
        raise
    volume = ProbeVolume.load(args.volume)
    try:
        files = export(volume, args.output, args.format, options)
    except InvalidArgumentError as exc:
        if exc.argument == "order":
            raise InvalidArgumentError(f"--format {args.format}", exc.problem) from None
        raise
    extra = f" and {len(files) - 1} texture file(s) beside it" if len(files) > 1 else ""
    print(f"wrote {files[0]}{extra}: {args.format}, {volume.probe_count} probes of order {volume.order}")
    return 0
