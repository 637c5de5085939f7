"""Seeded points of a scene, on its surfaces and in free space: where a volume is queried,
shaded, fitted and compared with the reference.

Surface points are area-weighted on the non-emissive triangles, on their front side and moved
``surface_offset`` x the scene diagonal along the normal; free points are uniform in the
bounds with random unit normals and kept clear of every surface. A point is redrawn when it
lies inside geometry (more than :data:`INSIDE_THRESHOLD` of :data:`INSIDE_TEST_RAYS` rays from
it hit back faces) or within ``probe_clearance`` of a probe, so no point sits where a volume
stores its data. The Embree scene of :mod:`shprobe.reference` answers the ray queries.
Everything is seeded.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial import cKDTree

from . import reference
from .adaptive import AdaptiveGrid
from .errors import InvalidArgumentError
from .scene import Scene
from .scenes import resolve
from .sh import fibonacci_sphere
from .volume import ProbeVolume

__all__ = ["QueryPoints", "SamplePoints", "query_points", "sample_points", "nearest_surface_distance",
           "INSIDE_TEST_RAYS", "INSIDE_THRESHOLD", "DISTANCE_RAYS"]

#: Rays of the inside-geometry test of candidate points.
INSIDE_TEST_RAYS = 32
#: A candidate point is inside geometry above this back-face fraction (the bake's own threshold).
INSIDE_THRESHOLD = 0.25
#: Rays of the distance-to-surface estimate of free-space points.
DISTANCE_RAYS = 64


def _check_positive_int(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise InvalidArgumentError(name, f"must be a positive integer, got {value!r}")
    if value < 1:
        raise InvalidArgumentError(name, f"must be a positive integer, got {value}")
    return int(value)


def _first_hits(prepared, origins: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closest hits ``(triangle [N] (-1: miss), distance [N])`` of rays on the Embree scene."""
    n = origins.shape[0]
    if prepared.embree is None or n == 0:
        return np.full(n, -1, np.int64), np.full(n, np.inf)
    r = prepared.embree.run(np.ascontiguousarray(origins, np.float32), np.ascontiguousarray(dirs, np.float32),
                            output=1)
    tri = np.asarray(r["primID"], dtype=np.int64)
    miss = np.asarray(r["geomID"]) < 0
    tri[miss] = -1
    t = np.asarray(r["tfar"], dtype=np.float64)
    t[miss] = np.inf
    return tri, t


def _sphere_dirs(count: int, rng: np.random.Generator) -> np.ndarray:
    """A spherical Fibonacci set of ``count`` directions, randomly rotated."""
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return np.asarray(fibonacci_sphere(count), dtype=np.float64) @ q.T


def _inside_fraction(prepared, points: np.ndarray, rng: np.random.Generator,
                     rays: int = INSIDE_TEST_RAYS) -> np.ndarray:
    """Share ``[N]`` of ``rays`` rays from each point whose first hit is a back face."""
    if points.shape[0] == 0:
        return np.zeros(0)
    d = _sphere_dirs(rays, rng)
    o = np.repeat(points, rays, axis=0)
    dd = np.tile(d, (points.shape[0], 1))
    tri, _ = _first_hits(prepared, o, dd)
    hit = tri >= 0
    back = np.zeros(tri.shape, bool)
    back[hit] = np.einsum("ij,ij->i", prepared.normal[tri[hit]], dd[hit]) > 0.0
    return back.reshape(-1, rays).mean(axis=1)


