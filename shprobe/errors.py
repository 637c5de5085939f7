"""The exceptions shprobe raises.

Every error that bad input can cause is a :class:`ShprobeError` subclass, so callers
can catch one type, and the CLI turns any of them into a one-line message and a
non-zero exit status.
"""

from __future__ import annotations

__all__ = [
    "ShprobeError",
    "InvalidArgumentError",
    "ShprobeFileError",
    "ImageError",
    "SceneError",
    "VolumeFormatError",
    "DeviceError",
    "FitError",
]


class ShprobeError(Exception):
    """Base class of every error shprobe raises on bad input."""


class InvalidArgumentError(ShprobeError, ValueError):
    """An argument has the wrong shape, dtype, range or value.

    ``argument`` names the offending parameter.
    """

    def __init__(self, argument: str, problem: str):
        self.argument = argument
        self.problem = problem
        super().__init__(f"{argument}: {problem}")


class ShprobeFileError(ShprobeError, OSError):
    """A file is missing, unreadable or not what it claims to be.

    ``path`` names the file.
    """

    def __init__(self, path, problem: str):
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")

    def __str__(self) -> str:  # OSError's own __str__ would show errno fields
        return f"{self.path}: {self.problem}"


class ImageError(ShprobeFileError):
    """An image (EXR) cannot be read or holds unusable texels."""


class SceneError(ShprobeFileError):
    """A scene file or manifest cannot be loaded."""


class VolumeFormatError(ShprobeFileError):
    """A probe-volume file is truncated, foreign or of another format version."""


class DeviceError(ShprobeError):
    """The requested Warp device does not exist here."""


class FitError(InvalidArgumentError):
    """A probe fit (:func:`shprobe.fit.fit`) cannot run on its input: the volume was baked for
    another scene, holds no valid probe or non-finite values, an option is out of range, or no
    sample constrains a probe. ``argument`` names what is wrong."""
