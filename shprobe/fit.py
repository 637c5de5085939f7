"""Least-squares probe fitting: coefficients whose *blend* matches light traced at sample points.

A bake stores at each probe the light seen from the probe, but a query blends eight probes
with DDGI's weights at points where no probe sits, so even exact probes give a blend that
differs from the light at the query point (the "interpolation" share of the validation's error
attribution). :func:`fit` instead solves for the coefficients whose blend matches light traced at
sample points of the scene: a regularised linear least-squares problem (C. L. Lawson and R. J.
Hanson, "Solving Least Squares Problems", 1974; Tikhonov regularisation toward a prior), as in
least-squares fitted SH probes and light maps (P.-P. Sloan, "Stupid Spherical Harmonics (SH)
Tricks", GDC 2008, sec. "least squares"; H. Silvennoinen and J. Lehtinen, "Real-time Global
Illumination by Precomputed Local Reconstruction from Sparse Radiance Probes", SIGGRAPH Asia
2017), with DDGI's blend (Majercik et al., "Dynamic Diffuse Global Illumination with Ray-Traced
Irradiance Fields", JCGT 8(2), 2019) as the model.

Samples and rows
----------------
``S = samples_per_probe x (valid probes)`` points from :func:`shprobe.validate.sample_points`
(area-weighted on non-emissive surfaces, just off the surface, and ``free_fraction`` uniform in
free space; inside the scene's bounds and at most a cell outside the lattice), on seed streams of
their own. The bake's own Warp kernels (:class:`shprobe.bake._Baker`, ``rays_per_sample`` rays,
the volume's bounces) trace the radiance SH ``T_s`` at each, at ``target_order`` (8) so that the
target irradiance is close to the true cosine integral (order 2 truncates it by several percent).
Each sample gives rows ``r``, one normal ``n_r`` each:

* a surface sample one row, at its surface normal;
* a free sample ``m = free_normals`` rows (default ``(L+1)^2``) at a spherical Fibonacci set of
  normals turned by a random rotation per sample, each with share ``q_r = 1/m``. Irradiance at
  ``m >= K`` normals in general position fixes every irradiance-visible combination of the SH at
  the point, so all normals stay constrained; and each row is blended with the query's own
  weights for its normal (normal bias, back face), so a row is exactly what a query computes.

A row's target is ``t_r = g_r . T_s`` with ``g_r = A_l Y_lm(R^T n_r)``. The query's default blend
there (trilinear x validity x back face x visibility, default biases, no view direction;
:func:`shprobe.kernels.interpolate.corner_weights_local`) gives corner probes ``c`` with weights
``w_rc``. A corner is one of the row's unknowns only if its probe is valid and ``w_rc >=
min_corner_weight``: a sample constrains only the probes that see it, so the two sides of a wall
do not share a compromise; other corners keep their baked values.

Objective
---------
The unknowns are relative corrections ``z_c`` (``[K, 3]`` per valid probe): fitted coefficients
``x_c = b_c + s_c z_c``, ``b_c`` the baked ones, ``s_c`` the probe's mean irradiance over normals
(``A_0 Y_00 b_c0``, luminance, floored like ``d_r``). With ``u_r`` the baked blend's irradiance::

    minimise  sum_r q_r rho_r / d_r^2 |u_r + sum_c w_rc s_c g_r . z_c - t_r|^2     (data)
            + lambda sum_c |z_c|_B^2                                               (toward the bake)
            + mu sum_(c,c') |z_c - z_c'|_B^2                                       (smoothness)

* ``d_r = max(E_r, relative_floor x mean E)`` makes the data term the squared *relative* error,
  as the validation measures it. ``E_r`` is the previous solve's blend (the baked one first), not
  the noisy target: a target's noise in its own weight biases a fit dark (by about twice its
  relative variance).
* ``rho_r = 1 / (1 + (e_r / c)^2)``: Cauchy weights of the previous blend's relative error ``e_r``,
  ``c = robust_tuning x 1.4826 x median |e|`` (Holland and Welsch, "Robust regression using
  iteratively reweighted least-squares", 1977). A row the blend misses by far more than is typical
  (a shadow edge inside a cell, a sunlit box beside a shaded one) cannot be fixed by eight smooth
  probes; without the weights its squared error drags its neighbours' light toward it.
* ``|z|_B^2 = sum_k beta_k^2 |z_k|^2``, ``beta_k = A_l / sqrt(4 pi)``: the mean over normals of
  the squared irradiance of ``z``, so the regularisers are in the data's units (bands irradiance
  cannot see, ``A_l = 0``, take ``beta_0`` and keep their baked values).
* Smoothness pairs are lattice 6-neighbours that some row blends together (both kept), so it never
  couples probes across a wall the blend separates.
* ``lambda = prior_weight x m``, ``mu = smooth_weight x m``, ``m`` the data a typical probe
  receives: the median over probes with data of ``trace(data block) / sum_k beta_k^2``, i.e. in
  "samples at the probe". So ``prior_weight = 1`` lets the bake count as much as a typical probe's
  samples, whatever ``samples_per_probe``, the scene's brightness or its size.

``1 + reweight_rounds`` solves (iteratively reweighted least squares) update ``E_r`` and ``rho_r``.

Normal equations and solver
---------------------------
With ``A`` the scaled rows (entries ``sqrt(q_r rho_r) w_rc s_c g_r / d_r``), ``e = sqrt(q_r rho_r)
(t_r - u_r) / d_r``, ``B = diag(beta_k^2)`` and ``L`` the neighbour graph's Laplacian::

    (A^T A + lambda I (x) B + mu L (x) B) z = A^T e

for the three channels at once (one matrix), by conjugate gradients (Hestenes and Stiefel 1952)
preconditioned by the inverted ``K x K`` diagonal blocks (block Jacobi; Y. Saad, "Iterative Methods
for Sparse Linear Systems", 2nd ed., 2003, sec. 10.1), in float64, matrix-free, in the Warp kernels
of :mod:`shprobe.kernels.fit` on the CPU or CUDA. The forward product gathers each row's entries
and the adjoint each unknown's (a probe -> rows CSR list built once in numpy), and dot products sum
fixed blocks in order, so on the CPU a seed gives the same bits whatever the thread count. A solve
stops when every channel's residual is at most ``tolerance`` times its right-hand side.

Cost: by default the samples trace ``ray_fraction`` (0.6) of the bake's rays, so that with point
placement, blending and solves the fit takes no longer than the bake (Cornell box, 8^3 probes,
1024 rays, 16 bounces, 2 CPU threads, best of 3: bake 1.43 s, fit 0.94 s).

Result: a :class:`~shprobe.volume.ProbeVolume` of the same format with the fitted coefficients,
invalid probes re-filled from their fitted neighbours (:func:`shprobe.bake.dilate`), everything
else (visibility, states, ``standard_error``: the bake's) unchanged, and ``metadata["fit"]``: the
options, sample and row counts, iterations, and residuals before and after.
"""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
import warp as wp

