"""Built-in scenes, installed as ``shprobe.scenes``: ``load(name, **kwargs)``, ``names()``.

========== ==========================================================================
name       what it is
========== ==========================================================================
cornell_box the measured Cornell box (metres, +y up), Mitsuba's RGB colours and light
two_rooms  two closed rooms sharing a 10 cm wall with a doorway, light in one: light leaks
courtyard  ground, walls open to the sky, blocks; HDRI (or procedural sky) plus a sun
furnace    closed box of albedo rho and emission Le: radiance Le / (1 - rho) everywhere
box_field  ~240k triangles of boxes on a ground plane under a sky (performance)
atrium     two-storey courtyard building, ~110k triangles: arcades, rooms behind thin walls;
           courtyard's sky plus a sun through the court and windows (light leaks, 2 m probes)
========== ==========================================================================

:func:`resolve` takes either a built-in name or a path to a scene file (what the CLI's
``SCENE`` arguments take). Skies for custom scenes are in :mod:`shprobe.scenes.skies`.
"""

from __future__ import annotations

import importlib
import os
from pathlib import Path

from shprobe.errors import InvalidArgumentError

__all__ = ["names", "load", "resolve", "is_builtin"]

_BUILTINS = {
    "cornell_box": "cornell_box",
    "two_rooms": "two_rooms",
    "courtyard": "courtyard",
    "furnace": "furnace",
    "box_field": "box_field",
    "atrium": "atrium",
}


def names() -> list[str]:
    """Names of the built-in scenes."""
    return list(_BUILTINS)


def is_builtin(name) -> bool:
    return isinstance(name, str) and name in _BUILTINS


def load(name: str, **kwargs):
    """Build the built-in scene ``name`` (keyword arguments go to its builder)."""
    if not is_builtin(name):
        raise InvalidArgumentError("name", f"no built-in scene {name!r} (built-ins: {', '.join(_BUILTINS)})")
    module = importlib.import_module(f"{__name__}.{_BUILTINS[name]}")
    scene = module.build(**kwargs)
    scene.name = name
    return scene


def resolve(spec: str | os.PathLike, **kwargs):
    """A scene from a built-in name or a path (mesh file or manifest); a name wins only when no such file exists."""
    from shprobe.scene import load_scene

    if is_builtin(spec) and not Path(spec).exists():
        return load(spec, **kwargs)
    if kwargs:
        raise InvalidArgumentError("kwargs", "builder arguments apply only to built-in scenes")
    return load_scene(spec)
