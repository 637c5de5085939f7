"""Atomic file output: write to a temporary file beside the target, then rename."""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import Iterator

from .errors import ShprobeError, ShprobeFileError

__all__ = ["atomic_path", "os_error_message"]


def os_error_message(exc: OSError) -> str:
    """The operating system's reason for ``exc`` ("No space left on device"), without errno fields."""
    return exc.strerror or str(exc) or type(exc).__name__


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, *, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; rename it onto ``path`` on success.

    On any exception, :class:`KeyboardInterrupt` and :class:`SystemExit` included, the
    temporary file is removed and ``path`` is left untouched, so an interrupted write never
    leaves a half-written output or a stray temporary file behind. An :class:`OSError` of the
    file system while writing (a full disk, a read-only file system, no permission) is raised
    as :class:`ShprobeFileError` naming ``path``. ``suffix`` defaults to the target's own (some
    writers choose the format from it). A symbolic link is followed (the file it names is replaced, not the
    link); an existing target that is not a regular file (a device, a FIFO) is refused. Missing parent
    folders are created.
    """
    target = Path(os.path.realpath(path)) if os.path.islink(path) else Path(path)
    if target.is_dir():
        raise ShprobeFileError(path, "is a directory, not a file to write")
    if target.exists() and not target.is_file():
        raise ShprobeFileError(path, "exists and is not a regular file (a device or a pipe); write to a file")
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(
            prefix=f".{target.name}.", suffix=suffix if suffix is not None else target.suffix,
            dir=target.parent,
        )
    except OSError as exc:
        raise ShprobeFileError(target, f"cannot write here ({os_error_message(exc)})") from None
    tmp_path = Path(tmp)
    try:
        os.close(fd)
        # mkstemp creates 0600; give the output the permissions a plain open() would
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp_path, 0o666 & ~umask)
        try:
            yield tmp_path
        except ShprobeError:
            raise
        except OSError as exc:
            raise ShprobeFileError(target, f"cannot write ({os_error_message(exc)})") from None
        try:
            os.replace(tmp_path, target)
        except OSError as exc:
            raise ShprobeFileError(target, f"cannot write ({os_error_message(exc)})") from None
    except BaseException:
        with contextlib.suppress(OSError):
            tmp_path.unlink()
        raise
