"""What a bake accepts as its scene: a :class:`~shprobe.scene.Scene`, or only a sky (an
environment and/or a sun, :func:`sky_scene`)."""

from __future__ import annotations

import numpy as np

from ..errors import InvalidArgumentError
from ..scene import EnvironmentLight, Material, Scene, Sun
from ..volume import fingerprint_arrays

__all__ = ["sky_scene", "as_scene", "has_geometry", "scene_fingerprint"]


def sky_scene(environment: EnvironmentLight | None = None, sun: Sun | None = None) -> Scene:
    """A scene of only an environment and/or a sun, baked without any geometry.

    :class:`~shprobe.scene.Scene` requires a triangle (``wp.Mesh`` cannot be empty), so
    this holds one tiny placeholder triangle and is marked ``metadata["sky_only"]``: the
    bake then never intersects it.
    """
    if environment is None and sun is None:
        raise InvalidArgumentError("environment", "a sky scene needs an environment or a sun")
    tri = np.array([[0.0, -1e6, 0.0], [1e-6, -1e6, 0.0], [0.0, -1e6, 1e-6]], dtype=np.float32)
    return Scene(
        tri,
        np.array([[0, 1, 2]]),
        np.array([0]),
        [Material(base_color=(0.0, 0.0, 0.0), name="placeholder")],
        environment=environment,
        sun=sun,
        name="sky",
        metadata={"sky_only": True},
    )


def as_scene(scene: Scene | EnvironmentLight) -> Scene:
    """``scene``, or the :func:`sky_scene` of an environment; anything else is refused."""
    if isinstance(scene, EnvironmentLight):
        return sky_scene(scene)
    if not isinstance(scene, Scene):
        raise InvalidArgumentError("scene", f"must be a shprobe Scene or EnvironmentLight, got {type(scene).__name__}")
    return scene


def has_geometry(scene: Scene) -> bool:
    """False for a :func:`sky_scene`, whose placeholder triangle is never traced."""
    return not bool(scene.metadata.get("sky_only", False))


def scene_fingerprint(scene: Scene) -> str:
    """The scene's own fingerprint, or a hash of its geometry for a scene-like object without one."""
    fp = getattr(scene, "fingerprint", None)
    if callable(fp):
        return str(fp())
    return fingerprint_arrays([np.asarray(scene.positions), np.asarray(scene.indices), np.asarray(scene.material_ids)])
