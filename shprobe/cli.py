"""The ``shprobe`` command line: one subcommand per stage.

Each subcommand lives in :mod:`shprobe.commands` as a module with ``register(subparsers)``,
which adds its parser and sets ``func``. Errors from bad input are one line on stderr and
exit status 2; an interrupted run exits 130. No traceback reaches the user.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from . import __version__
from .errors import ShprobeError

#: Subcommand modules under shprobe.commands, in the order ``--help`` lists them.
COMMAND_MODULES = ["sh", "scene", "bake", "reference", "render", "query", "validate", "bench"]

EXIT_BAD_INPUT = 2


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (no usage dump) and no traceback."""

    def error(self, message: str):  # noqa: D401 - argparse API
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="shprobe",
        description="Spherical-harmonic light probe volumes: bake with Warp, query, shade, "
        "and validate against an Embree path tracer.",
    )
    parser.add_argument("--version", action="version", version=f"shprobe {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name in COMMAND_MODULES:
        importlib.import_module(f"shprobe.commands.{name}").register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    # A CPU-only machine makes Warp warn about the missing CUDA driver on every run.
    os.environ.setdefault("SHPROBE_WARP_LOG", "error")
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "func", None) is None:
        parser.print_help()
        return EXIT_BAD_INPUT
    try:
        return int(args.func(args) or 0)
    except ShprobeError as exc:
        print(f"shprobe {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print(f"shprobe {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
