"""The blend options: how the eight probes around a point are weighted.

:class:`BlendOptions` holds what the irradiance query (:func:`shprobe.query.irradiance`),
shading (:func:`shprobe.shade.shade`) and rendering (:func:`shprobe.render.render`) compute
from a volume at a point: the two lookup biases and the three extra weights of DDGI's blend
(:mod:`shprobe.kernels.interpolate` states them). Where the work runs (``device``,
``threads``, ``chunk_size``) stays a plain keyword of each function: it changes how fast a
result comes, never the result, so one set of blend options serves every device.

The command line's blend flags (``--normal-bias``, ``--view-bias``, ``--no-validity``,
``--no-backface``, ``--no-visibility``) are added by :func:`add_blend_arguments` and read
back by :func:`blend_from_args`.
"""

from __future__ import annotations

import argparse
import warnings
from dataclasses import dataclass, fields
from typing import Any, Mapping

import numpy as np

from .errors import InvalidArgumentError

__all__ = [
    "BlendOptions",
    "DEFAULT_BLEND",
    "BLEND_KEYWORDS",
    "DEFAULT_NORMAL_BIAS",
    "DEFAULT_VIEW_BIAS",
    "blend_options",
    "add_blend_arguments",
    "blend_from_args",
]

#: Normal bias used with visibility weighting when none is given, as a fraction of the
#: smallest probe spacing (DDGI's (0.2 n + 0.8 wo) * 0.75 * spacing * 0.3 split).
DEFAULT_NORMAL_BIAS = 0.045
#: View bias used with visibility weighting and view directions, fraction of the smallest spacing.
DEFAULT_VIEW_BIAS = 0.18


def _bias(name: str, value: Any) -> float | None:
    if value is None:
        return None
    if isinstance(value, (bool, np.bool_)):
        raise InvalidArgumentError(name, f"must be a number of metres, got {value!r}")
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise InvalidArgumentError(name, f"must be a number of metres, got {value!r}") from None
    if not np.isfinite(value):
        raise InvalidArgumentError(name, f"must be finite, got {value}")
    return value


def _switch(name: str, value: Any) -> bool:
    # 0 and 1 pass as the old keywords took them; a string such as "false" would read as True
    if isinstance(value, (bool, np.bool_)) or (isinstance(value, (int, np.integer)) and value in (0, 1)):
        return bool(value)
    raise InvalidArgumentError(name, f"must be True or False, got {value!r}")


@dataclass(frozen=True)
class BlendOptions:
    """How the eight probes around a point are weighted (DDGI's blend; all on by default).

    Shared by :func:`shprobe.query.irradiance`, :func:`shprobe.shade.shade` and
    :func:`shprobe.render.render`. ``device`` and ``threads`` are not blend options: they say
    where the same blend runs, so they stay keywords of those functions.
    """

    normal_bias: float | None = None
    """Metres the lookup point moves along the surface normal. None: :data:`DEFAULT_NORMAL_BIAS`
    times the smallest probe spacing with ``visibility`` on, else 0."""
    view_bias: float | None = None
    """Metres the lookup point moves along the view direction (towards the viewer); used only
    where view directions are given. None: :data:`DEFAULT_VIEW_BIAS` times the smallest probe
    spacing with ``visibility`` on, else 0."""
    validity: bool = True
    """Give invalid probes no weight (unless all eight are invalid)."""
    backface: bool = True
    """DDGI's smooth back-face weight ``((cos + 1) / 2)^2 + 0.2`` towards each probe."""
    visibility: bool = True
    """Chebyshev's visibility test on the probes' stored hit-distance moments."""

    def __post_init__(self) -> None:
        for name in ("normal_bias", "view_bias"):
            object.__setattr__(self, name, _bias(name, getattr(self, name)))
        for name in ("validity", "backface", "visibility"):
            object.__setattr__(self, name, _switch(name, getattr(self, name)))

    @classmethod
    def trilinear(cls) -> "BlendOptions":
        """Plain trilinear interpolation: no bias and every extra weight off."""
        return cls(normal_bias=0.0, view_bias=0.0, validity=False, backface=False, visibility=False)

    @property
    def weighted(self) -> bool:
        """Whether any extra weight (validity, back face, visibility) is on."""
        return self.validity or self.backface or self.visibility

    def biases(self, spacing: float, *, has_view: bool) -> tuple[float, float]:
        """``(normal_bias, view_bias)`` in metres for a volume whose smallest probe spacing is
        ``spacing`` metres: the given values, else the defaults; the view bias is 0 without
        view directions."""
        nb, vb = self.normal_bias, self.view_bias
        if nb is None:
            nb = DEFAULT_NORMAL_BIAS * spacing if self.visibility else 0.0
        if vb is None:
            vb = DEFAULT_VIEW_BIAS * spacing if self.visibility else 0.0
        return nb, vb if has_view else 0.0


