"""A field of boxes on a ground plane under the procedural sky: about 240k triangles, for timing.

``box_count`` boxes (default 20 000, 12 triangles each) of random footprint and height,
placed uniformly on a square ``extent`` metres wide, from a fixed ``seed``; four materials.
"""

from __future__ import annotations

import numpy as np

from shprobe.errors import InvalidArgumentError
from shprobe.scene import Material, MeshPart, Scene, scene_from_parts

from ._build import box_faces
from .skies import procedural_sky_and_sun


def build(*, box_count: int = 20_000, extent: float = 200.0, seed: int = 7) -> Scene:
    n = int(box_count)
    if n < 1:
        raise InvalidArgumentError("box_count", f"must be at least 1, got {box_count}")
    rng = np.random.default_rng(int(seed))
    unit_pos, unit_idx = box_faces([0, 0, 0], [1, 1, 1])  # 24 vertices, 12 outward triangles
    centre = rng.uniform(-extent / 2, extent / 2, size=(n, 2))
    footprint = rng.uniform(0.4, 2.0, size=(n, 2))
    height = rng.lognormal(mean=0.3, sigma=0.6, size=n).clip(0.2, 12.0)
    lo = np.stack([centre[:, 0] - footprint[:, 0] / 2, np.zeros(n), centre[:, 1] - footprint[:, 1] / 2], axis=1)
    size = np.stack([footprint[:, 0], height, footprint[:, 1]], axis=1)
    positions = (lo[:, None, :] + unit_pos[None] * size[:, None, :]).reshape(-1, 3)
    indices = (unit_idx[None] + 24 * np.arange(n)[:, None, None]).reshape(-1, 3)
    kind = rng.integers(0, 4, size=n)
    palette = [
        Material(base_color=(0.7, 0.7, 0.7), roughness=0.6, name="grey"),
        Material(base_color=(0.6, 0.3, 0.2), roughness=0.5, name="brick"),
        Material(base_color=(0.2, 0.35, 0.55), roughness=0.3, name="blue"),
        Material(base_color=(0.8, 0.75, 0.5), roughness=0.4, metallic=0.3, name="sand"),
    ]
    parts = []
    for k, mat in enumerate(palette):
        sel = np.nonzero(kind == k)[0]
        tri = (12 * sel[:, None] + np.arange(12)[None]).reshape(-1)
        parts.append(MeshPart(positions, indices[tri], mat))
    g = extent
    ground = Material(base_color=(0.3, 0.3, 0.28), roughness=0.9, name="ground")
    parts.append(MeshPart(np.array([[-g, 0, -g], [-g, 0, g], [g, 0, g], [g, 0, -g]], float),
                          np.array([[0, 1, 2], [0, 2, 3]]), ground))
    env, sun = procedural_sky_and_sun()
    return scene_from_parts(parts, source="built-in scene box_field", name="box_field", environment=env, sun=sun,
                            metadata={"builtin": "box_field", "box_count": n, "seed": int(seed)})
