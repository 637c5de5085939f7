"""Small geometry builders shared by the built-in scenes (all in metres, +y up)."""

from __future__ import annotations

import numpy as np

from shprobe.scene import EnvironmentLight, Material, MeshPart, Scene, Sun, scene_from_parts

__all__ = ["Builder", "quad_facing", "box_faces"]


def quad_facing(corners, toward) -> tuple[np.ndarray, np.ndarray]:
    """A planar quad ``[4, 3]`` (corners in order around it) as two triangles whose front faces ``toward`` a point.

    Returns ``(positions [4, 3], indices [2, 3])``.
    """
    c = np.asarray(corners, dtype=np.float64)
    idx = np.array([[0, 1, 2], [0, 2, 3]])
    n = np.cross(c[1] - c[0], c[2] - c[0])
    if np.dot(n, np.asarray(toward, dtype=np.float64) - c.mean(axis=0)) < 0:
        idx = idx[:, ::-1]
    return c, idx


def box_faces(lo, hi, *, inward: bool = False, skip: tuple[str, ...] = ()) -> tuple[np.ndarray, np.ndarray]:
    """An axis-aligned box as 12 triangles (fewer with ``skip`` of "-x", "+x", "-y", "+y", "-z", "+z").

    Front faces point out of the box, or into it with ``inward``.
    """
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    centre = 0.5 * (lo + hi)
    pos, idx = [], []
    for axis in range(3):
        for side, value in (("-", lo[axis]), ("+", hi[axis])):
            if f"{side}{'xyz'[axis]}" in skip:
                continue
            a, b = [k for k in range(3) if k != axis]
            corners = np.zeros((4, 3))
            corners[:, axis] = value
            for k, (sa, sb) in enumerate(((0, 0), (1, 0), (1, 1), (0, 1))):
                corners[k, a] = (lo, hi)[sa][a]
                corners[k, b] = (lo, hi)[sb][b]
            out = corners.mean(axis=0) + (corners.mean(axis=0) - centre)
            target = centre if inward else out
            c, i = quad_facing(corners, target)
            idx.append(i + 4 * len(pos))
            pos.append(c)
    return np.concatenate(pos), np.concatenate(idx)


class Builder:
    """Collects triangles by material and makes a :class:`Scene`."""

    def __init__(self, name: str):
        self.name = name
        self.parts: list[MeshPart] = []

    def add(self, positions, indices, material: Material) -> None:
        self.parts.append(MeshPart(np.asarray(positions, np.float64), np.asarray(indices, np.int64), material))

    def quad(self, corners, toward, material: Material) -> None:
        self.add(*quad_facing(corners, toward), material)

    def box(self, lo, hi, material: Material, **kwargs) -> None:
        self.add(*box_faces(lo, hi, **kwargs), material)

    def build(self, *, environment: EnvironmentLight | None = None, sun: Sun | None = None, **metadata) -> Scene:
        return scene_from_parts(
            self.parts, source=f"built-in scene {self.name}", name=self.name,
            environment=environment, sun=sun, metadata={"builtin": self.name, **metadata},
        )
