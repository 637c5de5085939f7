"""Precomputed glossy tables: zonal GGX lobes, the DFG table and the SH transfer of the GGX lobe.

The glossy term of :func:`shprobe.shade.shade` comes in the variants of :class:`GlossyModel`;
each is a way of splitting ``L_o(v) = integral L(l) f(v, l) max(0, n.l) dl`` for the GGX
specular BRDF ``f`` (height-correlated Smith ``G2``, Schlick's Fresnel, ``F0 =
lerp(0.04, base_color, metallic)``, perceptual roughness, ``alpha = roughness^2``):

``SPLIT_SUM``
    Karis, "Real Shading in Unreal Engine 4" (SIGGRAPH 2013 course), the split sum:
    ``L_pre(r) (F0 A + B)``, ``r`` the reflection of the view, ``L_pre`` the radiance SH
    convolved with the normalised GGX lobe of reflected directions under ``n = v = r``
    (``K(l) = D(h) / 4``, ``h = normalize(r + l)``; it integrates to 1, so a constant
    environment prefilters to itself) and ``(A, B)`` the DFG table of ``integral f cos``.
``SPLIT_SUM_DOMINANT``
    The same with the lookup direction moved from ``r`` towards ``n`` as the lobe widens,
    Frostbite's ``lerp(n, r, s (sqrt(s) + alpha))``, ``s = 1 - alpha`` (S. Lagarde and C. de
    Rousiers, "Moving Frostbite to Physically Based Rendering 3.0", SIGGRAPH 2014 course,
    sec. 4.9.3).
``COSINE_PREFILTER``
    The cosine-weighted lobe ``K(l) max(0, r.l)`` about ``r`` (normalised by ``integral K``
    only) for the radiance and the table of ``integral f`` without the cosine.
``SEED``
    The split of Ramamoorthi & Hanrahan's reproduction as written: ``E(n) (F0 A' + B')``,
    the diffuse irradiance times the table of ``integral f`` without the cosine.
``SH_TRANSFER``
    Exact up to the lighting's SH truncation and the table's resolution: ``L_o = sum_lm
    L_lm (F0 T_1,lm + T_2,lm)``, the SH projections of ``f max(0, n.l)`` tabulated over
    ``(n.v, roughness)`` in the local frame (:func:`transfer_table`, the kernel in
    :mod:`shprobe.kernels.transfer`) and turned into the lighting's frame by the SH rotation
    of the shading frame (:mod:`shprobe.kernels.rotation`).
``AUTO`` (the default)
    ``SH_TRANSFER`` at roughness from :func:`auto_roughness` up, ``SPLIT_SUM`` below. The
    transfer sees only the bands of the lobe the lighting's order holds; while those hold
    less than :data:`AUTO_ENERGY_SHARE` of the lobe's energy the missing part rings, and the
    split sum, whose normalised lobe degrades gracefully, measures better (docs/accuracy.md).

In a constant environment ``L = c`` the models return (``F0 = 1`` below): ``SPLIT_SUM``,
``SPLIT_SUM_DOMINANT`` and ``SH_TRANSFER`` ``c (A + B) = c integral f cos``, the truth;
``COSINE_PREFILTER`` ``c Lambda_0 (A' + B')`` with ``Lambda_0 = integral K max(0, r.l)``;
``SEED`` ``pi c (A' + B') = pi c integral f``. docs/accuracy.md derives these.

The zonal lobes' per-band factors ``Lambda_l`` are integrated in float64
(:func:`lobe_zonal_f64`) and tabulated over roughness (:func:`lobe_table`); the DFG and
transfer tables are computed by Warp kernels, kept in memory per device and, with
``disk_cache=True`` (or ``$SHPROBE_DISK_CACHE=1``), under ``$SHPROBE_CACHE_DIR`` (default
``~/.cache/shprobe``).
"""

from __future__ import annotations

import enum
import functools
import math
import os
from pathlib import Path
from typing import Callable

