"""Shading points from a probe volume: diffuse SH irradiance and a glossy GGX term (Warp kernels).

:func:`shade` returns the outgoing radiance towards the viewer of surface points with
metallic-roughness materials, lit by a :class:`~shprobe.volume.ProbeVolume`:

* **diffuse**: ``base_color (1 - metallic) / pi * E(n)``, ``E`` the blended irradiance of
  :func:`shprobe.query.irradiance` (same weights and options);
* **glossy**: the GGX specular term with ``F0 = lerp(0.04, base_color, metallic)`` in one of
  the models of :class:`~shprobe.glossy.GlossyModel` (split sum, its dominant-direction
  variant, the cosine prefilter, the seed's ``E(n) integral f`` and the exact SH transfer of
  the lobe; :mod:`shprobe.glossy` states each and builds their tables). The diffuse term is
  not scaled by ``1 - F``: the two are simply added.

:func:`shade_f64` is the float64 mirror (the same blend; lobe factors at the exact
roughness; bilinear lookups in the kernels' DFG and transfer tables; the rotation by
:func:`shprobe.sh.rotation_matrix`).
"""

from __future__ import annotations

import enum
from typing import Any

import numpy as np
import warp as wp

from ._arrays import DeviceLike, as_enum, check_array, is_warp_array, launch_split, resolve_device
from .blend import DEFAULT_BLEND, BlendOptions, blend_options
from .launch import (DEFAULT_CHUNK_SIZE, RowKind, VolumeLike, as_volume, check_chunk_size, check_colors,
                     check_fractions, check_points, host_volume, launch_device, prepare_inputs, run_pointwise, upload)
from .query import blend_weights_f64, irradiance, irradiance_f64
from .glossy import (DFG_SAMPLES, DFG_SIZE, LOBE_ROWS, MIN_N_DOT_V, TRANSFER_SIZE, GlossyModel, auto_roughness,
                     dfg_lookup_f64, dfg_scaled,
                     dfg_table, dfg_table_f64, lobe_table, lobe_zonal_f64, lookup_table, transfer_lookup_f64,
                     transfer_table)
from .kernels import shade as kshade
from .scene import orthonormal_frame
from .sh import cosine_lobe_factors, eval_basis_f64, order_of, rotation_matrix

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
    "TRANSFER_SIZE",
    "glossy_variant",
    "shade_tables",
    "prefilter",
    "prefilter_f64",
    "shading_frames_f64",
    "shade",
    "shade_f64",
]

class ShadeMode(str, enum.Enum):
    """Which terms :func:`shade` returns."""

    FULL = "full"
    """Diffuse plus glossy."""
    DIFFUSE = "diffuse"
    """``base_color (1 - metallic) / pi * E``."""
    GLOSSY = "glossy"
    """The glossy term only."""
    IRRADIANCE = "irradiance"
    """The irradiance ``E(n)`` itself (W/m^2), ignoring the material."""


_MODE_INT = {ShadeMode.FULL: kshade.MODE_FULL, ShadeMode.DIFFUSE: kshade.MODE_DIFFUSE,
             ShadeMode.GLOSSY: kshade.MODE_GLOSSY, ShadeMode.IRRADIANCE: kshade.MODE_IRRADIANCE}


# --------------------------------------------------------------------------- device tables


_tables_memory: dict[tuple, tuple] = {}

#: The kernel variant of each glossy model (:mod:`shprobe.kernels.shade`).
_VARIANT = {GlossyModel.SPLIT_SUM: kshade.GLOSSY_ZONAL, GlossyModel.COSINE_PREFILTER: kshade.GLOSSY_ZONAL,
            GlossyModel.SPLIT_SUM_DOMINANT: kshade.GLOSSY_DOMINANT, GlossyModel.SEED: kshade.GLOSSY_SEED,
            GlossyModel.SH_TRANSFER: kshade.GLOSSY_TRANSFER, GlossyModel.AUTO: kshade.GLOSSY_AUTO}


