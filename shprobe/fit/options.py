"""The fit's options (:class:`FitOptions`), seed streams and fixed constants."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from ..errors import FitError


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


def stream_seed(seed: int, stream: int) -> int:
    return int(np.random.SeedSequence([int(seed), int(stream)]).generate_state(1, np.uint32)[0])

