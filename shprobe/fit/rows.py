"""The fit's rows: one normal each at a sample, with the query's blend there."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import warp as wp

from .. import conventions as cv
from .._arrays import DeviceLike, launch_split
from ..blend import DEFAULT_BLEND
from ..kernels import fit as kfit
from ..kernels import interpolate as kint
from ..launch import upload
from ..sh import cosine_lobe_factors, eval_basis_f64, fibonacci_sphere
from ..volume import ProbeVolume
from .options import HOLDOUT_STREAM, NORMAL_STREAM, FitOptions
from .samples import FitSamples


@dataclass
class FitRows:
    """The rows of the fit before scaling: one normal each, with the blend there."""

    sample: np.ndarray
    """``[R]`` the sample each row belongs to."""
    share: np.ndarray
    """``[R]`` the row's share of its sample (1 for surface rows, ``1/m`` for free rows)."""
    normals: np.ndarray
    """``[R, 3]`` unit world normals."""
    idx: np.ndarray
    """``[R, 8]`` int64 the blend's corner probes."""
    weights: np.ndarray
    """``[R, 8]`` float64 the blend's normalised weights."""
    transfer: np.ndarray
    """``[R, K]`` ``A_l Y_lm(R^T n_r)``."""
    target: np.ndarray
    """``[R, 3]`` traced irradiance ``g_r . T_s``, W/m^2."""
    unfitted: np.ndarray
    """``[R, 3]`` the baked volume's blended irradiance."""
    on_surface: np.ndarray
    """``[R]`` bool: the row belongs to a surface sample."""


def _fibonacci_rotated(count: int, samples: int, rng: np.random.Generator) -> np.ndarray:
    """``[samples, count, 3]``: a spherical Fibonacci set of ``count`` directions, turned by a uniformly
    random rotation per sample (unit quaternions, Shoemake 1992)."""
    base = np.asarray(fibonacci_sphere(count), np.float64) if count > 1 else np.array([[0.0, 0.0, 1.0]])
    q = rng.normal(size=(samples, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    rot = np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], 1)  # [samples, 3, 3]
    return np.einsum("sij,nj->sni", rot, base)


def _row_weights(volume: ProbeVolume, points: np.ndarray, normals: np.ndarray, device, threads) -> tuple:
    """The query's blend at each row: ``(idx [R, 8] int64, w [R, 8] float64)``, from the Warp kernel."""
    dv = upload(volume, device)
    data = dv.blend_data(DEFAULT_BLEND, has_view=False)  # the query's default blend, without view directions
    n = points.shape[0]
    p = wp.array(np.ascontiguousarray(points, np.float32), dtype=wp.vec3, device=dv.device)
    nn = wp.array(np.ascontiguousarray(normals, np.float32), dtype=wp.vec3, device=dv.device)
    idx = wp.empty(n, dtype=kint.vec8i, device=dv.device)
    w = wp.empty(n, dtype=kint.vec8f, device=dv.device)
    launch_split(kfit.row_weights_kernel, n, [data, p, nn], [idx, w], device=dv.device, threads=threads)
    return idx.numpy().reshape(n, 8).astype(np.int64), w.numpy().reshape(n, 8).astype(np.float64)


def _lobe(order: int) -> np.ndarray:
    return np.repeat(cosine_lobe_factors(order), 2 * np.arange(order + 1) + 1)


def _blended_sh(coefficients: np.ndarray, idx: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """``sum_c w_c coefficients[idx_c]`` ``[R, K, 3]`` float64, corner by corner in a fixed order."""
    out = np.zeros((idx.shape[0], *coefficients.shape[1:]), np.float64)
    for c in range(idx.shape[1]):
        out += weights[:, c, None, None] * coefficients[idx[:, c]]
    return out


def blend_rows(volume: ProbeVolume, samples: FitSamples, options: FitOptions, *, device: DeviceLike = "cpu",
               threads: int | None = None) -> FitRows:
    """The rows of ``samples`` (see the module docstring): normals, blend, transfer, target and unfitted value."""
    order = volume.order
    m = options.free_normals or cv.coeff_count(order)
    surf = np.nonzero(samples.on_surface)[0]
    free = np.nonzero(~samples.on_surface)[0]
    rng = np.random.default_rng(np.random.SeedSequence([options.seed, NORMAL_STREAM]))
    free_normals = _fibonacci_rotated(m, free.size, rng).reshape(-1, 3)
    sample = np.concatenate([surf, np.repeat(free, m)]).astype(np.int64)
    normals = np.concatenate([samples.normals[surf].astype(np.float64), free_normals])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    share = np.concatenate([np.ones(surf.size), np.full(free.size * m, 1.0 / m)])
    idx, w = _row_weights(volume, samples.points[sample], normals, device, threads)
    local = volume.grid.directions_to_local(normals)
    target_order = cv.sh_lm(samples.coefficients.shape[1] - 1)[0]
    target_transfer = np.asarray(eval_basis_f64(local, target_order), np.float64) * _lobe(target_order)
    target = np.einsum("rk,rkm->rm", target_transfer, samples.coefficients[sample].astype(np.float64))
    transfer = target_transfer[:, :cv.coeff_count(order)]
    unfitted = _blend_irradiance(volume.coefficients, idx, w, transfer)
    return FitRows(sample=sample, share=share, normals=normals, idx=idx, weights=w, transfer=transfer,
                   target=target, unfitted=unfitted, on_surface=samples.on_surface[sample])


def _blend_irradiance(coefficients: np.ndarray, idx: np.ndarray, weights: np.ndarray,
                      transfer: np.ndarray) -> np.ndarray:
    """``[R, 3]`` float64: the irradiance the query's blend of ``coefficients`` ``[P, K, 3]`` gives at rows of
    corners ``idx``, ``weights`` and transfer ``g_r``."""
    blended = _blended_sh(coefficients.astype(np.float64), idx, weights)
    return np.einsum("rk,rkm->rm", transfer, blended)


def take_rows(rows: FitRows, mask: np.ndarray) -> FitRows:
    """The rows where ``mask`` ``[R]`` holds (every field cut alike; ``sample`` keeps the samples' indices)."""
    return FitRows(**{f.name: getattr(rows, f.name)[mask] for f in dataclasses.fields(FitRows)})


def holdout_split(on_surface: np.ndarray, fraction: float, seed: int) -> np.ndarray:
    """``[S]`` bool: the held-out samples. Of each kind (surface, free) ``min(round(fraction x n), n - 1)`` of
    its ``n`` samples, drawn without replacement on the seed stream :data:`HOLDOUT_STREAM` of ``seed``, so a
    kind keeps a training sample and has held-out ones in proportion (deterministic; per sample, so a free
    sample's rows stay together)."""
    on_surface = np.asarray(on_surface, bool)
    held = np.zeros(on_surface.size, bool)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), HOLDOUT_STREAM]))
    for kind in (on_surface, ~on_surface):
        members = np.nonzero(kind)[0]
        count = min(int(round(fraction * members.size)), max(members.size - 1, 0))
        held[members[rng.permutation(members.size)[:count]]] = True
    return held