from . import conventions as cv
from ._arrays import cpu_thread_count, launch_split, resolve_device
from .bake import (CPU_BVH_LEAF_SIZE, BakeSettings, _as_scene, _Baker, _default_brick_size, _fingerprint,
                   _has_geometry, dilate)
from .errors import FitError, InvalidArgumentError
from .kernels import fit as kfit
from .kernels import interpolate as kint
from .query import default_biases, upload
from .sh import cosine_lobe_factors, eval_basis_f64, fibonacci_sphere
from .validate import sample_points, volume_scene_mismatch
from .volume import ProbeVolume

__all__ = ["FitOptions", "FitProgress", "FitSamples", "FitRows", "FitProblem", "SolveInfo", "fit", "samples_per_probe",
           "trace_samples", "blend_rows", "assemble", "solve", "solve_rounds", "robust_weights", "data_residual",
           "fitted_rows", "fitted_volume", "load_kernels"]

#: Seed streams (mixed with ``FitOptions.seed``) of the sample points, the tracing and the free samples' normals.
POINT_STREAM = 0x66697431
TRACE_STREAM = 0x66697432
NORMAL_STREAM = 0x66697433
#: Highest SH order of the traced targets (the bake's own limit).
MAX_TARGET_ORDER = 8
#: Holland and Welsch's tuning constant of the Cauchy weight (95% efficiency for Gaussian residuals).
CAUCHY_TUNING = 2.385
#: Normal-consistent scale of the median absolute deviation (1 / Phi^-1(3/4)).
MAD_SCALE = 1.4826
#: ``Y_00 = 1 / sqrt(4 pi)``.
Y00 = 0.28209479177387814


def _check_int(name: str, value, lo: int, hi: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise FitError(name, f"must be an integer, got {value!r}")
    if value < lo or (hi is not None and value > hi):
        raise FitError(name, f"must lie in [{lo}, {hi if hi is not None else 'inf'}], got {value}")
    return int(value)


def _check_float(name: str, value, lo: float, hi: float, *, open_lo: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise FitError(name, f"must be a number, got {value!r}") from None
    if isinstance(value, bool) or not math.isfinite(v) or v < lo or v > hi or (open_lo and v == lo):
        bracket = "(" if open_lo else "["
        raise FitError(name, f"must lie in {bracket}{lo}, {hi}], got {value!r}")
    return v


#: Integer options: allowed range.
_INT_RANGES = {"samples_per_probe": (1, 1 << 16), "rays_per_sample": (2, 1 << 20), "free_normals": (1, 1024),
               "seed": (0, 2**32 - 1), "reweight_rounds": (0, 16), "max_iterations": (1, 1 << 20),
               "bounces": (0, 1024), "target_order": (0, MAX_TARGET_ORDER)}
#: Real options: allowed range and whether its lower end is excluded.
_FLOAT_RANGES = {"ray_fraction": (0.0, 1e3, True), "free_fraction": (0.0, 1.0, False), "prior_weight": (0.0, 1e6, True),
                 "smooth_weight": (0.0, 1e6, False), "relative_floor": (0.0, 1.0, True),
                 "min_corner_weight": (0.0, 0.5, False), "robust_tuning": (0.0, 1e3, True),
                 "tolerance": (0.0, 1.0, True)}
#: Options that may be None.
_OPTIONAL = {"samples_per_probe", "free_normals", "bounces", "robust_tuning"}


@dataclass(frozen=True)
class FitOptions:
    """Everything that decides a fit's result (runtime options such as the device are separate)."""

    samples_per_probe: int | None = None
    """Sample points per valid probe (their total is this times the valid probes); None: as many as
    trace ``ray_fraction`` of the bake's rays (the volume's mean ``sample_count``), at least 1."""
    ray_fraction: float = 0.6
    """Rays traced from the samples as a fraction of the bake's, when ``samples_per_probe`` is None
    (below 1 so that the fit, which also places points, blends and solves, takes no longer than the bake)."""
    rays_per_sample: int = 128
    """Rays traced from each sample point (by the bake's kernels, in 2 passes or more)."""
    free_fraction: float = 0.25
    """Share of the samples placed in free space (the rest on non-emissive surfaces), 0..1."""
    free_normals: int | None = None
    """Normals (rows) per free sample; None: ``(order + 1)**2``, enough to fix every irradiance-visible coefficient."""
    seed: int = 0
    """Seed of the sample points, their tracing and the free samples' normals (0 .. 2**32-1)."""
    prior_weight: float = 1.0
    """Pull toward the baked coefficients, in units of the data a typical (median) probe receives
    (dimensionless, > 0 so that probes no sample sees stay defined; 1: the bake counts as much as the
    samples of a typical probe)."""
    smooth_weight: float = 1.0
    """Pull of lattice neighbours toward the same relative correction, in the same units (>= 0)."""
    relative_floor: float = 0.05
    """Rows divide their error by ``max(E, relative_floor x mean E)`` (irradiance, luminance), as the
    validation's relative error does, so dark rows do not dominate."""
    min_corner_weight: float = 0.01
    """Blend weights (normalised, 0..1) below this leave their probe out of the row's unknowns."""
    reweight_rounds: int = 1
    """Re-solves after the first, each row's denominator and robust weight taken from the previous fit."""
    robust_tuning: float | None = CAUCHY_TUNING
    """Cauchy loss constant, in robust standard deviations (1.4826 x median absolute relative error) of
    the rows' errors; None: plain least squares."""
    max_iterations: int = 400
    """Most conjugate-gradient iterations per solve."""
    tolerance: float = 1e-5
    """Stop when every channel's residual norm is at most this fraction of its right-hand side's."""
    bounces: int | None = None
    """Diffuse bounces of the sample paths; None: the volume's bake setting."""
    target_order: int = 8
    """SH order of the traced targets (at least the volume's): their irradiance is nearer the true
    cosine integral than the volume's own order gives (at order 2 the clamped cosine's truncation
    is several percent)."""

    def __post_init__(self):
        for name, (lo, hi) in _INT_RANGES.items():
            value = getattr(self, name)
            if value is not None or name not in _OPTIONAL:
                object.__setattr__(self, name, _check_int(name, value, lo, hi))
        for name, (lo, hi, open_lo) in _FLOAT_RANGES.items():
            value = getattr(self, name)
            if value is not None or name not in _OPTIONAL:
                object.__setattr__(self, name, _check_float(name, value, lo, hi, open_lo=open_lo))

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "FitOptions":
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})