import numpy as np
import warp as wp
from numpy.typing import ArrayLike

from ._arrays import DeviceLike, as_enum, check_array, launch_split, resolve_device
from ._io import atomic_path
from .errors import InvalidArgumentError
from .kernels import dfg as kdfg
from .kernels import transfer as ktransfer
from .sh import eval_basis_f64
from .sh.projection import check_order

__all__ = [
    "GlossyModel",
    "DFG_SIZE",
    "DFG_SAMPLES",
    "LOBE_ROWS",
    "TRANSFER_SIZE",
    "TRANSFER_SAMPLES",
    "lobe_zonal_f64",
    "lobe_table",
    "dfg_table",
    "dfg_table_f64",
    "dfg_lookup_f64",
    "dfg_scaled",
    "lookup_table",
    "transfer_table",
    "transfer_rows_f64",
    "transfer_lookup_f64",
    "furnace_glossy_f64",
    "lobe_energy_share",
    "auto_roughness",
    "AUTO_ENERGY_SHARE",
]

#: Nodes per axis of the DFG table (n.v x roughness).
DFG_SIZE = 32
#: Lattice samples per DFG node.
DFG_SAMPLES = 32768
#: Smallest n.v the tables hold and the shading uses (as :data:`shprobe.kernels.dfg.MIN_N_DOT_V`).
MIN_N_DOT_V = 1.0e-4
#: Roughness rows of the tabulated lobe factors.
LOBE_ROWS = 256
#: Nodes per axis of the transfer table (n.v x roughness).
TRANSFER_SIZE = 32
#: Lattice samples per transfer node.
TRANSFER_SAMPLES = 16384
_CACHE_VERSION = 5  # 5: float64 sampling; 4: tables on nodes i / (size - 1) with both ends


class GlossyModel(str, enum.Enum):
    """How the glossy term is formed from the radiance SH (see the module docstring)."""

    SPLIT_SUM = "split_sum"
    """Normalised GGX lobe about the reflection for the radiance; the DFG table of ``f cos``."""
    SPLIT_SUM_DOMINANT = "split_sum_dominant"
    """:attr:`SPLIT_SUM` looked up along Frostbite's dominant direction instead of the reflection."""
    COSINE_PREFILTER = "cosine_prefilter"
    """Cosine-weighted lobe for the radiance; the table integrates ``f`` without ``n.l``."""
    SEED = "seed"
    """``E(n)`` times the table of ``integral f`` without the cosine."""
    SH_TRANSFER = "sh_transfer"
    """The SH projection of ``f max(0, n.l)``, rotated to the shading frame, dotted with the radiance SH."""
    AUTO = "auto"
    """Per point: :attr:`SH_TRANSFER` where the lighting's order holds the lobe (:func:`auto_roughness`),
    :attr:`SPLIT_SUM` below."""


#: Share of the lobe's energy the lighting's bands must hold for AUTO to use the transfer.
AUTO_ENERGY_SHARE = 0.95

#: Models whose DFG table integrates ``f`` without the cosine.
_WITHOUT_COSINE = {GlossyModel.COSINE_PREFILTER, GlossyModel.SEED}


def _cache_dir() -> Path:
    return Path(os.environ.get("SHPROBE_CACHE_DIR") or Path.home() / ".cache" / "shprobe")


_table_memory: dict[tuple, np.ndarray] = {}


