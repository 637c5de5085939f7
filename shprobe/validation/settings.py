"""The sizes and switches of every validation study (:class:`ValidateSettings`) and the studies' fixed constants."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..adaptive import PlacementOptions
from ..errors import InvalidArgumentError
from ..grid import ProbeLayout
from ._json import jsonable
from ..points import _check_positive_int

__all__ = ["ValidateSettings", "ADAPTIVE", "LAYOUTS", "GLOSSY_F0", "DISTANCE_BINS", "STORAGE_ENCODINGS"]

#: The adaptive layout's name among ``ValidateSettings.layout``'s values.
ADAPTIVE = "adaptive"
#: Every value of ``ValidateSettings.layout``: the adaptive octree and the uniform :class:`~shprobe.grid.ProbeLayout`s.
LAYOUTS = (ADAPTIVE,) + tuple(m.value for m in ProbeLayout)
#: Reflectance (``base_color`` of a metal) of the glossy comparison.
GLOSSY_F0 = (0.9, 0.9, 0.9)
#: Edges of the distance-to-surface bins, in units of the smallest probe spacing.
DISTANCE_BINS = (0.0, 0.1, 0.25, 0.5, 1.0, math.inf)
#: The per-probe encodings of the equal-storage study: ``(name, kind)``; "L2 + 1 light" is ``l2+caps`` with
#: one cap (:data:`shprobe.volume.VOLUME_CAPS`).
STORAGE_ENCODINGS = (("L1", "l1"), ("ZH3", "zh3"), ("L2", "l2"), ("L2 + 1 light", "l2+caps"), ("L4", "l4"))

_POSITIVE_INTS = ("points", "spp", "rays", "truncation_probes", "truncation_normals", "truncation_spp",
                  "probe_sh_spp", "glossy_points", "glossy_spp", "glossy_sh_spp", "image_spp", "image_supersample")
_NON_NEGATIVE_INTS = ("order", "bounces", "seed")
#: ``(field, lowest, highest)`` of the float settings.
_RANGES = (("free_fraction", 0.0, 1.0), ("eps", 1e-9, 1.0), ("surface_offset", 0.0, 0.1),
           ("probe_clearance", 0.0, 0.5), ("spacing_fraction", 1e-6, 1.0))


@dataclass(frozen=True)
class ValidateSettings:
    """Sizes of every study of :func:`~shprobe.validation.validate` (defaults: the full run; :meth:`quick`:
    seconds). Bad values raise :class:`~shprobe.errors.InvalidArgumentError` naming the field."""

    points: int = 4000
    """Query points (surface and free space together)."""
    free_fraction: float = 0.25
    """Share of the query points placed in free space (the rest on surfaces)."""
    spp: int = 1024
    """Reference paths per query point."""
    seed: int = 0
    """Seed of the point sampling, the reference and every bake."""
    eps: float = 0.05
    """Relative errors divide by ``max(E_ref, eps * mean(E_ref))`` (dark points do not dominate)."""
    surface_offset: float = 1e-3
    """Distance of surface points from their surface, as a fraction of the scene's diagonal."""
    probe_clearance: float = 0.1
    """Points closer than this to a probe are dropped, as a fraction of the smallest spacing."""
    spacing_fraction: float = 1.0 / 8.0
    """Probe spacing of the baked volume (no volume given, no ``spacing``), as a fraction of the
    scene's longest extent."""
    spacing: float | None = None
    """Probe spacing of the baked volume, metres (overrides ``spacing_fraction``)."""
    layout: str | None = None
    """Probe layout of the baked volume: ``"adaptive"`` (:class:`~shprobe.adaptive.AdaptiveGrid`, with
    ``placement``) or a uniform :class:`~shprobe.grid.ProbeLayout` value (``"walls"``, ``"centres"``);
    None: adaptive, or walls when ``spacing`` is given (as ``shprobe bake``)."""
    placement: PlacementOptions = field(default_factory=PlacementOptions)
    """Options of the adaptive layout (None fields: derived from the scene)."""
    compare_uniform: bool = True
    """With an adaptive volume, also bake the uniform default grid (walls, the longest extent / 8: what the
    adaptive default's probe budget is set against) with the same rays, bounces and order, and measure it at
    the same points (``result.baseline``)."""
    rays: int = 1024
    """Rays per probe of the baked volume."""
    order: int = 2
    """SH order of the baked volume."""
    bounces: int = 16
    """Diffuse bounces of the bakes (the reference follows paths to 64 segments)."""
    truncation_probes: int = 32
    """Probe centres of the truncation and bake-error study."""
    truncation_normals: int = 64
    """Normals (spherical Fibonacci) per probe centre."""
    truncation_spp: int = 1024
    """Reference paths per (centre, normal) irradiance."""
    probe_sh_spp: int = 32768
    """Reference paths per centre for its SH projection (order 4)."""
    glossy_points: int = 256
    """Surface points of the glossy comparison."""
    glossy_spp: int = 512
    """Reference paths per glossy point."""
    roughness: tuple[float, ...] = (0.25, 0.5, 0.75, 1.0)
    """Perceptual roughness values of the glossy comparison."""
    convergence_rays: tuple[int, ...] = (64, 256, 1024, 4096)
    """Rays per probe of the convergence bakes."""
    convergence_spacing: tuple[float, ...] = (1.0 / 4.0, 1.0 / 6.0, 1.0 / 8.0, 1.0 / 12.0)
    """Spacings of the convergence bakes, as fractions of the scene's longest extent."""
    encoding_order: int = 4
    """Order of the bake the encodings are cut from."""
    image_size: tuple[int, int] = (160, 160)
    """Width and height of the renders, pixels."""
    image_spp: int = 256
    """Reference paths per pixel of the reference render."""
    image_supersample: int = 4
    """The probe render shoots ``k x k`` stratified primary rays per pixel (1..16)."""
    glossy_local: bool = True
    """Also shade the glossy points from the reference's SH at each point (a perfect probe there)."""
    glossy_sh_spp: int = 4096
    """Reference paths per glossy point for that SH."""
    glossy_orders: tuple[int, ...] = (6, 8)
    """Further orders of that SH (beside the volume's and 4), each also with a Lanczos window, shaded at the
    roughness values up to :attr:`glossy_low_roughness`, where the lighting's truncation dominates."""
    glossy_low_roughness: float = 0.5
    """Highest roughness shaded with :attr:`glossy_orders`."""
    glossy: bool = True
    """Run the glossy comparison."""
    convergence: bool = True
    """Run the convergence bakes."""
    encodings: bool = True
    """Run the encoding comparison."""
    storage: bool = True
    """Run the comparison of per-probe irradiance encodings at their storage (:data:`STORAGE_ENCODINGS`,
    each derived from the :attr:`encoding_order` bake by :func:`shprobe.volume.encode_volume`)."""
    attribution: bool = True
    """Run the probe-centre study (SH truncation and bake error)."""
    images: bool = True
    """Render the reference and probe images."""
    quick_sizes: bool = False
    """Whether these are the :meth:`quick` sizes (recorded in the result)."""
    fit: bool = False
    """Also fit the volume (:func:`shprobe.fit.fit`, default options, this ``seed``) and measure unfitted and
    fitted at the same query points. The fit draws its samples and rays from its own seed streams, so it
    never sees these points."""

    def __post_init__(self):
        self._check_numbers()
        self._set("layout", self._checked_layout())
        if not isinstance(self.placement, PlacementOptions):
            raise InvalidArgumentError("placement", f"must be a PlacementOptions, got {type(self.placement).__name__}")
        self._check_sequences()

    def _set(self, name: str, value) -> None:
        object.__setattr__(self, name, value)

    def _check_numbers(self) -> None:
        for name in _POSITIVE_INTS:
            self._set(name, _check_positive_int(name, getattr(self, name)))
        for name in _NON_NEGATIVE_INTS:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
                raise InvalidArgumentError(name, f"must be a non-negative integer, got {v!r}")
            self._set(name, int(v))
        if self.encoding_order < 1 or self.encoding_order > 4:
            raise InvalidArgumentError("encoding_order", f"must lie in [1, 4], got {self.encoding_order}")
        for name, lo, hi in _RANGES:
            v = float(getattr(self, name))
            if not lo <= v <= hi:
                raise InvalidArgumentError(name, f"must lie in [{lo}, {hi}], got {v}")
            self._set(name, v)
        if self.spacing is not None:
            s = float(self.spacing)
            if not (math.isfinite(s) and s > 0.0):
                raise InvalidArgumentError("spacing", f"must be a positive number of metres, got {self.spacing}")
            self._set("spacing", s)

    def _checked_layout(self) -> str:
        layout = self.layout
        if layout is None:
            layout = ProbeLayout.WALLS.value if self.spacing is not None else ADAPTIVE
        if isinstance(layout, ProbeLayout):
            layout = layout.value
        if layout not in LAYOUTS:
            raise InvalidArgumentError("layout", f"must be one of {', '.join(LAYOUTS)}, got {self.layout!r}")
        if layout == ADAPTIVE and self.spacing is not None:
            raise InvalidArgumentError("spacing", "sets a uniform grid: give layout walls or centres with it")
        return layout

    def _check_sequences(self) -> None:
        rough = tuple(float(r) for r in self.roughness)
        if any(not 0.0 < r <= 1.0 for r in rough):
            raise InvalidArgumentError("roughness", f"values must lie in (0, 1], got {list(rough)}")
        self._set("roughness", rough)
        self._set("convergence_rays", tuple(_check_positive_int("convergence_rays", r) for r in self.convergence_rays))
        cs = tuple(float(s) for s in self.convergence_spacing)
        if any(not 0.0 < s <= 1.0 for s in cs):
            raise InvalidArgumentError("convergence_spacing", f"fractions must lie in (0, 1], got {list(cs)}")
        self._set("convergence_spacing", cs)
        if self.image_supersample > 16:
            raise InvalidArgumentError("image_supersample", f"must lie in [1, 16], got {self.image_supersample}")
        size = tuple(_check_positive_int("image_size", v) for v in self.image_size)
        if len(size) != 2:
            raise InvalidArgumentError("image_size", f"must be (width, height), got {self.image_size!r}")
        self._set("image_size", size)

    @classmethod
    def quick(cls, **overrides: Any) -> "ValidateSettings":
        """Small sizes: every study but the equal-storage one runs, the whole validation in seconds (the tests
        use it)."""
        base = dict(points=400, spp=64, rays=256, truncation_probes=4, truncation_normals=16, truncation_spp=64,
                    probe_sh_spp=2048, glossy_points=32, glossy_spp=32, glossy_sh_spp=256, convergence_rays=(64, 256),
                    convergence_spacing=(1.0 / 4.0, 1.0 / 6.0), spacing_fraction=1.0 / 6.0, image_size=(32, 32),
                    image_spp=8, image_supersample=1, glossy_orders=(), storage=False, quick_sizes=True)
        base.update(overrides)
        return cls(**base)

    def with_overrides(self, **overrides: Any) -> "ValidateSettings":
        """A copy with ``overrides`` (field names) replaced; an unknown name raises
        :class:`~shprobe.errors.InvalidArgumentError`."""
        names = {f.name for f in dataclasses.fields(ValidateSettings)}
        for k in overrides:
            if k not in names:
                raise InvalidArgumentError(k, "is not a validation setting")
        return dataclasses.replace(self, **overrides) if overrides else self

    def to_dict(self) -> dict:
        return jsonable(dataclasses.asdict(self))
