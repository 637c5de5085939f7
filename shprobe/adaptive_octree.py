"""The octree of :mod:`shprobe.adaptive`: surface area per cell at each level, and the refinement
that splits the cells holding the most of it within a probe budget."""

from __future__ import annotations

import heapq
from typing import Union

import numpy as np
from numpy.typing import ArrayLike
from scipy.ndimage import maximum_filter

from .scene import Scene

#: Where a grid is placed: a scene, or the ``(lo, hi)`` corners ``[3]`` of a box, metres.
SceneOrBounds = Union[Scene, tuple[ArrayLike, ArrayLike]]

#: Most levels of an adaptive grid (the finest spacing is then at least ``max_spacing / 2**(MAX_LEVELS - 1)``).
MAX_LEVELS = 6
#: An axis is halved at the next level when it is longer than this fraction of the cell's longest axis.
HALVE_FRACTION = 0.75
#: A level is added while its longest spacing is at least this fraction of ``min_spacing``.
LEVEL_SLACK = 0.9
#: Refinement ends after this many splits in a row were skipped for the budget.
MAX_SKIPPED = 64
#: Most surface samples taken to find the cells that hold geometry.
MAX_SURFACE_SAMPLES = 1 << 22

#: The 8 corner offsets of a cell, corner ``c`` at ``(c & 1, (c >> 1) & 1, (c >> 2) & 1)`` (as the uniform blend).
CORNER_OFFSETS = np.array([[(c >> a) & 1 for a in range(3)] for c in range(8)], dtype=np.int64)


def _triangles(scene) -> np.ndarray:
    """``[T, 3, 3]`` float64 world corners of a scene's triangles (none for bounds or a sky-only scene)."""
    positions = np.asarray(getattr(scene, "positions", np.zeros((0, 3))), dtype=np.float64)
    indices = np.asarray(getattr(scene, "indices", np.zeros((0, 3))), dtype=np.int64).reshape(-1, 3)
    if bool(getattr(scene, "metadata", {}).get("sky_only", False)):
        indices = indices[:0]
    return positions[indices]


def _areas(tri: np.ndarray) -> np.ndarray:
    """``[T]`` areas of triangles ``[T, 3, 3]``, m^2."""
    return 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)


def surface_area(scene: SceneOrBounds) -> float:
    """Total area of a scene's triangles, m^2 (0 for bounds or a sky)."""
    return float(_areas(_triangles(scene)).sum())


# --------------------------------------------------------------------------- levels and geometry


def level_scales(root_spacing: np.ndarray, min_spacing: float) -> np.ndarray:
    """``[L, 3]`` finest cells per cell of each level (level 0 the root, the last all ones)."""
    factors = []
    s = root_spacing.astype(np.float64).copy()
    while len(factors) < MAX_LEVELS - 1:
        r = np.where(s > HALVE_FRACTION * s.max(), 2, 1)
        nxt = s / r
        if nxt.max() < LEVEL_SLACK * min_spacing:  # slack: the wall inset shrinks the box a little
            break
        factors.append(r)
        s = nxt
    scales = [np.ones(3, dtype=np.int64)]
    for r in reversed(factors):
        scales.append(scales[-1] * r)
    return np.array(scales[::-1], dtype=np.int64)