def glossy_variant(model: GlossyModel | str) -> int:
    """The shade kernels' variant (``GLOSSY_ZONAL``, ...) of a :class:`GlossyModel`."""
    return _VARIANT[as_enum(GlossyModel, model, "glossy_model")]


def shade_tables(order: int, *, model: GlossyModel | str = GlossyModel.SPLIT_SUM, device: DeviceLike = None,
                 disk_cache: bool | None = None) -> kshade.ShadeTables:
    """The :class:`~shprobe.kernels.shade.ShadeTables` struct for ``order`` and ``model`` on ``device`` (cached).

    The transfer table (seconds to build at high orders) is built only for the models that use it.
    """
    model = as_enum(GlossyModel, model, "model")
    dev = resolve_device(device)
    key = (str(dev), int(order), model)
    hit = _tables_memory.get(key)
    if hit is not None:
        return hit[0]
    scaled = dfg_scaled(model)
    dfg = lookup_table(dfg_table(model=model, device=dev, disk_cache=disk_cache), scaled)
    keep = [wp.array(dfg.astype(np.float32), dtype=wp.vec2, device=dev),
            wp.array(lobe_table(order, model=model).astype(np.float32), dtype=wp.float32, device=dev)]
    t = kshade.ShadeTables()
    t.dfg, t.lobe = keep
    t.dfg_size = DFG_SIZE
    t.dfg_scaled = int(scaled)
    t.lobe_rows = LOBE_ROWS
    t.auto_roughness = auto_roughness(order)  # inf at orders that never hold the lobe: the split sum throughout
    if model in (GlossyModel.SH_TRANSFER, GlossyModel.AUTO):
        keep.append(wp.array(transfer_table(order, device=dev, disk_cache=disk_cache), dtype=wp.float32, device=dev))
        t.transfer = keep[-1]
        t.transfer_size = TRANSFER_SIZE
    _tables_memory[key] = (t, keep)
    return t


# --------------------------------------------------------------------------- prefiltered environment


def prefilter(coeffs: Any, dirs: Any, roughness: Any, *, model: GlossyModel | str = GlossyModel.SPLIT_SUM,
              device: DeviceLike = None) -> np.ndarray:
    """Prefiltered radiance ``[N, 3]`` float32 of one radiance SH set ``[coeff_count, 3]`` along ``dirs`` ``[N, 3]``.

    ``sum_lm Lambda_l(roughness) L_lm Y_lm(d)`` with the tabulated lobe of ``model``;
    ``roughness`` scalar or ``[N]`` in [0, 1].
    """
    c = check_array("coeffs", coeffs, shape=(None, 3))
    order = order_of(c.shape[0], "coeffs")
    d = check_points("dirs", dirs, nonzero=True)
    rough = check_fractions("roughness", roughness, d.shape[0])
    dev = resolve_device(device)
    tables = shade_tables(order, model=model, device=dev)
    out = wp.empty(d.shape[0], dtype=wp.vec3, device=dev)
    if d.shape[0]:
        launch_split(kshade.prefilter_kernel(order), d.shape[0],
                     [tables, wp.array(c.astype(np.float32), dtype=wp.vec3, device=dev),
                      wp.array(d.astype(np.float32), dtype=wp.vec3, device=dev),
                      wp.array(rough.astype(np.float32), dtype=wp.float32, device=dev)], [out], device=dev)
    return out.numpy().reshape(-1, 3)


def prefilter_f64(coeffs: Any, dirs: Any, roughness: Any, *,
                  model: GlossyModel | str = GlossyModel.SPLIT_SUM) -> np.ndarray:
    """Float64 :func:`prefilter` with the lobe factors integrated at the exact roughness."""
    c = check_array("coeffs", coeffs, shape=(None, 3))
    order = order_of(c.shape[0], "coeffs")
    d = check_points("dirs", dirs, nonzero=True)
    rough = check_fractions("roughness", roughness, d.shape[0])
    lam = lobe_zonal_f64(rough, order, model=model)  # [N, L+1]
    lam_k = np.repeat(lam, 2 * np.arange(order + 1) + 1, axis=1)
    return (eval_basis_f64(d, order) * lam_k) @ c


