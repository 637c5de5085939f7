"""Held-out validation of a fit: the split, the bootstrap comparison and the choice of strength."""

from __future__ import annotations

from typing import Callable

import numpy as np

from .. import conventions as cv
from .._arrays import DeviceLike
from ..volume import ProbeVolume
from .options import (BOOTSTRAP_REPLICATES, BOOTSTRAP_STREAM, HOLDOUT_CONFIDENCE, HOLDOUT_QUANTILES, PRIOR_LADDER,
                      FitOptions, stream_seed)
from .problem import _floor
from .rounds import solve_rounds
from .rows import FitRows, _blend_irradiance, take_rows
from .solver import fitted_coefficients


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
               "seed": stream_seed(options.seed, BOOTSTRAP_STREAM), "block": max(1, (1 << 22) // den.size),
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


def select_strength(volume: ProbeVolume, rows: FitRows, held: np.ndarray, options: FitOptions, *,
                    device: DeviceLike = "cpu", threads: int | None = None,
                    report: Callable[[str, float, float], None] | None = None) -> tuple[tuple | None, dict]:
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


