"""``shprobe scene``: inspect scenes (built-in names or files)."""

from __future__ import annotations

import argparse

from shprobe.scenes import names, resolve


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("scene", help="inspect a scene (built-in name, mesh file or manifest)")
    sub = parser.add_subparsers(dest="scene_command", metavar="ACTION", parser_class=type(parser))
    info = sub.add_parser("info", help="print triangles, materials, emitters, environment, sun and bounds")
    info.add_argument("scene", metavar="SCENE", help="a built-in scene name (see `shprobe scene list`) or a path")
    info.set_defaults(func=_info)
    lst = sub.add_parser("list", help="list the built-in scene names")
    lst.set_defaults(func=_list)
    parser.set_defaults(func=lambda args: (parser.print_help(), 2)[1])


def _info(args) -> int:
    scene = resolve(args.scene)  # its loader's warnings print as one line each (shprobe.cli)
    print(scene.summary())
    print(f"fingerprint: {scene.fingerprint()}")
    return 0


def _list(args) -> int:
    for name in names():
        print(name)
    return 0
