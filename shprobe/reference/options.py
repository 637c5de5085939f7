"""The reference's options, their checks, and its result type :class:`Estimate`."""

from __future__ import annotations

import dataclasses
import enum
import warnings
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from .._arrays import as_enum
from ..errors import InvalidArgumentError
from ..scene import Scene
from .prepared import PreparedScene

DEFAULT_MAX_DEPTH = 64
DEFAULT_RR_DEPTH = 4
#: Paths per chunk: larger chunks spend less of numpy's time per op in Python and the GIL
#: (Cornell, 2 threads: 2**16 -> 2**17 is 13% faster), for about 30 MB per 2**16 paths.
DEFAULT_CHUNK_SIZE = 1 << 17
#: Most paths per point (2**30): sample indices are hashed as 64-bit point x spp + sample.
MAX_SPP = 1 << 30
#: Highest SH band of :func:`sh_basis` (Sloan's polynomial forms through band 4).
MAX_SH_ORDER = 8


class Strategy(str, enum.Enum):
    """How direct light is sampled at each vertex."""

    MIS = "mis"
    """Light sampling and BSDF sampling, combined by the power heuristic."""
    LIGHT = "light"
    """Light sampling only (next-event estimation)."""
    BSDF = "bsdf"
    """BSDF sampling only."""


@dataclass
class Estimate:
    """A Monte Carlo estimate: ``mean`` and its standard error ``stderr`` (same shape)."""

    mean: np.ndarray
    stderr: np.ndarray
    spp: int
    """Independent samples per point."""
    rays: int = 0
    """Embree queries cast (closest-hit and shadow rays together)."""

    def zscore(self, expected: ArrayLike) -> np.ndarray:
        """``(mean - expected) / stderr`` (elementwise)."""
        return (self.mean - np.asarray(expected, dtype=np.float64)) / self.stderr


@dataclass(frozen=True)
class PathOptions:
    """How the reference traces its paths: with ``spp`` and ``seed``, what decides an estimate."""

    max_depth: int = DEFAULT_MAX_DEPTH
    """Most segments (rays) per path, counted from the query (1: the light arriving directly; the
    default leaves a truncation bias below ``albedo**64``)."""
    rr_depth: int = DEFAULT_RR_DEPTH
    """Segment from which Russian roulette ends paths, each surviving with probability
    ``min(1, max_channel(throughput))``."""
    strategy: Strategy = Strategy.MIS
    """How direct light is sampled at each vertex (a :class:`Strategy` or its name)."""
    chunk_size: int = DEFAULT_CHUNK_SIZE
    """Paths per chunk, the unit of work of a thread or a cluster task; it changes a result only by
    rounding (at most ``spp x points`` paths are traced in all)."""

    def __post_init__(self) -> None:
        for name in ("max_depth", "rr_depth", "chunk_size"):
            object.__setattr__(self, name, _check_int(name, getattr(self, name), 1))
        object.__setattr__(self, "strategy", as_enum(Strategy, self.strategy, "strategy"))


#: The keywords the estimators took before :class:`PathOptions` (deprecated; one release).
_PATH_KEYWORDS = tuple(f.name for f in dataclasses.fields(PathOptions))


def _path_options(paths: PathOptions | None, legacy: dict) -> PathOptions:
    """``paths`` (default :class:`PathOptions()`), or one of the deprecated keywords ``legacy``
    (``max_depth=...`` and the like), with a :class:`DeprecationWarning` for the estimator's caller."""
    if paths is not None and not isinstance(paths, PathOptions):
        raise InvalidArgumentError("paths", f"must be a shprobe.reference.PathOptions, got {type(paths).__name__}")
    if not legacy:
        return PathOptions() if paths is None else paths
    unknown = sorted(set(legacy) - set(_PATH_KEYWORDS))
    if unknown:
        raise TypeError(f"unexpected keyword argument {unknown[0]!r}")
    if paths is not None:
        raise InvalidArgumentError(sorted(legacy)[0], "is given twice: once in paths=PathOptions(...) and once alone")
    warnings.warn(f"the reference's keywords {', '.join(sorted(legacy))} are deprecated; pass "
                  f"paths=shprobe.reference.PathOptions({', '.join(f'{k}=...' for k in sorted(legacy))})",
                  DeprecationWarning, stacklevel=3)
    return PathOptions(**legacy)


@dataclass(frozen=True)
class _Run:
    """One estimate's checked options: what every chunk of its samples shares."""

    spp: int
    seed: int
    chunk_size: int
    max_depth: int
    rr_depth: int
    strategy: Strategy

    def chunk_paths(self, total: int, first: int, stop: int) -> int:
        """Paths in chunks ``first .. stop-1`` of an estimate of ``total`` paths."""
        return min(total, stop * self.chunk_size) - first * self.chunk_size


def _check_int(name: str, value, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise InvalidArgumentError(name, f"must be an integer, got {value!r}")
    if value < minimum:
        raise InvalidArgumentError(name, f"must be at least {minimum}, got {value}")
    return int(value)


def _options(scene, spp, seed, paths: PathOptions) -> _Run:
    spp = _check_int("spp", spp, 1)
    if spp > MAX_SPP:
        raise InvalidArgumentError("spp", f"must be at most {MAX_SPP}, got {spp}")
    seed = _check_int("seed", seed, 0)
    if seed >= 2**63:
        raise InvalidArgumentError("seed", f"must be below 2**63, got {seed}")
    if not isinstance(scene, (Scene, PreparedScene)):
        raise InvalidArgumentError("scene", f"must be a shprobe.scene.Scene, got {type(scene).__name__}")
    return _Run(spp, seed, paths.chunk_size, paths.max_depth, paths.rr_depth, paths.strategy)


def _check_pair(name_a: str, a: np.ndarray, name_b: str, b: np.ndarray) -> None:
    if a.shape[0] != b.shape[0]:
        raise InvalidArgumentError(name_b, f"has {b.shape[0]} rows but {name_a} has {a.shape[0]}")



def _check_order(order) -> int:
    order = _check_int("order", order, 0)
    if order > MAX_SH_ORDER:
        raise InvalidArgumentError("order", f"must be at most {MAX_SH_ORDER}, got {order}")
    return order