#: The default: every weight on, the default biases.
DEFAULT_BLEND = BlendOptions()

#: The keywords that :func:`shprobe.query.irradiance`, :func:`shprobe.shade.shade` and
#: :func:`shprobe.render.render` took before :class:`BlendOptions` (deprecated aliases).
BLEND_KEYWORDS = tuple(f.name for f in fields(BlendOptions))


def blend_options(blend: BlendOptions | None, legacy: Mapping[str, Any], caller: str) -> BlendOptions:
    """The blend options of a call: ``blend`` (None: :data:`DEFAULT_BLEND`), or the options given
    as the deprecated keywords ``legacy`` of ``caller`` (a :class:`DeprecationWarning`).

    A keyword that is no blend option is a :class:`TypeError`, as Python's own; giving both
    ``blend`` and old keywords is an :class:`InvalidArgumentError`.
    """
    unknown = [k for k in legacy if k not in BLEND_KEYWORDS]
    if unknown:
        raise TypeError(f"{caller}() got an unexpected keyword argument {unknown[0]!r}")
    if blend is not None and not isinstance(blend, BlendOptions):
        raise InvalidArgumentError("blend", f"must be a shprobe.BlendOptions, got {type(blend).__name__}")
    if not legacy:
        return DEFAULT_BLEND if blend is None else blend
    if blend is not None and blend is not DEFAULT_BLEND:
        raise InvalidArgumentError("blend", f"give blend=BlendOptions(...) or the old keywords {sorted(legacy)}, "
                                            "not both")
    # stacklevel 3: the warning names the line that called ``caller``
    warnings.warn(f"{caller}(..., {', '.join(legacy)}=...) is deprecated; pass blend=shprobe.BlendOptions(...)",
                  DeprecationWarning, stacklevel=3)
    return BlendOptions(**legacy)


def add_blend_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the blend flags to an ``argparse`` parser: ``--normal-bias M``, ``--view-bias M``,
    ``--no-validity``, ``--no-backface`` and ``--no-visibility``."""
    parser.add_argument("--normal-bias", type=float, default=None, metavar="M", help="normal bias, metres")
    parser.add_argument("--view-bias", type=float, default=None, metavar="M", help="view bias, metres")
    parser.add_argument("--no-validity", action="store_true", help="blend invalid probes too")
    parser.add_argument("--no-backface", action="store_true", help="no back-face weighting")
    parser.add_argument("--no-visibility", action="store_true", help="no Chebyshev visibility weighting")


def blend_from_args(args: argparse.Namespace) -> BlendOptions:
    """The :class:`BlendOptions` of parsed :func:`add_blend_arguments` flags; a bad bias raises
    :class:`InvalidArgumentError` naming its flag (``--normal-bias``)."""
    try:
        return BlendOptions(normal_bias=args.normal_bias, view_bias=args.view_bias, validity=not args.no_validity,
                            backface=not args.no_backface, visibility=not args.no_visibility)
    except InvalidArgumentError as exc:
        raise InvalidArgumentError("--" + exc.argument.replace("_", "-"), exc.problem) from None