@dataclass(frozen=True)
class FitProgress:
    """What a progress callback receives: the stage and how far it is."""

    stage: str
    """"points", "load" (kernels; compiled on the first run only), "trace" (samples), "solve N"
    (conjugate-gradient iterations of the N-th solve)."""
    done: float
    total: float
    elapsed_s: float
    """Seconds since the fit started."""


# --------------------------------------------------------------------------- samples


@dataclass
class FitSamples:
    """Sample points and the SH traced there."""

    points: np.ndarray
    """``[S, 3]`` world positions, metres."""
    normals: np.ndarray
    """``[S, 3]`` unit normals (surface normal; random for free samples, unused)."""
    on_surface: np.ndarray
    """``[S]`` bool: a surface sample (else free space)."""
    coefficients: np.ndarray
    """``[S, K_t, 3]`` float32 traced radiance SH at the target order, the volume's frame."""
    standard_error: np.ndarray
    """``[S, K_t, 3]`` float32 standard error of each coefficient."""
    rays: int = 0
    """Rays traced from the samples in all."""
    kernel_load_s: float = 0.0


def _stream_seed(seed: int, stream: int) -> int:
    return int(np.random.SeedSequence([int(seed), int(stream)]).generate_state(1, np.uint32)[0])


def samples_per_probe(volume: ProbeVolume, options: FitOptions) -> int:
    """``options.samples_per_probe``, or the count that traces ``ray_fraction`` of the bake's rays (at least 1)."""
    if options.samples_per_probe is not None:
        return options.samples_per_probe
    valid = volume.valid
    bake_rays = float(np.mean(volume.sample_count[valid])) if valid.any() else 0.0
    if not bake_rays > 0.0:
        bake_rays = float(volume.settings.get("rays_per_probe") or options.rays_per_sample)
    return max(1, int(round(options.ray_fraction * bake_rays / options.rays_per_sample)))


def _target_order(volume: ProbeVolume, options: FitOptions) -> int:
    return max(int(volume.order), options.target_order)