def _cached_table(name: str, shape: tuple, device, disk_cache: bool | None,
                  compute: Callable[[wp.context.Device], np.ndarray]) -> np.ndarray:
    """A float32 table ``shape`` computed on ``device`` once per process (and on disk when asked); read-only."""
    if disk_cache is None:
        disk_cache = os.environ.get("SHPROBE_DISK_CACHE") == "1"
    dev = resolve_device(device)
    key = (str(dev), name)
    hit = _table_memory.get(key)
    if hit is not None:
        return hit
    host = None
    path = _cache_dir() / f"{name}-v{_CACHE_VERSION}.npy"
    if disk_cache and path.is_file():
        try:
            a = np.load(path, allow_pickle=False)
            if a.shape == shape and a.dtype == np.float32 and np.all(np.isfinite(a)):
                host = a
        except (OSError, ValueError):
            host = None  # an unreadable cache entry is recomputed and rewritten
    if host is None:
        host = np.ascontiguousarray(compute(dev), dtype=np.float32)
        if disk_cache:
            try:
                with atomic_path(path, suffix=".npy") as tmp:
                    np.save(tmp, host)
            except OSError:
                pass  # the cache is an optimisation; an unwritable one is not an error
    host.setflags(write=False)
    _table_memory[key] = host
    return host


def _check_size(name: str, v, lo: int) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
        raise InvalidArgumentError(name, f"must be an integer >= {lo}, got {v!r}")
    return int(v)


# --------------------------------------------------------------------------- zonal lobes


@functools.lru_cache(maxsize=None)
def _lobe_nodes() -> tuple[np.ndarray, np.ndarray]:
    """Nodes and weights on t in [0, 1]: Gauss-Legendre on geometric sub-intervals (dense near 0)."""
    edges = np.concatenate([[0.0], np.geomspace(1e-16, 1.0, 96)])
    x, w = np.polynomial.legendre.leggauss(24)
    lo, hi = edges[:-1, None], edges[1:, None]
    t = 0.5 * (hi - lo) * x[None, :] + 0.5 * (hi + lo)
    return t.reshape(-1), (0.5 * (hi - lo) * w[None, :]).reshape(-1)


def _legendre(order: int, x: np.ndarray) -> np.ndarray:
    """``P_l(x)`` for ``l = 0..order``, ``[order+1, ...]``."""
    out = np.empty((order + 1,) + x.shape)
    out[0] = 1.0
    if order >= 1:
        out[1] = x
    for l in range(2, order + 1):
        out[l] = ((2 * l - 1) * x * out[l - 1] - (l - 1) * out[l - 2]) / l
    return out


def lobe_zonal_f64(roughness: ArrayLike, order: int, *, model: GlossyModel | str = GlossyModel.SPLIT_SUM) -> np.ndarray:
    """Per-band factors ``Lambda_l`` ``[M, order+1]`` (float64) of the glossy lobe at roughness ``[M]``.

    ``Lambda_l = integral K(l) P_l(r.l) dl``. Drawing ``h`` from ``D(h)(n.h)`` by the
    sampling variable ``t = 1 - u1`` in [0, 1], ``cos^2(theta_h) = t / (alpha^2 + t (1 -
    alpha^2))`` and ``r.l = cos(2 theta_h)``, so ``Lambda_l = integral_0^1 P_l(cos 2theta_h)
    [max(0, cos 2theta_h)] dt`` (the bracket for ``COSINE_PREFILTER``).
    """
    model = as_enum(GlossyModel, model, "model")
    rough = np.atleast_1d(check_array("roughness", roughness)).astype(np.float64)
    if rough.ndim != 1 or np.any(rough < 0) or np.any(rough > 1):
        raise InvalidArgumentError("roughness", "must be values in [0, 1]")
    t, w = _lobe_nodes()
    a2 = (rough**2)[:, None] ** 2
    c2 = t[None, :] / (a2 + t[None, :] * (1.0 - a2))
    cos_rl = np.clip(2.0 * c2 - 1.0, -1.0, 1.0)  # [M, T]
    p = _legendre(int(order), cos_rl)  # [L+1, M, T]
    if model is GlossyModel.COSINE_PREFILTER:
        p = p * np.maximum(cos_rl, 0.0)[None]
    return np.einsum("lmt,t->ml", p, w)


@functools.lru_cache(maxsize=None)
def _lobe_table_cached(order: int, model: GlossyModel, rows: int) -> np.ndarray:
    table = lobe_zonal_f64(np.linspace(0.0, 1.0, rows), order, model=model)
    table.setflags(write=False)
    return table


