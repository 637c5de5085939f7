"""A courtyard: ground, walls open to the sky, a few blocks, under an HDRI and a sun.

The sky is ``courtyard.exr`` from the HDRI folder (``$SHPROBE_HDRI_DIR``, else
``../shared/hdri`` beside the checkout; Poly Haven "courtyard", CC0) when present, else
the procedural sky of :mod:`shprobe.envmap`. The sun is a :class:`~shprobe.scene.Sun`
added on top: with the HDRI it points at the map's brightest texel (the map's own sun,
dimmed and blurred at 1K, stays in the map); with the procedural sky it is that sky's
disc, taken out of the image so it is not counted twice. ``scene.metadata["sky"]`` says
which sky was used.
"""

from __future__ import annotations

import numpy as np

from shprobe.imageio import read_exr
from shprobe.scene import EnvironmentLight, Material, Scene, Sun

from ._build import Builder
from .skies import brightest_direction, find_hdri, procedural_sky_and_sun


def build(*, size: float = 12.0, wall_height: float = 4.0, sun_irradiance=(8.0, 7.6, 7.0),
          hdri: str | None = "courtyard", intensity: float = 1.0, rotation: float = 0.0) -> Scene:
    """The courtyard (``size`` metres square inside its walls); ``hdri=None`` forces the procedural sky."""
    ground = Material(base_color=(0.35, 0.33, 0.3), roughness=0.9, name="ground")
    walls = Material(base_color=(0.75, 0.7, 0.62), roughness=0.7, name="walls")
    blocks = Material(base_color=(0.5, 0.55, 0.6), roughness=0.4, metallic=0.0, name="blocks")
    red = Material(base_color=(0.6, 0.15, 0.1), roughness=0.5, name="red block")
    s, h, t = float(size), float(wall_height), 0.3
    b = Builder("courtyard")
    g = 3.0 * s
    b.quad([[-g, 0, -g], [g, 0, -g], [g, 0, g], [-g, 0, g]], [0, 1, 0], ground)
    half = s / 2
    # four walls with a 3 m gap in the south (+z) wall
    b.box([-half - t, 0, -half - t], [half + t, h, -half], walls, skip=("-y",))
    b.box([-half - t, 0, -half], [-half, h, half], walls, skip=("-y",))
    b.box([half, 0, -half], [half + t, h, half], walls, skip=("-y",))
    b.box([-half - t, 0, half], [-1.5, h, half + t], walls, skip=("-y",))
    b.box([1.5, 0, half], [half + t, h, half + t], walls, skip=("-y",))
    b.box([-3.0, 0, -3.0], [-1.0, 1.5, -1.0], blocks, skip=("-y",))
    b.box([1.0, 0, -2.0], [2.5, 3.0, -0.5], blocks, skip=("-y",))
    b.box([-1.0, 0, 2.0], [1.0, 0.8, 3.5], red, skip=("-y",))
    b.box([3.0, 0, 1.5], [4.0, 2.0, 2.5], blocks, skip=("-y",))

    path = find_hdri(hdri) if hdri else None
    if path is not None:
        env = EnvironmentLight(read_exr(path), intensity=intensity, rotation=rotation, name=str(path))
        sun = Sun(brightest_direction(env), sun_irradiance, np.deg2rad(0.53))
        sky = f"hdri {path.name}"
    else:
        env, sun = procedural_sky_and_sun()
        env = EnvironmentLight(env.image, intensity=intensity, rotation=rotation, name=env.name)
        if rotation:
            c, sn = np.cos(rotation), np.sin(rotation)
            x, y, z = sun.direction
            sun = Sun((c * x + sn * z, y, -sn * x + c * z), sun.irradiance, sun.angular_diameter)
        sky = "procedural"
    return b.build(environment=env, sun=sun, sky=sky)
