"""Relative-error statistics of probe irradiance against the reference, in luminance and per channel.

The relative error of a point is ``(E_probe - E_ref) / max(E_ref, eps * mean(E_ref))`` (dark points
do not dominate); :class:`ErrorStats` summarises it over a set of points together with the share the
reference's own noise explains. :class:`ReferenceLuminance` holds one reference's luminance, standard
error and floor, so every study measures its subsets against the same denominators.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from numpy.typing import ArrayLike

from .. import conventions as cv
from ..errors import InvalidArgumentError

__all__ = ["ErrorStats", "ChannelStats", "ReferenceLuminance", "luminance_stderr", "relative_errors", "error_stats",
           "channel_stats", "reference_means", "POINT_KINDS"]

#: The kinds of query points the studies report separately: all of them, those on surfaces, those in free space.
POINT_KINDS = ("all", "surface", "free")


@dataclass
class ErrorStats:
    """Statistics of relative errors over a set of points (fractions: 0.05 is 5%)."""

    count: int
    mean: float
    """Mean of ``|E_probe - E_ref| / denominator``."""
    median: float
    p90: float
    p95: float
    max: float
    bias: float
    """Mean signed relative error ``(E_probe - E_ref) / denominator`` (positive: too bright)."""
    rms: float
    """Root mean square relative error."""
    noise_rms: float
    """Root mean square relative standard error of the reference."""
    noise_share: float
    """``noise_rms^2 / rms^2``: share of the squared error the reference's noise explains."""
    noise_mean_abs: float
    """Mean ``|error|`` the reference's noise alone gives: ``sqrt(2/pi)`` x mean relative standard error."""


@dataclass
class ChannelStats:
    """:class:`ErrorStats` in luminance and per channel."""

    luminance: ErrorStats
    r: ErrorStats
    g: ErrorStats
    b: ErrorStats


def luminance_stderr(stderr: ArrayLike) -> np.ndarray:
    """Standard error ``[N]`` of the luminance of RGB estimates ``[N, 3]`` whose channels share paths.

    Fully correlated channels: ``sum_c w_c se_c`` (an upper bound of the true value).
    """
    return np.asarray(stderr, dtype=np.float64) @ cv.LUMINANCE_WEIGHTS