def lobe_table(order: int, *, model: GlossyModel | str = GlossyModel.SPLIT_SUM, rows: int = LOBE_ROWS) -> np.ndarray:
    """``Lambda_l`` ``[rows, order+1]`` float64 at roughness ``j / (rows - 1)`` (read-only, cached)."""
    if rows < 2:
        raise InvalidArgumentError("rows", f"must be at least 2, got {rows}")
    model = as_enum(GlossyModel, model, "model")
    lobe = GlossyModel.COSINE_PREFILTER if model is GlossyModel.COSINE_PREFILTER else GlossyModel.SPLIT_SUM
    return _lobe_table_cached(int(order), lobe, int(rows))



# --------------------------------------------------------------------------- DFG table


def dfg_table(*, model: GlossyModel | str = GlossyModel.SPLIT_SUM, size: int = DFG_SIZE, samples: int = DFG_SAMPLES,
              device: DeviceLike = None, disk_cache: bool | None = None) -> np.ndarray:
    """The DFG table ``[size, size, 2]`` float32: ``(A, B)`` at ``n.v = i/(size-1)`` (at least 1e-4), roughness
    ``j/(size-1)``.

    With the cosine (``integral f cos``) for :attr:`GlossyModel.SPLIT_SUM`,
    :attr:`~GlossyModel.SPLIT_SUM_DOMINANT` and :attr:`~GlossyModel.SH_TRANSFER`, without it
    (``integral f``) for :attr:`~GlossyModel.COSINE_PREFILTER` and :attr:`~GlossyModel.SEED`.
    Computed by a Warp kernel on ``device`` once per process (and read from / written to the
    disk cache when ``disk_cache``; None: when ``$SHPROBE_DISK_CACHE`` is ``1``). Read-only.
    """
    model = as_enum(GlossyModel, model, "model")
    size = _check_size("size", size, 2)
    samples = _check_size("samples", samples, 1)
    cosine = model not in _WITHOUT_COSINE

    def compute(dev):
        table = wp.empty((size, size), dtype=wp.vec2, device=dev)
        launch_split(kdfg.dfg_kernel, size * size, [size, samples, int(cosine)], [table], device=dev, min_chunk=1)
        return table.numpy()

    name = f"dfg-{'cos' if cosine else 'nocos'}-{size}x{size}-{samples}"
    return _cached_table(name, (size, size, 2), device, disk_cache, compute)


def dfg_table_f64(n_dot_v: ArrayLike, roughness: ArrayLike, *, model: GlossyModel | str = GlossyModel.SPLIT_SUM,
                  resolution: int = 1024) -> np.ndarray:
    """Float64 numpy ``(A, B)`` ``[M, 2]`` at ``(n_dot_v [M], roughness [M])``: the midpoint rule on a
    ``resolution x resolution`` grid of the kernel's sampling variables ``(q, u2)`` (a tensor
    grid, not the kernel's lattice)."""
    model = as_enum(GlossyModel, model, "model")
    nv = np.atleast_1d(np.asarray(n_dot_v, dtype=np.float64))
    rr = np.atleast_1d(np.asarray(roughness, dtype=np.float64))
    u = (np.arange(resolution) + 0.5) / resolution
    qq, u2 = np.meshgrid(u, u, indexing="ij")
    qq, u2 = qq.reshape(-1), u2.reshape(-1)
    t = qq * qq  # 1 - u1, weight 2 q (see shprobe.kernels.dfg)
    out = np.zeros((nv.shape[0], 2))
    for k, (c, r) in enumerate(zip(nv, rr)):
        a = r * r
        a2 = a * a
        cos2 = np.clip(t / np.maximum(a2 + t * (1.0 - a2), 1e-300), 0.0, 1.0)
        ct = np.sqrt(cos2)
        st = np.sqrt(1.0 - cos2)
        phi = 2 * np.pi * u2
        h = np.stack([st * np.cos(phi), st * np.sin(phi), ct], axis=-1)
        v = np.array([math.sqrt(max(0.0, 1 - c * c)), 0.0, c])
        vh = h @ v
        l = 2 * vh[:, None] * h - v
        nl = l[:, 2]
        ok = (nl > 0) & (vh > 0) & (ct > 0)

        def lam(x):
            x2 = np.maximum(x * x, 1e-300)
            return 0.5 * (np.sqrt(1 + a2 * np.maximum(1 - x2, 0) / x2) - 1)

        g = np.where(ok, 1.0 / (1 + lam(c) + lam(np.where(ok, nl, 1.0))) * vh / (np.where(ok, ct, 1.0) * c), 0.0) * 2 * qq
        if model in _WITHOUT_COSINE:
            g = np.where(ok, g / np.where(ok, nl, 1.0), 0.0)
        fc = np.clip(1 - vh, 0, 1) ** 5
        out[k] = [np.mean((1 - fc) * g), np.mean(fc * g)]
    return out


