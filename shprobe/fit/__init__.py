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
``S = samples_per_probe x (valid probes)`` points from :func:`shprobe.points.query_points`
(area-weighted on non-emissive surfaces, just off the surface, and ``free_fraction`` uniform in
free space; inside the scene's bounds and at most a cell outside the lattice), on seed streams of
their own. The bake's own Warp kernels (:class:`shprobe.bake.ProbeTracer`, ``rays_per_sample`` rays,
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

Modules: :mod:`.options` (:class:`FitOptions`, constants), :mod:`.samples` (points and their traced
SH), :mod:`.rows` (the blend at each row), :mod:`.problem` (the least-squares problem),
:mod:`.solver` (conjugate gradients on a Warp device), :mod:`.rounds` (the reweighted solves),
:mod:`.holdout` (the held-out choice) and :mod:`.fitting` (:func:`fit`).
"""

from __future__ import annotations

from .fitting import fit
from .holdout import holdout_comparison, holdout_measure, holdout_quantiles, select_strength
from .options import (BOOTSTRAP_REPLICATES, BOOTSTRAP_STREAM, CAUCHY_TUNING, HOLDOUT_CONFIDENCE, HOLDOUT_QUANTILES,
                      HOLDOUT_STREAM, MAD_SCALE, MAX_TARGET_ORDER, NORMAL_STREAM, POINT_STREAM, PRIOR_LADDER,
                      SOLVER_CHUNK, TRACE_STREAM, Y00, FitOptions, FitProgress, FitWarning)
from .problem import FitProblem, assemble, expand_hanging
from .rounds import robust_weights, solve_rounds
from .rows import FitRows, blend_rows, holdout_split, take_rows
from .samples import FitSamples, samples_per_probe, trace_samples
from .solver import (SolveInfo, data_residual, fitted_coefficients, fitted_rows, fitted_volume, load_kernels,
                     solve)
from . import rows as _rows
from . import solver as _solver

__all__ = ["FitOptions", "FitWarning", "FitProgress", "FitSamples", "FitRows", "FitProblem", "SolveInfo", "fit",
           "samples_per_probe", "trace_samples", "blend_rows", "take_rows", "holdout_split", "assemble", "solve",
           "solve_rounds", "robust_weights", "data_residual", "fitted_rows", "fitted_coefficients", "fitted_volume",
           "holdout_measure", "holdout_quantiles", "holdout_comparison", "select_strength", "load_kernels",
           "PRIOR_LADDER", "expand_hanging", "POINT_STREAM", "TRACE_STREAM", "NORMAL_STREAM", "HOLDOUT_STREAM",
           "BOOTSTRAP_STREAM", "HOLDOUT_QUANTILES", "BOOTSTRAP_REPLICATES", "HOLDOUT_CONFIDENCE", "MAX_TARGET_ORDER",
           "CAUCHY_TUNING", "MAD_SCALE", "SOLVER_CHUNK", "Y00"]

# Kept under their old names (tests read them): the blend of probe SH, the device problem, a volume with
# new coefficients.
_blended_sh = _rows._blended_sh
_DeviceProblem = _solver._DeviceProblem
_with_coefficients = _solver._with_coefficients
