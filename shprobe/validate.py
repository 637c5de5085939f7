"""In-scene validation of a probe volume against the Embree reference.

:func:`validate` measures how well a :class:`~shprobe.volume.ProbeVolume` reproduces the
light of its scene, with :mod:`shprobe.reference` (the Embree path tracer, which shares no
light transport with the Warp bake) as the ground truth, and returns a
:class:`ValidationResult` (plain numbers, JSON-serialisable with :meth:`~ValidationResult.to_dict`).
:func:`shprobe.report.write_report` turns it into ``report.md``, ``metrics.json`` and figures.

What is measured
----------------
* **Query points**: area-weighted samples on the non-emissive surfaces (front side, moved
  ``surface_offset`` along the normal) and uniform samples in free space with random unit
  normals, kept as far from every surface. A point is dropped when it lies inside geometry (more than a quarter of 32 rays
  from it hit back faces) or within ``probe_clearance`` of a probe, so no point sits where
  the volume stores its data. Everything is seeded.
* **Irradiance** ``E_ref`` (with its standard error) from the reference and ``E_probe``
  from :func:`shprobe.query.irradiance`; the relative error
  ``|E_probe - E_ref| / max(E_ref, eps * mean(E_ref))`` and its statistics
  (:class:`ErrorStats`) in luminance and per channel, over all points and by kind, distance
  to the nearest surface, and validity of the eight probes around each point.
* **Noise**: the share of the squared error that the reference's own noise explains,
  ``mean((stderr / denominator)^2) / mean(relative error^2)``, and the mean ``|error|``
  that noise alone would give (``sqrt(2 / pi)`` times the mean relative standard error, the
  mean of a half-normal). The luminance standard error adds the channels' errors linearly
  (channels share their paths, so they are taken as fully correlated: an upper bound).
* **Where the error comes from** (:class:`Attribution`), as mean squared relative error:
  the reference's noise and the bake's noise (the volume's ``standard_error`` propagated
  through the blend weights and the irradiance transfer, coefficients taken as
  independent) at the query points; at a sample of probe centres, the **SH truncation**
  (reference irradiance for many normals against the order-L irradiance of
  :func:`shprobe.reference.probe_sh`) and the **bake's own error** (the volume's
  coefficients against the reference's, minus the noise of both: bias such as the bounce
  limit); **interpolation** is what remains of the total.
* **Leak** (scenes whose metadata name ``room_a`` and ``room_b`` boxes, as ``two_rooms``):
  ``(mean E_probe - mean E_ref)`` over the dark room's points as a fraction of the mean
  reference irradiance in the lit room (the room holding the emitters).
* **Glossy**: GGX specular of a metal (``base_color`` :data:`GLOSSY_F0`, metallic 1) at
  surface points seen from cosine-distributed view directions, :func:`shprobe.shade.shade`
  in every :class:`~shprobe.glossy.GlossyModel` against :func:`shprobe.reference.glossy`,
  per roughness, from the volume and from perfect probes at the points (the reference's
  own SH there, at the volume's order and 4, and at low roughness also at 6 and 8, plain
  and Lanczos-windowed).
* **Convergence**: the irradiance error of volumes baked with more rays per probe and with
  finer spacing, at the same points against the same reference.
* **Encodings**: one order-4 bake, truncated to L1..L4 and windowed (Lanczos), at the
  same points.
"""

from __future__ import annotations

import dataclasses
import enum
import json
import math
import time
import warnings
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from . import conventions as cv
from .errors import InvalidArgumentError
from .adaptive import UNIFORM_DEFAULT_PROBES_LONGEST_AXIS, AdaptiveGrid, PlacementOptions
from .grid import ProbeGrid, ProbeLayout
from .volume import ProbeState, ProbeVolume, encode_volume, encoding_min_order
from . import reference
from .scene import orthonormal_frame
from .sh import WindowKind, window_factors
from .shade import GlossyModel, shade
from .camera import default_camera, lit_and_dark_rooms
from .validation.points import QueryPoints, _check_positive_int, nearest_surface_distance, query_points
from .volume import scene_name as _scene_name, volume_scene_mismatch

sample_points = query_points

__all__ = [
    "ValidateSettings",
    "ErrorStats",
    "ChannelStats",
    "Attribution",
    "ValidationResult",
    "ValidationData",
    "QueryPoints",
    "relative_errors",
    "error_stats",
    "channel_stats",
    "luminance_stderr",
    "sample_points",
    "nearest_surface_distance",
    "bake_irradiance_stderr",
    "default_grid",
    "default_camera",
    "volume_scene_mismatch",
    "validate",
    "GLOSSY_F0",
    "DISTANCE_BINS",
]

#: Reflectance (``base_color`` of a metal) of the glossy comparison.
GLOSSY_F0 = (0.9, 0.9, 0.9)
#: Edges of the distance-to-surface bins, in units of the smallest probe spacing.
DISTANCE_BINS = (0.0, 0.1, 0.25, 0.5, 1.0, math.inf)


# --------------------------------------------------------------------------- settings


#: The adaptive layout's name among ``ValidateSettings.layout``'s values.
ADAPTIVE = "adaptive"
LAYOUTS = (ADAPTIVE,) + tuple(m.value for m in ProbeLayout)