def nearest_surface_distance(prepared: reference.PreparedScene, points: ArrayLike, *, rays: int = DISTANCE_RAYS,
                             seed: int = 0) -> np.ndarray:
    """Distance ``[N]`` from each point to the nearest surface, estimated as the shortest of ``rays``
    ray hits (an upper bound within ``1/cos`` of the angular gap between the rays; inf where all miss)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if p.shape[0] == 0:
        return np.zeros(0)
    d = _sphere_dirs(rays, np.random.default_rng(seed))
    out = np.empty(p.shape[0])
    step = max(1, (1 << 18) // rays)
    for lo in range(0, p.shape[0], step):
        chunk = p[lo:lo + step]
        _, t = _first_hits(prepared, np.repeat(chunk, rays, axis=0), np.tile(d, (chunk.shape[0], 1)))
        out[lo:lo + step] = t.reshape(-1, rays).min(axis=1)
    return out


def _nearest_probe_distance(volume: ProbeVolume, points: np.ndarray) -> np.ndarray:
    """Distance ``[N]`` to the nearest probe (baked positions; on a uniform grid among the 27 lattice neighbours)."""
    grid = volume.grid
    if isinstance(grid, AdaptiveGrid):
        return cKDTree(volume.positions()).query(points)[0] if points.shape[0] else np.zeros(0)
    res = np.asarray(grid.resolution)
    positions = volume.positions()
    centre = np.clip(np.rint(grid.world_to_grid(points)).astype(np.int64), 0, res - 1)
    best = np.full(points.shape[0], np.inf)
    for dz in (-1, 0, 1):
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                c = np.clip(centre + np.array([dx, dy, dz]), 0, res - 1)
                idx = grid.index(c[:, 0], c[:, 1], c[:, 2])
                best = np.minimum(best, np.linalg.norm(positions[idx] - points, axis=1))
    return best


@dataclass
class QueryPoints:
    """Query points ``[N, 3]``, unit normals ``[N, 3]``, whether on a surface ``[N]`` and distance to it ``[N]``."""

    points: np.ndarray
    normals: np.ndarray
    on_surface: np.ndarray
    surface_distance: np.ndarray

    @property
    def count(self) -> int:
        return int(self.points.shape[0])

    def subset(self, mask: np.ndarray) -> "QueryPoints":
        return QueryPoints(self.points[mask], self.normals[mask], self.on_surface[mask], self.surface_distance[mask])


@dataclass
class _Sampler:
    """Draws candidate points of one scene and keeps those clear of geometry and probes (:func:`query_points`)."""

    prepared: reference.PreparedScene
    rng: np.random.Generator
    seed: int
    lo: np.ndarray
    """``[3]`` lowest corner of the box points may lie in, metres."""
    hi: np.ndarray
    offset: float
    """Metres surface points sit off their surface (and the slack of the box test)."""
    volume: ProbeVolume | None
    clearance: float
    """Metres a point keeps from every probe of ``volume`` (0: none)."""
    free_clearance: float
    """Metres a free-space point keeps from every surface."""
    tri_pos: np.ndarray
    """``[T, 3, 3]`` triangle corners."""
    tri_normals: np.ndarray
    weight: np.ndarray
    """``[T]`` the triangles' chance to hold a surface point (area; 0 for emitters and outside the box)."""

    def keep(self, p: np.ndarray, free: bool) -> np.ndarray:
        """Which of the candidates ``p`` ``[M, 3]`` are inside the box, clear of probes and outside geometry."""
        ok = np.all((p >= self.lo - self.offset) & (p <= self.hi + self.offset), axis=1)
        if self.clearance > 0.0 and ok.any():
            ok[ok] = _nearest_probe_distance(self.volume, p[ok]) >= self.clearance
        if ok.any():
            ok[ok] = _inside_fraction(self.prepared, p[ok], self.rng) <= INSIDE_THRESHOLD
        if free and ok.any():
            ok[ok] = nearest_surface_distance(self.prepared, p[ok], seed=self.seed + 1) >= self.free_clearance
        return ok

    def candidates(self, m: int, kind: str) -> tuple[np.ndarray, np.ndarray]:
        """``m`` candidate points and normals ``[m, 3]``: area-weighted on surfaces, or uniform in the box."""
        rng = self.rng
        if kind == "surface":
            t = rng.choice(self.weight.size, size=m, p=self.weight / self.weight.sum())
            u = rng.uniform(size=(m, 2))
            su = np.sqrt(u[:, 0])
            b0, b1 = 1.0 - su, su * (1.0 - u[:, 1])
            v = self.tri_pos[t]
            nn = self.tri_normals[t]
            p = b0[:, None] * v[:, 0] + b1[:, None] * v[:, 1] + (1.0 - b0 - b1)[:, None] * v[:, 2] + self.offset * nn
            return p, nn
        p = self.lo + (self.hi - self.lo) * rng.uniform(size=(m, 3))
        nn = rng.normal(size=(m, 3))
        nn /= np.linalg.norm(nn, axis=1, keepdims=True)
        return p, nn

    def draw(self, n: int, kind: str) -> tuple[np.ndarray, np.ndarray]:
        """``n`` kept points and normals ``[n, 3]`` of ``kind`` (``"surface"`` or ``"free"``)."""
        pts, nrm, have = [], [], 0
        for _ in range(64):
            if have >= n:
                break
            p, nn = self.candidates(max(64, 2 * (n - have)), kind)
            ok = self.keep(p, kind == "free")
            pts.append(p[ok])
            nrm.append(nn[ok])
            have += int(ok.sum())
        if have < n:
            raise InvalidArgumentError("points", f"found only {have} of {n} {kind} points clear of geometry and probes")
        return np.concatenate(pts)[:n], np.concatenate(nrm)[:n]


