"""The fit itself (:func:`fit`): inputs checked, samples traced, rows blended, solved or declined."""

from __future__ import annotations

import os
import time
import warnings
from typing import Any, Callable

import numpy as np

from .. import conventions as cv
from .._arrays import DeviceLike, cpu_thread_count, resolve_device
from ..bake import as_scene, scene_fingerprint
from ..errors import FitError, InvalidArgumentError
from ..scene import Scene
from ..scenes import resolve
from ..volume import ProbeVolume, volume_scene_mismatch
from .holdout import select_strength
from .options import FitOptions, FitProgress, FitWarning
from .rounds import _row_error_stats, solve_rounds
from .rows import FitRows, _blend_irradiance, blend_rows, holdout_split
from .samples import FitSamples, trace_samples
from .solver import _with_coefficients, fitted_coefficients, load_kernels


def _check_inputs(scene, volume) -> tuple[Any, ProbeVolume]:
    if isinstance(volume, str) or hasattr(volume, "__fspath__"):
        volume = ProbeVolume.load(volume)
    if not isinstance(volume, ProbeVolume):
        raise FitError("volume", f"must be a ProbeVolume or a path, got {type(volume).__name__}")
    if isinstance(scene, str):
        scene = resolve(scene)
    try:
        scene = as_scene(scene)
    except InvalidArgumentError as exc:
        raise FitError("scene", exc.problem) from None
    if not volume.scene_fingerprint:
        warnings.warn("the volume records no scene fingerprint; it is assumed to belong to this scene", stacklevel=3)
    mismatch = volume_scene_mismatch(volume, scene, scene_fingerprint(scene))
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


def fit(scene: Scene | str | os.PathLike, volume: ProbeVolume | str | os.PathLike, *, options: FitOptions | None = None,
        device: DeviceLike = "cpu", threads: int | None = None,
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
