"""Built-in environment lights: a constant-colour sky, the procedural sky, and the HDRI folder."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from shprobe import conventions as cv
from shprobe.envmap import ProceduralSky
from shprobe.errors import InvalidArgumentError
from shprobe.scene import EnvironmentLight, Sun

__all__ = ["constant_sky", "procedural_sky", "procedural_sky_and_sun", "hdri_dir", "find_hdri"]


def constant_sky(radiance=(1.0, 1.0, 1.0), *, height: int = 8, width: int = 16) -> EnvironmentLight:
    """A sky of the same ``radiance`` (RGB W/(sr m^2)) in every direction."""
    c = np.broadcast_to(np.asarray(radiance, dtype=np.float64), (3,))
    if not np.all(np.isfinite(c)) or (c < 0).any():
        raise InvalidArgumentError("radiance", f"must be finite and non-negative, got {radiance!r}")
    image = np.broadcast_to(c.astype(np.float32), (height, width, 3)).copy()
    return EnvironmentLight(image, name=f"constant sky {c.tolist()}")


def procedural_sky(*, height: int = 128, width: int = 256, intensity: float = 1.0, rotation: float = 0.0,
                   **fields) -> EnvironmentLight:
    """The procedural sky of :mod:`shprobe.envmap` with its sun disc baked into the image."""
    image = ProceduralSky(**fields).to_latlong(height, width)
    return EnvironmentLight(image, intensity=intensity, rotation=rotation, name="procedural sky")


def procedural_sky_and_sun(*, height: int = 128, width: int = 256, **fields) -> tuple[EnvironmentLight, Sun]:
    """The procedural sky without its disc, and the disc as a :class:`Sun` (sampled exactly, no texel blur)."""
    sky = ProceduralSky(**fields)
    image = ProceduralSky(**{**fields, "sun_irradiance": (0.0, 0.0, 0.0)}).to_latlong(height, width)
    sun = Sun(sky.sun_direction, sky.sun_irradiance, sky.sun_angular_diameter)
    return EnvironmentLight(image, name="procedural sky (sun separate)"), sun


def hdri_dir() -> Path | None:
    """``$SHPROBE_HDRI_DIR``, else ``../shared/hdri`` beside the checkout or the installed package."""
    here = Path(__file__).resolve()
    candidates = [os.environ.get("SHPROBE_HDRI_DIR"), here.parent.parent.parent / "shared" / "hdri",
                  here.parent.parent / "shared" / "hdri"]
    for cand in candidates:
        if cand and Path(cand).is_dir():
            return Path(cand)
    return None


def find_hdri(name: str) -> Path | None:
    """The path of ``name.exr`` in :func:`hdri_dir`, or None."""
    d = hdri_dir()
    if d is None:
        return None
    p = d / f"{name}.exr"
    return p if p.is_file() else None


def brightest_direction(env: EnvironmentLight) -> np.ndarray:
    """World direction ``[3]`` of the centre of the brightest texel of ``env``."""
    lum = cv.luminance(env.image)
    j, i = np.unravel_index(int(np.argmax(lum)), lum.shape)
    d = cv.latlong_to_direction((i + 0.5) / env.width, (j + 0.5) / env.height)[None]
    return env._to_world(d)[0]