def _sampler(scene, *, seed: int, surface_offset: float, volume: ProbeVolume | None, probe_clearance: float, bounds,
             prepared) -> _Sampler:
    rng = np.random.default_rng(seed)
    prepared = prepared if prepared is not None else reference.prepare(scene)
    s_lo, s_hi = scene.bounds
    lo, hi = (s_lo, s_hi) if bounds is None else (np.asarray(bounds[0], float), np.asarray(bounds[1], float))
    diag = float(np.linalg.norm(s_hi - s_lo))
    offset = float(surface_offset) * diag
    clearance = 0.0 if volume is None else float(probe_clearance) * float(np.min(volume.grid.spacing))
    tri_pos = scene.positions.astype(np.float64)[scene.indices]  # [T, 3, 3]
    area = 0.5 * np.linalg.norm(np.cross(tri_pos[:, 1] - tri_pos[:, 0], tri_pos[:, 2] - tri_pos[:, 0]), axis=1)
    emissive = np.any(scene.triangle_emission > 0.0, axis=1)
    # emitters are skipped (their light is the emission, not the probes'), unless nothing else exists
    weight = np.where(emissive, 0.0, area) if not emissive.all() else area.copy()
    if bounds is not None:
        cent = tri_pos.mean(axis=1)
        weight = np.where(np.all((cent >= lo) & (cent <= hi), axis=1), weight, 0.0)
    # Free points keep clear of surfaces: the reference moves ray origins along the normal by its own
    # offset, which would carry a point closer than that through the wall it faces.
    extent = max(diag, float(np.abs(np.concatenate([s_lo, s_hi])).max()))
    free_clearance = max(offset, 10.0 * reference.OFFSET_SCALE * extent)
    return _Sampler(prepared, rng, seed, lo, hi, offset, volume, clearance, free_clearance, tri_pos,
                    scene.triangle_normals, weight)


def query_points(scene: Scene, count: int, *, seed: int = 0, free_fraction: float = 0.25, surface_offset: float = 1e-3,
                  volume: ProbeVolume | None = None, probe_clearance: float = 0.1,
                  bounds: tuple[ArrayLike, ArrayLike] | None = None,
                  prepared: reference.PreparedScene | None = None) -> QueryPoints:
    """``count`` seeded query points of ``scene`` (see the module docstring).

    ``free_fraction`` of them in free space (uniform in ``bounds``, default the scene's, with
    random unit normals, at least ``surface_offset`` x the scene diagonal, and ten times the reference's
    ray offset, from every surface), the rest area-weighted on non-emissive triangles, on the front side,
    ``surface_offset`` x the scene diagonal off the surface. Points inside geometry, outside
    ``bounds`` or within ``probe_clearance`` x the smallest spacing of a probe of ``volume`` are
    redrawn. Raises :class:`InvalidArgumentError` when too few can be found.
    """
    count = _check_positive_int("points", count)
    for name, value in (("free_fraction", free_fraction), ("surface_offset", surface_offset),
                        ("probe_clearance", probe_clearance)):
        if not (isinstance(value, (int, float, np.floating)) and 0.0 <= float(value) <= 1.0):
            raise InvalidArgumentError(name, f"must be a number in [0, 1], got {value!r}")
    sampler = _sampler(scene, seed=seed, surface_offset=surface_offset, volume=volume, probe_clearance=probe_clearance,
                       bounds=bounds, prepared=prepared)
    n_free = int(round(count * float(free_fraction)))
    n_surf = count - n_free
    parts = []
    if n_surf:
        if not sampler.weight.sum() > 0.0:
            raise InvalidArgumentError("scene", "has no surface inside the bounds to place query points on")
        parts.append(sampler.draw(n_surf, "surface") + (np.ones(n_surf, bool),))
    if n_free:
        parts.append(sampler.draw(n_free, "free") + (np.zeros(n_free, bool),))
    points = np.concatenate([p[0] for p in parts])
    normals = np.concatenate([p[1] for p in parts])
    on_surface = np.concatenate([p[2] for p in parts])
    dist = np.full(points.shape[0], sampler.offset)
    if (~on_surface).any():
        dist[~on_surface] = nearest_surface_distance(sampler.prepared, points[~on_surface], seed=seed + 1)
    return QueryPoints(points, normals, on_surface, dist)


