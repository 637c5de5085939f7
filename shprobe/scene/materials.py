"""Materials and base-colour textures of a scene (the transport model is :mod:`shprobe.scene`'s)."""

from __future__ import annotations

import functools
import hashlib
import json
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from .._arrays import check_array
from ..errors import InvalidArgumentError


def check_rgb(name: str, value: ArrayLike, *, nonnegative: bool = True) -> tuple[float, float, float]:
    """``value`` as an RGB triple of floats, or one :class:`~shprobe.errors.InvalidArgumentError` naming ``name``."""
    a = check_array(name, value, shape=(3,), dtype=np.float64)
    if nonnegative and (a < 0).any():
        raise InvalidArgumentError(name, f"must be non-negative, got {a.tolist()}")
    return tuple(float(x) for x in a)


def bilinear_repeat(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear lookup ``[N, C]`` float64 of ``image [H, W, C]`` at ``uv [N, 2]``, wrapping (REPEAT) on both axes.

    ``(0, 0)`` is the top-left corner of the image; texel ``(j, i)`` has its centre at
    ``((i + 0.5) / W, (j + 0.5) / H)``.
    """
    img = np.asarray(image, dtype=np.float64)
    h, w = img.shape[:2]
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    x = (uv[:, 0] - np.floor(uv[:, 0])) * w - 0.5
    y = (uv[:, 1] - np.floor(uv[:, 1])) * h - 0.5
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    i0 = np.mod(x0.astype(np.int64), w)
    j0 = np.mod(y0.astype(np.int64), h)
    i1, j1 = np.mod(i0 + 1, w), np.mod(j0 + 1, h)
    top = img[j0, i0] * (1.0 - fx) + img[j0, i1] * fx
    bottom = img[j1, i0] * (1.0 - fx) + img[j1, i1] * fx
    return top * (1.0 - fy) + bottom * fy


class ImageSize:
    """``height`` and ``width`` of an ``image`` ``[H, W, 3]`` attribute."""

    @property
    def height(self) -> int:
        return int(self.image.shape[0])

    @property
    def width(self) -> int:
        return int(self.image.shape[1])


@dataclass(eq=False)
class Texture(ImageSize):
    """A base-colour texture: linear RGB texels in [0, 1], row 0 at the top of the image."""

    image: np.ndarray = field(repr=False)
    """``[H, W, 3]`` float32 linear RGB (the loaders decode 8-bit sRGB files)."""
    name: str = ""

    def __post_init__(self):
        img = check_array("image", self.image, shape=(None, None, 3), dtype=np.float32)
        if img.shape[0] < 1 or img.shape[1] < 1:
            raise InvalidArgumentError("image", f"must have at least one texel, got shape {list(img.shape)}")
        if img.min() < 0.0 or img.max() > 1.0:
            raise InvalidArgumentError("image", "texels must lie in [0, 1] (linear albedo)")
        self.image = np.ascontiguousarray(img)
        self.name = str(self.name)


    @functools.cached_property
    def mean(self) -> np.ndarray:
        """``[3]`` float64 mean texel (the colour a lookup averages to over one repeat)."""
        return self.image.astype(np.float64).reshape(-1, 3).mean(axis=0)

    def sample(self, uv: ArrayLike) -> np.ndarray:
        """Linear RGB ``[N, 3]`` float64 at ``uv [N, 2]`` (bilinear, REPEAT; see the module docstring)."""
        return bilinear_repeat(self.image, check_array("uv", uv, shape=(None, 2), dtype=np.float64))

    @functools.cached_property
    def digest(self) -> str:
        """sha256 hex digest of the texels (what :meth:`Scene.fingerprint` hashes)."""
        return hashlib.sha256(np.ascontiguousarray(self.image, dtype="<f4").tobytes()
                              + json.dumps(list(self.image.shape)).encode()).hexdigest()


@dataclass
class Material:
    """A surface material."""

    base_color: tuple[float, float, float] = (0.8, 0.8, 0.8)
    """Linear RGB albedo in [0, 1]."""
    emission: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Emitted radiance, linear RGB, W/(sr m^2)."""
    roughness: float = 0.5
    """Perceptual GGX roughness in [0, 1] (shading only)."""
    metallic: float = 0.0
    """Metalness in [0, 1]; transport uses albedo ``base_color * (1 - metallic)``."""
    name: str = ""
    texture: Texture | None = None
    """Optional base-colour texture: the base colour at a point is ``base_color * texture(uv)``."""

    def __post_init__(self):
        self.base_color = check_rgb("base_color", self.base_color)
        if max(self.base_color) > 1.0:
            raise InvalidArgumentError("base_color", f"albedo must lie in [0, 1], got {list(self.base_color)}")
        self.emission = check_rgb("emission", self.emission)
        for key in ("roughness", "metallic"):
            value = float(getattr(self, key))
            if not 0.0 <= value <= 1.0:
                raise InvalidArgumentError(key, f"must lie in [0, 1], got {value}")
            setattr(self, key, value)
        self.name = str(self.name)
        if self.texture is not None and not isinstance(self.texture, Texture):
            raise InvalidArgumentError("texture", f"must be a Texture or None, got {type(self.texture).__name__}")

    @property
    def albedo_factor(self) -> np.ndarray:
        """``[3]`` ``base_color * (1 - metallic)``: the transport albedo, before any texture multiplies it."""
        return np.asarray(self.base_color, dtype=np.float64) * (1.0 - float(self.metallic))

    @property
    def mean_base_color(self) -> np.ndarray:
        """``[3]`` base colour averaged over the texture (``base_color`` when untextured)."""
        c = np.asarray(self.base_color, dtype=np.float64)
        return c if self.texture is None else c * self.texture.mean

    @property
    def diffuse_albedo(self) -> np.ndarray:
        """The Lambertian albedo light transport uses, ``[3]`` (averaged over the texture, if any)."""
        a = self.albedo_factor
        return a if self.texture is None else a * self.texture.mean

    @property
    def is_emissive(self) -> bool:
        return max(self.emission) > 0.0

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "base_color": list(self.base_color),
            "emission": list(self.emission),
            "roughness": self.roughness,
            "metallic": self.metallic,
            **({"texture": self.texture.digest} if self.texture is not None else {}),
        }


