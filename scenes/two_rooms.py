"""Two rooms sharing a 10 cm wall with a doorway; the light is only in the first room.

The light-leak test: a probe volume that interpolates through the shared wall lights the
dark room where it should not. Both rooms are closed to the outside (every face is
two-sided geometry; front faces look into the rooms). Room A spans ``x`` in
``[0, room_width]``, the wall ``[room_width, room_width + wall]``, room B beyond; the
doorway is centred in ``z`` on the floor. The light is a square panel under room A's
ceiling, both sides emitting (its back, 1 cm below the ceiling, lights the ceiling).
"""

from __future__ import annotations

import numpy as np

from shprobe.scene import Material, Scene

from ._build import Builder


def build(
    *,
    room_width: float = 4.0,
    depth: float = 4.0,
    height: float = 2.5,
    wall: float = 0.1,
    door_width: float = 0.9,
    door_height: float = 2.0,
    light_size: float = 0.8,
    light_radiance=(15.0, 15.0, 15.0),
    albedo=(0.7, 0.7, 0.7),
) -> Scene:
    """Room A lit by a ceiling panel of ``light_radiance``; room B reached only through the doorway."""
    grey = Material(base_color=tuple(np.broadcast_to(albedo, 3)), roughness=0.8, name="walls")
    light = Material(base_color=(0.8, 0.8, 0.8), emission=tuple(np.broadcast_to(light_radiance, 3)), name="light")
    w, t, d, h = float(room_width), float(wall), float(depth), float(height)
    total = 2 * w + t
    b = Builder("two_rooms")
    # the outer shell, facing in
    b.box([0, 0, 0], [total, h, d], grey, inward=True)
    # the shared wall: a slab with a doorway, built from three boxes whose faces look out into the rooms
    z0, z1 = d / 2 - door_width / 2, d / 2 + door_width / 2
    b.box([w, 0, 0], [w + t, h, z0], grey, skip=("-y", "+y", "-z"))
    b.box([w, 0, z1], [w + t, h, d], grey, skip=("-y", "+y", "+z"))
    b.box([w, door_height, z0], [w + t, h, z1], grey, skip=("+y", "-z", "+z"))
    # the light panel, 1 cm under room A's ceiling
    s = light_size / 2
    lc = np.array([w / 2, h - 0.01, d / 2])
    corners = lc + np.array([[-s, 0, -s], [s, 0, -s], [s, 0, s], [-s, 0, s]])
    b.quad(corners, lc - np.array([0, 1, 0]), light)
    return b.build(
        room_a=[[0.0, 0.0, 0.0], [w, h, d]], room_b=[[w + t, 0.0, 0.0], [total, h, d]],
        wall=[[w, 0.0, 0.0], [w + t, h, d]],
    )
