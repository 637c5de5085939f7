"""Adaptive probe placement: an octree of cells, refined where the geometry is.

An :class:`AdaptiveGrid` lays probes at the corners of the leaf cells of a balanced octree
over the scene's box, dense near surfaces and sparse in open space, in the spirit of
Unity's Adaptive Probe Volumes and Unreal's volumetric lightmaps (bricks on an octree of
cells) and of Greger et al.'s irradiance volumes ("The Irradiance Volume", IEEE CG&A 18(2),
1998: an octree subdivided near geometry, probes at its cells' corners).

Layout
------
* **Levels.** The box (the scene's bounds in the grid's frame, less :data:`~shprobe.grid.WALL_INSET`
  of a quarter of ``max_spacing`` on every face, as the uniform ``walls`` layout insets its
  outer probes; a flat scene's box is thickened) is cut into ``ceil(extent / max_spacing)``
  root cells per axis (level 0). Each finer level halves every axis longer than 3/4 of the
  cell's longest axis (cells stay close to cubes in flat scenes), down to the finest level
  whose cells are no smaller than about ``min_spacing``. All levels are subdivisions of one
  **finest lattice** of ``lattice`` cells of ``lattice_spacing`` metres: a level-``l`` cell
  spans ``level_scale[l]`` finest cells per axis (``spacing`` is the finest level that has
  leaves).
* **Leaves.** A cell is split into its children while geometry lies in it or within one
  finest cell of it, the largest :func:`split_priority` (surface area times size) first, until
  the next splits would pass the probe budget. The tree is kept
  **2:1 balanced**: leaves that touch (faces, edges or corners) differ by at most one level.
* **Probes** sit at the leaves' corners; a corner shared by several leaves is one probe.
  Probe order: by finest-lattice coordinates, x fastest.
* **Hanging probes.** A corner of a fine leaf that lies on the face or edge of a coarser
  neighbour, but is not one of its corners, is *hanging* (the finite-element term). Its
  coefficients are not its own: :meth:`AdaptiveGrid.stitch` sets them to the coarser leaf's
  trilinear interpolation at that point, so plain trilinear blending is continuous across
  every level boundary (Unreal stitches its detail bricks to their parents the same way);
  the DDGI weights still differ across it by about 2% (docs/accuracy.md). Hanging probes are
  still traced: their hit-distance maps and validity are their own. ``seamless=False`` keeps
  their own light instead.
* **Lookup.** Every finest cell holds the index of the leaf that covers it (the
  indirection grid), and every leaf its origin, size and eight corner probes, so a query
  finds its leaf with one read and blends its eight corners as a uniform grid blends a
  cell's (:mod:`shprobe.kernels.interpolate`).

Defaults (:func:`resolve_placement`) scale with the scene: ``max_spacing`` is a quarter of
the longest extent (twice the uniform default's spacing), ``min_spacing`` an eighth of that
(four levels), and the probe budget twice the probe count of the uniform default grid.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike

from .adaptive_octree import (CORNER_OFFSETS, HALVE_FRACTION, LEVEL_SLACK, MAX_LEVELS, MAX_SKIPPED,
                              MAX_SURFACE_SAMPLES, Octree, SceneOrBounds, level_scales, split_priority, surface_area,
                              surface_area_grid)
from .errors import InvalidArgumentError
from .grid import (DEFAULT_PROBES_LONGEST_AXIS, WALL_INSET, GridFrame, ProbeGrid, _rotation, _vec3,
                   thicken_flat)

__all__ = ["AdaptiveGrid", "PlacementOptions", "resolve_placement", "UNIFORM_DEFAULT_PROBES_LONGEST_AXIS",
           "MAX_LEVELS", "grid_from_dict", "trilinear_weights", "surface_area", "split_priority", "CORNER_OFFSETS",
           "HALVE_FRACTION", "LEVEL_SLACK", "MAX_SKIPPED", "MAX_SURFACE_SAMPLES", "MAX_LOOKUP_CELLS",
           "INSET_LEVEL_SPACING"]

#: Probes along the longest axis of the uniform default grid (``shprobe bake --layout walls`` without a spacing).
UNIFORM_DEFAULT_PROBES_LONGEST_AXIS = DEFAULT_PROBES_LONGEST_AXIS
#: Most cells of the finest lattice (the indirection grid holds one int32 each).
MAX_LOOKUP_CELLS = 1 << 24
#: The box's outer probes sit :data:`~shprobe.grid.WALL_INSET` of this fraction of ``max_spacing`` (the
#: spacing two levels down) inside its faces: against WALL_INSET of the finest spacing it lowered the median
#: error in the two rooms from 10.5% to 9.6% and in the Cornell box from 5.3% to 5.1% (atrium 25.5% either way).
INSET_LEVEL_SPACING = 0.25


def trilinear_weights(alpha: ArrayLike) -> np.ndarray:
    """Float64 trilinear weights ``[..., 8]`` of the corners (:data:`CORNER_OFFSETS`) at cell fractions ``[..., 3]``."""
    a = np.asarray(alpha, dtype=np.float64)[..., None, :]
    return np.prod(np.where(CORNER_OFFSETS == 1, a, 1.0 - a), axis=-1)


def _check_optional_positive(name: str, value) -> float | None:
    if value is None:
        return None
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InvalidArgumentError(name, f"must be a number of metres, got {value!r}") from None
    if not (math.isfinite(v) and v > 0.0):
        raise InvalidArgumentError(name, f"must be a positive number of metres, got {value!r}")
    return v


@dataclass(frozen=True)
class PlacementOptions:
    """How :meth:`AdaptiveGrid.fit` places probes (None: derived from the scene, :func:`resolve_placement`)."""

    max_spacing: float | None = None
    """Probe spacing of the coarsest level (open space), metres; None: a quarter of the scene's longest extent."""
    min_spacing: float | None = None
    """Smallest probe spacing (near geometry), metres; None: ``max_spacing / 8`` (four levels)."""
    probe_budget: int | None = None
    """Most probes; None: twice the probe count of the uniform default grid (longest extent / 8, walls layout)."""
    probe_density: float | None = None
    """Instead of ``probe_budget``: most probes per square metre of the scene's surface (the budget becomes
    this times the triangles' total area, and at least the coarsest level), so it scales with a model."""
    margin: float = 0.0
    """Grows (negative: shrinks) the scene's bounds on every side before placing, metres."""
    seamless: bool = True
    """Stitch the hanging probes (see the module docstring), so the blend is continuous across level boundaries;
    False keeps their own light, a little more accurate and with seams of up to the coarser level's error."""

    def __post_init__(self):
        object.__setattr__(self, "seamless", bool(self.seamless))
        object.__setattr__(self, "max_spacing", _check_optional_positive("max_spacing", self.max_spacing))
        object.__setattr__(self, "min_spacing", _check_optional_positive("min_spacing", self.min_spacing))
        if self.max_spacing is not None and self.min_spacing is not None and self.min_spacing > self.max_spacing:
            raise InvalidArgumentError("min_spacing", f"must not exceed max_spacing ({self.min_spacing} > {self.max_spacing})")
        d = self.probe_density
        if d is not None:
            try:
                d = float(d)
            except (TypeError, ValueError):
                raise InvalidArgumentError("probe_density", f"must be a number of probes per m^2, got {d!r}") from None
            if not (math.isfinite(d) and d > 0.0):
                raise InvalidArgumentError("probe_density", f"must be a positive number of probes per m^2, got {d}")
            if self.probe_budget is not None:
                raise InvalidArgumentError("probe_density", "give probe_budget or probe_density, not both")
            object.__setattr__(self, "probe_density", d)
        b = self.probe_budget
        if b is not None:
            if isinstance(b, bool) or not isinstance(b, (int, np.integer)) or b < 8:
                raise InvalidArgumentError("probe_budget", f"must be an integer of at least 8 probes, got {b!r}")
            object.__setattr__(self, "probe_budget", int(b))
        try:
            m = float(self.margin)
        except (TypeError, ValueError):
            raise InvalidArgumentError("margin", f"must be a number of metres, got {self.margin!r}") from None
        if not math.isfinite(m):
            raise InvalidArgumentError("margin", f"must be finite, got {self.margin!r}")
        object.__setattr__(self, "margin", m)

    def to_dict(self) -> dict:
        return {"max_spacing": self.max_spacing, "min_spacing": self.min_spacing, "probe_budget": self.probe_budget,
                "probe_density": self.probe_density, "margin": self.margin, "seamless": self.seamless}


