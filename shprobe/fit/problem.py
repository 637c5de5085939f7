"""The fit's regularised linear least-squares problem (:class:`FitProblem`), assembled from its rows."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .. import conventions as cv
from ..adaptive import AdaptiveGrid
from ..errors import FitError
from ..volume import ProbeVolume
from .options import Y00, FitOptions
from .rows import FitRows, _lobe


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


