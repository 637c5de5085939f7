"""Regular grids of light probes, optionally oriented.

A :class:`ProbeGrid` places ``resolution = (nx, ny, nz)`` probes at

    position(i, j, k) = origin + rotation @ (spacing * (i, j, k))

in world space (metres). ``rotation`` (``[3, 3]``, columns = the grid's local x, y, z
axes in world coordinates; identity when the grid is axis-aligned) also defines the
volume's frame: the SH coefficients of an oriented volume are expressed in it, i.e. a
world direction ``w`` is looked up as ``rotation.T @ w``.

Probe index order: **x fastest**, then y, then z:
``index = i + nx * (j + ny * k)``.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from .errors import InvalidArgumentError

if TYPE_CHECKING:
    from .scene import Scene

__all__ = ["ProbeGrid", "ProbeLayout", "WALL_INSET", "DEFAULT_PROBES_LONGEST_AXIS"]

#: Inset of the outer probes of :attr:`ProbeLayout.WALLS`, as a fraction of the spacing.
WALL_INSET = 0.15
#: A scene box axis thinner than ``FLAT_THRESHOLD`` of the longest (a flat scene, e.g. a ground plane) is
#: thickened to ``FLAT_FRACTION`` of it, so probes sit on both sides of the surface.
FLAT_THRESHOLD = 1e-3
FLAT_FRACTION = 1.0 / 8.0
#: Probes along the longest axis when :meth:`ProbeGrid.fit` is given neither spacing nor resolution
#: (the uniform default grid; ``shprobe bake --layout walls`` without a spacing).
DEFAULT_PROBES_LONGEST_AXIS = 8


class ProbeLayout(str, enum.Enum):
    """Where :meth:`ProbeGrid.fit` puts the probes of a box."""

    WALLS = "walls"
    """The default. The outer probes :data:`WALL_INSET` of a spacing inside the faces, the
    rest evenly between (the spacing grows a little to fit): points near the faces are
    interpolated, which is what a room's walls need (DDGI volumes span their room the same
    way). In the Cornell box (1/8 spacing, order 2, the same 512 probes) it lowers the
    median / p95 irradiance error from 7.8% / 44.5% to 5.2% / 34.7% (docs/accuracy.md)."""
    CENTRES = "centres"
    """A probe at the centre of each cell of about ``spacing``: the outer probes sit half a
    cell inside the box, so points near its faces are extrapolated from the last layer."""


def thicken_flat(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(lo, hi)`` with every axis thinner than :data:`FLAT_THRESHOLD` of the longest grown, about its
    middle, to :data:`FLAT_FRACTION` of it (an empty box stays empty)."""
    extent = hi - lo
    longest = float(np.max(extent))
    if not longest > 0.0:
        return lo, hi
    pad = np.where((extent >= 0.0) & (extent < FLAT_THRESHOLD * longest), 0.5 * (FLAT_FRACTION * longest - extent), 0.0)
    return lo - pad, hi + pad


def _vec3(name: str, value, *, positive: bool = False) -> np.ndarray:
    a = np.asarray(value, dtype=np.float64)
    if a.ndim == 0:
        a = np.full(3, float(a))
    if a.shape != (3,):
        raise InvalidArgumentError(name, f"must be a scalar or 3 numbers, got shape {list(a.shape)}")
    if not np.all(np.isfinite(a)):
        raise InvalidArgumentError(name, "must be finite")
    if positive and np.any(a <= 0.0):
        raise InvalidArgumentError(name, f"must be positive, got {a.tolist()}")
    return a


def _resolution(value) -> tuple[int, int, int]:
    a = np.asarray(value)
    if a.ndim == 0:
        a = np.full(3, a)
    if a.shape != (3,) or not np.all(np.equal(np.mod(a, 1), 0)):
        raise InvalidArgumentError("resolution", f"must be 3 integers, got {np.asarray(value).tolist()}")
    if np.any(a < 1):
        raise InvalidArgumentError("resolution", f"every axis needs at least 1 probe, got {a.tolist()}")
    return int(a[0]), int(a[1]), int(a[2])


def _rotation(value) -> np.ndarray:
    if value is None:
        return np.eye(3)
    r = np.asarray(value, dtype=np.float64)
    if r.shape != (3, 3) or not np.all(np.isfinite(r)):
        raise InvalidArgumentError("rotation", f"must be a finite 3x3 matrix, got shape {list(r.shape)}")
    if not np.allclose(r.T @ r, np.eye(3), atol=1e-5) or np.linalg.det(r) < 0.0:
        raise InvalidArgumentError("rotation", "must be a proper rotation (orthonormal, determinant +1)")
    if np.allclose(r.T @ r, np.eye(3), atol=1e-14, rtol=0.0):
        return r.copy()
    # re-orthonormalise a slightly-off (e.g. float32) rotation
    u, _, vt = np.linalg.svd(r)
    return u @ vt


