"""Shading points from a probe volume: diffuse SH irradiance and glossy split-sum (Warp kernels).

:func:`shade` returns the outgoing radiance towards the viewer of surface points with
metallic-roughness materials, lit by a :class:`~shprobe.volume.ProbeVolume`:

* **diffuse**: ``base_color (1 - metallic) / pi * E(n)``, ``E`` the blended irradiance of
  :func:`shprobe.query.irradiance` (same weights and options);
* **glossy** (Karis, "Real Shading in Unreal Engine 4", SIGGRAPH 2013 course, the split
  sum): ``L_pre(r) * (F0 A + B)``, ``r`` the reflection of the view direction,
  ``F0 = lerp(0.04, base_color, metallic)``, ``(A, B)`` from a DFG table
  (:func:`dfg_table`) and ``L_pre`` the blended radiance SH convolved with a zonal
  approximation of the GGX lobe (:func:`lobe_zonal_f64`). The diffuse term is not scaled
  by ``1 - F``: the two are simply added.

The lobe and the table come in two variants, :class:`GlossyModel`:

``SPLIT_SUM`` (default)
    Prefilter with the normalised GGX lobe of reflected directions under Karis's
    ``n = v = r`` assumption, ``K(l) = D(h) / 4`` with ``h = normalize(r + l)`` (the pdf
    of ``l`` when ``h`` is drawn from ``D(h) (n.h)``; it integrates to 1), and use the DFG
    table of ``integral f cos``. A constant environment prefilters to itself at every
    roughness.
``COSINE_PREFILTER``
    "The cosine kept with the irradiance, a BRDF table without it": prefilter with the
    cosine-weighted lobe ``K(l) max(0, r.l)`` (normalised by ``integral K`` only, so a
    constant environment ``c`` prefilters to ``c <r.l>_K``) and use the table of
    ``integral f`` without the ``n.l`` factor. Under ``n = v = r`` the product matches the
    first variant's; the two differ away from normal incidence, which is what validation
    compares. (At low roughness and grazing views this variant tends to ``F / (n.v)``.)

Both lobes are zonal about ``r``; their per-band factors ``Lambda_l`` (``L_pre,lm =
Lambda_l L_lm``) are integrated numerically in float64 (:func:`lobe_zonal_f64`: the
integral over the GGX sampling variable, where the lobe is smooth, by composite
Gauss-Legendre on a geometric grid) and tabulated over roughness for the kernels
(:func:`lobe_table`, :data:`LOBE_ROWS` rows, linear interpolation). Roughness is
perceptual, ``alpha = roughness^2``. The DFG table uses the height-correlated Smith
``G2`` and Schlick's Fresnel; it is computed by the Warp kernel of
:mod:`shprobe.kernels.dfg`, kept in memory per device and, with ``disk_cache=True`` (or
``$SHPROBE_DISK_CACHE=1``), under ``$SHPROBE_CACHE_DIR`` (default ``~/.cache/shprobe``).
"""

from __future__ import annotations

import enum
import functools
import math
import os
from pathlib import Path

import numpy as np
import warp as wp

from ._arrays import check_array, check_device_array, device_vec3_view, is_warp_array, launch_split, resolve_device
from ._io import atomic_path
from .errors import InvalidArgumentError
from .kernels import dfg as kdfg
from .kernels import shade as kshade
from . import query as q

__all__ = [
    "GlossyModel",
    "ShadeMode",
    "DFG_SIZE",
    "DFG_SAMPLES",
    "LOBE_ROWS",
    "lobe_zonal_f64",
    "lobe_table",
    "dfg_table",
    "dfg_table_f64",
    "dfg_lookup_f64",
    "prefilter",
    "prefilter_f64",
    "shade",
    "shade_f64",
]

#: Cells per axis of the DFG table (n.v x roughness).
DFG_SIZE = 32
#: Lattice samples per DFG cell.
DFG_SAMPLES = 32768
#: Roughness rows of the tabulated lobe factors.
LOBE_ROWS = 256
_DFG_CACHE_VERSION = 2  # 2: G2 / n.l formed directly in kernels/dfg.py


class GlossyModel(str, enum.Enum):
    """How the glossy lobe is split between the prefiltered radiance and the DFG table."""

    SPLIT_SUM = "split_sum"
    """Normalised GGX lobe for the radiance; the table integrates ``f cos``."""
    COSINE_PREFILTER = "cosine_prefilter"
    """Cosine-weighted lobe for the radiance; the table integrates ``f`` without ``n.l``."""


