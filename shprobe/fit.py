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
``S = samples_per_probe x (valid probes)`` points from :func:`shprobe.validation.points.query_points`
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

Held-out validation
-------------------
Five samples a probe (a 1024-ray bake's default) at 128 rays each are noisy targets (median relative
noise about 6% in the Cornell box, 10 to 15% in the atrium) and fewer than two rows per unknown, so
a fit can follow the noise, or trade one kind of point for another (on a coarse grid, free space for
surfaces), and end worse than the bake out of sample. With ``holdout_fraction`` ``f`` > 0 (default
0.2) the fit checks itself on samples it did not fit:

1. *Split* (:func:`holdout_split`): of each kind's ``n`` samples (surface, free), ``min(round(f n),
   n - 1)`` are held out, drawn on a seed stream of their own; whole samples, so a free sample's rows
   stay together.
2. *Ladder*: the solves above (every IRLS round) run on the training rows alone, for ``prior_weight``
   times 1, 8 and 64 (:data:`PRIOR_LADDER`: a 64-fold range in three solves, which the time budget
   affords; ``m`` is the training rows' typical mass, so a step means the same whatever the split),
   weakest first, each solve warm-started from the previous one. At 64 the fit changes the
   coefficients a third (Cornell box) to a sixth (atrium) as much as at 1; stronger pulls keep the
   direction of those changes while shrinking them, so they add a solve but rarely a safe fit (at 256
   the validation found some statistic worse for 28 of 36 built-in scene and seed pairs).
3. *Measure*: each fitted volume, exactly as it would be returned (float32, invalid probes dilated),
   is blended at the held-out rows with all eight corners, as a query does, and its relative errors
   ``|e_r| = |lum(v_r - t_r)| / max(lum t_r, relative_floor x mean lum t)`` taken against the
   held-out targets: the validation's measure, the traced targets standing for the reference. The
   baked volume is measured on the same rows with the same denominators. Statistics
   (:data:`HOLDOUT_QUANTILES`): the share-weighted median and 95th percentile of ``|e|`` over all,
   surface and free rows, six numbers.
4. *Rule*: the comparison is repeated on :data:`BOOTSTRAP_REPLICATES` (200) resamples of the held-out
   samples (B. Efron, "Bootstrap methods: another look at the jackknife", 1979; Poisson(1) counts per
   sample, the same resample for both volumes, so each comparison is paired). A strength **passes**
   when (a) in at least half of the resamples (:data:`HOLDOUT_CONFIDENCE`) none of the six statistics
   of the fitted volume exceeds the baked volume's, and (b) none of the six is larger on the training
   samples either. The fit returns the weakest passing strength. If none passes the fit is
   **declined**: the baked coefficients are returned unchanged, ``metadata["fit"]["declined"]`` is
   true with the reason, and a :class:`FitWarning` is issued.
   Why (a): comparing the point values alone would pass a statistic the fit leaves unchanged half
   the time by luck, and with six statistics and three strengths some degradation would pass often;
   asking that "nothing worse" be the likelier outcome under resampling passes a strength only when
   the held-out evidence favours it on every statistic at once. Why (b): the training samples are
   four times as many, the baked volume never saw them (its error there is unbiased) and the fitted
   one was fitted to them (its error there is optimistic), so a statistic worse even there is one
   the fit trades away (free space for surfaces, say), whatever the held-out noise. Both err toward
   declining: a statistic the fit does not truly change holds the pass near even odds.
5. *Returned*: the training-only solution of the chosen strength, not a refit on every sample: its
   held-out errors are the recorded ones, so "no worse on the held-out samples" is a statement about
   the returned coefficients themselves (a refit would be another, unchecked solution, and one more
   solve). The held-out fifth of the samples is the price.

With ``holdout_fraction = 0`` the fit is one solve at ``prior_weight`` on every sample (the method
before the hold-out).

Measured at :func:`shprobe.validate.validate`'s defaults (its 4000 points and Embree reference, six
built-in scenes, fit seeds 0 to 5): without the hold-out 30 of the 36 fits were worse than the bake on
at least one of the six statistics (all, surface, free; median, p95); with it 33 are declined, and of
the 3 kept 2 are better on all six (Cornell box: surface median 4.29% -> 3.05% and 3.30%) and 1 worse
on the three medians by at most 0.45 points (two rooms). The held-out fifth of five samples a probe
rarely shows a fit safe on every statistic; with eight times the samples (``ray_fraction=4.8``, seeds
0 to 2) the Cornell box and two rooms keep the weakest strength, better on all six statistics
(Cornell surface median 4.29% -> 2.75%), box field, courtyard and furnace decline, and the atrium
keeps 64 once (free p95 2844% -> 2847%, the rest better).