# --------------------------------------------------------------------------- shading


def shade(
    volume: VolumeLike,
    points: Any,
    normals: Any,
    view_dirs: Any,
    base_color: Any,
    roughness: Any,
    metallic: Any,
    *,
    mode: ShadeMode | str = ShadeMode.FULL,
    glossy_model: GlossyModel | str = GlossyModel.AUTO,
    blend: BlendOptions = DEFAULT_BLEND,
    device: DeviceLike = None,
    threads: int | None = None,
    chunk_size: int = DEFAULT_CHUNK_SIZE,
    **deprecated: Any,
) -> np.ndarray | wp.array:
    """Outgoing radiance ``[N, 3]`` (float32, W/(sr m^2)) towards ``view_dirs`` of points lit by ``volume``.

    ``points``, ``normals``, ``view_dirs`` (towards the viewer) ``[N, 3]``; ``base_color``
    ``[3]`` or ``[N, 3]`` linear RGB; ``roughness`` and ``metallic`` scalars or ``[N]`` in
    [0, 1]. ``mode`` a :class:`ShadeMode`, ``glossy_model`` a :class:`GlossyModel`; ``blend``
    the :class:`~shprobe.blend.BlendOptions` of :func:`shprobe.query.irradiance` (its old
    keywords work, deprecated), ``device``, ``threads`` and ``chunk_size`` as there. Warp inputs
    (all seven arrays as float32 device arrays: ``vec3`` for the vectors and colours,
    ``float32`` for roughness and metallic) are used without copies and give a Warp result.

    A volume that stores an irradiance encoding (:func:`shprobe.volume.encode_volume`) takes its
    irradiance, and so the diffuse term, from the encoding (:func:`shprobe.query.irradiance`);
    the glossy term always uses its SH coefficients.
    """
    volume = as_volume(volume)
    blend = blend_options(blend, deprecated, "shade")
    mode = as_enum(ShadeMode, mode, "mode")
    glossy_model = as_enum(GlossyModel, glossy_model, "glossy_model")
    where = dict(device=device, threads=threads, chunk_size=chunk_size)
    if volume.encoding is not None and mode is not ShadeMode.GLOSSY:
        return _shade_encoded(volume, points, normals, view_dirs, base_color, roughness, metallic, mode,
                              glossy_model, blend, where)
    return _shade_sh(volume, points, normals, view_dirs, base_color, roughness, metallic, mode, glossy_model, blend,
                     **where)


def _shade_encoded(volume, points, normals, view_dirs, base_color, roughness, metallic, mode: ShadeMode,
                   glossy_model: GlossyModel, blend: BlendOptions, where: dict):
    """:func:`shade` of a volume with an encoding: the irradiance from it, the glossy term from the SH."""
    e = irradiance(volume, points, normals, view_dirs=view_dirs, blend=blend, **where)
    glossy = None
    if mode is ShadeMode.FULL:
        glossy = shade(volume, points, normals, view_dirs, base_color, roughness, metallic, mode=ShadeMode.GLOSSY,
                       glossy_model=glossy_model, blend=blend, **where)
    if is_warp_array(e):
        out = wp.empty_like(e)
        dev = e.device
        if e.shape[0]:
            wp.launch(kshade.encoded_diffuse_kernel, e.shape[0], inputs=[
                e, base_color, metallic, e if glossy is None else glossy, _MODE_INT[mode]], outputs=[out], device=dev)
        return out
    count = e.shape[0]
    if mode is ShadeMode.IRRADIANCE:
        return e
    color = check_colors("base_color", base_color, count)
    metal = check_fractions("metallic", metallic, count)[:, None]
    diffuse = (color * (1.0 - metal) / np.pi * e).astype(np.float32)
    return diffuse if glossy is None else diffuse + glossy


