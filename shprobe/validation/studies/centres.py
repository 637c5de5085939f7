"""SH truncation and the bake's own error, measured at the probe centres the query points use."""

from __future__ import annotations

import numpy as np

from ... import conventions as cv
from ... import reference
from ...query import blend_weights_f64
from ...sh import WindowKind, fibonacci_sphere, irradiance_f64, window
from ...volume import ProbeState, ProbeVolume
from ..stats import ReferenceLuminance, error_stats, luminance_stderr
from ..volumes import irradiance_transfer
from .context import StudyContext

__all__ = ["probe_centre_study", "serving_probes"]


def serving_probes(volume: ProbeVolume, points: np.ndarray, normals: np.ndarray, count: int,
                   rng: np.random.Generator) -> np.ndarray:
    """Indices ``[<= count]`` (sorted) of the probes that serve the query points: the heaviest-weighted valid
    probe of points taken in random order, until ``count`` distinct ones are found, so the probes are sampled
    as the queries use them (the first valid probes when no point has one)."""
    order_pts = rng.permutation(points.shape[0])
    idx, w = blend_weights_f64(volume, points[order_pts], normals[order_pts])
    w = np.where(volume.state[idx] == ProbeState.INVALID, -1.0, w)
    heaviest = idx[np.arange(idx.shape[0]), np.argmax(w, axis=1)]
    heaviest = heaviest[volume.state[heaviest] != ProbeState.INVALID]
    _, first = np.unique(heaviest, return_index=True)
    chosen = np.sort(heaviest[np.sort(first)][:count])
    if chosen.size == 0:
        chosen = np.nonzero(volume.valid)[0][:count]
    return chosen


def _sh_irradiance(coeffs: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """Irradiance ``[M * k, 3]`` of SH coefficients ``[M, K, 3]`` for each of ``k`` normals ``[k, 3]``."""
    return np.concatenate([irradiance_f64(c, directions) for c in coeffs])


def _sh_irradiance_stderr(stderr: np.ndarray, directions: np.ndarray, order: int) -> np.ndarray:
    """Standard error ``[M * k, 3]`` of :func:`_sh_irradiance` from coefficient errors ``[M, K, 3]`` (independent)."""
    t = irradiance_transfer(directions, order)
    return np.concatenate([np.sqrt((t**2) @ (se ** 2)) for se in stderr])


def _encodings(sh_order: int) -> list:
    """``(name, order, window)`` of the plain orders 1..``sh_order`` with a Lanczos-windowed L2 after L2."""
    encodings = [(f"L{o}", o, None) for o in range(1, sh_order + 1)]
    encodings.insert(2, ("L2 windowed", 2, WindowKind.LANCZOS))
    return encodings


def _truncation_stats(coeffs, directions: np.ndarray, ref: ReferenceLuminance, sh_order: int, volume_order: int,
                      eps: float) -> tuple[dict, float | None]:
    """Per encoding, the reference SH's irradiance against the reference irradiance; and the truncation at the
    volume's order (mean squared, noise removed)."""
    m = coeffs.mean.shape[0]
    out, truncation = {}, None
    for name, order, win in _encodings(sh_order):
        kk = cv.coeff_count(order)
        c = coeffs.mean[:, :kk].astype(np.float64)
        se = coeffs.stderr[:, :kk].astype(np.float64)
        if win is not None:
            flat = window(np.moveaxis(c, 1, 0).reshape(kk, -1), win)
            c = np.moveaxis(np.asarray(flat).reshape(kk, m, 3), 0, 1)
        e = _sh_irradiance(c, directions)
        e_se = np.sqrt(luminance_stderr(_sh_irradiance_stderr(se, directions, order)) ** 2 + ref.stderr**2)
        st = error_stats(cv.luminance(e), ref.value, e_se, eps=eps, mean_ref=ref.mean)
        out[name] = st
        if name == f"L{volume_order}" and win is None:
            truncation = max(0.0, st.rms**2 - st.noise_rms**2)
    return out, truncation


def probe_centre_study(ctx: StudyContext) -> tuple[dict, dict]:
    """SH truncation and the bake's own error at probe centres: ``(truncation dict, squared-error parts)``.

    The centres are :func:`serving_probes`; at each, reference irradiance for ``truncation_normals`` normals
    against the order-L irradiance of :func:`shprobe.reference.probe_sh`, and the volume's own coefficients
    against the reference's at its order. Relative errors take their floor from the query points' mean
    luminance, as at the query points. The parts: ``sh_truncation`` and ``bake_bias`` (mean squared, noise removed).
    """
    s, volume, prepared = ctx.settings, ctx.volume, ctx.prepared
    chosen = serving_probes(volume, ctx.query.points, ctx.query.normals, s.truncation_probes, ctx.rng(1))
    centres = volume.positions()[chosen]
    dirs = np.asarray(fibonacci_sphere(s.truncation_normals), np.float64)
    m, k = centres.shape[0], dirs.shape[0]
    ref = reference.irradiance(prepared, np.repeat(centres, k, axis=0), np.tile(dirs, (m, 1)), spp=s.truncation_spp,
                               seed=s.seed + 101, progress=False)
    sh_order = min(max(volume.order, 4), reference.MAX_SH_ORDER)
    coeffs = reference.probe_sh(prepared, centres, order=sh_order, spp=s.probe_sh_spp, seed=s.seed + 102,
                                progress=False)
    centre_ref = ReferenceLuminance(cv.luminance(ref.mean), luminance_stderr(ref.stderr), ctx.reference.mean, s.eps)
    out: dict = {"probes": int(m), "normals": int(k), "spp": s.truncation_spp, "probe_sh_spp": s.probe_sh_spp}
    out["encodings"], truncation = _truncation_stats(coeffs, dirs, centre_ref, sh_order, volume.order, s.eps)
    parts: dict = {} if truncation is None else {"sh_truncation": truncation}
    # the volume's own coefficients at the same centres against the reference's, at its order
    vo = min(volume.order, sh_order)
    kk = cv.coeff_count(vo)
    # the volume's coefficients live in its frame
    e_vol = _sh_irradiance(volume.coefficients[chosen, :kk].astype(np.float64), volume.grid.directions_to_local(dirs))
    e_rsh = _sh_irradiance(coeffs.mean[:, :kk].astype(np.float64), dirs)
    se_both = np.sqrt(
        luminance_stderr(_sh_irradiance_stderr(volume.standard_error[chosen, :kk].astype(np.float64), dirs, vo)) ** 2
        + luminance_stderr(_sh_irradiance_stderr(coeffs.stderr[:, :kk].astype(np.float64), dirs, vo)) ** 2)
    st = error_stats(cv.luminance(e_vol), cv.luminance(e_rsh), se_both, eps=s.eps, mean_ref=ctx.reference.mean)
    out["bake"] = st
    parts["bake_bias"] = max(0.0, st.rms**2 - st.noise_rms**2)
    out["order"] = volume.order
    return out, parts