def _bilinear_f64(table, n_dot_v, roughness) -> np.ndarray:
    """Bilinear lookup ``[N, ...]`` in a ``[S, S, ...]`` table between its nodes, clamped, as the kernels do."""
    t = np.asarray(table, dtype=np.float64)
    s = t.shape[0]
    x = np.clip(np.atleast_1d(np.asarray(n_dot_v, np.float64)) * (s - 1), 0, s - 1)
    y = np.clip(np.atleast_1d(np.asarray(roughness, np.float64)) * (s - 1), 0, s - 1)
    i0 = np.minimum(x.astype(np.int64), s - 1)
    j0 = np.minimum(y.astype(np.int64), s - 1)
    i1, j1 = np.minimum(i0 + 1, s - 1), np.minimum(j0 + 1, s - 1)
    tail = (1,) * (t.ndim - 2)
    fx, fy = (x - i0).reshape(-1, *tail), (y - j0).reshape(-1, *tail)
    top = t[i0, j0] * (1 - fy) + t[i0, j1] * fy
    bottom = t[i1, j0] * (1 - fy) + t[i1, j1] * fy
    return top * (1 - fx) + bottom * fx


def dfg_lookup_f64(table: ArrayLike, n_dot_v: ArrayLike, roughness: ArrayLike, *, scaled: bool = False) -> np.ndarray:
    """Bilinear lookup ``[N, 2]`` in a ``[S, S, 2]`` table, as the kernel does (between nodes, clamped);
    ``scaled``: interpolate ``n.v (A, B)`` (:func:`lookup_table`) and divide by ``n.v`` afterwards."""
    if not scaled:
        return _bilinear_f64(table, n_dot_v, roughness)
    nv = np.maximum(np.atleast_1d(np.asarray(n_dot_v, np.float64)), MIN_N_DOT_V)
    return _bilinear_f64(lookup_table(table, True), nv, roughness) / nv[:, None]


def dfg_scaled(model: GlossyModel | str) -> bool:
    """Whether the kernels interpolate ``n.v (A, B)`` for ``model`` (its table integrates ``f`` without the cosine)."""
    return as_enum(GlossyModel, model, "model") in _WITHOUT_COSINE


def lookup_table(table: ArrayLike, scaled: bool) -> np.ndarray:
    """The DFG table as the kernels hold it: ``n.v (A, B)`` per node when ``scaled``."""
    t = np.asarray(table, dtype=np.float64)
    if not scaled:
        return t
    nv = np.maximum(np.arange(t.shape[0]) / (t.shape[0] - 1), MIN_N_DOT_V)
    return t * nv[:, None, None]


# --------------------------------------------------------------------------- SH transfer