def _shade_sh(volume, points, normals, view_dirs, base_color, roughness, metallic, mode: ShadeMode,
              glossy_model: GlossyModel, blend: BlendOptions, *, device, threads, chunk_size):
    """:func:`shade` from the volume's SH coefficients (the one kernel launch)."""
    chunk_size = check_chunk_size(chunk_size)
    dev = launch_device(device, points, normals, view_dirs, base_color)
    count, arrays, warp_out = prepare_inputs(dev, {
        "points": (points, RowKind.POSITION), "normals": (normals, RowKind.DIRECTION),
        "view_dirs": (view_dirs, RowKind.DIRECTION), "base_color": (base_color, RowKind.COLOR),
        "roughness": (roughness, RowKind.FRACTION), "metallic": (metallic, RowKind.FRACTION)})
    dv = upload(volume, dev)
    data = dv.blend_data(blend, has_view=True)
    tables = shade_tables(dv.order, model=glossy_model, device=dev)
    if count == 0:
        return wp.empty(0, dtype=wp.vec3, device=dev) if warp_out else np.zeros((0, 3), np.float32)
    (out,) = run_pointwise(kshade.shade_kernel(dv.order, glossy_variant(glossy_model)), dev, [data, tables], arrays,
                           [_MODE_INT[mode]], count=count, chunk_size=chunk_size, threads=threads, warp_out=warp_out)
    return out


def shade_f64(volume: VolumeLike, points: Any, normals: Any, view_dirs: Any, base_color: Any, roughness: Any,
              metallic: Any, *,
              mode: ShadeMode | str = ShadeMode.FULL, glossy_model: GlossyModel | str = GlossyModel.AUTO,
              dfg: np.ndarray | None = None, transfer: np.ndarray | None = None, blend: BlendOptions = DEFAULT_BLEND,
              **deprecated: Any) -> np.ndarray:
    """Float64 numpy mirror of :func:`shade`: the same blend, lobe factors at the exact roughness,
    bilinear lookups in ``dfg`` (default: :func:`~shprobe.glossy.dfg_table` of ``glossy_model``) and
    ``transfer`` (default: :func:`~shprobe.glossy.transfer_table` of the volume's order), and the SH
    rotation of :func:`shprobe.sh.rotation_matrix`. ``blend`` as :func:`shade` (its old keywords work,
    deprecated)."""
    blend = blend_options(blend, deprecated, "shade_f64")
    vol = host_volume(as_volume(volume))
    mode = as_enum(ShadeMode, mode, "mode")
    glossy_model = as_enum(GlossyModel, glossy_model, "glossy_model")
    p = check_points("points", points)
    count = p.shape[0]
    n = check_points("normals", normals, count, nonzero=True)
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    wo = check_points("view_dirs", view_dirs, count, nonzero=True)
    wo = wo / np.linalg.norm(wo, axis=1, keepdims=True)
    color = check_colors("base_color", base_color, count)
    rough = check_fractions("roughness", roughness, count)
    metal = check_fractions("metallic", metallic, count)[:, None]
    idx, w = blend_weights_f64(vol, p, n, view_dirs=wo, blend=blend)
    blended = np.einsum("nc,nckm->nkm", w, vol.coefficients.astype(np.float64)[idx])  # [N, K, 3]
    order = vol.order
    reps = 2 * np.arange(order + 1) + 1
    n_local, wo_local = vol.grid.directions_to_local(n), vol.grid.directions_to_local(wo)
    if vol.encoding is not None:  # the irradiance from the encoding, as shade()
        e = irradiance_f64(vol, p, n, view_dirs=wo, blend=blend)
    else:
        ya = eval_basis_f64(n_local, order) * np.repeat(cosine_lobe_factors(order), reps)
        e = np.einsum("nk,nkm->nm", ya, blended)
    if mode is ShadeMode.IRRADIANCE:
        return e
    diffuse = color * (1 - metal) / np.pi * e
    if mode is ShadeMode.DIFFUSE:
        return diffuse
    f0 = 0.04 * (1 - metal) + color * metal
    parts = {glossy_model: np.arange(count)}
    if glossy_model is GlossyModel.AUTO:
        by_transfer = rough >= auto_roughness(order)
        parts = {GlossyModel.SH_TRANSFER: np.nonzero(by_transfer)[0], GlossyModel.SPLIT_SUM: np.nonzero(~by_transfer)[0]}
    spec = np.zeros((count, 3))
    for model, i in parts.items():
        if i.size:
            spec[i] = _glossy_f64(model, blended[i], n_local[i], wo_local[i], e[i], rough[i], f0[i], dfg, transfer)
    return spec if mode is ShadeMode.GLOSSY else spec + diffuse


