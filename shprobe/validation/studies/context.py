"""What every study of a validation measures against: :class:`StudyContext`."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ... import conventions as cv
from ...adaptive import AdaptiveGrid
from ...blend import DEFAULT_BLEND, BlendOptions
from ...grid import ProbeGrid
from ...query import irradiance
from ...reference import PreparedScene
from ...scene import Scene
from ...volume import ProbeVolume
from ...points import QueryPoints
from ..settings import ValidateSettings
from ..stats import ErrorStats, ReferenceLuminance, luminance_stderr, relative_errors
from ..volumes import bake_irradiance_stderr, bake_volume

__all__ = ["StudyContext", "blend_keywords", "probe_irradiance"]


def blend_keywords(device: Any, *, exact: bool = False) -> dict:
    """The blend options of every query, shade and render of a validation (the one place they are chosen).

    The defaults of :func:`shprobe.query.irradiance` (validity, back-face and visibility weights on);
    ``exact``: plain trilinear weights, for probes looked up exactly at their lattice points.
    """
    return {"device": device, "blend": BlendOptions.trilinear() if exact else DEFAULT_BLEND}


def probe_irradiance(volume: ProbeVolume, query: QueryPoints, device: Any) -> np.ndarray:
    """Irradiance ``[N, 3]`` float64 of ``volume`` at the query points, W/m^2."""
    return np.asarray(irradiance(volume, query.points, query.normals, **blend_keywords(device)), np.float64)


@dataclass(eq=False)
class StudyContext:
    """The validated volume, its query points and the reference there: what each study measures against."""

    scene: Scene
    prepared: PreparedScene | None
    """The scene's Embree reference (:func:`shprobe.reference.prepare`)."""
    volume: ProbeVolume
    query: QueryPoints
    e_ref: np.ndarray
    """``[N, 3]`` reference irradiance at the query points, W/m^2."""
    e_ref_stderr: np.ndarray
    """``[N, 3]`` its standard error."""
    e_probe: np.ndarray
    """``[N, 3]`` the volume's irradiance at the query points (:func:`probe_irradiance`)."""
    settings: ValidateSettings
    device: Any
    """The Warp device of the bakes, queries, shading and renders."""
    base_rays: int
    """Rays per probe of the volume: what the studies' further bakes use unless they vary it."""
    base_bounces: int
    """Bounces of the volume's bake."""
    bake_stderr: np.ndarray | None = None
    """``[N, 3]`` the volume's irradiance standard error from its bake's noise (:func:`bake_irradiance_stderr`)."""
    reference: ReferenceLuminance = field(init=False)
    """The reference in luminance, with the floor every study's relative errors share."""
    _encoding_volume: ProbeVolume | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        self.reference = ReferenceLuminance.of(self.e_ref, self.e_ref_stderr, self.settings.eps)

    def rng(self, stream: int) -> np.random.Generator:
        """The random stream of one study: switching a study off leaves the others' samples unchanged."""
        return np.random.default_rng([self.settings.seed, stream])

    def blend(self, *, exact: bool = False) -> dict:
        """The keywords of every query, shade and render (:func:`blend_keywords`)."""
        return blend_keywords(self.device, exact=exact)

    def irradiance(self, volume: ProbeVolume) -> np.ndarray:
        """``volume``'s irradiance ``[N, 3]`` at the query points."""
        return probe_irradiance(volume, self.query, self.device)

    def bake(self, grid: ProbeGrid | AdaptiveGrid | None = None, *, rays: int | None = None,
             order: int | None = None, seed: int | None = None) -> ProbeVolume:
        """A bake like the volume's (its grid, rays, order, bounces and the settings' seed) with the given changes."""
        return bake_volume(self.scene, self.volume.grid if grid is None else grid,
                           rays=self.base_rays if rays is None else rays,
                           order=self.volume.order if order is None else order, bounces=self.base_bounces,
                           seed=self.settings.seed if seed is None else seed, device=self.device)

    def encoding_volume(self) -> ProbeVolume:
        """The order-``encoding_order`` volume the encoding studies cut: the volume itself when its order is high
        enough, else one bake of its grid (made once, on first use)."""
        if self._encoding_volume is None:
            eo = self.settings.encoding_order
            self._encoding_volume = self.volume if self.volume.order >= eo else self.bake(order=eo)
        return self._encoding_volume

    def stats_and_bake_noise(self, volume: ProbeVolume) -> tuple[ErrorStats, float]:
        """Luminance :class:`ErrorStats` of ``volume`` at the query points and its propagated bake noise (rms of the
        relative standard error)."""
        e = self.irradiance(volume)
        st = self.reference.stats_rgb(e)
        se_b = bake_irradiance_stderr(volume, self.query.points, self.query.normals)
        _, den = relative_errors(cv.luminance(e), self.reference.value, eps=self.settings.eps,
                                 mean_ref=self.reference.mean)
        bake_rms = float(np.sqrt(np.mean((luminance_stderr(se_b) / den) ** 2)))
        return st, bake_rms