def transfer_table(order: int, *, size: int = TRANSFER_SIZE, samples: int = TRANSFER_SAMPLES,
                   device: DeviceLike = None, disk_cache: bool | None = None) -> np.ndarray:
    """The transfer table ``[size, size, 2, coeff_count]`` float32 of ``order``: ``T_1,lm`` and ``T_2,lm``
    (:mod:`shprobe.kernels.transfer`) at ``n.v = i/(size-1)``, roughness ``j/(size-1)``. Read-only,
    cached like :func:`dfg_table`."""
    order = check_order(order)
    size = _check_size("size", size, 2)
    samples = _check_size("samples", samples, 1)
    count = (order + 1) ** 2

    def compute(dev):
        table = wp.zeros((size, size, 2, count), dtype=wp.float32, device=dev)
        launch_split(ktransfer.transfer_table_kernel(order), size * size, [size, samples, count], [table],
                     device=dev, min_chunk=1)
        return table.numpy()

    return _cached_table(f"transfer-o{order}-{size}x{size}-{samples}", (size, size, 2, count), device, disk_cache,
                         compute)


def transfer_lookup_f64(table: ArrayLike, n_dot_v: ArrayLike, roughness: ArrayLike) -> np.ndarray:
    """Bilinear lookup ``[N, 2, coeff_count]`` in a transfer table, as the kernel does."""
    return _bilinear_f64(table, n_dot_v, roughness)


@functools.lru_cache(maxsize=8)
def _hemisphere_nodes(mu_nodes: int, phi_nodes: int) -> tuple[np.ndarray, np.ndarray]:
    """Directions ``[M, 3]`` and weights ``[M]`` of the upper hemisphere: Gauss-Legendre in ``cos(theta)``,
    the midpoint rule in the (periodic) azimuth."""
    x, w = np.polynomial.legendre.leggauss(mu_nodes)
    mu, w_mu = 0.5 * (x + 1.0), 0.5 * w
    phi = (np.arange(phi_nodes) + 0.5) * (2.0 * np.pi / phi_nodes)
    st = np.sqrt(np.maximum(0.0, 1.0 - mu * mu))
    dirs = np.stack([st[:, None] * np.cos(phi)[None], st[:, None] * np.sin(phi)[None],
                     np.broadcast_to(mu[:, None], (mu_nodes, phi_nodes))], axis=-1).reshape(-1, 3)
    weights = np.repeat(w_mu * (2.0 * np.pi / phi_nodes), phi_nodes)
    return dirs, weights


