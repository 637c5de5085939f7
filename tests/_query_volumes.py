"""Synthetic probe volumes for the query, shading and render tests (not a test module)."""

from __future__ import annotations

import numpy as np

from shprobe import conventions as cv
from shprobe.grid import ProbeGrid
from shprobe.volume import ProbeVolume


def synthetic_volume(grid: ProbeGrid, coefficients, *, state=None, offsets=None, visibility=None,
                     visibility_map=None, max_distance: float = 2.0) -> ProbeVolume:
    """A ProbeVolume on ``grid`` holding the given ``[probe_count, coeff_count, 3]`` coefficients."""
    c = np.asarray(coefficients, dtype=np.float32)
    n, k = c.shape[0], c.shape[1]
    order = int(round(np.sqrt(k))) - 1
    return ProbeVolume(
        grid=grid,
        order=order,
        coefficients=c,
        standard_error=np.zeros_like(c),
        sample_count=np.full(n, 64, np.int64),
        state=np.zeros(n, np.uint8) if state is None else np.asarray(state, np.uint8),
        offsets=np.zeros((n, 3), np.float32) if offsets is None else np.asarray(offsets, np.float32),
        backface_fraction=np.zeros(n, np.float32),
        visibility=np.zeros((n, cv.coeff_count(1), 2), np.float32) if visibility is None else visibility,
        visibility_max_distance=max_distance,
        visibility_map=visibility_map,
    )


def random_visibility_maps(rng, probe_count: int, size: int = 6) -> np.ndarray:
    """Bordered octahedral maps ``[probe_count, size + 2, size + 2, 2]``: a mean distance of 0.2-0.8 m
    varying with direction and by steps (walls), and a second moment above its square."""
    dirs = cv.octahedral_texel_directions(size).reshape(-1, 3)
    base = rng.uniform(0.2, 0.8, size=(probe_count, 1))
    tilt = rng.normal(size=(probe_count, 3)) * 0.15
    step = np.where(dirs[None, :, 0] > rng.uniform(-0.5, 0.5, size=(probe_count, 1)), rng.uniform(0.3, 1.0, size=(probe_count, 1)), 1.0)
    mean = np.maximum(base + tilt @ dirs.T, 0.05) * step
    second = mean**2 + rng.uniform(0.001, 0.05, size=mean.shape)
    maps = np.stack([mean, second], axis=-1).reshape(probe_count, size, size, 2)
    return cv.octahedral_add_border(maps).astype(np.float32)


def random_volume(rng, *, order: int = 2, rotation=None, resolution=(4, 3, 5), spacing=(0.5, 0.4, 0.6),
                  origin=(0.1, 0.2, -0.3), invalid_fraction: float = 0.15, maps: bool = False,
                  grid=None) -> ProbeVolume:
    """Random coefficients, states, small offsets and plausible distance moments (order-1 SH,
    and with ``maps`` octahedral visibility maps too), on ``grid`` (e.g. an adaptive one) or a
    uniform grid of the given layout."""
    if grid is None:
        grid = ProbeGrid(origin=origin, spacing=spacing, resolution=resolution, rotation=rotation)
    n = grid.probe_count
    k = cv.coeff_count(order)
    coeffs = rng.normal(size=(n, k, 3))
    coeffs[:, 0, :] = np.abs(coeffs[:, 0, :]) + 3.0
    state = rng.choice([0, 1, 2], size=n, p=[1 - 2 * invalid_fraction / 2 - invalid_fraction / 2,
                                              invalid_fraction / 2, invalid_fraction])
    offsets = np.where((state == 1)[:, None], rng.normal(size=(n, 3)) * 0.05, 0.0)
    # distance moments: mean around 0.5 m with a directional term, second moment above mean^2
    y0 = 0.28209479177387814
    mean = rng.uniform(0.2, 0.8, size=n)
    vis = np.zeros((n, 4, 2))
    vis[:, 0, 0] = mean / y0
    vis[:, 1:, 0] = rng.normal(size=(n, 3)) * 0.2
    vis[:, 0, 1] = (mean**2 + rng.uniform(0.01, 0.05, size=n)) / y0
    vis[:, 1:, 1] = rng.normal(size=(n, 3)) * 0.1
    visibility_map = random_visibility_maps(rng, n) if maps else None
    return synthetic_volume(grid, coeffs, state=state, offsets=offsets, visibility=vis.astype(np.float32),
                            visibility_map=visibility_map)


def probe_irradiance_f64(coeffs, normals) -> np.ndarray:
    """Float64 irradiance ``[N, 3]`` of single SH sets ``[N, coeff_count, 3]`` at ``normals [N, 3]``."""
    from shprobe.sh import cosine_lobe_factors, eval_basis_f64

    c = np.asarray(coeffs, np.float64)
    order = int(round(np.sqrt(c.shape[1]))) - 1
    y = eval_basis_f64(normals, order) * np.repeat(cosine_lobe_factors(order), 2 * np.arange(order + 1) + 1)
    return np.einsum("nk,nkm->nm", y, c)