def relative_errors(probe: ArrayLike, ref: ArrayLike, *, eps: float = 0.05,
                    mean_ref: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Signed relative errors ``(probe - ref) / denominator`` and the denominators ``[N]``.

    ``denominator = max(ref, eps * mean_ref)`` (``mean_ref`` defaults to ``mean(ref)``; pass
    the whole set's mean when measuring a subset, so the floor is the same).
    """
    p = np.asarray(probe, dtype=np.float64).reshape(-1)
    r = np.asarray(ref, dtype=np.float64).reshape(-1)
    if p.shape != r.shape:
        raise InvalidArgumentError("probe", f"has {p.size} values but ref has {r.size}")
    if mean_ref is None:
        mean_ref = float(r.mean()) if r.size else 0.0
    floor = float(eps) * float(mean_ref)
    den = np.maximum(r, floor)
    den = np.where(den > 0.0, den, 1.0)  # an all-dark set: absolute errors
    return (p - r) / den, den


def error_stats(probe: ArrayLike, ref: ArrayLike, stderr: ArrayLike | None = None, *, eps: float = 0.05,
                mean_ref: float | None = None) -> ErrorStats:
    """:class:`ErrorStats` of ``probe`` against ``ref`` (``[N]`` each), ``stderr`` the reference's ``[N]``."""
    signed, den = relative_errors(probe, ref, eps=eps, mean_ref=mean_ref)
    n = int(signed.size)
    if n == 0:
        nan = float("nan")
        return ErrorStats(0, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan)
    a = np.abs(signed)
    rel_se = np.zeros(n) if stderr is None else np.nan_to_num(np.asarray(stderr, np.float64).reshape(-1) / den)
    ms = float(np.mean(signed**2))
    noise_ms = float(np.mean(rel_se**2))
    return ErrorStats(
        count=n,
        mean=float(a.mean()),
        median=float(np.median(a)),
        p90=float(np.percentile(a, 90)),
        p95=float(np.percentile(a, 95)),
        max=float(a.max()),
        bias=float(signed.mean()),
        rms=math.sqrt(ms),
        noise_rms=math.sqrt(noise_ms),
        noise_share=noise_ms / ms if ms > 0 else (0.0 if noise_ms == 0 else math.inf),
        noise_mean_abs=float(math.sqrt(2.0 / math.pi) * rel_se.mean()),
    )


def channel_stats(probe: ArrayLike, ref: ArrayLike, stderr: ArrayLike | None = None, *, eps: float = 0.05,
                  mean_ref: Sequence[float | None] | None = None) -> ChannelStats:
    """:class:`ChannelStats` of RGB ``probe`` against ``ref`` ``[N, 3]`` (``stderr`` ``[N, 3]``).

    ``mean_ref`` (``[4]``: luminance, r, g, b) fixes the denominators' floor, as in
    :func:`relative_errors`.
    """
    p = np.asarray(probe, dtype=np.float64).reshape(-1, 3)
    r = np.asarray(ref, dtype=np.float64).reshape(-1, 3)
    se = None if stderr is None else np.asarray(stderr, dtype=np.float64).reshape(-1, 3)
    if mean_ref is None:
        mean_ref = [None] * 4
    lum = error_stats(cv.luminance(p), cv.luminance(r), None if se is None else luminance_stderr(se), eps=eps,
                      mean_ref=mean_ref[0])
    per = [error_stats(p[:, c], r[:, c], None if se is None else se[:, c], eps=eps, mean_ref=mean_ref[1 + c])
           for c in range(3)]
    return ChannelStats(lum, *per)


def reference_means(ref: ArrayLike) -> list[float]:
    """Means ``[4]`` (luminance, r, g, b) of RGB reference values ``[N, 3]``: the floors of :func:`channel_stats`."""
    r = np.asarray(ref, dtype=np.float64).reshape(-1, 3)
    return [float(cv.luminance(r).mean()), *(float(v) for v in r.mean(axis=0))]


@dataclass(frozen=True, eq=False)
class ReferenceLuminance:
    """One reference estimate in luminance: values and standard errors ``[N]`` and the floor's mean."""

    value: np.ndarray
    """``[N]`` reference luminance, W/m^2."""
    stderr: np.ndarray
    """``[N]`` its standard error (channels fully correlated, :func:`luminance_stderr`)."""
    mean: float
    """Mean luminance of the whole set: the floor of every subset's denominators."""
    eps: float
    """The floor's fraction of ``mean`` (:attr:`ValidateSettings.eps`)."""

    @classmethod
    def of(cls, mean_rgb: ArrayLike, stderr_rgb: ArrayLike, eps: float) -> "ReferenceLuminance":
        """From a reference's RGB mean and standard error ``[N, 3]``."""
        return cls(cv.luminance(mean_rgb), luminance_stderr(stderr_rgb), reference_means(mean_rgb)[0], eps)

    def stats(self, lum_probe: np.ndarray, mask: np.ndarray | None = None) -> ErrorStats:
        """:class:`ErrorStats` of probe luminance ``[N]`` (at ``mask``, a boolean ``[N]``, when given)."""
        if mask is None:
            return error_stats(lum_probe, self.value, self.stderr, eps=self.eps, mean_ref=self.mean)
        return error_stats(lum_probe[mask], self.value[mask], self.stderr[mask], eps=self.eps, mean_ref=self.mean)

    def stats_rgb(self, e_probe: ArrayLike) -> ErrorStats:
        """:class:`ErrorStats` of probe irradiance ``[N, 3]`` at every point, in luminance."""
        return self.stats(cv.luminance(e_probe))

    def by_kind(self, e_probe: ArrayLike, on_surface: np.ndarray) -> dict:
        """``{all, surface, free}`` (:data:`POINT_KINDS`) luminance :class:`ErrorStats` of probe irradiance
        ``[N, 3]``, ``on_surface`` ``[N]`` telling the kinds apart."""
        lum = cv.luminance(e_probe)
        masks = (np.ones(on_surface.shape[0], bool), on_surface, ~on_surface)
        return {kind: self.stats(lum, m) for kind, m in zip(POINT_KINDS, masks)}
