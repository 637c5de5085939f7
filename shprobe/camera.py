"""A pinhole camera and its primary rays (numpy, float64).

Image ``[height, width]``, row 0 at the top, column 0 on the left, as every image in
shprobe. The camera looks from ``eye`` towards ``target``; ``up`` fixes the roll (+y, the
world up of :mod:`shprobe.conventions`, by default); ``fov_y`` is the full vertical field
of view. Pixel ``(row j, column i)`` spans ``[i, i+1] x [j, j+1]`` in pixel units; a
sample at offset ``(sx, sy)`` in [0, 1)^2 inside it goes through the image-plane point

    x = (2 (i + sx) / width - 1) tan(fov_y / 2) width / height
    y = (1 - 2 (j + sy) / height) tan(fov_y / 2)

along ``normalize(forward + x right + y up')`` with ``right = forward x up`` and
``up' = right x forward`` (unit).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Sequence

import numpy as np

from .errors import InvalidArgumentError

if TYPE_CHECKING:
    from .scene import Scene

__all__ = ["Camera", "default_camera", "lit_and_dark_rooms"]


@dataclass(frozen=True)
class Camera:
    """A pinhole camera."""

    eye: tuple[float, float, float]
    """Position of the pinhole, metres."""
    target: tuple[float, float, float]
    """A point the camera looks at, metres."""
    up: tuple[float, float, float] = (0.0, 1.0, 0.0)
    """World direction that appears upward in the image (need not be unit or orthogonal)."""
    fov_y: float = 45.0
    """Full vertical field of view, degrees, in (0, 180)."""
    width: int = 256
    """Image width, pixels."""
    height: int = 256
    """Image height, pixels."""

    def __post_init__(self) -> None:
        for name in ("eye", "target", "up"):
            v = np.asarray(getattr(self, name), dtype=np.float64)
            if v.shape != (3,) or not np.all(np.isfinite(v)):
                raise InvalidArgumentError(name, f"must be 3 finite numbers, got {getattr(self, name)!r}")
        for name in ("width", "height"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise InvalidArgumentError(name, f"must be a positive integer, got {v!r}")
        if not (np.isfinite(self.fov_y) and 0.0 < float(self.fov_y) < 180.0):
            raise InvalidArgumentError("fov_y", f"must be in (0, 180) degrees, got {self.fov_y!r}")
        fwd = np.asarray(self.target, np.float64) - np.asarray(self.eye, np.float64)
        if np.linalg.norm(fwd) < 1e-12:
            raise InvalidArgumentError("target", "coincides with eye")
        fwd /= np.linalg.norm(fwd)
        up = np.asarray(self.up, np.float64)
        if np.linalg.norm(up) < 1e-12 or np.linalg.norm(np.cross(fwd, up / np.linalg.norm(up))) < 1e-6:
            raise InvalidArgumentError("up", "is zero or parallel to the viewing direction")

    @property
    def pixel_count(self) -> int:
        return int(self.width) * int(self.height)

    def basis(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Unit ``(forward, right, up)`` vectors ``[3]`` of the camera frame."""
        fwd = np.asarray(self.target, np.float64) - np.asarray(self.eye, np.float64)
        fwd /= np.linalg.norm(fwd)
        right = np.cross(fwd, np.asarray(self.up, np.float64))
        right /= np.linalg.norm(right)
        return fwd, right, np.cross(right, fwd)

    def generate_rays(self, pixels: np.ndarray | None = None, offsets: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Primary rays ``(origins [N, 3], dirs [N, 3])`` float64, unit directions.

        ``pixels`` ``[N]`` are flat pixel indices ``row * width + column`` (all pixels in
        row-major order when None); ``offsets`` ``[N, 2]`` in [0, 1) place each sample
        inside its pixel as ``(x, y)`` (pixel centres, 0.5, when None).
        """
        w, h = int(self.width), int(self.height)
        if pixels is None:
            pixels = np.arange(w * h, dtype=np.int64)
        pixels = np.asarray(pixels, dtype=np.int64)
        if offsets is None:
            offsets = np.full((pixels.shape[0], 2), 0.5)
        offsets = np.asarray(offsets, dtype=np.float64)
        col = (pixels % w).astype(np.float64)
        row = (pixels // w).astype(np.float64)
        tan_half = np.tan(np.deg2rad(float(self.fov_y)) * 0.5)
        x = (2.0 * (col + offsets[:, 0]) / w - 1.0) * tan_half * (w / h)
        y = (1.0 - 2.0 * (row + offsets[:, 1]) / h) * tan_half
        fwd, right, up = self.basis()
        d = fwd[None, :] + x[:, None] * right[None, :] + y[:, None] * up[None, :]
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        o = np.broadcast_to(np.asarray(self.eye, np.float64), d.shape).copy()
        return o, d


def default_camera(scene: Scene, size: Sequence[int] = (160, 160)) -> Camera:
    """A camera that shows ``scene``: the measured Cornell box view, a view from the dark room of
    two rooms towards the doorway, else a view from outside the bounds (-z side, slightly above)."""
    w, h = (int(size[0]), int(size[1]))
    lo, hi = scene.bounds
    name = getattr(scene, "name", "") or scene.metadata.get("builtin", "")
    if name == "cornell_box":
        return Camera(eye=(0.278, 0.273, -0.800), target=(0.278, 0.273, 0.0), fov_y=39.3, width=w, height=h)
    # the two-room view; buildings keep the outside one
    rooms = lit_and_dark_rooms(scene) if "room_a" in scene.metadata else []
    if len(rooms) == 1:
        (lit_lo, lit_hi), (dark_lo, dark_hi) = rooms[0]
        # stand in the dark room's far corner, look at the wall it shares with the lit one
        lit_c, dark_c = 0.5 * (lit_lo + lit_hi), 0.5 * (dark_lo + dark_hi)
        axis = int(np.argmax(np.abs(lit_c - dark_c)))
        eye = dark_c.copy()
        eye[axis] = dark_c[axis] + 0.45 * (dark_c[axis] - lit_c[axis]) * (dark_hi[axis] - dark_lo[axis]) / max(
            abs(dark_c[axis] - lit_c[axis]), 1e-9)
        eye[1] = dark_lo[1] + 0.6 * (dark_hi[1] - dark_lo[1])
        other = 2 if axis == 0 else 0
        eye[other] = dark_lo[other] + 0.1 * (dark_hi[other] - dark_lo[other])
        target = dark_c.copy()
        target[axis] = dark_c[axis] - 0.5 * (dark_c[axis] - lit_c[axis])
        target[1] = dark_lo[1] + 0.35 * (dark_hi[1] - dark_lo[1])
        return Camera(eye=tuple(eye), target=tuple(target), fov_y=70.0, width=w, height=h)
    if name == "furnace":
        c = 0.5 * (lo + hi)
        return Camera(eye=tuple(c), target=tuple(c - np.array([0.0, 0.0, 1.0])), fov_y=70.0, width=w, height=h)
    c = 0.5 * (lo + hi)
    ext = hi - lo
    eye = np.array([c[0], c[1] + 0.35 * ext[1] + 0.15 * max(ext[0], ext[2]), lo[2] - 0.8 * max(ext[0], ext[1])])
    return Camera(eye=tuple(eye), target=tuple(c), fov_y=50.0, width=w, height=h)


def lit_and_dark_rooms(scene: Scene) -> list:
    """``[(lit_lo, lit_hi), (dark_lo, dark_hi)]`` pairs of rooms a wall separates, from the scene's metadata:
    a two-room scene's ``room_a``/``room_b`` (the lit one holds the emitters), or ``leak_pairs`` naming
    boxes of ``rooms`` (as the atrium's). Empty when the scene names none."""
    meta = scene.metadata
    box = lambda v: tuple(np.asarray(x, np.float64) for x in v)  # noqa: E731
    if "leak_pairs" in meta and isinstance(meta.get("rooms"), dict):
        rooms = meta["rooms"]
        return [(box(rooms[p["lit"]]), box(rooms[p["dark"]])) for p in meta["leak_pairs"]
                if p.get("lit") in rooms and p.get("dark") in rooms]
    if "room_a" not in meta or "room_b" not in meta:
        return []
    a, b = box(meta["room_a"]), box(meta["room_b"])
    em = scene.emitters
    if len(em.triangles) == 0:
        return []
    pos = scene.positions.astype(np.float64)[scene.indices[np.asarray(em.triangles)]].mean(axis=(0, 1))

    def inside(r) -> bool:
        return bool(np.all(pos >= r[0]) and np.all(pos <= r[1]))

    if inside(a) and not inside(b):
        return [(a, b)]
    if inside(b) and not inside(a):
        return [(b, a)]
    return []