def _box(scene_or_bounds, rotation: np.ndarray, margin: float) -> tuple[np.ndarray, np.ndarray]:
    """``(lo, hi)`` of the scene's vertices (or given bounds) in the grid's frame, grown by ``margin``."""
    if isinstance(scene_or_bounds, (tuple, list)) and len(scene_or_bounds) == 2:
        lo, hi = _vec3("bounds", scene_or_bounds[0]), _vec3("bounds", scene_or_bounds[1])
        pts = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    else:
        pts = np.asarray(getattr(scene_or_bounds, "positions", None), dtype=np.float64)
        if pts.ndim != 2 or pts.shape[0] == 0:
            raise InvalidArgumentError("scene", "has no vertices to place probes in; pass bounds=(lo, hi) instead")
    local = pts @ rotation
    lo, hi = local.min(axis=0) - margin, local.max(axis=0) + margin
    if np.any(hi - lo < 0.0) or np.all(hi - lo <= 0.0):
        raise InvalidArgumentError("margin", f"leaves an empty box (extent {(hi - lo).tolist()})")
    return thicken_flat(lo, hi)  # a flat scene (a ground plane): probes on both sides of it


def resolve_placement(scene_or_bounds: SceneOrBounds, options: PlacementOptions | None = None, *,
                      rotation: ArrayLike | None = None) -> PlacementOptions:
    """``options`` with every None filled in from the scene's box (see :class:`PlacementOptions`)."""
    opts = options if options is not None else PlacementOptions()
    if not isinstance(opts, PlacementOptions):
        raise InvalidArgumentError("options", f"must be a PlacementOptions, got {type(opts).__name__}")
    rot = _rotation(rotation)
    lo, hi = _box(scene_or_bounds, rot, opts.margin)
    longest = float(np.max(hi - lo))
    max_spacing = opts.max_spacing if opts.max_spacing is not None else longest / 4.0
    min_spacing = opts.min_spacing if opts.min_spacing is not None else max_spacing / 8.0
    min_spacing = min(min_spacing, max_spacing)
    budget = opts.probe_budget
    if opts.probe_density is not None:
        budget = max(8, int(math.ceil(opts.probe_density * surface_area(scene_or_bounds))))
    elif budget is None:
        uniform = ProbeGrid.fit((tuple(lo), tuple(hi)), spacing=longest / UNIFORM_DEFAULT_PROBES_LONGEST_AXIS)
        budget = 2 * uniform.probe_count
    return replace(opts, max_spacing=max_spacing, min_spacing=min_spacing, probe_budget=int(budget),
                   probe_density=None)