class ShadeMode(str, enum.Enum):
    """Which terms :func:`shade` returns."""

    FULL = "full"
    """Diffuse plus glossy."""
    DIFFUSE = "diffuse"
    """``base_color (1 - metallic) / pi * E``."""
    GLOSSY = "glossy"
    """The split-sum specular term only."""
    IRRADIANCE = "irradiance"
    """The irradiance ``E(n)`` itself (W/m^2), ignoring the material."""


_MODE_INT = {ShadeMode.FULL: kshade.MODE_FULL, ShadeMode.DIFFUSE: kshade.MODE_DIFFUSE,
             ShadeMode.GLOSSY: kshade.MODE_GLOSSY, ShadeMode.IRRADIANCE: kshade.MODE_IRRADIANCE}


def _enum(cls, value, name: str):
    try:
        return value if isinstance(value, cls) else cls(str(value).lower())
    except ValueError:
        raise InvalidArgumentError(name, f"must be one of {[m.value for m in cls]}, got {value!r}") from None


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


def lobe_zonal_f64(roughness, order: int, *, model=GlossyModel.SPLIT_SUM) -> np.ndarray:
    """Per-band factors ``Lambda_l`` ``[M, order+1]`` (float64) of the glossy lobe at roughness ``[M]``.

    ``Lambda_l = integral K(l) P_l(r.l) dl``. Drawing ``h`` from ``D(h)(n.h)`` by the
    sampling variable ``t = 1 - u1`` in [0, 1], ``cos^2(theta_h) = t / (alpha^2 + t (1 -
    alpha^2))`` and ``r.l = cos(2 theta_h)``, so ``Lambda_l = integral_0^1 P_l(cos 2theta_h)
    [max(0, cos 2theta_h)] dt`` (the bracket for ``COSINE_PREFILTER``).
    """
    model = _enum(GlossyModel, model, "model")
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


def lobe_table(order: int, *, model=GlossyModel.SPLIT_SUM, rows: int = LOBE_ROWS) -> np.ndarray:
    """``Lambda_l`` ``[rows, order+1]`` float64 at roughness ``j / (rows - 1)`` (read-only, cached)."""
    if rows < 2:
        raise InvalidArgumentError("rows", f"must be at least 2, got {rows}")
    return _lobe_table_cached(int(order), _enum(GlossyModel, model, "model"), int(rows))


# --------------------------------------------------------------------------- DFG table


_dfg_memory: dict[tuple, tuple[np.ndarray, wp.array]] = {}


def _cache_dir() -> Path:
    return Path(os.environ.get("SHPROBE_CACHE_DIR") or Path.home() / ".cache" / "shprobe")


def _dfg_compute(model: GlossyModel, size: int, samples: int, dev) -> wp.array:
    table = wp.empty((size, size), dtype=wp.vec2, device=dev)
    include = 1 if model is GlossyModel.SPLIT_SUM else 0
    launch_split(kdfg.dfg_kernel, size * size, [size, samples, include], [table], device=dev, min_chunk=1)
    return table


