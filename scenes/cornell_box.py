"""The Cornell box, from the measured geometry of the Cornell Program of Computer Graphics.

Geometry: "Cornell Box Data", https://www.graphics.cornell.edu/online/box/data.html
(millimetres, converted to metres here; the data is already +y up, camera at
``(0.278, 0.273, -0.800)`` looking along +z). The light sits in a hole cut out of the
ceiling (the data puts it in the ceiling's plane), so no two surfaces overlap.

Colours: the RGB conversions of the measured spectra used by Mitsuba 3's ``cbox`` scene
(mitsuba-data, ``scenes/cbox/cbox.xml``): white ``(0.885809, 0.698859, 0.666422)``,
green ``(0.105421, 0.37798, 0.076425)``, red ``(0.570068, 0.0430135, 0.0443706)``, light
radiance ``(18.387, 13.9873, 6.75357)`` W/(sr m^2) (its BSDF is the white one,
as in Mitsuba's scene). The light is two-sided like every shprobe emitter; its back
faces out of the closed box, where nothing sees it.
"""

from __future__ import annotations

import numpy as np

from shprobe.scene import Material, Scene

from ._build import Builder

WHITE = (0.885809, 0.698859, 0.666422)
GREEN = (0.105421, 0.37798, 0.076425)
RED = (0.570068, 0.0430135, 0.0443706)
LIGHT_RADIANCE = (18.387, 13.9873, 6.75357)

MM = 1e-3
CENTRE = np.array([278.0, 274.4, 279.6]) * MM

FLOOR = [[552.8, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 559.2], [549.6, 0.0, 559.2]]
BACK = [[549.6, 0.0, 559.2], [0.0, 0.0, 559.2], [0.0, 548.8, 559.2], [556.0, 548.8, 559.2]]
RIGHT = [[0.0, 0.0, 559.2], [0.0, 0.0, 0.0], [0.0, 548.8, 0.0], [0.0, 548.8, 559.2]]  # green
LEFT = [[552.8, 0.0, 0.0], [549.6, 0.0, 559.2], [556.0, 548.8, 559.2], [556.0, 548.8, 0.0]]  # red
LIGHT = [[343.0, 548.8, 227.0], [343.0, 548.8, 332.0], [213.0, 548.8, 332.0], [213.0, 548.8, 227.0]]
# the ceiling 556.0 x 559.2 at y = 548.8 minus the light's rectangle, as four quads
CEILING = [
    [[0.0, 548.8, 0.0], [556.0, 548.8, 0.0], [556.0, 548.8, 227.0], [0.0, 548.8, 227.0]],
    [[0.0, 548.8, 332.0], [556.0, 548.8, 332.0], [556.0, 548.8, 559.2], [0.0, 548.8, 559.2]],
    [[0.0, 548.8, 227.0], [213.0, 548.8, 227.0], [213.0, 548.8, 332.0], [0.0, 548.8, 332.0]],
    [[343.0, 548.8, 227.0], [556.0, 548.8, 227.0], [556.0, 548.8, 332.0], [343.0, 548.8, 332.0]],
]
SHORT_BLOCK = [
    [[130.0, 165.0, 65.0], [82.0, 165.0, 225.0], [240.0, 165.0, 272.0], [290.0, 165.0, 114.0]],
    [[290.0, 0.0, 114.0], [290.0, 165.0, 114.0], [240.0, 165.0, 272.0], [240.0, 0.0, 272.0]],
    [[130.0, 0.0, 65.0], [130.0, 165.0, 65.0], [290.0, 165.0, 114.0], [290.0, 0.0, 114.0]],
    [[82.0, 0.0, 225.0], [82.0, 165.0, 225.0], [130.0, 165.0, 65.0], [130.0, 0.0, 65.0]],
    [[240.0, 0.0, 272.0], [240.0, 165.0, 272.0], [82.0, 165.0, 225.0], [82.0, 0.0, 225.0]],
]
TALL_BLOCK = [
    [[423.0, 330.0, 247.0], [265.0, 330.0, 296.0], [314.0, 330.0, 456.0], [472.0, 330.0, 406.0]],
    [[423.0, 0.0, 247.0], [423.0, 330.0, 247.0], [472.0, 330.0, 406.0], [472.0, 0.0, 406.0]],
    [[472.0, 0.0, 406.0], [472.0, 330.0, 406.0], [314.0, 330.0, 456.0], [314.0, 0.0, 456.0]],
    [[314.0, 0.0, 456.0], [314.0, 330.0, 456.0], [265.0, 330.0, 296.0], [265.0, 0.0, 296.0]],
    [[265.0, 0.0, 296.0], [265.0, 330.0, 296.0], [423.0, 330.0, 247.0], [423.0, 0.0, 247.0]],
]


def _block_outward(quads):
    centre = np.mean([np.mean(q, axis=0) for q in quads], axis=0)
    return [(np.asarray(q) * MM, 2.0 * np.mean(q, axis=0) * MM - centre * MM) for q in quads]


def build(*, light_radiance=LIGHT_RADIANCE, light_scale: float = 1.0) -> Scene:
    """The Cornell box; ``light_radiance`` (RGB W/(sr m^2)) times ``light_scale`` for the light."""
    white = Material(base_color=WHITE, roughness=1.0, name="white")
    green = Material(base_color=GREEN, roughness=1.0, name="green")
    red = Material(base_color=RED, roughness=1.0, name="red")
    light = Material(
        base_color=WHITE, emission=tuple(np.asarray(light_radiance, float) * float(light_scale)),
        roughness=1.0, name="light",
    )
    b = Builder("cornell_box")
    for quad, mat in ((FLOOR, white), (BACK, white), (RIGHT, green), (LEFT, red)):
        b.quad(np.asarray(quad) * MM, CENTRE, mat)
    for quad in CEILING:
        b.quad(np.asarray(quad) * MM, CENTRE, white)
    b.quad(np.asarray(LIGHT) * MM, CENTRE, light)
    for quads in (SHORT_BLOCK, TALL_BLOCK):
        for q, out in _block_outward(quads):
            b.quad(q, out, white)
    return b.build(source_data="https://www.graphics.cornell.edu/online/box/data.html")