def surface_area_grid(scene: SceneOrBounds, rotation: np.ndarray, lo: np.ndarray, spacing: np.ndarray,
                       lattice: np.ndarray) -> np.ndarray:
    """Surface area (m^2) per finest cell ``[nz, ny, nx]``, from samples on a barycentric lattice of each
    triangle no coarser than half a finest cell (so every cell a triangle crosses receives some), up to
    4096 steps an edge and :data:`MAX_SURFACE_SAMPLES` in all, past which the lattices coarsen."""
    area = np.zeros(tuple(int(v) for v in lattice[::-1]), dtype=np.float64)
    tri = _triangles(scene) @ rotation  # [T, 3, 3] in the grid's frame
    if tri.shape[0] == 0:
        return area
    tri_area = _areas(tri)
    longest = np.max(np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2), axis=1)
    step = 0.5 * float(spacing.min())
    k = np.clip(np.ceil(longest / step), 1, 1 << 12).astype(np.int64)
    while int(((k + 1) * (k + 2) // 2).sum()) > MAX_SURFACE_SAMPLES and k.max() > 1:
        k = np.maximum(1, k // 2)  # coarser sampling on huge scenes: big cells still see their triangles
    for kv in np.unique(k):
        sel = np.nonzero(k == kv)[0]
        i, j = np.meshgrid(np.arange(kv + 1), np.arange(kv + 1), indexing="ij")
        keep = (i + j) <= kv
        u, v = (i[keep] / kv)[None, :, None], (j[keep] / kv)[None, :, None]  # [1, S, 1]
        chunk = max(1, (1 << 20) // u.shape[1])  # triangles per pass: about a million samples
        for lo_t in range(0, sel.size, chunk):
            part = sel[lo_t:lo_t + chunk]
            t = tri[part]
            pts = t[:, None, 0] + u * (t[:, None, 1] - t[:, None, 0]) + v * (t[:, None, 2] - t[:, None, 0])
            cell = np.clip(np.floor((pts.reshape(-1, 3) - lo) / spacing), 0, lattice - 1).astype(np.int64)
            weight = np.repeat(tri_area[part] / u.shape[1], u.shape[1])
            np.add.at(area, (cell[:, 2], cell[:, 1], cell[:, 0]), weight)
    return area


def _block_sums(values: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """Sums of ``values [nz, ny, nx]`` over blocks of ``scale`` (x, y, z) finest cells."""
    nz, ny, nx = values.shape
    sx, sy, sz = (int(v) for v in scale)
    return values.reshape(nz // sz, sz, ny // sy, sy, nx // sx, sx).sum(axis=(1, 3, 5))


def _grown(area: np.ndarray) -> np.ndarray:
    """``[nz, ny, nx]`` bool: geometry in the finest cell or in one of its 26 neighbours."""
    return maximum_filter(area > 0.0, size=3, mode="constant", cval=False)


# --------------------------------------------------------------------------- refinement


class Octree:
    """Leaves of a balanced octree over a finest lattice, refined under a probe budget."""

    def __init__(self, root_resolution: np.ndarray, scales: np.ndarray):
        self.scales = scales
        self.lattice = root_resolution * scales[0]
        self.leaf_of = np.full(tuple(int(v) for v in self.lattice[::-1]), -1, dtype=np.int64)
        self.corners = np.zeros(tuple(int(v) + 1 for v in self.lattice[::-1]), dtype=bool)
        self.count = 0
        self.level: list[int] = []
        self.origin: list[np.ndarray] = []
        self.alive: list[bool] = []
        r = root_resolution
        for k in range(int(np.prod(r))):
            c = np.array([k % r[0], (k // r[0]) % r[1], k // (r[0] * r[1])], dtype=np.int64)
            self._add(0, c * scales[0])

    @property
    def probe_count(self) -> int:
        return self.count

    def _box(self, leaf: int) -> tuple[np.ndarray, np.ndarray]:
        lo = self.origin[leaf]
        return lo, lo + self.scales[self.level[leaf]]

    def _add(self, level: int, origin: np.ndarray) -> None:
        leaf = len(self.level)
        self.level.append(level)
        self.origin.append(origin)
        self.alive.append(True)
        lo, hi = origin, origin + self.scales[level]
        self.leaf_of[lo[2]:hi[2], lo[1]:hi[1], lo[0]:hi[0]] = leaf
        for off in CORNER_OFFSETS:
            x, y, z = np.where(off == 1, hi, lo)
            if not self.corners[z, y, x]:
                self.corners[z, y, x] = True
                self.count += 1

    def neighbours(self, leaf: int) -> np.ndarray:
        """Leaves touching ``leaf`` (faces, edges or corners), in index order."""
        lo, hi = self._box(leaf)
        a, b = np.maximum(lo - 1, 0), np.minimum(hi + 1, self.lattice)
        found = np.unique(self.leaf_of[a[2]:b[2], a[1]:b[1], a[0]:b[0]])
        return found[found != leaf]

    def closure(self, leaf: int) -> list[int]:
        """``leaf`` and every coarser neighbour that must split first to keep the tree 2:1 balanced."""
        out, stack, seen = [], [leaf], {leaf}
        while stack:
            x = stack.pop()
            out.append(x)
            for nb in self.neighbours(x):
                nb = int(nb)
                if self.level[nb] < self.level[x] and nb not in seen:
                    seen.add(nb)
                    stack.append(nb)
        return out

    def _children(self, leaf: int) -> list[np.ndarray]:
        level = self.level[leaf]
        child = self.scales[level + 1]
        f = self.scales[level] // child
        return [self.origin[leaf] + child * np.array([i, j, k]) for k in range(f[2]) for j in range(f[1])
                for i in range(f[0])]

    def new_corners(self, leaves: list[int]) -> int:
        """Probes that splitting ``leaves`` would add."""
        points = set()
        for leaf in leaves:
            level = self.level[leaf]
            child = self.scales[level + 1]
            lo, hi = self._box(leaf)
            axes = [np.arange(lo[a], hi[a] + 1, child[a]) for a in range(3)]
            z, y, x = np.meshgrid(axes[2], axes[1], axes[0], indexing="ij")
            new = ~self.corners[z, y, x]
            points.update(zip(x[new].tolist(), y[new].tolist(), z[new].tolist()))
        return len(points)

    def split(self, leaves: list[int]) -> None:
        """Split ``leaves`` (a :meth:`closure`), coarsest first."""
        for leaf in sorted(leaves, key=lambda x: (self.level[x], x)):
            level = self.level[leaf]
            self.alive[leaf] = False
            for origin in self._children(leaf):
                self._add(level + 1, origin)

    def refine(self, area: np.ndarray, budget: int, cell_size: np.ndarray) -> None:
        """Split leaves holding geometry, the largest :func:`split_priority` first, within ``budget`` probes.

        ``area [nz, ny, nx]``: surface area per finest cell (m^2); ``cell_size [3]``: a finest cell, metres.
        A split that would pass the budget is skipped; refinement ends after :data:`MAX_SKIPPED` in a row.
        """
        near = _grown(area).astype(np.int64)
        level_area = [_block_sums(area, sc) for sc in self.scales]
        level_near = [_block_sums(near, sc) for sc in self.scales]
        last = len(self.scales) - 1
        heap: list = []

        def push(leaf: int) -> None:
            level = self.level[leaf]
            cell = tuple((self.origin[leaf] // self.scales[level])[::-1])
            if level < last and level_near[level][cell] > 0:
                size = float(np.max(self.scales[level] * cell_size))
                heapq.heappush(heap, (-split_priority(float(level_area[level][cell]), size), leaf))

        for leaf in range(len(self.level)):
            push(leaf)
        skipped = 0
        while heap and skipped < MAX_SKIPPED:
            _, leaf = heapq.heappop(heap)
            if not self.alive[leaf]:
                continue
            group = self.closure(leaf)
            if self.probe_count + self.new_corners(group) > budget:
                skipped += 1
                continue
            skipped = 0
            first = len(self.level)
            self.split(group)
            for child in range(first, len(self.level)):
                push(child)


def split_priority(area: float, size: float) -> float:
    """How much splitting a cell of ``size`` metres holding ``area`` m^2 of surface is worth: the surface
    it serves times its size, the width of the band around a shadow edge or a wall that a blend of its
    corners gets wrong (smooth light fares better, as ``size^2``, so this favours the edges)."""
    return area * size