# --------------------------------------------------------------------------- the grid


class AdaptiveGrid(GridFrame):
    """Probes at the corners of a balanced octree's leaves (see the module docstring).

    Build one with :meth:`fit`; ``AdaptiveGrid(origin, lattice_spacing, lattice, level_scale, leaf_level,
    leaf_origin, rotation)`` rebuilds a stored one. Shapes: ``leaf_level [leaf_count]``,
    ``leaf_origin [leaf_count, 3]`` (finest-lattice coordinates of each leaf's low corner).
    """

    layout = "octree"

    def __init__(self, origin, lattice_spacing, lattice, level_scale, leaf_level, leaf_origin, rotation=None, *,
                 seamless: bool = True):
        self.origin = _vec3("origin", origin)
        self.lattice_spacing = _vec3("lattice_spacing", lattice_spacing, positive=True)
        """``[3]`` the finest lattice's spacing along the local axes, metres (its cells index the leaves)."""
        self.rotation = _rotation(rotation)
        self.lattice = np.asarray(lattice, dtype=np.int64).reshape(3)
        self.level_scale = np.asarray(level_scale, dtype=np.int64).reshape(-1, 3)
        self.leaf_level = np.asarray(leaf_level, dtype=np.int64).reshape(-1)
        self.leaf_origin = np.asarray(leaf_origin, dtype=np.int64).reshape(-1, 3)
        self.seamless = bool(seamless)
        """Whether the hanging probes are stitched (:attr:`PlacementOptions.seamless`)."""
        self._check()
        self._derive()

    # -- construction -------------------------------------------------------------

    @classmethod
    def fit(cls, scene_or_bounds: SceneOrBounds, options: PlacementOptions | None = None, *,
            rotation: ArrayLike | None = None) -> "AdaptiveGrid":
        """Place probes for a scene (or empty bounds ``(lo, hi)``) with ``options`` (:class:`PlacementOptions`)."""
        opts = resolve_placement(scene_or_bounds, options, rotation=rotation)
        rot = _rotation(rotation)
        lo, hi = _box(scene_or_bounds, rot, opts.margin)
        extent = hi - lo
        inset = np.minimum(WALL_INSET * INSET_LEVEL_SPACING * opts.max_spacing, 0.25 * extent)
        lo, extent = lo + inset, extent - 2.0 * inset
        root = np.maximum(1, np.ceil(extent / opts.max_spacing - 1e-9)).astype(np.int64)
        scales = level_scales(extent / root, opts.min_spacing)
        while int(np.prod(root * scales[0])) > MAX_LOOKUP_CELLS and len(scales) > 1:
            scales = scales[:-1] // scales[-2]  # drop the finest level
        lattice = root * scales[0]
        spacing = extent / lattice
        tree = Octree(root, scales)
        if options is not None and options.probe_density is not None and tree.probe_count > opts.probe_budget:
            opts = replace(opts, probe_budget=tree.probe_count)  # a density's budget is at least the coarsest level
        if tree.probe_count > opts.probe_budget:
            raise InvalidArgumentError(
                "probe_budget", f"{opts.probe_budget} probes cannot hold even the coarsest level "
                f"({tree.probe_count} probes at max_spacing {opts.max_spacing:g} m); raise it or max_spacing")
        is_scene = not (isinstance(scene_or_bounds, (tuple, list)) and len(scene_or_bounds) == 2)
        if is_scene and len(scales) > 1:
            tree.refine(surface_area_grid(scene_or_bounds, rot, lo, spacing, lattice), opts.probe_budget, spacing)
        alive = np.nonzero(tree.alive)[0]
        grid = cls(rot @ lo, spacing, lattice, scales, np.array(tree.level)[alive],
                   np.array(tree.origin).reshape(-1, 3)[alive], rot, seamless=opts.seamless)
        grid.placement = opts
        return grid

    def _check(self) -> None:
        L = self.level_scale.shape[0]
        if L < 1 or np.any(self.level_scale < 1) or np.any(self.level_scale[-1] != 1) or np.any(self.lattice < 1):
            raise InvalidArgumentError("grid", "adaptive grid with invalid levels or lattice")
        if np.any(self.lattice % self.level_scale[0]):
            raise InvalidArgumentError("grid", "adaptive grid lattice is not a whole number of root cells")
        if L > 1 and np.any(self.level_scale[:-1] % self.level_scale[1:]):
            raise InvalidArgumentError("grid", "adaptive grid levels do not nest (each must divide the one above)")
        if int(np.prod(self.lattice)) > MAX_LOOKUP_CELLS:
            raise InvalidArgumentError("grid", f"adaptive grid lattice of {self.lattice.tolist()} cells exceeds "
                                               f"{MAX_LOOKUP_CELLS} cells")
        if self.leaf_level.shape[0] != self.leaf_origin.shape[0] or self.leaf_level.shape[0] == 0:
            raise InvalidArgumentError("grid", "adaptive grid needs one level and one origin per leaf")
        if np.any((self.leaf_level < 0) | (self.leaf_level >= L)):
            raise InvalidArgumentError("grid", "adaptive grid leaf level out of range")
        size = self.level_scale[self.leaf_level]
        if np.any(self.leaf_origin < 0) or np.any(self.leaf_origin + size > self.lattice) or np.any(self.leaf_origin % size):
            raise InvalidArgumentError("grid", "adaptive grid leaf outside the lattice or off its level's cells")
        if int(np.prod(size, axis=1).sum()) != int(np.prod(self.lattice)):
            raise InvalidArgumentError("grid", "adaptive grid leaves do not tile the lattice once")

    # -- derived tables -------------------------------------------------------------

    def _derive(self) -> None:
        size = self.level_scale[self.leaf_level]  # [B, 3]
        corners = self.leaf_origin[:, None, :] + CORNER_OFFSETS[None] * size[:, None, :]  # [B, 8, 3]
        key = self._key(corners.reshape(-1, 3))
        unique, inverse = np.unique(key, return_inverse=True)
        self.probe_coords = self._unkey(unique)
        self.leaf_probes = inverse.reshape(-1, 8).astype(np.int64)
        nx, ny, nz = (int(v) for v in self.lattice)
        leaf_of = np.full((nz, ny, nx), -1, dtype=np.int64)
        for leaf in range(self.leaf_count):
            lo, hi = self.leaf_origin[leaf], self.leaf_origin[leaf] + size[leaf]
            leaf_of[lo[2]:hi[2], lo[1]:hi[1], lo[0]:hi[0]] = leaf
        if np.any(leaf_of < 0):
            raise InvalidArgumentError("grid", "adaptive grid leaves overlap")
        self._check_balance(self.leaf_level[leaf_of])
        self.leaf_of_cell = leaf_of.reshape(-1)
        self._hanging()

    @staticmethod
    def _check_balance(level: np.ndarray) -> None:
        """Refuse leaves that touch (faces, edges, corners) two or more levels apart; ``level [nz, ny, nx]``
        is the level of each finest cell's leaf."""
        nz, ny, nx = level.shape
        for dz in (0, 1):
            for dy in (-1, 0, 1):
                for dx in (-1, 0, 1):
                    if (dz, dy, dx) <= (0, 0, 0):
                        continue  # each unordered neighbour pair once
                    a = level[0:nz - dz, max(0, -dy):ny - max(0, dy), max(0, -dx):nx - max(0, dx)]
                    b = level[dz:nz, max(0, dy):ny - max(0, -dy), max(0, dx):nx - max(0, -dx)]
                    if a.size and np.any(np.abs(a - b) > 1):
                        raise InvalidArgumentError("grid", "adaptive grid is not 2:1 balanced (touching leaves "
                                                           "two levels apart)")

    def _key(self, coords: np.ndarray) -> np.ndarray:
        nx, ny = int(self.lattice[0]) + 1, int(self.lattice[1]) + 1
        c = np.asarray(coords, dtype=np.int64)
        return c[..., 0] + nx * (c[..., 1] + ny * c[..., 2])

    def _unkey(self, key: np.ndarray) -> np.ndarray:
        nx, ny = int(self.lattice[0]) + 1, int(self.lattice[1]) + 1
        return np.stack([key % nx, (key // nx) % ny, key // (nx * ny)], axis=-1)

    def _hanging(self) -> None:
        """Find the hanging probes and the trilinear weights of the coarser leaf corners they take."""
        key_sorted = self._key(self.probe_coords)  # sorted: probe_coords came from np.unique
        rows, sources, weights = [], [], []
        taken = np.zeros(self.probe_count, dtype=bool)
        for leaf in np.lexsort((np.arange(self.leaf_count), self.leaf_level)) if self.seamless else ():
            level = int(self.leaf_level[leaf])
            if level + 1 >= self.level_count:
                continue
            size = self.level_scale[level]
            step = self.level_scale[level + 1]
            lo = self.leaf_origin[leaf]
            axes = [np.arange(0, size[a] + 1, step[a]) for a in range(3)]
            z, y, x = np.meshgrid(axes[2], axes[1], axes[0], indexing="ij")
            rel = np.stack([x.reshape(-1), y.reshape(-1), z.reshape(-1)], axis=1)
            on_boundary = np.any((rel == 0) | (rel == size), axis=1)
            corner = np.all((rel == 0) | (rel == size), axis=1)
            rel = rel[on_boundary & ~corner]
            if rel.size == 0:
                continue
            key = self._key(lo + rel)
            pos = np.searchsorted(key_sorted, key)
            pos = np.minimum(pos, key_sorted.size - 1)
            found = key_sorted[pos] == key
            for r, p in zip(rel[found], pos[found]):
                if taken[p]:
                    continue
                taken[p] = True
                rows.append(int(p))
                sources.append(self.leaf_probes[leaf])
                weights.append(trilinear_weights(r / size))
        # leaves were visited coarsest first, so a hanging probe's sources are final before it is set
        self.hanging = np.array(rows, dtype=np.int64).reshape(-1)
        """``[H]`` hanging probes, in the order :meth:`stitch` sets them (coarser constraints first)."""
        self.hanging_sources = np.array(sources, dtype=np.int64).reshape(-1, 8)
        self.hanging_weights = np.array(weights, dtype=np.float64).reshape(-1, 8)

    # -- layout ---------------------------------------------------------------------

    @property
    def probe_count(self) -> int:
        return int(self.probe_coords.shape[0])

    @property
    def leaf_count(self) -> int:
        return int(self.leaf_level.shape[0])

    @property
    def level_count(self) -> int:
        return int(self.level_scale.shape[0])

    @property
    def level_spacing(self) -> np.ndarray:
        """``[L, 3]`` probe spacing of each level along the local axes, metres (level 0 the coarsest)."""
        return self.level_scale * self.lattice_spacing

    @property
    def spacing(self) -> np.ndarray:
        """``[3]`` probe spacing of the finest level that has leaves, metres (the smallest probe spacing: what
        biases, clearances and relocation limits scale with, as a uniform grid's ``spacing``)."""
        return self.level_spacing[int(self.leaf_level.max())]

    @property
    def cell_diagonal(self) -> float:
        """Diagonal of the largest leaf, metres."""
        return float(np.linalg.norm(self.level_spacing[int(self.leaf_level.min())]))

    @property
    def probe_level(self) -> np.ndarray:
        """``[probe_count]`` the finest level among the leaves each probe is a corner of."""
        out = np.zeros(self.probe_count, dtype=np.int64)
        np.maximum.at(out, self.leaf_probes.reshape(-1), np.repeat(self.leaf_level, 8))
        return out

    def positions(self, indices: ArrayLike | None = None) -> np.ndarray:
        """World positions ``[probe_count, 3]`` float64 of the probes (or of the given ``indices``)."""
        c = self.probe_coords if indices is None else self.probe_coords[np.asarray(indices, dtype=np.int64)]
        return self.origin + (c * self.lattice_spacing) @ self.rotation.T

    def to_local(self, points: ArrayLike) -> np.ndarray:
        """World points ``[..., 3]`` in the grid's frame, relative to ``origin``, metres."""
        return (np.asarray(points, dtype=np.float64) - self.origin) @ self.rotation

    def locate(self, local: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Float64 lookup of grid-frame points ``local [N, 3]`` (:meth:`to_local`): the leaf ``[N]``
        covering each (points outside the box take the nearest border leaf) and the point's
        fractional position in it ``[N, 3]``, clamped to [0, 1]."""
        p = np.asarray(local, dtype=np.float64).reshape(-1, 3)
        cell = np.clip(np.floor(p / self.lattice_spacing), 0, self.lattice - 1).astype(np.int64)
        nx, ny = int(self.lattice[0]), int(self.lattice[1])
        leaf = self.leaf_of_cell[cell[:, 0] + nx * (cell[:, 1] + ny * cell[:, 2])]
        size = self.level_scale[self.leaf_level[leaf]] * self.lattice_spacing
        alpha = np.clip((p - self.leaf_origin[leaf] * self.lattice_spacing) / size, 0.0, 1.0)
        return leaf, alpha

    def neighbours(self, indices: ArrayLike) -> np.ndarray:
        """``[n, K]`` the probes sharing a leaf with each of the probes ``indices [n]``, ascending, -1 padded."""
        if getattr(self, "_neighbours", None) is None:
            self._neighbours = self.neighbour_table()
        return self._neighbours[np.asarray(indices, dtype=np.int64)]

    def neighbour_table(self) -> np.ndarray:
        """``[probe_count, K]`` the probes sharing a leaf with each probe, ascending, padded with -1."""
        a = np.repeat(self.leaf_probes, 8, axis=1).reshape(-1)
        b = np.tile(self.leaf_probes, (1, 8)).reshape(-1)
        pairs = np.unique(np.stack([a, b], axis=1)[a != b], axis=0)
        counts = np.bincount(pairs[:, 0], minlength=self.probe_count)
        table = np.full((self.probe_count, max(1, int(counts.max(initial=0)))), -1, dtype=np.int64)
        start = np.concatenate([[0], np.cumsum(counts)[:-1]])
        col = np.arange(pairs.shape[0]) - start[pairs[:, 0]]
        table[pairs[:, 0], col] = pairs[:, 1]
        return table

    def stitch(self, values: np.ndarray, *, squared: bool = False) -> np.ndarray:
        """``values [probe_count, ...]`` with every hanging probe set to the trilinear interpolation of the
        coarser leaf's corners (coarser constraints first, so chains resolve). ``squared``: ``values`` are
        standard errors of independent estimates, combined as ``sqrt(sum w^2 se^2)``."""
        out = np.array(values, copy=True)
        flat = out.reshape(out.shape[0], -1)
        for row, src, w in zip(self.hanging, self.hanging_sources, self.hanging_weights):
            v = flat[src].astype(np.float64)
            if squared:
                flat[row] = np.sqrt(np.einsum("k,km->m", w * w, v * v)).astype(flat.dtype)
            else:
                flat[row] = np.einsum("k,km->m", w, v).astype(flat.dtype)
        return out

    def describe(self) -> str:
        """One line: probes, leaves, levels and their spacings."""
        spacings = ", ".join(f"{float(s.max()):.3g}" for s in self.level_spacing)
        stitched = f"{self.hanging.size} stitched" if self.seamless else "not stitched"
        return (f"adaptive: {self.probe_count} probes ({stitched}) on {self.leaf_count} leaves, "
                f"{self.level_count} levels of {spacings} m")

    # -- serialisation --------------------------------------------------------------

    def to_dict(self) -> dict:
        return {
            "layout": self.layout,
            "origin": self.origin.tolist(),
            "lattice_spacing": self.lattice_spacing.tolist(),
            "lattice": self.lattice.tolist(),
            "level_scale": self.level_scale.tolist(),
            "rotation": self.rotation.tolist(),
            "leaves": np.concatenate([self.leaf_level[:, None], self.leaf_origin], axis=1).reshape(-1).tolist(),
            "seamless": self.seamless,
        }

    @classmethod
    def from_dict(cls, d: dict) -> "AdaptiveGrid":
        try:
            leaves = np.asarray(d["leaves"], dtype=np.int64).reshape(-1, 4)
            return cls(d["origin"], d["lattice_spacing"], d["lattice"], d["level_scale"], leaves[:, 0], leaves[:, 1:],
                       d.get("rotation"), seamless=bool(d.get("seamless", True)))
        except (KeyError, TypeError, ValueError) as exc:
            raise InvalidArgumentError("grid", f"incomplete adaptive grid description ({exc})") from None

    def __eq__(self, other) -> bool:
        return (isinstance(other, AdaptiveGrid) and np.array_equal(self.origin, other.origin)
                and np.array_equal(self.lattice_spacing, other.lattice_spacing)
                and np.array_equal(self.rotation, other.rotation)
                and np.array_equal(self.lattice, other.lattice) and np.array_equal(self.level_scale, other.level_scale)
                and np.array_equal(self.leaf_level, other.leaf_level)
                and np.array_equal(self.leaf_origin, other.leaf_origin) and self.seamless == other.seamless)

    __hash__ = None

    def __repr__(self) -> str:
        return f"AdaptiveGrid({self.describe()})"


def grid_from_dict(d: dict) -> ProbeGrid | AdaptiveGrid:
    """A :class:`~shprobe.grid.ProbeGrid` or :class:`AdaptiveGrid` from its ``to_dict()``."""
    if not isinstance(d, dict):
        raise InvalidArgumentError("grid", f"must be a grid description, got {type(d).__name__}")
    if d.get("layout") == AdaptiveGrid.layout:
        return AdaptiveGrid.from_dict(d)
    return ProbeGrid.from_dict(d)
