"""The ``shprobe`` command line: one subcommand per stage.

Each subcommand lives in :mod:`shprobe.commands` as a module with ``register(subparsers)``,
which adds its parser and sets ``func``. Errors from bad input, and from the file system
(a full disk, a read-only file system, a folder that cannot be made), are one line on stderr and exit status 2; an
interrupted run (Ctrl-C) exits 130 and a terminated one (SIGTERM) 143, both after removing
any half-written output; a closed standard output (``shprobe ... | head``) ends the run
quietly with 141. No traceback reaches the user. A command that has to compile Warp kernels
says so on stderr first (:mod:`shprobe.commands._progress`).
"""

from __future__ import annotations

import argparse
import importlib
import os
import signal
import sys
import warnings

from ._version import __version__
from ._io import os_error_message
from .commands._progress import announce_compiles
from .errors import InvalidArgumentError, ShprobeError

#: Subcommand modules under shprobe.commands, in the order ``--help`` lists them.
COMMAND_MODULES = ["sh", "scene", "bake", "fit", "reference", "render", "query", "validate", "export", "bench"]

EXIT_BAD_INPUT = 2
#: Exit status of an interrupted run (128 + SIGINT), of a terminated one (128 + SIGTERM) and of
#: one whose standard output was closed by its reader (128 + SIGPIPE), as a shell reports them.
EXIT_INTERRUPTED = 130
EXIT_TERMINATED = 143
EXIT_BROKEN_PIPE = 141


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


#: Parsed-argument names that are output files (``report`` is an output folder), with their flags.
OUTPUT_ARGS = {"output": "-o", "png": "--png", "stderr": "--stderr", "irradiance_out": "--irradiance-out",
               "json": "--json", "markdown": "--markdown", "report": "--report"}
#: Parsed-argument names that may be input files.
INPUT_ARGS = {"scene": "SCENE", "volume": "VOLUME", "points": "--points", "normals": "--normals",
              "view_dirs": "--view-dirs", "envmap": "ENVMAP"}


def check_paths(args: argparse.Namespace) -> None:
    """Refuse, before any work, outputs that cannot be written or that would overwrite an
    input or another output of the same run."""
    def named(table):
        for attr, flag in table.items():
            value = getattr(args, attr, None)
            if isinstance(value, (str, os.PathLike)) and str(value) != "":
                yield flag, os.path.realpath(value), attr
    inputs = {path: flag for flag, path, _ in named(INPUT_ARGS) if os.path.isfile(path)}
    seen: dict[str, str] = {}
    for flag, path, attr in named(OUTPUT_ARGS):
        if path in inputs:
            raise InvalidArgumentError(flag, f"{getattr(args, attr)} is also the input {inputs[path]}; "
                                             "choose another output")
        if path in seen:
            raise InvalidArgumentError(flag, f"{getattr(args, attr)} is also the output {seen[path]}")
        seen[path] = flag
        if attr != "report" and os.path.isdir(path):
            raise InvalidArgumentError(flag, f"{getattr(args, attr)} is a directory")
        parent = os.path.dirname(path)
        while parent and not os.path.exists(parent):
            parent = os.path.dirname(parent) if os.path.dirname(parent) != parent else ""
        if parent and not os.path.isdir(parent):
            raise InvalidArgumentError(flag, f"cannot write {getattr(args, attr)}: {parent} is not a directory")
        if parent and not os.access(parent, os.W_OK):
            raise InvalidArgumentError(flag, f"cannot write {getattr(args, attr)}: {parent} is not writable")
    for attr in OUTPUT_ARGS:
        if getattr(args, attr, None) == "":
            raise InvalidArgumentError(OUTPUT_ARGS[attr], "is empty")


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised wherever the program is, so that cleanup (temporary files) runs as on Ctrl-C."""


def _on_sigterm(signum, frame):
    signal.signal(signal.SIGTERM, signal.SIG_DFL)  # a second SIGTERM ends the process at once
    raise Terminated()


def _os_error_line(exc: OSError) -> str:
    """One line for an operating-system error: the file it names and the system's reason."""
    reason = os_error_message(exc)
    if exc.filename is not None:
        where = os.fsdecode(exc.filename)
        if exc.filename2 is not None:
            where += f" -> {os.fsdecode(exc.filename2)}"
        return f"{where}: {reason}"
    return reason


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """A warning as one line on stderr, ``warning: ...``, without Python's source location."""
    print(f"warning: {message}", file=sys.stderr)


def _quiet_broken_pipe() -> int:
    """stdout's reader went away (``shprobe ... | head``): stop quietly, as a killed pipeline member does."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # the interpreter's final flush must not fail again
    except (OSError, ValueError, AttributeError):
        pass
    return EXIT_BROKEN_PIPE


def main(argv: list[str] | None = None) -> int:
    # A CPU-only machine makes Warp warn about the missing CUDA driver on every run.
    os.environ.setdefault("SHPROBE_WARP_LOG", "error")
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "func", None) is None:
        parser.print_help()
        return EXIT_BAD_INPUT
    try:
        previous_sigterm = signal.signal(signal.SIGTERM, _on_sigterm)
    except (ValueError, OSError):  # not the main thread: leave signals alone
        previous_sigterm = None
    name = f"shprobe {args.command}"
    try:
        check_paths(args)
        with announce_compiles(), warnings.catch_warnings():
            warnings.showwarning = _show_warning  # every warning one line, as the commands print theirs
            rc = int(args.func(args) or 0)
        sys.stdout.flush()  # a closed pipe shows here, not in the interpreter's exit
        return rc
    except BrokenPipeError:
        return _quiet_broken_pipe()
    except ShprobeError as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as exc:
        # the file system refused a read or a write (full disk, read-only, no permission, no such folder)
        print(f"{name}: error: {_os_error_line(exc)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except MemoryError as exc:
        # numpy's message names the allocation ("Unable to allocate 7.11 PiB ..."): the sizes asked for are too large
        print(f"{name}: error: out of memory ({exc}); ask for fewer probes, pixels or points",
              file=sys.stderr)
        return EXIT_BAD_INPUT
    except Terminated:
        print(f"{name}: terminated", file=sys.stderr)
        return EXIT_TERMINATED
    except KeyboardInterrupt:
        print(f"{name}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    finally:
        if previous_sigterm is not None:
            signal.signal(signal.SIGTERM, previous_sigterm)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