class GridFrame:
    """What both grids derive from their ``rotation [3, 3]`` (columns: the local axes in world coordinates)."""

    @property
    def is_rotated(self) -> bool:
        return not np.allclose(self.rotation, np.eye(3), atol=1e-12)

    def directions_to_local(self, dirs: ArrayLike) -> np.ndarray:
        """World directions ``[..., 3]`` in the volume's frame (``rotation.T @ w``)."""
        return np.asarray(dirs, dtype=np.float64) @ self.rotation


@dataclass(frozen=True, eq=False)
class ProbeGrid(GridFrame):
    """A regular ``nx x ny x nz`` lattice of probes (see the module docstring for the layout)."""

    origin: np.ndarray
    """``[3]`` world position of probe (0, 0, 0), metres."""
    spacing: np.ndarray
    """``[3]`` distance between neighbouring probes along the grid's local x, y, z, metres."""
    resolution: tuple[int, int, int]
    """Probe count along local x, y, z."""
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    """``[3, 3]`` rotation from the grid's frame to world (columns are the local axes)."""

    def __init__(self, origin, spacing, resolution, rotation=None):
        object.__setattr__(self, "origin", _vec3("origin", origin))
        object.__setattr__(self, "spacing", _vec3("spacing", spacing, positive=True))
        object.__setattr__(self, "resolution", _resolution(resolution))
        object.__setattr__(self, "rotation", _rotation(rotation))

    # -- construction -------------------------------------------------------------

    @classmethod
    def fit(
        cls,
        scene_or_bounds: Scene | tuple[ArrayLike, ArrayLike],
        *,
        spacing: float | ArrayLike | None = None,
        resolution: int | ArrayLike | None = None,
        margin: float = 0.0,
        rotation: ArrayLike | None = None,
        layout: ProbeLayout | str = ProbeLayout.WALLS,
    ) -> "ProbeGrid":
        """A grid filling a scene's bounds (or ``(lo, hi)``).

        The box is ``[lo - margin, hi + margin]`` (in the grid's frame when ``rotation`` is
        given: the bounds of the scene's vertices turned into it); a negative ``margin``
        shrinks it. Give at most one of ``spacing`` (metres, scalar or ``[3]``) or
        ``resolution`` (``(nx, ny, nz)``); with neither, the spacing is the box's longest extent over
        :data:`DEFAULT_PROBES_LONGEST_AXIS`. ``layout`` (a :class:`ProbeLayout`):

        * ``CENTRES``: ``ceil(extent / spacing)`` cells per axis (or ``resolution``, spacing
          ``extent / n``), a probe at each cell's centre, the lattice centred in the box;
        * ``WALLS``: ``max(2, ceil(extent / spacing))`` probes per axis (or ``resolution``),
          the outer ones :data:`WALL_INSET` of ``spacing`` (at most a quarter of the extent)
          inside the faces; with ``resolution`` the inset is taken of ``extent / n``. An axis
          of one probe puts it at the centre, and so does an axis thinner than ``spacing``
          (two layers millimetres apart would shrink the biases and clearances that scale
          with the smallest spacing).
        """
        try:
            layout = ProbeLayout(layout)
        except ValueError:
            raise InvalidArgumentError(
                "layout", f"must be one of {', '.join(m.value for m in ProbeLayout)}, got {layout!r}") from None
        if spacing is not None and resolution is not None:
            raise InvalidArgumentError("spacing", "give one of spacing= or resolution=, not both")
        rot = _rotation(rotation)
        if isinstance(scene_or_bounds, (tuple, list)) and len(scene_or_bounds) == 2:
            lo = _vec3("bounds", scene_or_bounds[0])
            hi = _vec3("bounds", scene_or_bounds[1])
            corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        else:
            pos = np.asarray(getattr(scene_or_bounds, "positions", None), dtype=np.float64)
            if pos.ndim != 2 or pos.shape[0] == 0:
                raise InvalidArgumentError("scene", "has no vertices to fit a grid to; pass bounds=(lo, hi) instead")
            corners = pos
        local = corners @ rot  # rows are rot.T @ p
        lo, hi = local.min(axis=0) - float(margin), local.max(axis=0) + float(margin)
        lo, hi = thicken_flat(lo, hi)
        extent = hi - lo
        if np.any(extent <= 0.0):
            raise InvalidArgumentError("margin", f"leaves an empty box (extent {extent.tolist()})")
        if spacing is None and resolution is None:
            spacing = float(np.max(extent)) / DEFAULT_PROBES_LONGEST_AXIS
        if spacing is not None:
            s = _vec3("spacing", spacing, positive=True)
            res = np.maximum(1, np.ceil(extent / s - 1e-9)).astype(int)
            if layout is ProbeLayout.WALLS:
                res = np.where(extent >= s * (1.0 - 1e-9), np.maximum(res, 2), res)
        else:
            res = np.asarray(_resolution(resolution))
            s = extent / res
        if layout is ProbeLayout.WALLS:
            inset = np.minimum(WALL_INSET * s, 0.25 * extent)
            s = np.where(res > 1, (extent - 2.0 * inset) / np.maximum(res - 1, 1), extent)
        first_local = 0.5 * (lo + hi) - 0.5 * s * (res - 1)
        return cls(rot @ first_local, s, tuple(int(r) for r in res), rot)

    # -- layout ---------------------------------------------------------------------

    @property
    def probe_count(self) -> int:
        nx, ny, nz = self.resolution
        return nx * ny * nz

    @property
    def lattice_spacing(self) -> np.ndarray:
        """``[3]`` the spacing of the lattice the blend kernels index: ``spacing`` (as an adaptive grid's)."""
        return self.spacing

    @property
    def cell_diagonal(self) -> float:
        """Length of one cell's diagonal, metres."""
        return float(np.linalg.norm(self.spacing))

    def neighbours(self, indices: ArrayLike) -> np.ndarray:
        """``[n, 26]`` the lattice neighbours of the probes ``indices [n]``, ascending (x fastest), -1 outside."""
        nx, ny, nz = self.resolution
        c = self.coords(indices)
        offs = np.array([(dx, dy, dz) for dz in (-1, 0, 1) for dy in (-1, 0, 1) for dx in (-1, 0, 1)
                         if (dx, dy, dz) != (0, 0, 0)])
        nb = c[:, None, :] + offs[None]
        inside = np.all((nb >= 0) & (nb < np.array([nx, ny, nz])), axis=2)
        return np.where(inside, self.index(nb[..., 0], nb[..., 1], nb[..., 2]), -1)

    def index(self, i: ArrayLike, j: ArrayLike, k: ArrayLike) -> np.ndarray:
        """Flat probe index of lattice coordinates (x fastest)."""
        nx, ny, _ = self.resolution
        return np.asarray(i) + nx * (np.asarray(j) + ny * np.asarray(k))

    def coords(self, index: ArrayLike) -> np.ndarray:
        """Lattice coordinates ``[..., 3]`` (i, j, k) of flat indices."""
        nx, ny, _ = self.resolution
        idx = np.asarray(index, dtype=np.int64)
        return np.stack([idx % nx, (idx // nx) % ny, idx // (nx * ny)], axis=-1)

    def positions(self, indices: ArrayLike | None = None) -> np.ndarray:
        """World positions ``[probe_count, 3]`` float64 (or of the given flat ``indices``)."""
        if indices is None:
            indices = np.arange(self.probe_count, dtype=np.int64)
        local = self.coords(indices) * self.spacing
        return self.origin + local @ self.rotation.T

    def world_to_grid(self, points: ArrayLike) -> np.ndarray:
        """Continuous lattice coordinates ``[..., 3]`` of world points (probe (i, j, k) at integers)."""
        p = np.asarray(points, dtype=np.float64)
        return ((p - self.origin) @ self.rotation) / self.spacing

    def describe(self) -> str:
        """One line: probes, resolution and spacing."""
        nx, ny, nz = self.resolution
        rot = ", rotated" if self.is_rotated else ""
        spacing = " x ".join(f"{v:.3g}" for v in self.spacing)
        return f"uniform: {self.probe_count} probes ({nx} x {ny} x {nz}) {spacing} m apart{rot}"

    # -- serialisation --------------------------------------------------------------

    def to_dict(self) -> dict:
        return {
            "origin": self.origin.tolist(),
            "spacing": self.spacing.tolist(),
            "resolution": list(self.resolution),
            "rotation": self.rotation.tolist(),
        }

    @classmethod
    def from_dict(cls, d: dict) -> "ProbeGrid":
        try:
            return cls(d["origin"], d["spacing"], d["resolution"], d.get("rotation"))
        except (KeyError, TypeError) as exc:
            raise InvalidArgumentError("grid", f"incomplete grid description ({exc})") from None

    def __eq__(self, other) -> bool:
        return (
            isinstance(other, ProbeGrid)
            and self.resolution == other.resolution
            and np.array_equal(self.origin, other.origin)
            and np.array_equal(self.spacing, other.spacing)
            and np.array_equal(self.rotation, other.rotation)
        )

    def __repr__(self) -> str:
        rot = ", rotated" if self.is_rotated else ""
        return (
            f"ProbeGrid(resolution={self.resolution}, origin={np.round(self.origin, 4).tolist()}, "
            f"spacing={np.round(self.spacing, 4).tolist()}{rot})"
        )