Cost: by default the samples trace ``ray_fraction`` (0.6) of the bake's rays; tracing dominates,
and the ladder's solves (up to six, small launches on one thread each) and held-out measures take
about a fifth of a second. Cornell box, 8^3 probes, 1024 rays, 16 bounces, 2 CPU threads, declined
(all three strengths solved), medians: in one process bake 0.74 s, fit 0.67 s (0.63 s before the
hold-out); as separate ``shprobe bake`` and ``shprobe fit`` runs, whose fit also starts its tracer
and kernels, 0.82 s and 0.87 s (0.86 s before).

Result: a :class:`~shprobe.volume.ProbeVolume` of the same format with the fitted coefficients,
invalid probes re-filled from their fitted neighbours (:func:`shprobe.bake.dilate`), everything
else (visibility, states, ``standard_error``: the bake's) unchanged, and ``metadata["fit"]``: the
options, sample and row counts, iterations, residuals before and after, whether the fit was
declined, the chosen ``prior_weight`` and, under ``"holdout"``, the split's sizes, the baked
volume's statistics (held-out and training), every strength tried with its statistics on both,
the statistics each finds worse, the held-out share of resamples with nothing worse, the rule and
the choice.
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
from .adaptive import AdaptiveGrid
from .errors import FitError, InvalidArgumentError
from .kernels import fit as kfit
from .kernels import interpolate as kint
from .query import default_biases, upload
from .sh import cosine_lobe_factors, eval_basis_f64, fibonacci_sphere
from .validation.points import query_points
from .volume import volume_scene_mismatch
from .volume import ProbeVolume, encode_volume

__all__ = ["FitOptions", "FitWarning", "FitProgress", "FitSamples", "FitRows", "FitProblem", "SolveInfo", "fit",
           "samples_per_probe", "trace_samples", "blend_rows", "take_rows", "holdout_split", "assemble", "solve",
           "solve_rounds", "robust_weights", "data_residual", "fitted_rows", "fitted_coefficients", "fitted_volume",
           "holdout_measure", "holdout_quantiles", "holdout_comparison", "select_strength", "load_kernels",
           "PRIOR_LADDER"]

#: Seed streams (mixed with ``FitOptions.seed``) of the sample points, the tracing and the free samples' normals.
POINT_STREAM = 0x66697431
TRACE_STREAM = 0x66697432
NORMAL_STREAM = 0x66697433
#: Seed stream of the split of the samples into training and held-out ones.
HOLDOUT_STREAM = 0x66697434
#: Seed stream of the resamples of the held-out samples.
BOOTSTRAP_STREAM = 0x66697435
#: Strengths of the pull toward the bake tried on the training samples, as multiples of ``prior_weight``,
#: weakest first, a factor 8 a step (module docstring, "Held-out validation").
PRIOR_LADDER = (1.0, 8.0, 64.0)
#: The held-out statistics compared, of ``|relative error|``: name and quantile (the validation's headline two).
HOLDOUT_QUANTILES = {"median": 0.5, "p95": 0.95}
#: Resamples (bootstrap, B. Efron 1979) of the held-out samples that measure the comparison's noise.
BOOTSTRAP_REPLICATES = 200
#: A strength passes when no statistic is worse in at least this share of the resamples: more likely than not.
HOLDOUT_CONFIDENCE = 0.5
#: Highest SH order of the traced targets (the bake's own limit).
MAX_TARGET_ORDER = 8
#: Holland and Welsch's tuning constant of the Cauchy weight (95% efficiency for Gaussian residuals).
CAUCHY_TUNING = 2.385
#: Normal-consistent scale of the median absolute deviation (1 / Phi^-1(3/4)).
MAD_SCALE = 1.4826
#: Fewest rows or unknowns per CPU thread of a solver launch: a smaller launch runs on one thread, its work
#: (well under a millisecond) being shorter than handing it to the pool (the bits are the same either way).
SOLVER_CHUNK = 32768
#: ``Y_00 = 1 / sqrt(4 pi)``.
Y00 = 0.28209479177387814


def _check_int(name: str, value, lo: int, hi: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise FitError(name, f"must be an integer, got {value!r}")
    if value < lo or (hi is not None and value > hi):
        raise FitError(name, f"must lie in [{lo}, {hi if hi is not None else 'inf'}], got {value}")
    return int(value)


class FitWarning(UserWarning):
    """A fit that ran but returned the baked coefficients (declined: every strength tried was worse held out)."""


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
                 "tolerance": (0.0, 1.0, True), "holdout_fraction": (0.0, 0.9, False)}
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
    samples of a typical probe). With a hold-out (``holdout_fraction`` > 0) the weakest of this times
    :data:`PRIOR_LADDER` that the held-out samples accept is used."""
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
    tolerance: float = 1e-4
    """Stop when every channel's residual norm is at most this fraction of its right-hand side's (1e-4:
    the Cornell box's validation statistics agree with 1e-5's to 0.01 points, far inside the targets'
    noise, in a fifth fewer iterations, which the held-out ladder's solves need)."""
    bounces: int | None = None
    """Diffuse bounces of the sample paths; None: the volume's bake setting."""
    target_order: int = 8
    """SH order of the traced targets (at least the volume's): their irradiance is nearer the true
    cosine integral than the volume's own order gives (at order 2 the clamped cosine's truncation
    is several percent)."""
    holdout_fraction: float = 0.2
    """Share of the samples (of each kind, surface and free) held out to choose the pull toward the bake
    and to decline a fit that makes them worse (module docstring, "Held-out validation"); 0: no hold-out,
    one fit at ``prior_weight`` on every sample."""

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
    (conjugate-gradient iterations of the N-th IRLS round; "solve N (prior xM)" on the held-out
    ladder's strength M)."""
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
        query = query_points(scene, count, seed=_stream_seed(options.seed, POINT_STREAM),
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


def _entries(idx: np.ndarray, weights: np.ndarray, kept: np.ndarray, row_scale: np.ndarray, probe_scale: np.ndarray,
             unknown_of: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The CSR list of rows with probes ``idx [R, C]`` and weights ``[R, C]`` over the rows with an unknown:
    ``(row_of [R'], row_start [R'+1], entry_unknown [E], entry_weight [E])``, entries in column order within
    each row."""
    row_of = np.nonzero(kept.any(axis=1))[0]
    kr = kept[row_of]
    entry_unknown = unknown_of[idx[row_of][kr]]
    entry_weight = (row_scale[row_of, None] * weights[row_of])[kr] * probe_scale[entry_unknown]
    row_start = np.zeros(row_of.size + 1, np.int64)
    np.cumsum(kr.sum(axis=1), out=row_start[1:])
    return row_of, row_start.astype(np.int32), entry_unknown.astype(np.int32), entry_weight


def _hanging_sources(grid: AdaptiveGrid) -> tuple[np.ndarray, np.ndarray]:
    """``(probe [P, W], weight [P, W])``: every probe as a combination of probes that are not hanging (itself
    with weight 1, or what :meth:`AdaptiveGrid.stitch` sets it from, chains resolved), zero-padded."""
    resolved: dict[int, dict[int, float]] = {}
    for h, src, wts in zip(grid.hanging, grid.hanging_sources, grid.hanging_weights):
        acc: dict[int, float] = {}
        for p, w in zip(src.tolist(), wts.tolist()):
            for q, v in (resolved[p].items() if p in resolved else ((p, 1.0),)):
                acc[q] = acc.get(q, 0.0) + w * v
        resolved[int(h)] = {q: v for q, v in sorted(acc.items()) if v != 0.0}
    width = max([1] + [len(v) for v in resolved.values()])
    probe = np.zeros((grid.probe_count, width), np.int64)
    weight = np.zeros((grid.probe_count, width), np.float64)
    probe[:, 0] = np.arange(grid.probe_count)
    weight[:, 0] = 1.0
    for h, combo in resolved.items():
        probe[h], weight[h] = 0, 0.0
        probe[h, :len(combo)] = list(combo)
        weight[h, :len(combo)] = list(combo.values())
    return probe, weight


def expand_hanging(volume: ProbeVolume, idx: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, ...]:
    """Rows' corners ``idx``/``weights`` ``[R, 8]`` with every hanging probe of an adaptive volume replaced by
    the probes it is stitched from, each probe once a row (its pieces summed, in ascending probe order):
    ``(idx [R, C], weights [R, C], real [R, C] bool)`` (``real``: not padding). A uniform volume's rows come
    back as they are."""
    grid = volume.grid
    if not isinstance(grid, AdaptiveGrid) or grid.hanging.size == 0:
        return idx, weights, np.ones(idx.shape, bool)
    probe, weight = _hanging_sources(grid)
    n = idx.shape[0]
    p = probe[idx].reshape(n, -1)
    w = (weights[:, :, None] * weight[idx]).reshape(n, -1)
    piece = (weight[idx] != 0.0).reshape(n, -1)
    rows = np.repeat(np.arange(n, dtype=np.int64), p.shape[1])[piece.reshape(-1)]
    key, inverse = np.unique(rows * grid.probe_count + p.reshape(-1)[piece.reshape(-1)], return_inverse=True)
    merged = np.bincount(inverse, weights=w.reshape(-1)[piece.reshape(-1)], minlength=key.size)
    row_of, probe_of = np.divmod(key, grid.probe_count)
    counts = np.bincount(row_of, minlength=n)
    col = np.arange(key.size) - np.repeat(np.cumsum(counts) - counts, counts)
    width = int(counts.max(initial=1))
    out_i, out_w = np.zeros((n, width), np.int64), np.zeros((n, width), np.float64)
    real = np.zeros((n, width), bool)
    out_i[row_of, col], out_w[row_of, col], real[row_of, col] = probe_of, merged, True
    return out_i, out_w, real


def _neighbour_csr(pairs: np.ndarray, unknown_count: int) -> tuple[np.ndarray, np.ndarray]:
    """``(neighbour_start [U+1], neighbour [N])`` of unordered ``pairs`` ``[N/2, 2]``, each listed from both ends."""
    both = np.concatenate([pairs, pairs[:, ::-1]])
    both = both[np.lexsort((both[:, 1], both[:, 0]))]
    start = np.zeros(unknown_count + 1, np.int64)
    np.cumsum(np.bincount(both[:, 0], minlength=unknown_count), out=start[1:])
    return start.astype(np.int32), both[:, 1].astype(np.int32)


def assemble(volume: ProbeVolume, rows: FitRows, options: FitOptions, denominators: np.ndarray | None = None,
             robust: np.ndarray | None = None, prior_weight: float | None = None,
             neighbours: tuple | None = None) -> FitProblem:
    """The scaled problem of ``rows`` (module docstring). ``denominators`` ``[R]``: the irradiance ``E_r``
    the rows' errors are relative to (default: the baked blend's luminance); ``robust`` ``[R]``: the rows'
    robust weights ``rho_r`` (default 1); ``prior_weight``: instead of ``options.prior_weight``;
    ``neighbours``: the ``(neighbour_start, neighbour)`` of an earlier problem of the same rows and options
    (the pairs depend on the rows' corners only), to skip finding them again."""
    free = volume.valid.copy()
    if isinstance(volume.grid, AdaptiveGrid):
        free[volume.grid.hanging] = False  # stitched from their coarser neighbours: not unknowns of their own
    unknown_probe = np.nonzero(free)[0]
    if unknown_probe.size == 0:
        raise FitError("volume", "has no valid probe to fit")
    unknown_of = np.full(volume.probe_count, -1, np.int64)
    unknown_of[unknown_probe] = np.arange(unknown_probe.size)
    source = cv.luminance(rows.unfitted) if denominators is None else np.asarray(denominators, np.float64)
    d_row, probe_scale = _scales(volume, rows, options, source, unknown_probe)
    weight = rows.share if robust is None else rows.share * np.asarray(robust, np.float64)
    row_scale = np.sqrt(weight) / d_row
    kept = free[rows.idx] & (rows.weights >= options.min_corner_weight)
    idx_x, w_x, real = expand_hanging(volume, rows.idx, rows.weights)
    kept_x = real & free[idx_x] & (w_x >= options.min_corner_weight)
    row_of, row_start, entry_unknown, entry_weight = _entries(idx_x, w_x, kept_x, row_scale, probe_scale, unknown_of)
    if row_of.size == 0:
        raise FitError("samples", "no sample constrains a valid probe (every blend weight is below "
                                  "min_corner_weight or on invalid probes)")
    neighbour_start, neighbour = neighbours or _neighbour_csr(_neighbour_pairs(rows, kept, unknown_of),
                                                              unknown_probe.size)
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
    prior_weight = options.prior_weight if prior_weight is None else float(prior_weight)
    problem.prior = prior_weight * problem.typical_mass * beta2
    problem.smooth = options.smooth_weight * problem.typical_mass * beta2
    return problem


# --------------------------------------------------------------------------- the solver


class _DeviceProblem:
    """A :class:`FitProblem` on a Warp device with the operators of :mod:`shprobe.kernels.fit`."""

    def __init__(self, problem: FitProblem, device, threads: int | None):
        self.p = problem
        self.device = device
        self.threads = cpu_thread_count(threads)  # once, not at every launch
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

    def _launch(self, kernel, dim: int, inputs: list, outputs: list, min_chunk: int = SOLVER_CHUNK) -> None:
        launch_split(kernel, dim, inputs, outputs, device=self.device, threads=self.threads, min_chunk=min_chunk)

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
        self._launch(kfit.dot_partials_kernel, blocks, [a, b, count], [partials], SOLVER_CHUNK // kfit.DOT_BLOCK)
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
    forward: np.ndarray | None = None
    """``[R, 3]`` ``A z`` at the solution (the forward kernel's), so ``A z - e`` needs no numpy product."""


def solve(problem: FitProblem, *, device="cpu", threads: int | None = None,
          max_iterations: int = 400, tolerance: float = 1e-6,
          report: Callable[[int], None] | None = None, start: np.ndarray | None = None) -> tuple[np.ndarray, SolveInfo]:
    """Solve the normal equations of ``problem`` by Jacobi-preconditioned conjugate gradients in Warp.

    Returns ``z`` ``[U, K, 3]`` float64 and a :class:`SolveInfo`. The three channels run as three
    independent CG recurrences on the same matrix (per-channel step sizes). ``start`` ``[U, K, 3]``: a
    warm start, the first iterate being its best multiple per channel (minimising the quadratic along it;
    default 0). The stopping test is relative to the right-hand side ``A^T e`` whatever the start.
    """
    dev = resolve_device(device)
    dp = _DeviceProblem(problem, dev, threads)
    b = dp.zeros()
    rhs = wp.array(np.ascontiguousarray(problem.rhs), dtype=wp.vec3d, device=dev)
    dp.adjoint(rhs, b)
    x, r, z, p, q = dp.zeros(), wp.clone(b), dp.zeros(), dp.zeros(), dp.zeros()
    if start is not None:  # the best multiple of ``start`` (per channel, in the energy norm), and its residual
        x = wp.array(np.ascontiguousarray(np.asarray(start, np.float64).reshape(-1, 3)), dtype=wp.vec3d, device=dev)
        dp.normal(x, q)
        xhx = dp.dot(x, q)
        scale = np.where(xhx > 0.0, dp.dot(b, x) / np.where(xhx > 0.0, xhx, 1.0), 0.0)
        dp.axpy(z, x, scale, x)  # z is still 0
        dp.axpy(b, q, -scale, r)  # r = b - H x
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
    dp.forward(x, dp.rows_tmp)
    return solution, SolveInfo(iterations=int(iterations), converged=bool(np.all(rel <= tolerance)),
                               residual=[float(v) for v in rel], forward=dp.rows_tmp.numpy().reshape(-1, 3))


def data_residual(problem: FitProblem, z: np.ndarray) -> np.ndarray:
    """``A z - e`` ``[R, 3]`` in float64 numpy (the scaled data residual)."""
    rows = problem.entry_rows()
    contrib = problem.entry_weight[:, None] * np.einsum("ek,ekm->em", problem.transfer[rows], z[problem.entry_unknown])
    # every problem row has an entry, so the CSR offsets are the segments' starts
    return np.add.reduceat(contrib, problem.row_start[:-1].astype(np.int64), axis=0) - problem.rhs


def fitted_rows(problem: FitProblem, rows: FitRows, z: np.ndarray, residual: np.ndarray | None = None) -> np.ndarray:
    """The fitted blend's irradiance ``[R_all, 3]`` at every row of ``rows`` (``u_r + (A z)_r / row_scale_r``;
    rows without unknowns keep the unfitted value). ``residual``: :func:`data_residual` if already computed."""
    residual = data_residual(problem, z) if residual is None else residual
    out = rows.unfitted.copy()
    out[problem.row_of] += (residual + problem.rhs) / problem.row_scale[:, None]
    return out


def fitted_coefficients(volume: ProbeVolume, problem: FitProblem, z: np.ndarray) -> np.ndarray:
    """``[P, K, 3]`` float32: ``b_c + s_c z_c`` at the unknowns, the invalid probes re-dilated (as stored)."""
    coeffs = volume.coefficients.astype(np.float64)
    coeffs[problem.unknown_probe] += problem.probe_scale[:, None, None] * z
    coeffs = coeffs.astype(np.float32)
    valid = volume.valid
    if not valid.all():
        dilate(volume.grid, valid, {"coefficients": coeffs})
    if isinstance(volume.grid, AdaptiveGrid):  # the hanging probes follow their sources, as the problem models
        coeffs = volume.grid.stitch(coeffs)
    return coeffs


def _with_coefficients(volume: ProbeVolume, coefficients: np.ndarray, metadata: dict) -> ProbeVolume:
    """``volume`` with fitted ``coefficients``; a stored irradiance encoding is derived again from them."""
    meta = dict(volume.metadata)
    meta["fit"] = metadata
    fitted = dataclasses.replace(volume, coefficients=coefficients, metadata=meta, encoding=None, encoded=None)
    return fitted if volume.encoding is None else encode_volume(fitted, volume.encoding)


def fitted_volume(volume: ProbeVolume, problem: FitProblem, z: np.ndarray, metadata: dict) -> ProbeVolume:
    """``volume`` with coefficients ``b_c + s_c z_c`` at the unknowns and invalid probes re-dilated."""
    return _with_coefficients(volume, fitted_coefficients(volume, problem, z), metadata)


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
    docstring), with the baked coefficients unchanged and a :class:`FitWarning` when the held-out
    samples decline the fit (``metadata["fit"]["declined"]``); raises
    :class:`~shprobe.errors.FitError` for a volume of another scene, without valid probes or with
    non-finite values, and when no sample constrains a probe.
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
    coefficients, solution, holdout = _solve_or_decline(volume, samples, rows, options, dev, threads, report)
    before = _row_error_stats(rows, rows.unfitted, options)
    fitted = None if solution is None else _blend_irradiance(coefficients, rows.idx, rows.weights, rows.transfer)
    errors = {"before": before, "after": before if fitted is None else _row_error_stats(rows, fitted, options)}
    meta = _metadata(options, samples, rows, solution, holdout, errors, t_trace, time.perf_counter() - t0)
    return _with_coefficients(volume, coefficients, meta)


def _solve_or_decline(volume: ProbeVolume, samples: FitSamples, rows: FitRows, options: FitOptions, device, threads,
                      report) -> tuple[np.ndarray, tuple | None, dict | None]:
    """``(coefficients, solution, holdout)``: without a hold-out one solve on every row; with one the held-out
    choice (:func:`select_strength`), or the baked coefficients and a :class:`FitWarning` when it declines."""
    held = holdout_split(samples.on_surface, options.holdout_fraction, options.seed)[rows.sample]
    if not held.any():
        problem, z, _, rounds = solve_rounds(volume, rows, options, device=device, threads=threads, report=report)
        return fitted_coefficients(volume, problem, z), (problem, z, rounds), None
    solution, holdout = select_strength(volume, rows, held, options, device=device, threads=threads, report=report)
    if solution is None:
        warnings.warn(f"fit declined: {holdout['reason']}", FitWarning, stacklevel=3)
        return volume.coefficients.copy(), None, holdout
    return fitted_coefficients(volume, solution[0], solution[1]), solution, holdout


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
                 report: Callable[[str, float, float], None] | None = None, prior_weight: float | None = None,
                 start: np.ndarray | None = None, neighbours: tuple | None = None):
    """The fit's solves: ``1 + reweight_rounds`` of them, each row's denominator and robust weight taken
    from the previous blend (the unfitted one first), each solve started from the previous one's solution
    (the first from ``start``, default 0). ``prior_weight``: instead of ``options.prior_weight``;
    ``neighbours``: as :func:`assemble`'s. Returns ``(problem, z, fitted rows [R, 3], rounds)``."""
    fitted = rows.unfitted
    rounds = []
    problem, z = None, start
    for round_index in range(options.reweight_rounds + 1):
        denominators = cv.luminance(fitted)
        robust, scale = None, 0.0
        if options.robust_tuning is not None:
            robust, scale = robust_weights(_relative_errors(rows, fitted, options, denominators), rows.share,
                                           options.robust_tuning)
        problem = assemble(volume, rows, options, denominators, robust, prior_weight, neighbours)
        neighbours = (problem.neighbour_start, problem.neighbour)
        z, info = solve(problem, device=device, threads=threads, max_iterations=options.max_iterations,
                        tolerance=options.tolerance, start=z,
                        report=None if report is None else
                        (lambda it, r=round_index: report(f"solve {r + 1}", it, options.max_iterations)))
        residual = info.forward - problem.rhs
        rounds.append({"iterations": info.iterations, "converged": info.converged,
                       "normal_residual": info.residual, "robust_scale": scale,
                       "data_norm_before": float(np.linalg.norm(problem.rhs)),
                       "data_norm_after": float(np.linalg.norm(residual)), "typical_mass": problem.typical_mass})
        fitted = fitted_rows(problem, rows, z, residual)
    return problem, z, fitted, rounds


# --------------------------------------------------------------------------- held-out validation


def holdout_measure(rows: FitRows, options: FitOptions, resamples: int = BOOTSTRAP_REPLICATES) -> dict:
    """The held-out comparison's fixed parts (module docstring, "Held-out validation"): the rows' denominators
    ``d_r = max(lum t_r, relative_floor x mean lum t)`` (the validation's, with the held-out targets as the
    reference), the kinds' row masks (``"all"``, ``"surface"``, ``"free"``; kinds without rows left out), each
    row's sample (``0 .. S-1``), and the count (``resamples``), seed and block size of the resamples."""
    den = _floor(cv.luminance(rows.target), rows.share, options.relative_floor)
    row_sample = np.unique(rows.sample, return_inverse=True)[1]
    kinds = {name: mask for name, mask in (("all", np.ones(rows.share.size, bool)), ("surface", rows.on_surface),
                                           ("free", ~rows.on_surface)) if mask.any()}
    measure = {"denominator": den, "row_sample": row_sample, "samples": int(row_sample.max()) + 1, "kinds": kinds,
               "seed": _stream_seed(options.seed, BOOTSTRAP_STREAM), "block": max(1, (1 << 22) // den.size),
               "resamples": int(resamples)}
    if measure["block"] > resamples:  # one block holds them all: draw it once for every volume measured
        measure["counts"] = _resample_counts(measure, 0)
    return measure


def _resample_counts(measure: dict, lo: int) -> np.ndarray:
    """``[n, S]`` each held-out sample's count in the block of resamples from ``lo`` (``n = measure["block"]``, or
    fewer at the end of ``0 .. B``): resample 0 is the rows' own set (ones), the others Poisson(1) counts
    (the Poisson bootstrap, J. A. Hanley and B. MacGibbon, Comput. Methods Programs Biomed. 83, 2006), drawn
    per block from a seed of its own, so a block has the same counts whichever volume or kind is measured."""
    if lo == 0 and "counts" in measure:
        return measure["counts"]
    hi = min(lo + measure["block"], 1 + measure["resamples"])
    rng = np.random.default_rng(np.random.SeedSequence([measure["seed"], lo]))
    counts = rng.poisson(1.0, (hi - lo, measure["samples"])).astype(np.float64)
    if lo == 0:
        counts[0] = 1.0
    return counts


def holdout_quantiles(rows: FitRows, values: np.ndarray, measure: dict) -> dict:
    """Per kind of :func:`holdout_measure`: ``[1 + B, len(HOLDOUT_QUANTILES)]`` weighted quantiles (weights: share
    x the sample's count) of the relative errors ``|e_r| = |lum(v_r - t_r)| / d_r`` of ``values`` ``[R, 3]``, for
    the rows' own set (row 0) and each of the ``B`` resamples (in blocks, so memory stays bounded)."""
    e = np.abs(cv.luminance(values - rows.target)) / measure["denominator"]
    parts = {name: [] for name in measure["kinds"]}
    for lo in range(0, 1 + measure["resamples"], measure["block"]):
        counts = _resample_counts(measure, lo)
        for name, mask in measure["kinds"].items():
            order = np.argsort(e[mask], kind="stable")
            cdf = np.cumsum(counts[:, measure["row_sample"][mask][order]] * rows.share[mask][order], axis=1)
            cdf /= np.maximum(cdf[:, -1:], 1e-300)
            picks = np.stack([np.sum(cdf < q, axis=1) for q in HOLDOUT_QUANTILES.values()], axis=1)
            parts[name].append(e[mask][order][np.minimum(picks, order.size - 1)])
    return {name: np.concatenate(p) for name, p in parts.items()}


def _holdout_summary(quantiles: dict) -> dict:
    """The point values (row 0 of :func:`holdout_quantiles`), per kind and statistic."""
    return {k: {s: float(q[0, i]) for i, s in enumerate(HOLDOUT_QUANTILES)} for k, q in quantiles.items()}


def holdout_comparison(fitted: dict, baked: dict) -> tuple[float, list]:
    """``(share, worse)``: the share of resamples in which no statistic of ``fitted`` exceeds ``baked``'s (both
    :func:`holdout_quantiles`; 1 without resamples), and the statistics row 0 finds worse (``"kind statistic"``)."""
    ok = np.ones(next(iter(baked.values())).shape[0] - 1, bool)
    worse = []
    for kind, b in baked.items():
        ok &= np.all(fitted[kind][1:] <= b[1:], axis=1)
        worse += [f"{kind} {s}" for i, s in enumerate(HOLDOUT_QUANTILES) if fitted[kind][0, i] > b[0, i]]
    return float(np.mean(ok)) if ok.size else 1.0, worse


def select_strength(volume: ProbeVolume, rows: FitRows, held: np.ndarray, options: FitOptions, *, device="cpu",
                    threads: int | None = None, report: Callable[[str, float, float], None] | None = None):
    """Solve on the training rows (``~held``) for ``prior_weight x`` each of :data:`PRIOR_LADDER`, weakest
    first, each warm-started from the last, until one passes (module docstring, "Held-out validation"): no
    statistic worse in at least :data:`HOLDOUT_CONFIDENCE` of the held-out resamples, and none worse on the
    training rows. Returns ``(solution, holdout)``: ``solution`` the passing ``(problem, z, rounds)``, or None
    when none passes (declined); ``holdout`` the metadata."""
    train, test = take_rows(rows, ~held), take_rows(rows, held)
    measures = {"held_out": (test, holdout_measure(test, options)),
                "training": (train, holdout_measure(train, options, resamples=0))}
    baked = {k: holdout_quantiles(r, r.unfitted, m) for k, (r, m) in measures.items()}
    ladder, z, neighbours, iterations = [], None, None, 0
    for multiple in PRIOR_LADDER:
        weight = options.prior_weight * multiple
        tagged = None if report is None else (lambda st, d, t, m=multiple: report(f"{st} (prior x{m:g})", d, t))
        problem, z, _, rounds = solve_rounds(volume, train, options, device=device, threads=threads, report=tagged,
                                             prior_weight=weight, start=z, neighbours=neighbours)
        neighbours = (problem.neighbour_start, problem.neighbour)
        coefficients = fitted_coefficients(volume, problem, z)
        step = {"multiple": multiple, "prior_weight": weight, "iterations": [r["iterations"] for r in rounds]}
        for name, (r, m) in measures.items():
            got = holdout_quantiles(r, _blend_irradiance(coefficients, r.idx, r.weights, r.transfer), m)
            share, worse = holdout_comparison(got, baked[name])
            step[name] = {"fitted": _holdout_summary(got), "worse": worse}
            if name == "held_out":
                step[name]["not_worse_share"] = share
        iterations += sum(step["iterations"])
        ladder.append(step)
        if step["held_out"]["not_worse_share"] >= HOLDOUT_CONFIDENCE and not step["training"]["worse"]:
            return (problem, z, rounds), _holdout_meta(train, test, baked, ladder, weight, iterations)
    return None, _holdout_meta(train, test, baked, ladder, None, iterations)


def _holdout_meta(train: FitRows, test: FitRows, baked: dict, ladder: list, chosen: float | None,
                  iterations: int) -> dict:
    def samples(r: FitRows) -> dict:
        surface = r.on_surface[np.unique(r.sample, return_index=True)[1]]
        return {"surface": int(surface.sum()), "free": int((~surface).sum()), "rows": int(r.sample.size)}

    reason = None
    if chosen is None:
        best = max(ladder, key=lambda s: s["held_out"]["not_worse_share"])
        also = ", ".join(f"x{s['multiple']:g}: {', '.join(s['training']['worse'])}" for s in ladder
                         if s["training"]["worse"])
        reason = (f"no pull toward the bake tried (prior_weight {ladder[0]['prior_weight']:g} to "
                  f"{ladder[-1]['prior_weight']:g}) passed: at best (prior_weight {best['prior_weight']:g}) no "
                  f"statistic was worse in {best['held_out']['not_worse_share']:.0%} of the held-out resamples "
                  f"(needed: {HOLDOUT_CONFIDENCE:.0%})"
                  + (f"; worse on the training samples themselves at {also}" if also else "")
                  + "; the baked coefficients are kept")
    return {"samples": {"training": samples(train), "held_out": samples(test)},
            "baked": {k: _holdout_summary(q) for k, q in baked.items()}, "ladder": ladder,
            "chosen_prior_weight": chosen, "declined": chosen is None, "reason": reason, "iterations": iterations,
            "resamples": BOOTSTRAP_REPLICATES, "confidence": HOLDOUT_CONFIDENCE,
            "rule": "the weakest prior_weight of the ladder for which (1) in at least `confidence` of the resamples of "
                    "the held-out samples the fitted volume's median and 95th percentile of |relative error| are at "
                    "most the baked volume's on all, surface and free rows alike, and (2) none of these six is larger "
                    "on the training samples; none: declined",
            "measure": "|relative error|: luminance irradiance error against the samples' traced targets over "
                       "max(target, relative_floor x mean target), share-weighted; the fitted volume solved on the "
                       "training samples only, as returned"}


def _metadata(options: FitOptions, samples: FitSamples, rows: FitRows, solution: tuple | None, holdout: dict | None,
              errors: dict, trace_s: float, total_s: float) -> dict:
    surface = int(np.count_nonzero(samples.on_surface))
    problem, _, rounds = solution if solution is not None else (None, None, [])
    norm_before = rounds[-1]["data_norm_before"] if rounds else None
    return {
        "options": options.to_dict(),
        "samples": {"total": int(samples.points.shape[0]), "surface": surface,
                    "free": int(samples.points.shape[0]) - surface, "rays_traced": samples.rays,
                    "target_order": int(cv.sh_lm(samples.coefficients.shape[1] - 1)[0])},
        "rows": {"total": int(rows.sample.size), "constrained": None if problem is None else problem.row_count,
                 "entries": None if problem is None else int(problem.entry_unknown.size)},
        "unknown_probes": None if problem is None else problem.unknown_count,
        "smoothness_pairs": None if problem is None else int(problem.neighbour.size // 2),
        "declined": solution is None,
        "prior_weight": None if solution is None else (holdout or {}).get("chosen_prior_weight", options.prior_weight),
        "holdout": holdout,
        "rounds": rounds,
        "iterations": int(holdout["iterations"]) if holdout else int(sum(r["iterations"] for r in rounds)),
        "residual_norm_before": norm_before,
        "residual_norm_after": rounds[-1]["data_norm_after"] if rounds else norm_before,
        "sample_error": errors,
        "notes": "rounds, residual_norm_*: the returned solve's (on the training samples with a hold-out; none when "
                 "declined): the last solve's weighted data residual |A z - e| (before: z = 0); iterations: every "
                 "solve's, the ladder's included; sample_error: relative irradiance error of the unfitted and the "
                 "returned blend at all the fit's samples, training and held-out (noisy targets, luminance, "
                 "share-weighted); holdout: module docstring, 'Held-out validation'",
        "trace_seconds": trace_s,
        "kernel_load_seconds": samples.kernel_load_s,
        "fit_seconds": total_s,
    }