def _dfg(model, size: int, samples: int, device, disk_cache: bool | None) -> tuple[np.ndarray, wp.array]:
    model = _enum(GlossyModel, model, "model")
    if disk_cache is None:
        disk_cache = os.environ.get("SHPROBE_DISK_CACHE") == "1"
    for name, v, lo in (("size", size, 2), ("samples", samples, 1)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
            raise InvalidArgumentError(name, f"must be an integer >= {lo}, got {v!r}")
    dev = resolve_device(device)
    key = (str(dev), model, int(size), int(samples))
    hit = _dfg_memory.get(key)
    if hit is not None:
        return hit
    host = None
    path = _cache_dir() / f"dfg-{model.value}-{size}x{size}-{samples}-v{_DFG_CACHE_VERSION}.npy"
    if disk_cache and path.is_file():
        try:
            a = np.load(path, allow_pickle=False)
            if a.shape == (size, size, 2) and a.dtype == np.float32 and np.all(np.isfinite(a)):
                host = a
        except (OSError, ValueError):
            host = None  # an unreadable cache entry is recomputed and rewritten
    if host is None:
        arr = _dfg_compute(model, int(size), int(samples), dev)
        host = arr.numpy().astype(np.float32)
        if disk_cache:
            try:
                with atomic_path(path, suffix=".npy") as tmp:
                    np.save(tmp, host)
            except OSError:
                pass  # the cache is an optimisation; an unwritable one is not an error
    else:
        arr = wp.array(host, dtype=wp.vec2, device=dev)
    host.setflags(write=False)
    _dfg_memory[key] = (host, arr)
    return host, arr


def dfg_table(*, model=GlossyModel.SPLIT_SUM, size: int = DFG_SIZE, samples: int = DFG_SAMPLES, device=None,
              disk_cache: bool | None = None) -> np.ndarray:
    """The DFG table ``[size, size, 2]`` float32: ``(A, B)`` at ``n.v = (i+0.5)/size``, roughness ``(j+0.5)/size``.

    Computed by a Warp kernel on ``device`` once per process (and read from / written to
    the disk cache when ``disk_cache``; None: when ``$SHPROBE_DISK_CACHE`` is ``1``). Read-only.
    """
    return _dfg(model, size, samples, device, disk_cache)[0]


def dfg_table_f64(n_dot_v, roughness, *, model=GlossyModel.SPLIT_SUM, resolution: int = 1024) -> np.ndarray:
    """Float64 numpy ``(A, B)`` ``[M, 2]`` at ``(n_dot_v [M], roughness [M])``: the midpoint rule on a
    ``resolution x resolution`` grid of the kernel's sampling variables ``(q, u2)`` (a tensor
    grid, not the kernel's lattice)."""
    model = _enum(GlossyModel, model, "model")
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
        if model is GlossyModel.COSINE_PREFILTER:
            g = np.where(ok, g / np.where(ok, nl, 1.0), 0.0)
        fc = np.clip(1 - vh, 0, 1) ** 5
        out[k] = [np.mean((1 - fc) * g), np.mean(fc * g)]
    return out


def dfg_lookup_f64(table, n_dot_v, roughness) -> np.ndarray:
    """Bilinear lookup ``[N, 2]`` in a ``[S, S, 2]`` table, as the kernel does (cell centres, clamped)."""
    t = np.asarray(table, dtype=np.float64)
    s = t.shape[0]
    x = np.clip(np.asarray(n_dot_v, np.float64) * s - 0.5, 0, s - 1)
    y = np.clip(np.asarray(roughness, np.float64) * s - 0.5, 0, s - 1)
    i0 = np.minimum(x.astype(np.int64), s - 1)
    j0 = np.minimum(y.astype(np.int64), s - 1)
    i1, j1 = np.minimum(i0 + 1, s - 1), np.minimum(j0 + 1, s - 1)
    fx, fy = (x - i0)[:, None], (y - j0)[:, None]
    top = t[i0, j0] * (1 - fy) + t[i0, j1] * fy
    bottom = t[i1, j0] * (1 - fy) + t[i1, j1] * fy
    return top * (1 - fx) + bottom * fx


# --------------------------------------------------------------------------- device tables


_tables_memory: dict[tuple, tuple] = {}


def shade_tables(order: int, *, model=GlossyModel.SPLIT_SUM, device=None,
                 disk_cache: bool | None = None) -> kshade.ShadeTables:
    """The :class:`~shprobe.kernels.shade.ShadeTables` struct for ``order`` on ``device`` (cached)."""
    model = _enum(GlossyModel, model, "model")
    dev = resolve_device(device)
    key = (str(dev), int(order), model)
    hit = _tables_memory.get(key)
    if hit is not None:
        return hit[0]
    _, dfg = _dfg(model, DFG_SIZE, DFG_SAMPLES, dev, disk_cache)
    lobe = wp.array(lobe_table(order, model=model).astype(np.float32), dtype=wp.float32, device=dev)
    t = kshade.ShadeTables()
    t.dfg = dfg
    t.dfg_size = DFG_SIZE
    t.lobe = lobe
    t.lobe_rows = LOBE_ROWS
    _tables_memory[key] = (t, dfg, lobe)
    return t


# --------------------------------------------------------------------------- prefiltered environment


def prefilter(coeffs, dirs, roughness, *, model=GlossyModel.SPLIT_SUM, device=None) -> np.ndarray:
    """Prefiltered radiance ``[N, 3]`` float32 of one radiance SH set ``[coeff_count, 3]`` along ``dirs`` ``[N, 3]``.

    ``sum_lm Lambda_l(roughness) L_lm Y_lm(d)`` with the tabulated lobe of ``model``;
    ``roughness`` scalar or ``[N]`` in [0, 1].
    """
    from .sh import order_of

    c = check_array("coeffs", coeffs, shape=(None, 3))
    order = order_of(c.shape[0], "coeffs")
    d = q.check_points("dirs", dirs, nonzero=True)
    rough = _per_point("roughness", roughness, d.shape[0])
    dev = resolve_device(device)
    tables = shade_tables(order, model=model, device=dev)
    out = wp.empty(d.shape[0], dtype=wp.vec3, device=dev)
    if d.shape[0]:
        launch_split(kshade.prefilter_kernel(order), d.shape[0],
                     [tables, wp.array(c.astype(np.float32), dtype=wp.vec3, device=dev),
                      wp.array(d.astype(np.float32), dtype=wp.vec3, device=dev),
                      wp.array(rough.astype(np.float32), dtype=wp.float32, device=dev)], [out], device=dev)
    return out.numpy().reshape(-1, 3)


def prefilter_f64(coeffs, dirs, roughness, *, model=GlossyModel.SPLIT_SUM) -> np.ndarray:
    """Float64 :func:`prefilter` with the lobe factors integrated at the exact roughness."""
    from .sh import eval_basis_f64, order_of

    c = check_array("coeffs", coeffs, shape=(None, 3))
    order = order_of(c.shape[0], "coeffs")
    d = q.check_points("dirs", dirs, nonzero=True)
    rough = _per_point("roughness", roughness, d.shape[0])
    lam = lobe_zonal_f64(rough, order, model=model)  # [N, L+1]
    lam_k = np.repeat(lam, 2 * np.arange(order + 1) + 1, axis=1)
    return (eval_basis_f64(d, order) * lam_k) @ c


# --------------------------------------------------------------------------- shading


def _per_point(name: str, value, count: int, *, lo: float = 0.0, hi: float = 1.0) -> np.ndarray:
    a = check_array(name, value)
    if a.ndim == 0:
        a = np.full(count, float(a))
    if a.shape != (count,):
        raise InvalidArgumentError(name, f"must be a scalar or have shape [{count}], got {list(a.shape)}")
    if np.any(a < lo) or np.any(a > hi):
        raise InvalidArgumentError(name, f"must lie in [{lo}, {hi}]")
    return a


def _colors(name: str, value, count: int) -> np.ndarray:
    a = check_array(name, value)
    if a.shape == (3,):
        a = np.broadcast_to(a, (count, 3))
    if a.shape != (count, 3):
        raise InvalidArgumentError(name, f"must have shape [3] or [{count}, 3], got {list(a.shape)}")
    if np.any(a < 0):
        raise InvalidArgumentError(name, "must be non-negative")
    return np.ascontiguousarray(a)


def shade(
    volume,
    points,
    normals,
    view_dirs,
    base_color,
    roughness,
    metallic,
    *,
    mode=ShadeMode.FULL,
    glossy_model=GlossyModel.SPLIT_SUM,
    normal_bias: float | None = None,
    view_bias: float | None = None,
    validity: bool = True,
    backface: bool = True,
    visibility: bool = True,
    device=None,
    threads: int | None = None,
    chunk_size: int = q.DEFAULT_CHUNK_SIZE,
):
    """Outgoing radiance ``[N, 3]`` (float32, W/(sr m^2)) towards ``view_dirs`` of points lit by ``volume``.

    ``points``, ``normals``, ``view_dirs`` (towards the viewer) ``[N, 3]``; ``base_color``
    ``[3]`` or ``[N, 3]`` linear RGB; ``roughness`` and ``metallic`` scalars or ``[N]`` in
    [0, 1]. ``mode`` a :class:`ShadeMode`, ``glossy_model`` a :class:`GlossyModel`; the
    blend options are those of :func:`shprobe.query.irradiance`. Warp inputs (all seven
    arrays as float32 device arrays: ``vec3`` for the vectors and colours, ``float32`` for
    roughness and metallic) are used without copies and give a Warp result.
    """
    volume = q.as_volume(volume)
    mode = _enum(ShadeMode, mode, "mode")
    glossy_model = _enum(GlossyModel, glossy_model, "glossy_model")
    chunk_size = q._check_chunk(chunk_size)
    dev = q._device_for(device, points, normals, view_dirs, base_color)
    fast = [device_vec3_view(x, dev) for x in (points, normals, view_dirs, base_color)]
    scalars = [x if is_warp_array(x) and x.device == dev and x.dtype == wp.float32 and x.ndim == 1 else None
               for x in (roughness, metallic)]
    warp_out = all(f is not None for f in fast) and all(s is not None for s in scalars)
    if warp_out:
        count = fast[0].shape[0]
        for name, a in zip(("normals", "view_dirs", "base_color", "roughness", "metallic"), fast[1:] + scalars):
            if a.shape[0] != count:
                raise InvalidArgumentError(name, f"must have {count} rows to match points, got {a.shape[0]}")
        for name, a, opts in zip(("points", "normals", "view_dirs", "base_color", "roughness", "metallic"),
                                 fast + scalars, ({}, {"nonzero": True}, {"nonzero": True}, {"lo": 0.0},
                                                  {"lo": 0.0, "hi": 1.0}, {"lo": 0.0, "hi": 1.0})):
            check_device_array(name, a, **opts)
        arrays = {k: (a, t) for k, a, t in zip(
            ("points", "normals", "view_dirs", "base_color", "roughness", "metallic"), fast + scalars,
            (wp.vec3, wp.vec3, wp.vec3, wp.vec3, wp.float32, wp.float32))}
    else:
        p = q.check_points("points", points)
        count = p.shape[0]
        arrays = {
            "points": (p, wp.vec3),
            "normals": (q.check_points("normals", normals, count, nonzero=True), wp.vec3),
            "view_dirs": (q.check_points("view_dirs", view_dirs, count, nonzero=True), wp.vec3),
            "base_color": (_colors("base_color", base_color, count), wp.vec3),
            "roughness": (_per_point("roughness", roughness, count), wp.float32),
            "metallic": (_per_point("metallic", metallic, count), wp.float32),
        }
    nb, vb = q.default_biases(volume, normal_bias, view_bias, visibility=visibility, has_view=True)
    dv = q.upload(volume, dev)
    data = dv.data(normal_bias=nb, view_bias=vb, validity=validity, backface=backface, visibility=visibility)
    tables = shade_tables(dv.order, model=glossy_model, device=dev)
    if count == 0:
        return wp.empty(0, dtype=wp.vec3, device=dev) if warp_out else np.zeros((0, 3), np.float32)
    (out,) = q.run_pointwise(kshade.shade_kernel(dv.order), dev, [data, tables], arrays, [_MODE_INT[mode]],
                             count=count, chunk_size=chunk_size, threads=threads, warp_out=warp_out)
    return out


def shade_f64(volume, points, normals, view_dirs, base_color, roughness, metallic, *, mode=ShadeMode.FULL,
              glossy_model=GlossyModel.SPLIT_SUM, dfg=None, **blend_options) -> np.ndarray:
    """Float64 numpy mirror of :func:`shade`: the same blend, lobe factors at the exact roughness, and
    a bilinear lookup in ``dfg`` (default: :func:`dfg_table` of ``glossy_model``)."""
    from .sh import cosine_lobe_factors, eval_basis_f64

    vol = q._host_volume(q.as_volume(volume))
    mode = _enum(ShadeMode, mode, "mode")
    glossy_model = _enum(GlossyModel, glossy_model, "glossy_model")
    p = q.check_points("points", points)
    count = p.shape[0]
    n = q.check_points("normals", normals, count, nonzero=True)
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    wo = q.check_points("view_dirs", view_dirs, count, nonzero=True)
    wo = wo / np.linalg.norm(wo, axis=1, keepdims=True)
    color = _colors("base_color", base_color, count)
    rough = _per_point("roughness", roughness, count)
    metal = _per_point("metallic", metallic, count)[:, None]
    idx, w = q.blend_weights_f64(vol, p, n, view_dirs=wo, **blend_options)
    coeffs = vol.coefficients.astype(np.float64)[idx]  # [N, 8, K, 3]
    blended = np.einsum("nc,nckm->nkm", w, coeffs)
    order = vol.order
    reps = 2 * np.arange(order + 1) + 1
    ya = eval_basis_f64(vol.grid.directions_to_local(n), order) * np.repeat(cosine_lobe_factors(order), reps)
    e = np.einsum("nk,nkm->nm", ya, blended)
    if mode is ShadeMode.IRRADIANCE:
        return e
    diffuse = color * (1 - metal) / np.pi * e
    if mode is ShadeMode.DIFFUSE:
        return diffuse
    nv = np.maximum(np.sum(n * wo, axis=1), 1e-4)
    r = 2 * np.sum(n * wo, axis=1)[:, None] * n - wo
    r = r / np.linalg.norm(r, axis=1, keepdims=True)
    lam = np.repeat(lobe_zonal_f64(rough, order, model=glossy_model), reps, axis=1)
    yb = eval_basis_f64(vol.grid.directions_to_local(r), order) * lam
    pre = np.einsum("nk,nkm->nm", yb, blended)
    table = dfg_table(model=glossy_model) if dfg is None else dfg
    ab = dfg_lookup_f64(table, nv, rough)
    f0 = 0.04 * (1 - metal) + color * metal
    spec = pre * (f0 * ab[:, :1] + ab[:, 1:])
    return spec if mode is ShadeMode.GLOSSY else spec + diffuse