def _glossy_f64(model, blended, n, wo, e, rough, f0, dfg, transfer) -> np.ndarray:
    """The glossy term ``[N, 3]`` of one model (not AUTO) from blended coefficients ``[N, K, 3]``."""
    if model is GlossyModel.SH_TRANSFER:
        table = transfer_table(order_of(blended.shape[1])) if transfer is None else transfer
        return _transfer_f64(blended, n, wo, rough, f0, table)
    table = dfg_table(model=model) if dfg is None else dfg
    ab = dfg_lookup_f64(table, np.maximum(np.sum(n * wo, axis=1), MIN_N_DOT_V), rough, scaled=dfg_scaled(model))
    scale = f0 * ab[:, :1] + ab[:, 1:]
    if model is GlossyModel.SEED:
        return e * scale
    return _prefiltered_f64(blended, n, wo, rough, model) * scale


def _prefiltered_f64(blended: np.ndarray, n: np.ndarray, wo: np.ndarray, rough: np.ndarray, model) -> np.ndarray:
    """``L_pre(d)`` ``[N, 3]`` of the zonal models: ``d`` the reflection (or the dominant direction)."""
    order = order_of(blended.shape[1])
    d = 2 * np.sum(n * wo, axis=1)[:, None] * n - wo
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    if model is GlossyModel.SPLIT_SUM_DOMINANT:
        alpha = (rough**2)[:, None]
        s = 1.0 - alpha
        d = n + (d - n) * (s * (np.sqrt(s) + alpha))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
    lam = np.repeat(lobe_zonal_f64(rough, order, model=model), 2 * np.arange(order + 1) + 1, axis=1)
    return np.einsum("nk,nkm->nm", eval_basis_f64(d, order) * lam, blended)


def shading_frames_f64(n: np.ndarray, wo: np.ndarray) -> np.ndarray:
    """Rotations ``[N, 3, 3]`` with columns ``(x, y, n)``, ``x`` towards ``wo`` in the tangent plane, as the kernel."""
    x = wo - n * np.sum(n * wo, axis=1, keepdims=True)
    length = np.linalg.norm(x, axis=1, keepdims=True)
    # at normal view any tangent does (the lobe is symmetric about n): the kernel's choice
    x = np.where(length > 1e-6, x / np.maximum(length, 1e-300), orthonormal_frame(n)[0])
    return np.stack([x, np.cross(n, x), n], axis=2)


def _transfer_f64(blended: np.ndarray, n: np.ndarray, wo: np.ndarray, rough: np.ndarray, f0: np.ndarray,
                  table) -> np.ndarray:
    """``sum_lm L_lm (F0 T_1,lm + T_2,lm)`` ``[N, 3]`` with the table rows turned into the lighting's frame."""
    order = order_of(blended.shape[1])
    rows = transfer_lookup_f64(table, np.maximum(np.sum(n * wo, axis=1), MIN_N_DOT_V), rough)  # [N, 2, K]
    frames = shading_frames_f64(n, wo)
    turned = np.stack([rows[i] @ rotation_matrix(frames[i], order).T for i in range(n.shape[0])])
    s1 = np.einsum("nk,nkm->nm", turned[:, 0], blended)
    s2 = np.einsum("nk,nkm->nm", turned[:, 1], blended)
    return f0 * s1 + s2