@dataclass(frozen=True)
class SamplePoints:
    """Seeded points of a scene (:func:`sample_points`), each with a unit normal."""

    points: np.ndarray
    """``[N, 3]`` float64 world positions, metres."""
    normals: np.ndarray
    """``[N, 3]`` float64 unit normals: the surface's front-face normal for surface points, a
    random direction for free-space points."""
    on_surface: np.ndarray
    """``[N]`` bool: True for a point on a surface (just off it along the normal), False in free space."""
    surface_distance: np.ndarray
    """``[N]`` float64 distance to the nearest surface, metres (estimated from 64 rays for
    free-space points; the offset off the surface for surface points)."""

    @property
    def count(self) -> int:
        return int(self.points.shape[0])

    def __len__(self) -> int:
        return self.count


def sample_points(scene: Scene | str | os.PathLike, count: int, *, seed: int = 0, free_fraction: float = 0.25,
                  surface_offset: float = 1e-3, volume: ProbeVolume | None = None,
                  probe_clearance: float = 0.1) -> SamplePoints:
    """``count`` seeded points of ``scene`` with normals: where to query, shade or validate a volume.

    ``scene``: a :class:`~shprobe.scene.Scene` or a built-in scene name or scene file.
    ``round(free_fraction * count)`` points lie uniformly in free space inside the scene's
    bounds with random unit normals, kept clear of every surface; the rest are area-weighted on
    the non-emissive triangles, on their front side, ``surface_offset`` x the scene diagonal off
    the surface along its normal. Points inside closed geometry are redrawn. With ``volume`` (a
    :class:`~shprobe.volume.ProbeVolume`), points within ``probe_clearance`` x its smallest
    spacing of a probe are redrawn too, so no point sits where the volume stores its data.
    The same arguments give the same points (``seed``). These are the points
    :func:`shprobe.validation.validate` measures at. Raises
    :class:`~shprobe.errors.InvalidArgumentError` for a bad argument and when the scene leaves
    too little room for ``count`` points.
    """
    if isinstance(scene, str) or hasattr(scene, "__fspath__"):
        scene = resolve(scene)
    if not isinstance(scene, Scene):
        raise InvalidArgumentError("scene", f"must be a shprobe Scene or a scene name/path, got {type(scene).__name__}")
    if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or count < 1:
        raise InvalidArgumentError("count", f"must be a positive integer, got {count!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InvalidArgumentError("seed", f"must be a non-negative integer, got {seed!r}")
    for name, value, lo, hi in (("free_fraction", free_fraction, 0.0, 1.0),
                                ("surface_offset", surface_offset, 0.0, 0.1),
                                ("probe_clearance", probe_clearance, 0.0, 0.5)):
        if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) \
                or not (math.isfinite(float(value)) and lo <= float(value) <= hi):
            raise InvalidArgumentError(name, f"must be a number in [{lo:g}, {hi:g}], got {value!r}")
    if volume is not None:
        if not isinstance(volume, ProbeVolume):
            raise InvalidArgumentError("volume", f"must be a ProbeVolume or None, got {type(volume).__name__}")
    q = query_points(scene, int(count), seed=int(seed), free_fraction=float(free_fraction),
                     surface_offset=float(surface_offset), volume=volume,
                     probe_clearance=float(probe_clearance))
    return SamplePoints(points=np.asarray(q.points, dtype=np.float64), normals=np.asarray(q.normals, dtype=np.float64),
                        on_surface=np.asarray(q.on_surface, dtype=bool),
                        surface_distance=np.asarray(q.surface_distance, dtype=np.float64))