def _sample_settings(volume: ProbeVolume, options: FitOptions):
    """The bake settings of the sample tracing: the volume's, with the fit's rays, seed and bounces."""
    base = BakeSettings.from_dict(volume.settings) if volume.settings else BakeSettings()
    rays = options.rays_per_sample
    passes = max(2, -(-rays // 64))
    changes = dict(rays_per_probe=rays, rays_per_pass=-(-rays // passes), order=_target_order(volume, options),
                   target_error=None,
                   seed=_stream_seed(options.seed, TRACE_STREAM))
    if options.bounces is not None:
        changes["bounces"] = options.bounces
    if "visibility_map_size" in {f.name for f in dataclasses.fields(BakeSettings)}:
        changes["visibility_map_size"] = 0  # the samples' distance maps are never used
    try:
        return dataclasses.replace(base, **changes)
    except InvalidArgumentError as exc:
        raise FitError(exc.argument, exc.problem) from None


def _sample_region(scene, volume: ProbeVolume, options: FitOptions) -> tuple[tuple, float]:
    """``((lo, hi), free_fraction)``: where samples go. The scene's bounds, cut to the lattice's box grown by a
    cell on every side (points farther out only see the border probes); a scene without geometry (a sky)
    has only free-space samples, in that box."""
    pos = volume.positions()
    margin = np.abs(volume.grid.rotation) @ volume.grid.spacing  # one cell along every local axis, in world
    lo, hi = pos.min(axis=0) - margin, pos.max(axis=0) + margin
    if not _has_geometry(scene):
        return (lo, hi), 1.0
    s_lo, s_hi = scene.bounds
    return (np.maximum(lo, s_lo), np.minimum(hi, s_hi)), options.free_fraction


def trace_samples(scene, volume: ProbeVolume, options: FitOptions, *, device="cpu", threads: int | None = None,
                  report: Callable[[str, float, float], None] | None = None) -> FitSamples:
    """Draw ``samples_per_probe x valid probes`` sample points and trace their SH with the bake's kernels."""
    report = report or (lambda stage, done, total: None)
    dev = resolve_device(device)
    count = samples_per_probe(volume, options) * int(np.count_nonzero(volume.valid))
    report("points", 0.0, 1.0)
    bounds, free_fraction = _sample_region(scene, volume, options)
    try:
        query = sample_points(scene, count, seed=_stream_seed(options.seed, POINT_STREAM),
                              free_fraction=free_fraction, bounds=bounds)
    except InvalidArgumentError as exc:
        raise FitError("samples", f"cannot place {count} sample points: {exc.argument}: {exc.problem}") from None
    settings = _sample_settings(volume, options)
    bvh = "lbvh" if dev.is_cuda else "sah"
    leaf = None if dev.is_cuda else CPU_BVH_LEAF_SIZE
    report("load", 0.0, 1.0)
    baker = _Baker(scene, volume.grid, settings, dev, threads, bvh, leaf)
    k = cv.coeff_count(settings.order)
    coeffs = np.zeros((count, k, 3), np.float32)
    stderr = np.zeros((count, k, 3), np.float32)
    brick = _default_brick_size(count, dev)
    try:
        for start in range(0, count, brick):
            stop = min(count, start + brick)
            out = baker.brick(start, stop, lambda f, a=start, b=stop: report("trace", a + f * (b - a), count),
                              points=query.points[start:stop])
            coeffs[start:stop] = out["coefficients"]
            stderr[start:stop] = out["standard_error"]
        report("trace", count, count)
    finally:
        baker.close()
    return FitSamples(points=query.points, normals=query.normals, on_surface=query.on_surface.astype(bool),
                      coefficients=coeffs, standard_error=stderr, rays=int(baker.rays_traced),
                      kernel_load_s=float(baker.kernel_load_s))


# --------------------------------------------------------------------------- rows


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
    nb, vb = default_biases(volume, None, None, visibility=True, has_view=False)
    data = dv.data(normal_bias=nb, view_bias=vb, validity=True, backface=True, visibility=True)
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


def blend_rows(volume: ProbeVolume, samples: FitSamples, options: FitOptions, *, device="cpu",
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
    blended = _blended_sh(volume.coefficients.astype(np.float64), idx, w)
    unfitted = np.einsum("rk,rkm->rm", transfer, blended)
    return FitRows(sample=sample, share=share, normals=normals, idx=idx, weights=w, transfer=transfer,
                   target=target, unfitted=unfitted, on_surface=samples.on_surface[sample])


# --------------------------------------------------------------------------- the linear problem


@dataclass
class FitProblem:
    """The scaled least-squares problem ``min |A z - e|^2 + regularisers`` in CSR form (see the module docstring).

    ``U`` unknown probes, ``K`` coefficients, ``R`` rows with at least one unknown, ``E`` entries.
    """

    order: int
    unknown_probe: np.ndarray
    """``[U]`` the probe (volume index) of each unknown."""
    probe_scale: np.ndarray
    """``[U]`` ``s_c``: fitted coefficients are ``b_c + s_c z_c``."""
    row_of: np.ndarray
    """``[R]`` the :class:`FitRows` row of each problem row."""
    row_scale: np.ndarray
    """``[R]`` ``sqrt(q_r) / d_r``: a row's irradiance error times this is its scaled residual."""
    row_start: np.ndarray
    """``[R + 1]`` int32 CSR offsets of the rows' entries."""
    entry_unknown: np.ndarray
    """``[E]`` int32 unknown of each entry."""
    entry_weight: np.ndarray
    """``[E]`` float64 ``sqrt(q_r) w_rc s_c / d_r``."""
    transfer: np.ndarray
    """``[R, K]`` float64 ``g_r``."""
    rhs: np.ndarray
    """``[R, 3]`` float64 ``e_r = sqrt(q_r) (t_r - u_r) / d_r``."""
    prior: np.ndarray
    """``[K]`` ``lambda beta_k^2``."""
    smooth: np.ndarray
    """``[K]`` ``mu beta_k^2``."""
    neighbour_start: np.ndarray
    """``[U + 1]`` int32 CSR offsets of each unknown's smoothness neighbours."""
    neighbour: np.ndarray
    """``[N]`` int32 neighbouring unknowns (each pair listed from both sides)."""
    neighbour_weight: np.ndarray
    """``[N]`` float64 pair weights (1)."""
    typical_mass: float
    """``m``: the median of :meth:`data_mass` over the unknowns that have data."""

    @property
    def unknown_count(self) -> int:
        return int(self.unknown_probe.size)

    @property
    def coeff_count(self) -> int:
        return cv.coeff_count(self.order)

    @property
    def row_count(self) -> int:
        return int(self.row_start.size - 1)

    def entry_rows(self) -> np.ndarray:
        """``[E]`` the row of each entry."""
        return np.repeat(np.arange(self.row_count, dtype=np.int64), np.diff(self.row_start))

    def transposed(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The unknown -> rows CSR list ``(unknown_start [U+1], tentry_row [E], tentry_weight [E])``,
        each unknown's entries in row order."""
        order = np.argsort(self.entry_unknown, kind="stable")
        start = np.zeros(self.unknown_count + 1, np.int64)
        np.cumsum(np.bincount(self.entry_unknown, minlength=self.unknown_count), out=start[1:])
        return start.astype(np.int32), self.entry_rows()[order].astype(np.int32), self.entry_weight[order]

    def degree(self) -> np.ndarray:
        """``[U]`` each unknown's summed smoothness pair weights."""
        return np.bincount(np.repeat(np.arange(self.unknown_count), np.diff(self.neighbour_start)),
                           weights=self.neighbour_weight, minlength=self.unknown_count)

    def regulariser_diagonal(self) -> np.ndarray:
        """``[U, K]`` the regularisers' part of the normal matrix's diagonal."""
        return self.prior[None, :] + self.degree()[:, None] * self.smooth[None, :]

    def data_mass(self) -> np.ndarray:
        """``[U]`` the trace of each unknown's data block over ``sum_k beta_k^2``: how many samples at
        the probe its data is worth."""
        contrib = self.entry_weight**2 * np.einsum("ek,ek->e", *(2 * [self.transfer[self.entry_rows()]]))
        return np.bincount(self.entry_unknown, weights=contrib, minlength=self.unknown_count) / np.sum(
            _band_weights(self.order))


def _band_weights(order: int) -> np.ndarray:
    """``beta_k^2 = A_l^2 / (4 pi)`` per coefficient, ``beta_0^2`` for bands irradiance cannot see."""
    lobe = _lobe(order)
    beta2 = lobe**2 / (4.0 * math.pi)
    return np.where(lobe != 0.0, beta2, beta2[0])


def _floor_value(values: np.ndarray, share: np.ndarray, relative_floor: float) -> float:
    """``relative_floor`` x the share-weighted mean of the values' positive part (a tiny positive floor if none)."""
    mean = float(np.sum(share * np.maximum(values, 0.0)) / max(float(np.sum(share)), 1e-300))
    return relative_floor * mean if mean > 0.0 else 1e-30


def _floor(values: np.ndarray, share: np.ndarray, relative_floor: float) -> np.ndarray:
    """``max(values, _floor_value(...))``."""
    return np.maximum(values, _floor_value(values, share, relative_floor))


def _neighbour_pairs(rows: FitRows, kept: np.ndarray, unknown_of: np.ndarray) -> np.ndarray:
    """``[N, 2]`` unknown pairs that are lattice 6-neighbours blended together (both kept) by some row."""
    pairs = []
    for c in range(8):
        for bit in (1, 2, 4):
            if c & bit:
                continue
            both = kept[:, c] & kept[:, c | bit]
            a, b = rows.idx[both, c], rows.idx[both, c | bit]
            distinct = a != b  # clamped border cells repeat a probe
            pairs.append(np.stack([unknown_of[a[distinct]], unknown_of[b[distinct]]], axis=1))
    p = np.sort(np.concatenate(pairs), axis=1)
    keys = np.unique(p[:, 0] * (unknown_of.max() + 1) + p[:, 1])
    return np.stack(np.divmod(keys, unknown_of.max() + 1), axis=1)


def _scales(volume: ProbeVolume, rows: FitRows, options: FitOptions, denominators: np.ndarray,
            unknown_probe: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(d_r [R], s_c [U])``: the rows' denominators and the probes' scales, both floored at
    ``relative_floor`` x the rows' share-weighted mean irradiance."""
    floor = _floor_value(denominators, rows.share, options.relative_floor)
    mean_irradiance = cv.luminance(volume.coefficients[unknown_probe, 0].astype(np.float64)) * _lobe(0)[0] * Y00
    return np.maximum(denominators, floor), np.maximum(mean_irradiance, floor)


def _entries(rows: FitRows, kept: np.ndarray, row_scale: np.ndarray, probe_scale: np.ndarray,
             unknown_of: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The rows' CSR list over the rows with an unknown: ``(row_of [R'], row_start [R'+1], entry_unknown [E],
    entry_weight [E])``, entries in corner order within each row."""
    row_of = np.nonzero(kept.any(axis=1))[0]
    kr = kept[row_of]
    entry_unknown = unknown_of[rows.idx[row_of][kr]]
    entry_weight = (row_scale[row_of, None] * rows.weights[row_of])[kr] * probe_scale[entry_unknown]
    row_start = np.zeros(row_of.size + 1, np.int64)
    np.cumsum(kr.sum(axis=1), out=row_start[1:])
    return row_of, row_start.astype(np.int32), entry_unknown.astype(np.int32), entry_weight


def _neighbour_csr(pairs: np.ndarray, unknown_count: int) -> tuple[np.ndarray, np.ndarray]:
    """``(neighbour_start [U+1], neighbour [N])`` of unordered ``pairs`` ``[N/2, 2]``, each listed from both ends."""
    both = np.concatenate([pairs, pairs[:, ::-1]])
    both = both[np.lexsort((both[:, 1], both[:, 0]))]
    start = np.zeros(unknown_count + 1, np.int64)
    np.cumsum(np.bincount(both[:, 0], minlength=unknown_count), out=start[1:])
    return start.astype(np.int32), both[:, 1].astype(np.int32)


def assemble(volume: ProbeVolume, rows: FitRows, options: FitOptions, denominators: np.ndarray | None = None,
             robust: np.ndarray | None = None) -> FitProblem:
    """The scaled problem of ``rows`` (module docstring). ``denominators`` ``[R]``: the irradiance ``E_r``
    the rows' errors are relative to (default: the baked blend's luminance); ``robust`` ``[R]``: the rows'
    robust weights ``rho_r`` (default 1)."""
    unknown_probe = np.nonzero(volume.valid)[0]
    if unknown_probe.size == 0:
        raise FitError("volume", "has no valid probe to fit")
    unknown_of = np.full(volume.probe_count, -1, np.int64)
    unknown_of[unknown_probe] = np.arange(unknown_probe.size)
    source = cv.luminance(rows.unfitted) if denominators is None else np.asarray(denominators, np.float64)
    d_row, probe_scale = _scales(volume, rows, options, source, unknown_probe)
    weight = rows.share if robust is None else rows.share * np.asarray(robust, np.float64)
    row_scale = np.sqrt(weight) / d_row
    kept = volume.valid[rows.idx] & (rows.weights >= options.min_corner_weight)
    row_of, row_start, entry_unknown, entry_weight = _entries(rows, kept, row_scale, probe_scale, unknown_of)
    if row_of.size == 0:
        raise FitError("samples", "no sample constrains a valid probe (every blend weight is below "
                                  "min_corner_weight or on invalid probes)")
    neighbour_start, neighbour = _neighbour_csr(_neighbour_pairs(rows, kept, unknown_of), unknown_probe.size)
    k = cv.coeff_count(volume.order)
    problem = FitProblem(
        order=volume.order, unknown_probe=unknown_probe, probe_scale=probe_scale, row_of=row_of,
        row_scale=row_scale[row_of], row_start=row_start, entry_unknown=entry_unknown, entry_weight=entry_weight,
        transfer=rows.transfer[row_of], rhs=row_scale[row_of, None] * (rows.target - rows.unfitted)[row_of],
        prior=np.zeros(k), smooth=np.zeros(k), neighbour_start=neighbour_start, neighbour=neighbour,
        neighbour_weight=np.ones(neighbour.size), typical_mass=0.0)
    mass = problem.data_mass()
    problem.typical_mass = float(np.median(mass[mass > 0.0])) if np.any(mass > 0.0) else 1.0
    beta2 = _band_weights(volume.order)
    problem.prior = options.prior_weight * problem.typical_mass * beta2
    problem.smooth = options.smooth_weight * problem.typical_mass * beta2
    return problem


# --------------------------------------------------------------------------- the solver


class _DeviceProblem:
    """A :class:`FitProblem` on a Warp device with the operators of :mod:`shprobe.kernels.fit`."""

    def __init__(self, problem: FitProblem, device, threads: int | None):
        self.p = problem
        self.device = device
        self.threads = threads
        self.n = problem.unknown_count * problem.coeff_count
        dev = device
        order = problem.order
        vec_t = kfit.transfer_vector_type(order)

        def arr(a, dtype):
            return wp.array(np.ascontiguousarray(a), dtype=dtype, device=dev)

        self.row_start = arr(problem.row_start, wp.int32)
        self.entry_unknown = arr(problem.entry_unknown, wp.int32)
        self.entry_weight = arr(problem.entry_weight, wp.float64)
        self.transfer = arr(problem.transfer, vec_t)
        start, trow, tweight = problem.transposed()
        self.unknown_start = arr(start, wp.int32)
        self.tentry_row = arr(trow, wp.int32)
        self.tentry_weight = arr(tweight, wp.float64)
        self.prior = arr(problem.prior, wp.float64)
        self.smooth = arr(problem.smooth, wp.float64)
        self.neighbour_start = arr(problem.neighbour_start, wp.int32)
        self.neighbour = arr(problem.neighbour if problem.neighbour.size else np.zeros(1, np.int32), wp.int32)
        self.neighbour_weight = arr(problem.neighbour_weight if problem.neighbour.size else np.zeros(1), wp.float64)
        self.block_jacobi_k = kfit.block_jacobi_kernel(order)
        self.blocks = self._inverse_blocks()
        self.forward_k = kfit.forward_kernel(order)
        self.adjoint_k = kfit.adjoint_kernel(order)
        self.regularise_k = kfit.regularise_kernel(order)
        self.rows_tmp = wp.zeros(problem.row_count, dtype=wp.vec3d, device=dev)
        self.aty_tmp = wp.zeros(self.n, dtype=wp.vec3d, device=dev)
        self.partials = wp.zeros(max(1, -(-self.n // kfit.DOT_BLOCK)), dtype=wp.vec3d, device=dev)

    def _inverse_blocks(self) -> wp.array:
        """The inverted diagonal blocks ``[U*K*K]`` of the block-Jacobi preconditioner (built by a
        Warp gather, inverted in numpy)."""
        p, k = self.p, self.p.coeff_count
        blocks = wp.zeros(p.unknown_count * k * k, dtype=wp.float64, device=self.device)
        reg = wp.array(np.ascontiguousarray(p.regulariser_diagonal().reshape(-1)), dtype=wp.float64, device=self.device)
        self._launch(kfit.normal_blocks_kernel(p.order), p.unknown_count,
                     [self.unknown_start, self.tentry_row, self.tentry_weight, self.transfer, reg], [blocks])
        inverse = np.linalg.inv(blocks.numpy().reshape(p.unknown_count, k, k))
        return wp.array(np.ascontiguousarray(inverse.reshape(-1)), dtype=wp.float64, device=self.device)

    def zeros(self, count: int | None = None) -> wp.array:
        return wp.zeros(self.n if count is None else count, dtype=wp.vec3d, device=self.device)

    def _launch(self, kernel, dim: int, inputs: list, outputs: list) -> None:
        launch_split(kernel, dim, inputs, outputs, device=self.device, threads=self.threads, min_chunk=256)

    def forward(self, z: wp.array, out: wp.array) -> None:
        """``out [R] = A z``."""
        self._launch(self.forward_k, self.p.row_count,
                     [self.row_start, self.entry_unknown, self.entry_weight, self.transfer, z], [out])

    def adjoint(self, y: wp.array, out: wp.array) -> None:
        """``out [U*K] = A^T y``."""
        self._launch(self.adjoint_k, self.p.unknown_count,
                     [self.unknown_start, self.tentry_row, self.tentry_weight, self.transfer, y], [out])

    def normal(self, z: wp.array, out: wp.array) -> None:
        """``out = (A^T A + regularisers) z``."""
        self.forward(z, self.rows_tmp)
        self.adjoint(self.rows_tmp, self.aty_tmp)
        self._launch(self.regularise_k, self.p.unknown_count,
                     [z, self.aty_tmp, self.prior, self.smooth, self.neighbour_start, self.neighbour,
                      self.neighbour_weight], [out])

    def dot(self, a: wp.array, b: wp.array) -> np.ndarray:
        """Per-channel ``<a, b>`` ``[3]`` float64, summed in fixed blocks (deterministic)."""
        count = a.shape[0]
        blocks = max(1, -(-count // kfit.DOT_BLOCK))
        partials = self.partials if blocks == self.partials.shape[0] else wp.zeros(blocks, dtype=wp.vec3d,
                                                                                   device=self.device)
        self._launch(kfit.dot_partials_kernel, blocks, [a, b, count], [partials])
        return partials.numpy().reshape(blocks, 3).sum(axis=0)

    def axpy(self, x: wp.array, y: wp.array, scale: np.ndarray, out: wp.array) -> None:
        """``out = x + scale * y`` per channel."""
        self._launch(kfit.axpy_kernel, x.shape[0], [x, y, wp.vec3d(*(float(s) for s in scale))], [out])

    def precondition(self, r: wp.array, out: wp.array) -> None:
        """``out = M^-1 r``, ``M`` the block diagonal of the normal matrix (block Jacobi)."""
        self._launch(self.block_jacobi_k, self.p.unknown_count, [r, self.blocks], [out])


@dataclass
class SolveInfo:
    iterations: int
    converged: bool
    residual: list
    """Per channel: the final normal-equation residual norm over the right-hand side's."""


def solve(problem: FitProblem, *, device="cpu", threads: int | None = None,
          max_iterations: int = 400, tolerance: float = 1e-6,
          report: Callable[[int], None] | None = None) -> tuple[np.ndarray, SolveInfo]:
    """Solve the normal equations of ``problem`` by Jacobi-preconditioned conjugate gradients in Warp.

    Returns ``z`` ``[U, K, 3]`` float64 and a :class:`SolveInfo`. The three channels run as three
    independent CG recurrences on the same matrix (per-channel step sizes).
    """
    dev = resolve_device(device)
    dp = _DeviceProblem(problem, dev, threads)
    b = dp.zeros()
    rhs = wp.array(np.ascontiguousarray(problem.rhs), dtype=wp.vec3d, device=dev)
    dp.adjoint(rhs, b)
    x, r, z, p, q = dp.zeros(), wp.clone(b), dp.zeros(), dp.zeros(), dp.zeros()
    b_norm = np.sqrt(dp.dot(b, b))
    dp.precondition(r, z)
    wp.copy(p, z)
    rz = dp.dot(r, z)
    iterations = 0
    rel = np.zeros(3)
    for iterations in range(max_iterations + 1):
        r_norm = np.sqrt(dp.dot(r, r))
        rel = np.where(b_norm > 0.0, r_norm / np.where(b_norm > 0.0, b_norm, 1.0), 0.0)
        if np.all(rel <= tolerance) or iterations == max_iterations:
            break
        dp.normal(p, q)
        pq = dp.dot(p, q)
        alpha = np.where(pq > 0.0, rz / np.where(pq > 0.0, pq, 1.0), 0.0)
        dp.axpy(x, p, alpha, x)
        dp.axpy(r, q, -alpha, r)
        dp.precondition(r, z)
        rz_new = dp.dot(r, z)
        beta = np.where(rz > 0.0, rz_new / np.where(rz > 0.0, rz, 1.0), 0.0)
        dp.axpy(z, p, beta, p)
        rz = rz_new
        if report is not None:
            report(iterations + 1)
    solution = x.numpy().reshape(problem.unknown_count, problem.coeff_count, 3)
    return solution, SolveInfo(iterations=int(iterations), converged=bool(np.all(rel <= tolerance)),
                               residual=[float(v) for v in rel])


def data_residual(problem: FitProblem, z: np.ndarray) -> np.ndarray:
    """``A z - e`` ``[R, 3]`` in float64 numpy (the scaled data residual)."""
    rows = problem.entry_rows()
    contrib = problem.entry_weight[:, None] * np.einsum("ek,ekm->em", problem.transfer[rows], z[problem.entry_unknown])
    out = np.zeros((problem.row_count, 3))
    np.add.at(out, rows, contrib)
    return out - problem.rhs


def fitted_rows(problem: FitProblem, rows: FitRows, z: np.ndarray) -> np.ndarray:
    """The fitted blend's irradiance ``[R_all, 3]`` at every row of ``rows`` (``u_r + (A z)_r / row_scale_r``;
    rows without unknowns keep the unfitted value)."""
    out = rows.unfitted.copy()
    out[problem.row_of] += (data_residual(problem, z) + problem.rhs) / problem.row_scale[:, None]
    return out


def fitted_volume(volume: ProbeVolume, problem: FitProblem, z: np.ndarray, metadata: dict) -> ProbeVolume:
    """``volume`` with coefficients ``b_c + s_c z_c`` at the unknowns and invalid probes re-dilated."""
    coeffs = volume.coefficients.astype(np.float64)
    coeffs[problem.unknown_probe] += problem.probe_scale[:, None, None] * z
    coeffs = coeffs.astype(np.float32)
    valid = volume.valid
    if not valid.all():
        dilate(volume.grid, valid, {"coefficients": coeffs})
    meta = dict(volume.metadata)
    meta["fit"] = metadata
    return dataclasses.replace(volume, coefficients=coeffs, metadata=meta)


# --------------------------------------------------------------------------- fit


def _check_inputs(scene, volume) -> tuple[Any, ProbeVolume]:
    if isinstance(volume, str) or hasattr(volume, "__fspath__"):
        volume = ProbeVolume.load(volume)
    if not isinstance(volume, ProbeVolume):
        raise FitError("volume", f"must be a ProbeVolume or a path, got {type(volume).__name__}")
    if isinstance(scene, str):
        from .scenes import resolve

        scene = resolve(scene)
    try:
        scene = _as_scene(scene)
    except InvalidArgumentError as exc:
        raise FitError("scene", exc.problem) from None
    if not volume.scene_fingerprint:
        warnings.warn("the volume records no scene fingerprint; it is assumed to belong to this scene", stacklevel=3)
    mismatch = volume_scene_mismatch(volume, scene, _fingerprint(scene))
    if mismatch is not None:
        raise FitError("volume", mismatch)
    for name in ("coefficients", "standard_error", "offsets", "visibility", "visibility_map"):
        a = getattr(volume, name, None)
        if a is None:
            continue
        bad = int(np.count_nonzero(~np.isfinite(a)))
        if bad:
            raise FitError("volume", f"holds {bad} NaN or infinite value(s) in {name!r}")
    if not np.any(volume.valid):
        raise FitError("volume", "has no valid probe to fit (every probe is invalid)")
    return scene, volume


def fit(scene, volume, *, options: FitOptions | None = None, device: Any = "cpu", threads: int | None = None,
        progress: Callable[[FitProgress], None] | None = None) -> ProbeVolume:
    """Fit ``volume``'s coefficients so its blend matches light traced at sample points of ``scene``.

    ``scene``: a :class:`~shprobe.scene.Scene` (or a built-in name / scene file); ``volume``: a
    :class:`~shprobe.volume.ProbeVolume` (or its path) baked for it. ``options``: a
    :class:`FitOptions`. ``device``: the Warp device ("cpu", "cuda"); ``threads``: CPU threads
    (default every core); ``progress``: called with a :class:`FitProgress` per stage and
    step. Returns a new :class:`~shprobe.volume.ProbeVolume` (the method in the module
    docstring); raises :class:`~shprobe.errors.FitError` for a volume of another scene,
    without valid probes or with non-finite values, and when no sample constrains a probe.
    """
    t0 = time.perf_counter()
    options = FitOptions() if options is None else options
    if not isinstance(options, FitOptions):
        raise FitError("options", f"must be a FitOptions, got {type(options).__name__}")
    dev = resolve_device(device)
    if threads is not None:
        cpu_thread_count(threads)
    scene, volume = _check_inputs(scene, volume)

    def report(stage: str, done: float, total: float) -> None:
        if progress is not None:
            progress(FitProgress(stage, float(done), float(total), time.perf_counter() - t0))

    samples = trace_samples(scene, volume, options, device=dev, threads=threads, report=report)
    t_trace = time.perf_counter() - t0
    report("load", 0.0, 1.0)
    samples.kernel_load_s += load_kernels(volume.order, dev)
    rows = blend_rows(volume, samples, options, device=dev, threads=threads)
    problem, z, fitted, rounds = solve_rounds(volume, rows, options, device=dev, threads=threads, report=report)
    errors = {"before": _row_error_stats(rows, rows.unfitted, options),
              "after": _row_error_stats(rows, fitted, options)}
    meta = _metadata(options, samples, rows, problem, rounds, errors, t_trace, time.perf_counter() - t0)
    return fitted_volume(volume, problem, z, meta)


def load_kernels(order: int, device) -> float:
    """Load (on a cold Warp cache: compile) the fit's kernels for ``order``; returns the seconds it took."""
    t0 = time.perf_counter()
    kernels = [kfit.row_weights_kernel, kfit.dot_partials_kernel, kfit.axpy_kernel, kfit.forward_kernel(order),
               kfit.adjoint_kernel(order), kfit.regularise_kernel(order), kfit.block_jacobi_kernel(order),
               kfit.normal_blocks_kernel(order)]
    for module in {id(k.module): k.module for k in kernels}.values():
        wp.load_module(module, device=device)
    return time.perf_counter() - t0


def _relative_errors(rows: FitRows, values: np.ndarray, options: FitOptions, denominators=None) -> np.ndarray:
    """``[R]`` signed relative irradiance error (luminance) of ``values`` ``[R, 3]`` against the rows'
    targets, over ``max(E, relative_floor x mean E)`` with ``E`` the ``denominators`` (default: targets)."""
    source = cv.luminance(rows.target) if denominators is None else denominators
    return cv.luminance(values - rows.target) / _floor(source, rows.share, options.relative_floor)


def _row_error_stats(rows: FitRows, values: np.ndarray, options: FitOptions) -> dict:
    """Share-weighted statistics of the relative error at the fit's own (noisy) samples."""
    e = np.abs(_relative_errors(rows, values, options))
    out = {}
    for name, mask in (("all", np.ones(e.size, bool)), ("surface", rows.on_surface), ("free", ~rows.on_surface)):
        if not mask.any():
            continue
        w = rows.share[mask]
        order = np.argsort(e[mask], kind="stable")
        cdf = np.cumsum(w[order]) / np.sum(w)
        pick = lambda q: float(e[mask][order][min(np.searchsorted(cdf, q), order.size - 1)])  # noqa: E731
        out[name] = {"rms": float(np.sqrt(np.sum(w * e[mask] ** 2) / np.sum(w))), "median": pick(0.5),
                     "p95": pick(0.95)}
    return out


def robust_weights(errors: np.ndarray, share: np.ndarray, tuning: float) -> tuple[np.ndarray, float]:
    """Cauchy IRLS weights ``1 / (1 + (e / c)^2)`` ``[R]`` of relative errors ``e``, ``c = tuning x 1.4826 x
    median |e|`` (share-weighted median): rows the blend misses by far more than is typical are outliers
    it cannot fix (a shadow edge inside a cell), and are kept from dragging their neighbours. Returns the
    weights and ``c``."""
    a = np.abs(errors)
    order = np.argsort(a, kind="stable")
    cdf = np.cumsum(share[order]) / max(float(np.sum(share)), 1e-300)
    median = float(a[order][min(np.searchsorted(cdf, 0.5), a.size - 1)]) if a.size else 0.0
    c = tuning * MAD_SCALE * median
    if not c > 0.0:
        return np.ones_like(a), 0.0
    return 1.0 / (1.0 + (a / c) ** 2), c


def solve_rounds(volume: ProbeVolume, rows: FitRows, options: FitOptions, *, device="cpu", threads: int | None = None,
                 report: Callable[[str, float, float], None] | None = None):
    """The fit's solves: ``1 + reweight_rounds`` of them, each row's denominator and robust weight taken
    from the previous blend (the unfitted one first). Returns ``(problem, z, fitted rows [R, 3], rounds)``."""
    fitted = rows.unfitted
    rounds = []
    problem = z = None
    for round_index in range(options.reweight_rounds + 1):
        denominators = cv.luminance(fitted)
        robust, scale = None, 0.0
        if options.robust_tuning is not None:
            robust, scale = robust_weights(_relative_errors(rows, fitted, options, denominators), rows.share,
                                           options.robust_tuning)
        problem = assemble(volume, rows, options, denominators, robust)
        z, info = solve(problem, device=device, threads=threads, max_iterations=options.max_iterations,
                        tolerance=options.tolerance,
                        report=None if report is None else
                        (lambda it, r=round_index: report(f"solve {r + 1}", it, options.max_iterations)))
        rounds.append({"iterations": info.iterations, "converged": info.converged,
                       "normal_residual": info.residual, "robust_scale": scale,
                       "data_norm_before": float(np.linalg.norm(problem.rhs)),
                       "data_norm_after": float(np.linalg.norm(data_residual(problem, z))),
                       "typical_mass": problem.typical_mass})
        fitted = fitted_rows(problem, rows, z)
    return problem, z, fitted, rounds


def _metadata(options: FitOptions, samples: FitSamples, rows: FitRows, problem: FitProblem, rounds: list,
              errors: dict, trace_s: float, total_s: float) -> dict:
    surface = int(np.count_nonzero(samples.on_surface))
    return {
        "options": options.to_dict(),
        "samples": {"total": int(samples.points.shape[0]), "surface": surface,
                    "free": int(samples.points.shape[0]) - surface, "rays_traced": samples.rays,
                    "target_order": int(cv.sh_lm(samples.coefficients.shape[1] - 1)[0])},
        "rows": {"total": int(rows.sample.size), "constrained": problem.row_count,
                 "entries": int(problem.entry_unknown.size)},
        "unknown_probes": problem.unknown_count,
        "smoothness_pairs": int(problem.neighbour.size // 2),
        "rounds": rounds,
        "iterations": int(sum(r["iterations"] for r in rounds)),
        "residual_norm_before": rounds[-1]["data_norm_before"],
        "residual_norm_after": rounds[-1]["data_norm_after"],
        "sample_error": errors,
        "notes": "residual_norm_*: the last solve's weighted data residual |A z - e| (before: z = 0); sample_error: "
                 "relative irradiance error of the unfitted and fitted blend at the fit's own samples (noisy "
                 "targets, luminance, share-weighted)",
        "trace_seconds": trace_s,
        "kernel_load_seconds": samples.kernel_load_s,
        "fit_seconds": total_s,
    }
