"""The furnace: a closed box of uniform albedo ``rho`` and uniform emission ``Le``.

Every ray inside hits a surface of radiance ``L = Le + rho L``, so the radiance is
``Le / (1 - rho)`` everywhere, in every direction: the analytic end-to-end check of a bake.
The parameters are in ``scene.metadata["albedo"]``, ``["emission"]`` and the expected
radiance in ``["radiance"]`` (RGB lists).
"""

from __future__ import annotations

import numpy as np

from shprobe.errors import InvalidArgumentError
from shprobe.scene import Material, Scene

from ._build import Builder


def _rgb(name, value):
    a = np.broadcast_to(np.asarray(value, dtype=np.float64), (3,)).copy()
    if not np.all(np.isfinite(a)) or (a < 0).any():
        raise InvalidArgumentError(name, f"must be finite and non-negative, got {value!r}")
    return a


def build(*, albedo=0.5, emission=1.0, size=(2.0, 2.0, 2.0), subdivisions: int = 1) -> Scene:
    """A closed box of ``size`` metres (centred at the origin, inner faces front), ``albedo``
    (number or RGB, each < 1) and ``emission`` (number or RGB, W/(sr m^2)). ``subdivisions``
    splits each face into that many quads per side (more, smaller emitters)."""
    rho = _rgb("albedo", albedo)
    le = _rgb("emission", emission)
    if (rho >= 1.0).any():
        raise InvalidArgumentError("albedo", f"must be below 1 for a finite radiance, got {rho.tolist()}")
    n = int(subdivisions)
    if n < 1:
        raise InvalidArgumentError("subdivisions", f"must be at least 1, got {subdivisions}")
    half = 0.5 * np.asarray(size, dtype=np.float64)
    mat = Material(base_color=tuple(rho), emission=tuple(le), roughness=1.0, name="furnace")
    b = Builder("furnace")
    edges = np.linspace(-1.0, 1.0, n + 1)
    for axis in range(3):
        a1, a2 = [k for k in range(3) if k != axis]
        for sign in (-1.0, 1.0):
            for i in range(n):
                for j in range(n):
                    c = np.zeros((4, 3))
                    c[:, axis] = sign * half[axis]
                    for k, (di, dj) in enumerate(((0, 0), (1, 0), (1, 1), (0, 1))):
                        c[k, a1] = edges[i + di] * half[a1]
                        c[k, a2] = edges[j + dj] * half[a2]
                    b.quad(c, np.zeros(3), mat)
    return b.build(albedo=rho.tolist(), emission=le.tolist(), radiance=(le / (1.0 - rho)).tolist())