def _ggx_f64(alpha: float, n_dot_v: float, l: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``f max(0, n.l)`` split by Fresnel, ``(f_1 n.l, f_2 n.l)`` ``[M]`` each, for ``v`` in the x-z plane."""
    v = np.array([math.sqrt(max(0.0, 1.0 - n_dot_v**2)), 0.0, n_dot_v])
    h = l + v
    h /= np.linalg.norm(h, axis=1, keepdims=True)
    a2 = alpha * alpha
    d = a2 / (np.pi * (h[:, 2] ** 2 * (a2 - 1.0) + 1.0) ** 2)
    n_l = l[:, 2]

    def lam(c):
        c2 = np.maximum(c * c, 1e-300)
        return 0.5 * (np.sqrt(1.0 + a2 * np.maximum(1.0 - c2, 0.0) / c2) - 1.0)

    g2 = 1.0 / (1.0 + lam(n_dot_v) + lam(n_l))
    spec_cos = d * g2 / (4.0 * n_dot_v)  # f n.l with F = 1
    fc = np.clip(1.0 - h @ v, 0.0, 1.0) ** 5
    return (1.0 - fc) * spec_cos, fc * spec_cos


def transfer_rows_f64(order: int, n_dot_v: ArrayLike, roughness: ArrayLike, *, mu_nodes: int = 512,
                      phi_nodes: int = 1024) -> np.ndarray:
    """Float64 ``[M, 2, coeff_count]`` rows of the transfer table at ``(n_dot_v [M], roughness [M])``,
    by quadrature over reflected directions (not the table's half-vector lattice).

    The lobe is resolved while its width, about ``2 alpha`` radians, spans several nodes: with the
    defaults, roughness >= 0.25.
    """

    nv = np.atleast_1d(np.asarray(n_dot_v, dtype=np.float64))
    rr = np.atleast_1d(np.asarray(roughness, dtype=np.float64))
    dirs, weights = _hemisphere_nodes(int(mu_nodes), int(phi_nodes))
    basis = eval_basis_f64(dirs, order)  # [M, K]
    out = np.empty((nv.size, 2, basis.shape[1]))
    for k, (c, r) in enumerate(zip(nv, rr)):
        f1, f2 = _ggx_f64(r * r, float(c), dirs)
        out[k, 0] = (f1 * weights) @ basis
        out[k, 1] = (f2 * weights) @ basis
    return out


@functools.lru_cache(maxsize=4)
def _unit_interval_nodes(nodes: int) -> tuple[np.ndarray, np.ndarray]:
    x, w = np.polynomial.legendre.leggauss(nodes)
    return 0.5 * (x + 1.0), 0.5 * w


def lobe_energy_share(order: int, roughness: float, *, nodes: int = 1024, bands: int = 96) -> float:
    """Share of the energy ``integral T^2`` of the transfer lobe ``f max(0, n.l)`` at normal view (``F = 1``,
    zonal about ``n``) in bands ``0..order``, by Gauss-Legendre in ``n.l`` and Legendre moments to ``bands``
    (resolved from roughness 0.1 up)."""
    mu, w = _unit_interval_nodes(int(nodes))
    st = np.sqrt(np.maximum(0.0, 1.0 - mu * mu))
    f1, f2 = _ggx_f64(float(roughness) ** 2, 1.0, np.stack([st, np.zeros_like(st), mu], axis=1))
    lobe = f1 + f2
    moments = 2.0 * np.pi * (np.polynomial.legendre.legvander(mu, bands) * (lobe * w)[:, None]).sum(axis=0)
    energy = (2 * np.arange(bands + 1) + 1) / (4.0 * np.pi) * moments**2
    return float(energy[: int(order) + 1].sum() / (2.0 * np.pi * np.sum(lobe * lobe * w)))


@functools.lru_cache(maxsize=None)
def auto_roughness(order: int, share: float = AUTO_ENERGY_SHARE) -> float:
    """The roughness from which :attr:`GlossyModel.AUTO` uses the transfer at ``order``: where bands
    ``0..order`` first hold ``share`` of the lobe's energy (bisection over [0.1, 0.8], where the share
    grows with roughness; inf where it never does: the split sum throughout). L2: 0.65, L4: 0.53."""
    lo, hi = 0.1, 0.8
    if lobe_energy_share(order, hi) < share:
        return math.inf
    if lobe_energy_share(order, lo) >= share:
        return lo
    for _ in range(24):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if lobe_energy_share(order, mid) >= share else (mid, hi)
    return hi


def furnace_glossy_f64(model: GlossyModel | str, n_dot_v: ArrayLike, roughness: ArrayLike, f0: ArrayLike, *,
                       resolution: int = 1024) -> np.ndarray:
    """What ``model`` returns in a constant environment of radiance 1, ``[M, 3]`` (float64), at
    ``(n_dot_v [M], roughness [M])`` with ``f0`` ``[3]`` or ``[M, 3]`` (derived in docs/accuracy.md)."""
    model = as_enum(GlossyModel, model, "model")
    nv = np.atleast_1d(np.asarray(n_dot_v, np.float64))
    rr = np.atleast_1d(np.asarray(roughness, np.float64))
    f0 = np.broadcast_to(np.asarray(f0, np.float64), (nv.size, 3))
    ab = dfg_table_f64(nv, rr, model=model, resolution=resolution)
    value = f0 * ab[:, :1] + ab[:, 1:]
    if model is GlossyModel.SEED:
        return np.pi * value
    if model is GlossyModel.COSINE_PREFILTER:
        return lobe_zonal_f64(rr, 0, model=model)[:, :1] * value
    return value
