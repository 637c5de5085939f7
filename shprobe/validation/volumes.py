"""The volumes a validation bakes and the host-side views of a volume its studies measure."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from .. import conventions as cv
from ..adaptive import AdaptiveGrid, PlacementOptions
from ..bake import BakeRuntime, BakeSettings, bake
from ..blend import DEFAULT_BLEND, BlendOptions
from ..grid import ProbeGrid, ProbeLayout
from ..query import blend_weights_f64
from ..scene import Scene
from ..sh import cosine_lobe_factors, eval_basis_f64
from ..volume import ProbeState, ProbeVolume
from .settings import ADAPTIVE

__all__ = ["default_grid", "bake_volume", "truncated_volume", "bake_irradiance_stderr", "cage_states",
           "volume_summary", "CAGE_STATES"]

#: Names of :func:`cage_states`' values 0, 1, 2.
CAGE_STATES = ("all_valid", "some_relocated", "some_invalid")


def default_grid(scene: Scene, *, spacing: float | None = None, spacing_fraction: float = 1.0 / 8.0,
                 layout: ProbeLayout | str = ProbeLayout.WALLS,
                 placement: PlacementOptions | None = None) -> ProbeGrid | AdaptiveGrid:
    """The grid :func:`~shprobe.validation.validate` bakes: for ``layout="adaptive"``, :meth:`AdaptiveGrid.fit`
    with ``placement``; else :meth:`ProbeGrid.fit` of the scene's bounds with ``layout``, about ``spacing``
    metres apart (default ``spacing_fraction`` of the scene's longest extent)."""
    if layout == ADAPTIVE:
        return AdaptiveGrid.fit(scene, placement)
    lo, hi = scene.bounds
    s = float(spacing) if spacing is not None else float(np.max(hi - lo)) * float(spacing_fraction)
    return ProbeGrid.fit(scene, spacing=s, layout=layout)


def bake_volume(scene: Scene, grid: ProbeGrid | AdaptiveGrid, *, rays: int, order: int, bounces: int, seed: int,
                device: Any) -> ProbeVolume:
    """:func:`shprobe.bake.bake` of ``grid`` with ``rays`` per probe in at least two passes of at most 64."""
    passes = max(2, -(-rays // 64))
    settings = BakeSettings(rays_per_probe=rays, rays_per_pass=-(-rays // passes), order=order, bounces=bounces,
                            seed=seed)
    return bake(scene, grid, settings, runtime=BakeRuntime(device=device))


def truncated_volume(volume: ProbeVolume, order: int, band_factors: np.ndarray | None = None) -> ProbeVolume:
    """The volume's first ``order`` bands (scaled per band by ``band_factors`` ``[order+1]``)."""
    k = cv.coeff_count(order)
    c = volume.coefficients[:, :k].astype(np.float64)
    se = volume.standard_error[:, :k].astype(np.float64)
    if band_factors is not None:
        f = np.repeat(np.asarray(band_factors, np.float64), 2 * np.arange(order + 1) + 1)[None, :, None]
        c, se = c * f, se * np.abs(f)
    return dataclasses.replace(volume, order=order, coefficients=c.astype(np.float32),
                               standard_error=se.astype(np.float32), encoding=None, encoded=None)


def irradiance_transfer(directions: np.ndarray, order: int) -> np.ndarray:
    """``A_l Y_lm(d)`` ``[N, (order+1)^2]`` of unit directions ``[N, 3]``: irradiance per coefficient."""
    lobe = np.repeat(cosine_lobe_factors(order), 2 * np.arange(order + 1) + 1)
    return np.asarray(eval_basis_f64(directions, order), np.float64) * lobe


def bake_irradiance_stderr(volume: ProbeVolume, points: ArrayLike, normals: ArrayLike, *,
                           blend: BlendOptions = DEFAULT_BLEND) -> np.ndarray:
    """Standard error ``[N, 3]`` of the volume's irradiance from its coefficients' standard errors.

    ``se_E^2 = sum_probes w^2 sum_k (A_l Y_k(n))^2 se_k^2`` with the blend weights ``w`` of
    :func:`shprobe.query.blend_weights_f64` (``blend`` as there; coefficients taken as
    independent). ``points``, ``normals``: ``[N, 3]``.
    """
    p = np.asarray(points, np.float64)
    n = np.asarray(normals, np.float64)
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    idx, w = blend_weights_f64(volume, p, n, blend=blend)
    t2 = irradiance_transfer(volume.grid.directions_to_local(n), volume.order) ** 2  # [N, K], the volume's frame
    se2 = volume.standard_error.astype(np.float64) ** 2  # [P, K, 3]
    per_probe = np.einsum("nk,nckm->ncm", t2, se2[idx])  # [N, 8, 3]
    return np.sqrt(np.einsum("nc,ncm->nm", w**2, per_probe))


def cage_states(volume: ProbeVolume, points: ArrayLike, normals: ArrayLike) -> np.ndarray:
    """Per point ``[N]``: 0 all eight blended probes valid, 1 some relocated (none invalid), 2 some invalid."""
    idx, _ = blend_weights_f64(volume, points, normals)
    st = volume.state[idx]
    out = np.zeros(st.shape[0], np.int64)
    out[np.any(st == ProbeState.RELOCATED, axis=1)] = 1
    out[np.any(st == ProbeState.INVALID, axis=1)] = 2
    return out


def volume_summary(volume: ProbeVolume) -> dict:
    """Grid, order, rays, bounces, settings and probe-state counts of ``volume`` (JSON values)."""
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
