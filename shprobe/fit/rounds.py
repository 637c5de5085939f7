"""Iteratively reweighted solves: relative errors of the rows, Cauchy weights, the rounds."""

from __future__ import annotations

from typing import Callable

import numpy as np

from .. import conventions as cv
from .._arrays import DeviceLike
from ..volume import ProbeVolume
from .options import MAD_SCALE, FitOptions
from .problem import FitProblem, _floor, assemble
from .rows import FitRows
from .solver import fitted_rows, solve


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


def solve_rounds(volume: ProbeVolume, rows: FitRows, options: FitOptions, *, device: DeviceLike = "cpu",
                 threads: int | None = None, report: Callable[[str, float, float], None] | None = None,
                 prior_weight: float | None = None, start: np.ndarray | None = None,
                 neighbours: tuple | None = None) -> tuple[FitProblem, np.ndarray, np.ndarray, list[dict]]:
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