@dataclass(frozen=True)
class ValidateSettings:
    """Sizes of every study of :func:`validate` (defaults: the full run; :meth:`quick`: seconds)."""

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
        for name in ("points", "spp", "rays", "truncation_probes", "truncation_normals", "truncation_spp",
                     "probe_sh_spp", "glossy_points", "glossy_spp", "glossy_sh_spp", "image_spp", "image_supersample"):
            object.__setattr__(self, name, _check_positive_int(name, getattr(self, name)))
        for name in ("order", "bounces", "seed"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
                raise InvalidArgumentError(name, f"must be a non-negative integer, got {v!r}")
            object.__setattr__(self, name, int(v))
        if self.encoding_order < 1 or self.encoding_order > 4:
            raise InvalidArgumentError("encoding_order", f"must lie in [1, 4], got {self.encoding_order}")
        for name, lo, hi in (("free_fraction", 0.0, 1.0), ("eps", 1e-9, 1.0), ("surface_offset", 0.0, 0.1),
                             ("probe_clearance", 0.0, 0.5), ("spacing_fraction", 1e-6, 1.0)):
            v = float(getattr(self, name))
            if not lo <= v <= hi:
                raise InvalidArgumentError(name, f"must lie in [{lo}, {hi}], got {v}")
            object.__setattr__(self, name, v)
        if self.spacing is not None:
            s = float(self.spacing)
            if not (math.isfinite(s) and s > 0.0):
                raise InvalidArgumentError("spacing", f"must be a positive number of metres, got {self.spacing}")
            object.__setattr__(self, "spacing", s)
        layout = self.layout
        if layout is None:
            layout = ProbeLayout.WALLS.value if self.spacing is not None else ADAPTIVE
        if isinstance(layout, ProbeLayout):
            layout = layout.value
        if layout not in LAYOUTS:
            raise InvalidArgumentError("layout", f"must be one of {', '.join(LAYOUTS)}, got {self.layout!r}")
        if layout == ADAPTIVE and self.spacing is not None:
            raise InvalidArgumentError("spacing", "sets a uniform grid: give layout walls or centres with it")
        object.__setattr__(self, "layout", layout)
        if not isinstance(self.placement, PlacementOptions):
            raise InvalidArgumentError("placement", f"must be a PlacementOptions, got {type(self.placement).__name__}")
        rough = tuple(float(r) for r in self.roughness)
        if any(not 0.0 < r <= 1.0 for r in rough):
            raise InvalidArgumentError("roughness", f"values must lie in (0, 1], got {list(rough)}")
        object.__setattr__(self, "roughness", rough)
        object.__setattr__(self, "convergence_rays",
                           tuple(_check_positive_int("convergence_rays", r) for r in self.convergence_rays))
        cs = tuple(float(s) for s in self.convergence_spacing)
        if any(not 0.0 < s <= 1.0 for s in cs):
            raise InvalidArgumentError("convergence_spacing", f"fractions must lie in (0, 1], got {list(cs)}")
        object.__setattr__(self, "convergence_spacing", cs)
        if self.image_supersample > 16:
            raise InvalidArgumentError("image_supersample", f"must lie in [1, 16], got {self.image_supersample}")
        size = tuple(_check_positive_int("image_size", v) for v in self.image_size)
        if len(size) != 2:
            raise InvalidArgumentError("image_size", f"must be (width, height), got {self.image_size!r}")
        object.__setattr__(self, "image_size", size)

    @classmethod
    def quick(cls, **overrides) -> "ValidateSettings":
        """Small sizes: every study but the equal-storage one runs, the whole validation in seconds (the tests
        use it)."""
        base = dict(points=400, spp=64, rays=256, truncation_probes=4, truncation_normals=16, truncation_spp=64,
                    probe_sh_spp=2048, glossy_points=32, glossy_spp=32, glossy_sh_spp=256, convergence_rays=(64, 256),
                    convergence_spacing=(1.0 / 4.0, 1.0 / 6.0), spacing_fraction=1.0 / 6.0, image_size=(32, 32),
                    image_spp=8, image_supersample=1, glossy_orders=(), storage=False, quick_sizes=True)
        base.update(overrides)
        return cls(**base)

    def to_dict(self) -> dict:
        return _jsonable(dataclasses.asdict(self))


# --------------------------------------------------------------------------- metrics


@dataclass
class ErrorStats:
    """Statistics of relative errors over a set of points (fractions: 0.05 is 5%)."""

    count: int
    mean: float
    """Mean of ``|E_probe - E_ref| / denominator``."""
    median: float
    p90: float
    p95: float
    max: float
    bias: float
    """Mean signed relative error ``(E_probe - E_ref) / denominator`` (positive: too bright)."""
    rms: float
    """Root mean square relative error."""
    noise_rms: float
    """Root mean square relative standard error of the reference."""
    noise_share: float
    """``noise_rms^2 / rms^2``: share of the squared error the reference's noise explains."""
    noise_mean_abs: float
    """Mean ``|error|`` the reference's noise alone gives: ``sqrt(2/pi)`` x mean relative standard error."""


@dataclass
class ChannelStats:
    """:class:`ErrorStats` in luminance and per channel."""

    luminance: ErrorStats
    r: ErrorStats
    g: ErrorStats
    b: ErrorStats


def luminance_stderr(stderr) -> np.ndarray:
    """Standard error ``[N]`` of the luminance of RGB estimates ``[N, 3]`` whose channels share paths.

    Fully correlated channels: ``sum_c w_c se_c`` (an upper bound of the true value).
    """
    return np.asarray(stderr, dtype=np.float64) @ cv.LUMINANCE_WEIGHTS


def relative_errors(probe, ref, *, eps: float = 0.05, mean_ref: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Signed relative errors ``(probe - ref) / denominator`` and the denominators ``[N]``.

    ``denominator = max(ref, eps * mean_ref)`` (``mean_ref`` defaults to ``mean(ref)``; pass
    the whole set's mean when measuring a subset, so the floor is the same).
    """
    p = np.asarray(probe, dtype=np.float64).reshape(-1)
    r = np.asarray(ref, dtype=np.float64).reshape(-1)
    if p.shape != r.shape:
        raise InvalidArgumentError("probe", f"has {p.size} values but ref has {r.size}")
    if mean_ref is None:
        mean_ref = float(r.mean()) if r.size else 0.0
    floor = float(eps) * float(mean_ref)
    den = np.maximum(r, floor)
    den = np.where(den > 0.0, den, 1.0)  # an all-dark set: absolute errors
    return (p - r) / den, den


def error_stats(probe, ref, stderr=None, *, eps: float = 0.05, mean_ref: float | None = None) -> ErrorStats:
    """:class:`ErrorStats` of ``probe`` against ``ref`` (``[N]`` each), ``stderr`` the reference's ``[N]``."""
    signed, den = relative_errors(probe, ref, eps=eps, mean_ref=mean_ref)
    n = int(signed.size)
    if n == 0:
        nan = float("nan")
        return ErrorStats(0, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan)
    a = np.abs(signed)
    rel_se = np.zeros(n) if stderr is None else np.nan_to_num(np.asarray(stderr, np.float64).reshape(-1) / den)
    ms = float(np.mean(signed**2))
    noise_ms = float(np.mean(rel_se**2))
    return ErrorStats(
        count=n,
        mean=float(a.mean()),
        median=float(np.median(a)),
        p90=float(np.percentile(a, 90)),
        p95=float(np.percentile(a, 95)),
        max=float(a.max()),
        bias=float(signed.mean()),
        rms=math.sqrt(ms),
        noise_rms=math.sqrt(noise_ms),
        noise_share=noise_ms / ms if ms > 0 else (0.0 if noise_ms == 0 else math.inf),
        noise_mean_abs=float(math.sqrt(2.0 / math.pi) * rel_se.mean()),
    )


def channel_stats(probe, ref, stderr=None, *, eps: float = 0.05, mean_ref=None) -> ChannelStats:
    """:class:`ChannelStats` of RGB ``probe`` against ``ref`` ``[N, 3]`` (``stderr`` ``[N, 3]``).

    ``mean_ref`` (``[4]``: luminance, r, g, b) fixes the denominators' floor, as in
    :func:`relative_errors`.
    """
    p = np.asarray(probe, dtype=np.float64).reshape(-1, 3)
    r = np.asarray(ref, dtype=np.float64).reshape(-1, 3)
    se = None if stderr is None else np.asarray(stderr, dtype=np.float64).reshape(-1, 3)
    if mean_ref is None:
        mean_ref = [None] * 4
    lum = error_stats(cv.luminance(p), cv.luminance(r), None if se is None else luminance_stderr(se), eps=eps,
                      mean_ref=mean_ref[0])
    per = [error_stats(p[:, c], r[:, c], None if se is None else se[:, c], eps=eps, mean_ref=mean_ref[1 + c])
           for c in range(3)]
    return ChannelStats(lum, *per)


def _means(ref: np.ndarray) -> list[float]:
    r = np.asarray(ref, dtype=np.float64).reshape(-1, 3)
    return [float(cv.luminance(r).mean()), *(float(v) for v in r.mean(axis=0))]


# --------------------------------------------------------------------------- volume helpers


def full_run_figures(scene_name: str) -> dict | None:
    """The headline of the latest full run of ``shprobe validate SCENE`` at the defaults for a built-in scene
    (``median``, ``p95``, ``layout``, ``probe_count``: package data written from docs/accuracy's metrics), or None."""
    import importlib.resources

    try:
        table = json.loads(importlib.resources.files("shprobe").joinpath("data/full_runs.json").read_text())
    except (OSError, ValueError):
        return None
    return table.get("scenes", {}).get(scene_name)


def default_grid(scene, *, spacing: float | None = None, spacing_fraction: float = 1.0 / 8.0,
                 layout: ProbeLayout | str = ProbeLayout.WALLS,
                 placement: PlacementOptions | None = None) -> ProbeGrid | AdaptiveGrid:
    """The grid :func:`validate` bakes: for ``layout="adaptive"``, :meth:`AdaptiveGrid.fit` with
    ``placement``; else :meth:`ProbeGrid.fit` of the scene's bounds with ``layout``, about ``spacing``
    metres apart (default ``spacing_fraction`` of the scene's longest extent)."""
    if layout == ADAPTIVE:
        return AdaptiveGrid.fit(scene, placement)
    lo, hi = scene.bounds
    s = float(spacing) if spacing is not None else float(np.max(hi - lo)) * float(spacing_fraction)
    return ProbeGrid.fit(scene, spacing=s, layout=layout)


def uniform_baseline(scene, volume: ProbeVolume, query: "QueryPoints", e_ref, e_ref_se, e_probe,
                     s: "ValidateSettings", rays: int, bounces: int, device) -> dict:
    """The uniform default grid (``shprobe bake --layout walls``: the longest extent / 8) baked like ``volume``
    and measured at the same points: ``{grid, probe_count, uniform, volume, median_ratio, probe_ratio}``,
    ``uniform`` and ``volume`` each ``{all, surface, free}`` luminance :class:`ErrorStats` (and ``leak``,
    :func:`leak_study`'s, where the scene names rooms). ``e_probe [N, 3]``: ``volume``'s irradiance there."""
    from .query import irradiance

    grid = default_grid(scene, spacing_fraction=1.0 / UNIFORM_DEFAULT_PROBES_LONGEST_AXIS, layout=ProbeLayout.WALLS)
    uniform = _bake(scene, grid, rays=rays, order=volume.order, bounces=bounces, seed=s.seed, device=device)
    means = _means(e_ref)
    lum_r, lum_se = cv.luminance(e_ref), luminance_stderr(e_ref_se)
    out = {"grid": grid.describe(), "probe_count": grid.probe_count}
    pairs = lit_and_dark_rooms(scene)
    e_uniform = np.asarray(irradiance(uniform, query.points, query.normals, device=device), np.float64)
    for name, e in (("uniform", e_uniform), ("volume", e_probe)):  # e_probe: the volume's, already queried
        lum_p = cv.luminance(e)
        out[name] = {kind: error_stats(lum_p[m], lum_r[m], lum_se[m], eps=s.eps, mean_ref=means[0])
                     for kind, m in (("all", np.ones(query.count, bool)), ("surface", query.on_surface),
                                     ("free", ~query.on_surface))}
        leak = leak_study(query.points, lum_p, lum_r, lum_se, pairs, lambda m: None) if pairs else None
        if leak is not None:
            out[name]["leak"] = leak["leak"]
    adaptive_median = out["volume"]["all"].median
    out["median_ratio"] = out["uniform"]["all"].median / adaptive_median if adaptive_median > 0 else None
    out["probe_ratio"] = volume.probe_count / grid.probe_count
    return out


def _bake(scene, grid: ProbeGrid, *, rays: int, order: int, bounces: int, seed: int, device) -> ProbeVolume:
    from .bake import bake

    passes = max(2, -(-rays // 64))
    return bake(scene, grid, rays_per_probe=rays, rays_per_pass=-(-rays // passes), order=order, bounces=bounces,
                seed=seed, device=device)


def _truncated(volume: ProbeVolume, order: int, band_factors: np.ndarray | None = None) -> ProbeVolume:
    """The volume's first ``order`` bands (scaled per band by ``band_factors`` ``[order+1]``)."""
    k = cv.coeff_count(order)
    c = volume.coefficients[:, :k].astype(np.float64)
    se = volume.standard_error[:, :k].astype(np.float64)
    if band_factors is not None:
        f = np.repeat(np.asarray(band_factors, np.float64), 2 * np.arange(order + 1) + 1)[None, :, None]
        c, se = c * f, se * np.abs(f)
    return dataclasses.replace(volume, order=order, coefficients=c.astype(np.float32),
                               standard_error=se.astype(np.float32), encoding=None, encoded=None)


def _transfer(volume: ProbeVolume, normals: np.ndarray, order: int | None = None) -> np.ndarray:
    """``A_l Y_lm(n)`` ``[N, K]`` in the volume's frame."""
    from .sh import cosine_lobe_factors, eval_basis_f64

    order = volume.order if order is None else order
    local = volume.grid.directions_to_local(normals)
    lobe = np.repeat(cosine_lobe_factors(order), 2 * np.arange(order + 1) + 1)
    return np.asarray(eval_basis_f64(local, order), np.float64) * lobe


def bake_irradiance_stderr(volume: ProbeVolume, points, normals, **blend_options) -> np.ndarray:
    """Standard error ``[N, 3]`` of the volume's irradiance from its coefficients' standard errors.

    ``se_E^2 = sum_probes w^2 sum_k (A_l Y_k(n))^2 se_k^2`` with the blend weights ``w`` of
    :func:`shprobe.query.blend_weights_f64` (coefficients taken as independent).
    """
    from .query import blend_weights_f64

    p = np.asarray(points, np.float64)
    n = np.asarray(normals, np.float64)
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    idx, w = blend_weights_f64(volume, p, n, **blend_options)
    t2 = _transfer(volume, n) ** 2  # [N, K]
    se2 = volume.standard_error.astype(np.float64) ** 2  # [P, K, 3]
    per_probe = np.einsum("nk,nckm->ncm", t2, se2[idx])  # [N, 8, 3]
    return np.sqrt(np.einsum("nc,ncm->nm", w**2, per_probe))


def _cage_states(volume: ProbeVolume, points, normals) -> np.ndarray:
    """Per point: 0 all eight blended probes valid, 1 some relocated (none invalid), 2 some invalid."""
    from .query import blend_weights_f64

    idx, _ = blend_weights_f64(volume, points, normals)
    st = volume.state[idx]
    out = np.zeros(st.shape[0], np.int64)
    out[np.any(st == ProbeState.RELOCATED, axis=1)] = 1
    out[np.any(st == ProbeState.INVALID, axis=1)] = 2
    return out


# --------------------------------------------------------------------------- cameras


def leak_study(points: np.ndarray, lum_p: np.ndarray, lum_r: np.ndarray, lum_se: np.ndarray, pairs: list,
               stats) -> dict | None:
    """Light leaking through the walls of ``pairs`` (:func:`_rooms`): each dark-room point's excess
    ``(E_probe - E_ref)`` over its lit room's mean reference irradiance, averaged over every pair's dark
    points (pairs without points in both rooms are left out). ``stats(mask)`` gives the luminance stats."""
    lit_all = np.zeros(points.shape[0], bool)
    dark_all = np.zeros(points.shape[0], bool)
    excess, noise, lit_means, used = [], [], [], []
    for (lit_lo, lit_hi), (dark_lo, dark_hi) in pairs:
        in_lit = np.all((points >= lit_lo) & (points <= lit_hi), axis=1)
        in_dark = np.all((points >= dark_lo) & (points <= dark_hi), axis=1)
        if not (in_lit.any() and in_dark.any()):
            continue
        lit_ref = float(lum_r[in_lit].mean())
        excess.append((lum_p[in_dark] - lum_r[in_dark]) / lit_ref)
        noise.append(lum_se[in_dark] / lit_ref)
        lit_means.append(lit_ref)
        used.append([[lit_lo.tolist(), lit_hi.tolist()], [dark_lo.tolist(), dark_hi.tolist()]])
        lit_all |= in_lit
        dark_all |= in_dark
    if not excess:
        return None
    ex, se = np.concatenate(excess), np.concatenate(noise)
    one = len(used) == 1
    return {
        "lit_room": used[0][0] if one else f"{len(used)} lit rooms", "dark_room": used[0][1] if one else
        f"{len(used)} dark rooms (the scene's leak_pairs)", "pairs": used,
        "lit_points": int(lit_all.sum()), "dark_points": int(ex.size),
        "lit_mean_ref": float(lum_r[lit_all].mean()), "dark_mean_ref": float(lum_r[dark_all].mean()),
        "dark_mean_probe": float(lum_p[dark_all].mean()), "leak": float(ex.mean()),
        "leak_stderr": float(np.sqrt(np.sum(se ** 2)) / ex.size), "leak_p95": float(np.percentile(ex, 95)),
        "dark_stats": stats(dark_all), "lit_stats": stats(lit_all),
    }


# --------------------------------------------------------------------------- result


@dataclass
class Attribution:
    """Mean squared relative irradiance error (luminance) split by cause; ``share`` = part / total."""

    total: float
    """Mean squared relative error at the query points."""
    reference_noise: float
    """The reference's noise at the query points."""
    bake_noise: float
    """The bake's Monte Carlo noise at the query points: ``bake_noise_measured`` when there is one,
    else ``bake_noise_propagated``."""
    bake_noise_propagated: float
    """From the volume's ``standard_error`` through the blend and the irradiance transfer
    (coefficients taken as independent)."""
    bake_noise_measured: float | None
    """Half the mean squared relative difference of the volume and a rebake with another seed."""
    sh_truncation: float | None
    """SH truncation at the volume's order, measured at probe centres (noise removed)."""
    bake_bias: float | None
    """The bake's error beyond its noise at probe centres (e.g. the bounce limit)."""
    sh_truncation_at_centres: float | None
    """The truncation as measured at the centres, before any scaling to fit the total."""
    bake_bias_at_centres: float | None
    """The bake bias as measured at the centres, before any scaling to fit the total."""
    interpolation: float
    """What remains: blending between probes (and everything not measured above), at least 0."""
    share: dict = field(default_factory=dict)
    """Each part divided by ``total``."""
    rms: dict = field(default_factory=dict)
    """Square root of each part: a relative error."""


@dataclass
class Check:
    """One accuracy target."""

    name: str
    value: float
    limit: float
    passed: bool
    applies: str
    """When the target applies (e.g. which scene and bake)."""


@dataclass
class ValidationResult:
    """Everything :func:`validate` measured (JSON via :meth:`to_dict`)."""

    scene: str
    scene_fingerprint: str
    volume: dict
    """Grid, order, settings and probe states of the validated volume."""
    settings: dict
    points: dict
    """Counts of query points by kind."""
    irradiance: ChannelStats
    by_kind: dict
    """``"surface"`` / ``"free"``: luminance :class:`ErrorStats`."""
    by_distance: list
    """Bins of distance to the nearest surface (in smallest spacings): ``{lo, hi, stats}``."""
    by_validity: dict
    """``"all_valid"`` / ``"some_relocated"`` / ``"some_invalid"`` (of the blended probes): luminance stats."""
    bake_noise: ErrorStats
    """Relative bake standard error at the query points, as if it were the error (its ``rms``)."""
    attribution: Attribution
    truncation: dict | None = None
    """Probe-centre study: per encoding (``"L1"``, ``"L2"``, ``"L2 windowed"``, ...), luminance stats of the
    reference SH irradiance against the reference irradiance; ``"bake"``: the volume's own SH against the
    reference's at its order."""
    leak: dict | None = None
    glossy: list | None = None
    """``{roughness, model, source, stats (luminance)}`` per roughness, variant and source (``"volume"``, or
    ``"local SH L2"``/``"local SH L4"``: the reference's SH at each shading point)."""
    convergence: dict | None = None
    """``"rays"`` and ``"spacing"``: lists of ``{rays or spacing, probes, stats, bake_noise_rms}``."""
    encodings: list | None = None
    """``{name, order, window, stats}`` of one order-4 bake cut into encodings."""
    storage: list | None = None
    """``{name, kind, floats, stats (luminance), encode_seconds}`` per encoding of :data:`STORAGE_ENCODINGS`
    that the bake's order allows: the per-probe encodings of one order-4 bake, queried at the query points."""
    images: dict | None = None
    """Summary of the render comparison (per-pixel relative error)."""
    checks: list = field(default_factory=list)
    timings: dict = field(default_factory=dict)
    """Seconds per stage."""
    warnings: list = field(default_factory=list)
    failures: list = field(default_factory=list)
    """``{study, error}`` of each optional study that raised (its result is then None)."""
    baseline: dict | None = None
    """An adaptive volume against the uniform default grid at the same points (:func:`uniform_baseline`)."""
    fit: dict | None = None
    """With ``settings.fit``: ``{"unfitted", "fitted"}``, each ``{"all", "surface", "free"}`` luminance
    :class:`ErrorStats` at the same query points, plus the fit's samples, iterations and seconds."""

    def to_dict(self) -> dict:
        """Plain JSON-compatible values (``NaN``/``inf`` become None)."""
        return _jsonable({f.name: getattr(self, f.name) for f in dataclasses.fields(self)})

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=1, sort_keys=False, allow_nan=False)


@dataclass
class ValidationData:
    """The arrays behind a :class:`ValidationResult` (what the report plots); not serialised."""

    scene: Any
    volume: ProbeVolume
    query: QueryPoints
    e_ref: np.ndarray
    e_ref_stderr: np.ndarray
    e_probe: np.ndarray
    bake_stderr: np.ndarray
    reference_image: np.ndarray | None = None
    reference_image_stderr: np.ndarray | None = None
    probe_image: np.ndarray | None = None
    validity_image: np.ndarray | None = None
    """Surfaces coloured by the states of the probes they blend (:class:`shprobe.render.RenderMode` VALIDITY)."""
    camera: Any = None
    fitted_volume: ProbeVolume | None = None
    """With ``settings.fit``: the fitted volume, and its irradiance ``[N, 3]`` at the query points."""
    e_fitted: np.ndarray | None = None


def _jsonable(x):
    if isinstance(x, enum.Enum):
        return x.value
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return {f.name: _jsonable(getattr(x, f.name)) for f in dataclasses.fields(x)}
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (float, np.floating)):
        v = float(x)
        return v if math.isfinite(v) else None
    return x


# --------------------------------------------------------------------------- the studies


def _probe_centre_study(prepared, volume: ProbeVolume, query: QueryPoints, floor_mean: float,
                        s: ValidateSettings, rng) -> tuple[dict, dict]:
    """SH truncation and the bake's own error at probe centres: ``(truncation dict, squared-error parts)``.

    The centres are the probes that serve the query points: the heaviest-weighted valid probe of
    query points taken in random order, until ``truncation_probes`` distinct ones are found, so the
    probes are sampled as the queries use them. Relative errors take their floor from the query
    points' mean luminance ``floor_mean``, as at the query points.
    """
    from . import reference
    from .query import blend_weights_f64
    from .sh import WindowKind, fibonacci_sphere, irradiance_f64, window

    order_pts = rng.permutation(query.count)
    idx, w = blend_weights_f64(volume, query.points[order_pts], query.normals[order_pts])
    w = np.where(volume.state[idx] == ProbeState.INVALID, -1.0, w)
    heaviest = idx[np.arange(idx.shape[0]), np.argmax(w, axis=1)]
    heaviest = heaviest[volume.state[heaviest] != ProbeState.INVALID]
    _, first = np.unique(heaviest, return_index=True)
    chosen = np.sort(heaviest[np.sort(first)][: s.truncation_probes])
    if chosen.size == 0:
        chosen = np.nonzero(volume.valid)[0][: s.truncation_probes]
    centres = volume.positions()[chosen]
    dirs = np.asarray(fibonacci_sphere(s.truncation_normals), np.float64)
    m, k = centres.shape[0], dirs.shape[0]
    pts = np.repeat(centres, k, axis=0)
    nrm = np.tile(dirs, (m, 1))
    ref = reference.irradiance(prepared, pts, nrm, spp=s.truncation_spp, seed=s.seed + 101, progress=False)
    sh_order = min(max(volume.order, 4), reference.MAX_SH_ORDER)
    coeffs = reference.probe_sh(prepared, centres, order=sh_order, spp=s.probe_sh_spp, seed=s.seed + 102,
                                progress=False)
    means = [float(floor_mean)]

    def irr(c: np.ndarray, normals: np.ndarray = dirs) -> np.ndarray:  # c [M, K, 3] -> [M*k, 3]
        return np.concatenate([irradiance_f64(c[i], normals) for i in range(m)])

    def irr_se(se: np.ndarray, order: int) -> np.ndarray:
        from .sh import cosine_lobe_factors, eval_basis_f64

        t = np.asarray(eval_basis_f64(dirs, order)) * np.repeat(cosine_lobe_factors(order), 2 * np.arange(order + 1) + 1)
        return np.concatenate([np.sqrt((t**2) @ (se[i] ** 2)) for i in range(m)])

    out: dict = {"probes": int(m), "normals": int(k), "spp": s.truncation_spp, "probe_sh_spp": s.probe_sh_spp,
                 "encodings": {}}
    parts: dict = {}
    lum_ref = cv.luminance(ref.mean)
    lum_ref_se = luminance_stderr(ref.stderr)
    encodings = [(f"L{o}", o, None) for o in range(1, sh_order + 1)]
    encodings.insert(2, ("L2 windowed", 2, WindowKind.LANCZOS))
    for name, order, win in encodings:
        kk = cv.coeff_count(order)
        c = coeffs.mean[:, :kk].astype(np.float64)
        se = coeffs.stderr[:, :kk].astype(np.float64)
        if win is not None:
            flat = window(np.moveaxis(c, 1, 0).reshape(kk, -1), win)
            c = np.moveaxis(np.asarray(flat).reshape(kk, m, 3), 0, 1)
        e = irr(c)
        e_se = np.sqrt(luminance_stderr(irr_se(se, order)) ** 2 + lum_ref_se**2)
        st = error_stats(cv.luminance(e), lum_ref, e_se, eps=s.eps, mean_ref=means[0])
        out["encodings"][name] = st
        if name == f"L{volume.order}" and win is None:
            parts["sh_truncation"] = max(0.0, st.rms**2 - st.noise_rms**2)
    # the volume's own coefficients at the same centres against the reference's, at its order
    vo = min(volume.order, sh_order)
    kk = cv.coeff_count(vo)
    # the volume's coefficients live in its frame
    e_vol = irr(volume.coefficients[chosen, :kk].astype(np.float64), volume.grid.directions_to_local(dirs))
    e_rsh = irr(coeffs.mean[:, :kk].astype(np.float64))
    se_both = np.sqrt(luminance_stderr(irr_se(volume.standard_error[chosen, :kk].astype(np.float64), vo)) ** 2
                      + luminance_stderr(irr_se(coeffs.stderr[:, :kk].astype(np.float64), vo)) ** 2)
    st = error_stats(cv.luminance(e_vol), cv.luminance(e_rsh), se_both, eps=s.eps, mean_ref=means[0])
    out["bake"] = st
    parts["bake_bias"] = max(0.0, st.rms**2 - st.noise_rms**2)
    out["order"] = volume.order
    return out, parts


def _cosine_views(n: np.ndarray, rng) -> np.ndarray:
    """Unit view directions ``[N, 3]`` cosine-distributed about the normals ``n``."""
    u = rng.uniform(size=(n.shape[0], 2))
    r, phi = np.sqrt(u[:, 0]), 2.0 * np.pi * u[:, 1]
    local = np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(np.maximum(0.0, 1.0 - u[:, 0]))], axis=1)
    t, b = orthonormal_frame(n)
    wo = local[:, :1] * t + local[:, 1:2] * b + local[:, 2:] * n
    return wo / np.linalg.norm(wo, axis=1, keepdims=True)


def _local_probes(prepared, p: np.ndarray, volume, s: ValidateSettings) -> list[tuple[str, ProbeVolume, float]]:
    """Perfect probes at the glossy points: ``(source name, volume, highest roughness to shade it at)``.

    The reference's own SH at each point, in a row of probes one metre apart, each looked up exactly
    at its lattice point with plain trilinear weights, gives each point its own probe through the
    unchanged :func:`~shprobe.shade.shade`. Orders beyond 4 come with a Lanczos-windowed twin.
    """
    extra = sorted(set(s.glossy_orders) - {4})
    top = max([4, volume.order, *extra])
    sh = reference.probe_sh(prepared, p, order=top, spp=s.glossy_sh_spp, seed=s.seed + 250, progress=False)
    count = p.shape[0]
    grid = ProbeGrid(origin=(0.0, 0.0, 0.0), spacing=1.0, resolution=(count, 1, 1))
    plans = [(f"local SH L{o}", o, None, 1.0) for o in sorted({min(volume.order, 4), 4})]
    plans += [(f"local SH L{o}", o, None, s.glossy_low_roughness) for o in extra]
    plans += [(f"local SH L{o} lanczos", o, WindowKind.LANCZOS, s.glossy_low_roughness) for o in [4, *extra]
              if extra]
    perfect = ProbeVolume(grid=grid, order=top, coefficients=sh.mean, standard_error=sh.stderr,
                          sample_count=np.full(count, s.glossy_sh_spp), state=np.zeros(count, np.uint8),
                          offsets=np.zeros((count, 3)), backface_fraction=np.zeros(count),
                          visibility=np.zeros((count, 4, 2)), visibility_max_distance=1.0)
    return [(name, _truncated(perfect, order, None if window is None else window_factors(window, order)), max_rough)
            for name, order, window, max_rough in plans]


def _glossy_study(prepared, volume, query: QueryPoints, s: ValidateSettings, rng, device) -> list:
    """Rows ``{roughness, model, source, stats}``: every glossy model from the volume and from perfect local
    probes, against :func:`shprobe.reference.glossy` at surface points with cosine-distributed views."""
    surf = np.nonzero(query.on_surface)[0][: s.glossy_points]
    if surf.size == 0:
        return []
    p, n = query.points[surf], query.normals[surf]
    wo = _cosine_views(n, rng)
    f0 = np.asarray(GLOSSY_F0, np.float64)
    local = _local_probes(prepared, p, volume, s) if s.glossy_local else []
    lattice = np.stack([np.arange(surf.size, dtype=np.float64), np.zeros(surf.size), np.zeros(surf.size)], axis=1)
    exact = dict(validity=False, backface=False, visibility=False)
    rows = []
    for k, rough in enumerate(s.roughness):
        ref = reference.glossy(prepared, p, n, wo, roughness=rough, f0=f0, spp=s.glossy_spp, seed=s.seed + 200 + k,
                               progress=False)
        means = _means(ref.mean)
        runs = [("volume", volume, p, {})] + [(name, v, lattice, exact) for name, v, top in local if rough <= top]
        for model in GlossyModel:
            for source, v, where, opts in runs:
                out = np.asarray(shade(v, where, n, wo, f0, rough, 1.0, mode="glossy", glossy_model=model,
                                       device=device, **opts), np.float64)
                st = error_stats(cv.luminance(out), cv.luminance(ref.mean), luminance_stderr(ref.stderr), eps=s.eps,
                                 mean_ref=means[0])
                rows.append({"roughness": rough, "model": model.value, "source": source, "stats": st})
    return rows


def _fit_study(scene, volume: ProbeVolume, query: QueryPoints, e_ref, e_ref_se, e_probe, s: ValidateSettings,
               device) -> tuple[dict, tuple]:
    """Unfitted and fitted luminance error at the same query points: ``(study dict, (fitted volume, E [N, 3]))``."""
    from .fit import FitOptions, FitWarning, fit
    from .query import irradiance

    t0 = time.perf_counter()
    with warnings.catch_warnings():  # a declined fit is reported in the study, not as a warning
        warnings.simplefilter("ignore", FitWarning)
        fitted = fit(scene, volume, options=FitOptions(seed=s.seed), device=device)
    seconds = time.perf_counter() - t0
    e_fit = np.asarray(irradiance(fitted, query.points, query.normals, device=device), np.float64)
    mean, lum_r, lum_se = _means(e_ref)[0], cv.luminance(e_ref), luminance_stderr(e_ref_se)
    kinds = (("all", np.ones(query.count, bool)), ("surface", query.on_surface), ("free", ~query.on_surface))

    def by_kind(e) -> dict:
        lum = cv.luminance(e)
        return {name: error_stats(lum[m], lum_r[m], lum_se[m], eps=s.eps, mean_ref=mean) for name, m in kinds}

    meta = fitted.metadata["fit"]
    study = {"unfitted": by_kind(e_probe), "fitted": by_kind(e_fit), "fit_seconds": seconds,
             "bake_seconds": volume.metadata.get("bake_seconds_this_run"), "samples": meta["samples"],
             "iterations": meta["iterations"], "options": meta["options"],
             "declined": bool((meta.get("holdout") or {}).get("declined", False)),
             "declined_reason": (meta.get("holdout") or {}).get("reason") if meta.get("holdout") else None,
             "points_note": "the fit's samples come from its own seed streams, never these query points"}
    return study, (fitted, e_fit)


#: The per-probe encodings of the equal-storage study: ``(name, kind)``; "L2 + 1 light" is ``l2+caps`` with
#: one cap (:data:`shprobe.volume.VOLUME_CAPS`).
STORAGE_ENCODINGS = (("L1", "l1"), ("ZH3", "zh3"), ("L2", "l2"), ("L2 + 1 light", "l2+caps"), ("L4", "l4"))


def storage_study(volume: ProbeVolume, query: "QueryPoints", e_ref, e_ref_se, s: ValidateSettings, device) -> list:
    """Irradiance error at the query points of each :data:`STORAGE_ENCODINGS` entry the volume's order allows,
    derived from ``volume`` (its SH) and queried through the encoded path (corners decoded, then blended)."""
    from .query import irradiance

    means = _means(e_ref)
    out = []
    for name, kind in STORAGE_ENCODINGS:
        if volume.order < encoding_min_order(kind):
            continue
        t0 = time.perf_counter()
        encoded = encode_volume(volume, kind)
        seconds = time.perf_counter() - t0
        e = np.asarray(irradiance(encoded, query.points, query.normals, device=device), np.float64)
        st = error_stats(cv.luminance(e), cv.luminance(e_ref), luminance_stderr(e_ref_se), eps=s.eps,
                         mean_ref=means[0])
        out.append({"name": name, "kind": kind, "floats": int(encoded.encoded.shape[1]), "stats": st,
                    "encode_seconds": round(seconds, 3)})
    return out


def _stats_for(volume, query: QueryPoints, e_ref, e_ref_se, s: ValidateSettings, device) -> tuple[ErrorStats, float]:
    from .query import irradiance

    e = np.asarray(irradiance(volume, query.points, query.normals, device=device), np.float64)
    means = _means(e_ref)
    st = error_stats(cv.luminance(e), cv.luminance(e_ref), luminance_stderr(e_ref_se), eps=s.eps, mean_ref=means[0])
    se_b = bake_irradiance_stderr(volume, query.points, query.normals)
    _, den = relative_errors(cv.luminance(e), cv.luminance(e_ref), eps=s.eps, mean_ref=means[0])
    bake_rms = float(np.sqrt(np.mean((luminance_stderr(se_b) / den) ** 2)))
    return st, bake_rms


def _volume_summary(volume: ProbeVolume) -> dict:
    states = np.bincount(volume.state, minlength=3)
    return {
        "grid": volume.grid.to_dict(),
        "layout": volume.grid.describe(),
        "probe_count": volume.probe_count,
        "order": volume.order,
        "rays_per_probe": int(volume.sample_count.max()) if volume.probe_count else 0,
        "bounces": volume.settings.get("bounces"),
        "states": {"valid": int(states[0]), "relocated": int(states[1]), "invalid": int(states[2])},
        "settings": volume.settings,
    }


def validate(
    scene,
    *,
    volume: ProbeVolume | str | None = None,
    settings: ValidateSettings | None = None,
    device: Any = "cpu",
    report: str | None = None,
    progress: Callable[[str], None] | None = None,
    **overrides,
) -> ValidationResult:
    """Validate ``volume`` (a :class:`~shprobe.volume.ProbeVolume` or ``.npz`` path; default: a bake
    of ``scene`` with ``settings``) against the Embree reference in ``scene``.

    ``settings``: a :class:`ValidateSettings` (keyword ``overrides`` replace its fields, e.g.
    ``points=1000``). ``device``: the Warp device of the bakes and queries. ``report``: a
    directory to write ``report.md``, ``metrics.json`` and the figures into
    (:func:`shprobe.report.write_report`). ``progress`` is called with the name of each stage.
    A volume baked for another scene (scene fingerprints differ) raises
    :class:`InvalidArgumentError`. Returns a :class:`ValidationResult`; the arrays behind it
    are on its ``data`` attribute (a :class:`ValidationData`).
    """
    from . import reference
    from .query import irradiance
    from .scene import Scene

    if isinstance(scene, str):
        from .scenes import resolve

        scene = resolve(scene)
    if not isinstance(scene, Scene):
        raise InvalidArgumentError("scene", f"must be a shprobe Scene or a scene name/path, got {type(scene).__name__}")
    s = settings if settings is not None else ValidateSettings()
    if not isinstance(s, ValidateSettings):
        raise InvalidArgumentError("settings", f"must be a ValidateSettings, got {type(s).__name__}")
    if overrides:
        names = {f.name for f in dataclasses.fields(ValidateSettings)}
        for k in overrides:
            if k not in names:
                raise InvalidArgumentError(k, "is not a validation setting")
        s = dataclasses.replace(s, **overrides)
    say = progress or (lambda stage: None)
    timings: dict = {}
    notes: list = []
    clock = [time.perf_counter()]

    def lap(name: str) -> None:
        now = time.perf_counter()
        timings[name] = round(now - clock[0], 3)
        clock[0] = now

    fingerprint = scene.fingerprint()
    if volume is not None:
        if isinstance(volume, (str, bytes)) or hasattr(volume, "__fspath__"):
            volume = ProbeVolume.load(volume)
        if not isinstance(volume, ProbeVolume):
            raise InvalidArgumentError("volume", f"must be a ProbeVolume or a path, got {type(volume).__name__}")
        if not volume.scene_fingerprint:
            notes.append("the volume records no scene fingerprint; it is assumed to belong to this scene")
            warnings.warn(notes[-1], stacklevel=2)
        mismatch = volume_scene_mismatch(volume, scene, fingerprint)
        if mismatch is not None:
            raise InvalidArgumentError("volume", mismatch)
        base_rays = int(volume.sample_count.max()) if volume.probe_count else s.rays
        base_bounces = int(volume.settings.get("bounces", s.bounces))
    else:
        say("bake")
        grid = default_grid(scene, spacing=s.spacing, spacing_fraction=s.spacing_fraction, layout=s.layout,
                            placement=s.placement)
        volume = _bake(scene, grid, rays=s.rays, order=s.order, bounces=s.bounces, seed=s.seed, device=device)
        base_rays, base_bounces = s.rays, s.bounces
        lap("bake")
    def study_rng(k: int) -> np.random.Generator:
        # one stream per study, so switching a study off leaves the others' samples unchanged
        return np.random.default_rng([s.seed, k])

    prepared = reference.prepare(scene)

    say("points")
    query = sample_points(scene, s.points, seed=s.seed, free_fraction=s.free_fraction,
                          surface_offset=s.surface_offset, volume=volume, probe_clearance=s.probe_clearance,
                          prepared=prepared)
    lap("points")
    say("reference irradiance")
    ref = reference.irradiance(prepared, query.points, query.normals, spp=s.spp, seed=s.seed + 1, progress=False)
    e_ref, e_ref_se = ref.mean, ref.stderr
    lap("reference")
    say("probe irradiance")
    e_probe = np.asarray(irradiance(volume, query.points, query.normals, device=device), np.float64)
    bake_se = bake_irradiance_stderr(volume, query.points, query.normals)
    lap("query")
    baseline = None
    if s.compare_uniform and isinstance(volume.grid, AdaptiveGrid):
        say("uniform baseline")
        baseline = uniform_baseline(scene, volume, query, e_ref, e_ref_se, e_probe, s, base_rays, base_bounces, device)
        lap("uniform_baseline")
    fit_study, fitted = None, None
    if s.fit:
        say("fit")
        fit_study, fitted = _fit_study(scene, volume, query, e_ref, e_ref_se, e_probe, s, device)
        lap("fit")

    means = _means(e_ref)
    lum_p, lum_r, lum_se = cv.luminance(e_probe), cv.luminance(e_ref), luminance_stderr(e_ref_se)
    total = channel_stats(e_probe, e_ref, e_ref_se, eps=s.eps, mean_ref=means)

    def lum_stats(mask) -> ErrorStats:
        return error_stats(lum_p[mask], lum_r[mask], lum_se[mask], eps=s.eps, mean_ref=means[0])

    by_kind = {"surface": lum_stats(query.on_surface), "free": lum_stats(~query.on_surface)}
    spacing_min = float(np.min(volume.grid.spacing))
    by_distance = []
    for lo_b, hi_b in zip(DISTANCE_BINS[:-1], DISTANCE_BINS[1:]):
        d = query.surface_distance / spacing_min
        mask = (d >= lo_b) & (d < hi_b)
        by_distance.append({"lo": lo_b, "hi": hi_b, "stats": lum_stats(mask)})
    cage = _cage_states(volume, query.points, query.normals)
    by_validity = {name: lum_stats(cage == k) for k, name in enumerate(("all_valid", "some_relocated", "some_invalid"))}
    _, den = relative_errors(lum_p, lum_r, eps=s.eps, mean_ref=means[0])
    bake_rel = luminance_stderr(bake_se) / den
    bake_noise = error_stats(lum_r + luminance_stderr(bake_se), lum_r, None, eps=s.eps, mean_ref=means[0])

    truncation, parts = None, {}
    if s.attribution:
        say("probe centres")
        truncation, parts = _probe_centre_study(prepared, volume, query, means[0], s, study_rng(1))
        lap("probe_centres")
    lum = total.luminance
    ms_total = lum.rms**2
    ms_ref = lum.noise_rms**2
    ms_bake_prop = float(np.mean(bake_rel**2))
    ms_bake_meas = None
    if s.attribution:
        say("bake noise (second seed)")
        twin = _bake(scene, volume.grid, rays=base_rays, order=volume.order, bounces=base_bounces,
                     seed=s.seed + 7919, device=device)
        e_twin = cv.luminance(np.asarray(irradiance(twin, query.points, query.normals, device=device), np.float64))
        ms_bake_meas = float(np.mean(((e_twin - lum_p) / den) ** 2) / 2.0)
        lap("bake_noise")
    ms_bake = ms_bake_meas if ms_bake_meas is not None else ms_bake_prop
    trunc = parts.get("sh_truncation")
    bias = parts.get("bake_bias")
    raw_trunc, raw_bias = trunc, bias
    room = max(0.0, ms_total - ms_ref - ms_bake)
    if (trunc or 0.0) + (bias or 0.0) > room:
        # the centres' parts do not transfer: they are capped to what the query points leave unexplained
        scale = room / ((trunc or 0.0) + (bias or 0.0))
        trunc = None if trunc is None else trunc * scale
        bias = None if bias is None else bias * scale
        if room > 0.0:
            notes.append(
                f"the parts measured at probe centres (SH truncation {raw_trunc or 0.0:.3g}, bake bias "
                f"{raw_bias or 0.0:.3g}) exceed what the noise leaves of the total at the query points ({room:.3g} of "
                f"{ms_total:.3g}): the centres see sharper light than the points they serve (e.g. probes beside an "
                "emitter), so they are scaled down to fit and interpolation is shown as 0; read them as upper bounds")
        else:
            notes.append("the reference's and the bake's noise explain the whole error at the query points; the parts "
                         "measured at probe centres are shown as 0")
    rest = max(0.0, ms_total - ms_ref - ms_bake - (trunc or 0.0) - (bias or 0.0))
    comp = {"reference_noise": ms_ref, "bake_noise": ms_bake, "sh_truncation": trunc, "bake_bias": bias,
            "interpolation": rest}
    attribution = Attribution(
        total=ms_total, reference_noise=ms_ref, bake_noise=ms_bake, bake_noise_propagated=ms_bake_prop,
        bake_noise_measured=ms_bake_meas, sh_truncation=trunc, bake_bias=bias,
        sh_truncation_at_centres=raw_trunc, bake_bias_at_centres=raw_bias, interpolation=rest,
        share={k: (None if v is None else (v / ms_total if ms_total > 0 else 0.0)) for k, v in comp.items()},
        rms={k: (None if v is None else math.sqrt(v)) for k, v in comp.items()},
    )

    leak = None
    pairs = lit_and_dark_rooms(scene)
    if pairs:
        leak = leak_study(query.points, lum_p, lum_r, lum_se, pairs, lum_stats)
        if leak is None:
            notes.append("the leak metric needs query points in both rooms of a pair; none had them")

    failures: list = []

    def attempt(name: str, fn: Callable[[], Any]):
        """Run one optional study; a failure is recorded (and reported) instead of losing the others."""
        say(name)
        try:
            out = fn()
        except Exception as exc:  # noqa: BLE001 - any failure of one study, reported with its type
            message = str(exc).strip().splitlines()
            failures.append({"study": name, "error": f"{type(exc).__name__}: {message[0] if message else ''}"[:500]})
            out = None
        lap(name)
        return out

    glossy = attempt("glossy", lambda: _glossy_study(prepared, volume, query, s, study_rng(2), device)) if s.glossy else None

    # the spacing study bakes uniform grids: the validated layout when uniform, else walls
    uniform_layout = ProbeLayout.WALLS if s.layout == ADAPTIVE else s.layout

    def convergence_study() -> dict:
        out = {"rays": [], "spacing": []}
        order = volume.order
        for rays in s.convergence_rays:
            v = volume if rays == base_rays else _bake(scene, volume.grid, rays=rays, order=order,
                                                       bounces=base_bounces, seed=s.seed, device=device)
            st, brms = _stats_for(v, query, e_ref, e_ref_se, s, device)
            out["rays"].append({"rays": rays, "probes": v.probe_count, "stats": st, "bake_noise_rms": brms})
        lo, hi = scene.bounds
        longest = float(np.max(hi - lo))
        for frac in s.convergence_spacing:
            g = default_grid(scene, spacing=frac * longest, layout=uniform_layout)
            v = volume if g == volume.grid else _bake(scene, g, rays=base_rays, order=order, bounces=base_bounces,
                                                      seed=s.seed, device=device)
            st, brms = _stats_for(v, query, e_ref, e_ref_se, s, device)
            out["spacing"].append({"fraction": frac, "spacing": frac * longest, "probes": v.probe_count,
                                   "stats": st, "bake_noise_rms": brms})
        return out

    convergence = attempt("convergence", convergence_study) if s.convergence else None

    encoding_bakes: list = []

    def encoding_volume() -> ProbeVolume:
        """The order-``encoding_order`` volume both encoding studies cut (baked once)."""
        if not encoding_bakes:
            eo = s.encoding_order
            encoding_bakes.append(volume if volume.order >= eo else _bake(
                scene, volume.grid, rays=base_rays, order=eo, bounces=base_bounces, seed=s.seed, device=device))
        return encoding_bakes[0]

    def encoding_study() -> list:
        eo = s.encoding_order
        v4 = encoding_volume()
        out = []
        variants = [("L1", 1, None), ("L2", 2, None), ("L2 windowed", 2, "lanczos")]
        variants += [(f"L{o}", o, None) for o in range(3, eo + 1)] + [(f"L{eo} windowed", eo, "lanczos")]
        for name, order, win in variants:
            factors = None if win is None else window_factors(win, order)
            st, brms = _stats_for(_truncated(v4, order, factors), query, e_ref, e_ref_se, s, device)
            out.append({"name": name, "order": order, "window": win, "stats": st, "bake_noise_rms": brms})
        return out

    encodings = attempt("encodings", encoding_study) if s.encodings else None
    storage = attempt("storage", lambda: storage_study(encoding_volume(), query, e_ref, e_ref_se, s, device)) \
        if s.storage else None

    renders: dict = {}

    def image_study() -> dict:
        camera = default_camera(scene, s.image_size)
        est = reference.render(prepared, camera, spp=s.image_spp, seed=s.seed + 300, progress=False)
        from .render import render as render_volume

        # emission + albedo / pi x E_probe: the reference's transport is Lambertian only
        probe_img = np.asarray(render_volume(scene, volume, camera, mode="diffuse", supersample=s.image_supersample,
                                             device=device), np.float64)
        validity_img = np.asarray(render_volume(scene, volume, camera, mode="validity", device=device), np.float64)
        renders.update(reference_image=est.mean, reference_image_stderr=est.stderr, probe_image=probe_img,
                       validity_image=validity_img, camera=camera)
        lr, lp = cv.luminance(est.mean).reshape(-1), cv.luminance(probe_img).reshape(-1)
        st = error_stats(lp, lr, luminance_stderr(est.stderr).reshape(-1), eps=s.eps)
        return {"width": camera.width, "height": camera.height, "spp": s.image_spp, "eye": list(camera.eye),
                "target": list(camera.target), "fov_y": camera.fov_y, "pixel_stats": st}

    images = attempt("images", image_study) if s.images else None

    checks = _checks(scene, volume, total, leak, glossy, base_rays, baseline)
    result = ValidationResult(
        scene=_scene_name(scene),
        scene_fingerprint=fingerprint,
        volume=_volume_summary(volume),
        settings=s.to_dict(),
        points={"total": query.count, "surface": int(query.on_surface.sum()), "free": int((~query.on_surface).sum()),
                "spp": s.spp},
        irradiance=total,
        by_kind=by_kind,
        by_distance=by_distance,
        by_validity=by_validity,
        bake_noise=bake_noise,
        attribution=attribution,
        truncation=truncation,
        leak=leak,
        glossy=glossy,
        convergence=convergence,
        encodings=encodings,
        storage=storage,
        images=images,
        checks=checks,
        timings=timings,
        warnings=notes,
        failures=failures,
        fit=fit_study,
        baseline=baseline,
    )
    result.data = ValidationData(scene=scene, volume=volume, query=query, e_ref=e_ref, e_ref_stderr=e_ref_se,
                                 e_probe=e_probe, bake_stderr=bake_se, **renders)
    if fitted is not None:
        result.data.fitted_volume, result.data.e_fitted = fitted
    timings["total"] = round(sum(v for k, v in timings.items()), 3)
    if report is not None:
        from .report import write_report

        say("report")
        write_report(result, report)
    return result


def _checks(scene, volume: ProbeVolume, total: ChannelStats, leak, glossy, rays: int, baseline=None) -> list:
    lo, hi = scene.bounds
    if isinstance(volume.grid, AdaptiveGrid):
        bake = f"{_scene_name(scene)}, {volume.grid.describe()}, {rays} rays per probe, order {volume.order}"
    else:
        frac = float(np.max(volume.grid.spacing)) / float(np.max(hi - lo))
        bake = (f"{_scene_name(scene)}, spacing 1/{1.0 / frac:.3g} of the scene, {rays} rays per probe, "
                f"order {volume.order}")
    target = "target set for cornell_box, spacing 1/8, 1024 rays; here: " + bake
    out = [
        Check("irradiance median relative error", total.luminance.median, 0.05,
              bool(total.luminance.median <= 0.05), target),
        Check("irradiance p95 relative error", total.luminance.p95, 0.20, bool(total.luminance.p95 <= 0.20), target),
    ]
    if leak is not None:
        out.append(Check("leak into the dark room (fraction of the lit room's irradiance)", leak["leak"], 0.01,
                         bool(leak["leak"] <= 0.01), "two-room scenes; here: " + bake))
    if glossy:
        for row in glossy:
            if row["roughness"] >= 0.5 and row["source"] == "volume":
                st = row["stats"]
                out.append(Check(f"glossy mean relative error, roughness {row['roughness']:g}, {row['model']}",
                                 st.mean, 0.10, bool(st.mean <= 0.10), "roughness >= 0.5; here: " + bake))
    if baseline is not None and baseline["median_ratio"] is not None:
        # as a share: the adaptive median over the uniform default's, at most 1/2 at no more than twice its probes
        share = 1.0 / baseline["median_ratio"]
        out.append(Check("adaptive median error as a share of the uniform default grid's", share, 0.5,
                         bool(share <= 0.5 and baseline["probe_ratio"] <= 2.0),
                         f"adaptive layout, at most 2x the uniform default's {baseline['probe_count']} probes "
                         f"(here {baseline['probe_ratio']:.2f}x); here: " + bake))
    return out
