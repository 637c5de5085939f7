"""The eight corner probes' blend weights at a point (step 3 of :mod:`shprobe.kernels.interpolate`).

:func:`corner_weights` / :func:`corner_weights_local` switch the weights at run time and read
the per-probe arrays (the shading, render and fit kernels); :func:`corner_weights_func` builds
them with the switches fixed and the corners read from a ``cells`` table (the irradiance query).
Both give the same weights: they share the lane helpers (:func:`backface_lanes`, the visibility
lanes of :mod:`shprobe.kernels.visibility`, :func:`crushed`, :func:`normalised`).
"""

import functools

import warp as wp

from .lattice import (VolumeData, biased_point, coincident_squared, locate_cell, octree_cell, row_loader,
                      trilinear_lanes, uniform_cell, vec8f)
from .visibility import map_visibility_lanes, moment_visibility_lanes, sh_visibility_lanes

wp.set_module_options({"enable_backward": False})

__all__ = [
    "TRILINEAR_FLOOR",
    "CRUSH_THRESHOLD",
    "backface_lanes",
    "crushed",
    "normalised",
    "corner_weights",
    "corner_weights_local",
    "corner_weights_func",
    "weights_tag",
]

#: Floor of the trilinear factor when back-face or visibility weighting is on (DDGI uses 0.001).
TRILINEAR_FLOOR = wp.constant(1.0e-4)
#: DDGI's threshold below which a weight is crushed (w -> w^3 / threshold^2).
CRUSH_THRESHOLD = wp.constant(0.2)
INV_CRUSH_SQUARED = wp.constant(25.0)  # 1 / CRUSH_THRESHOLD^2


@wp.func
def backface_lanes(px: vec8f, py: vec8f, pz: vec8f, pl: wp.vec3, nl: wp.vec3, near2: float) -> vec8f:
    """``((cos + 1) / 2)^2 + 0.2`` per corner, ``cos`` between ``n`` and the direction to the probe.

    A probe at the point itself (closer than :data:`COINCIDENT_CELLS` cells) has no direction: it faces the point.
    """
    tx = px - vec8f(pl[0])
    ty = py - vec8f(pl[1])
    tz = pz - vec8f(pl[2])
    d2 = wp.cw_mul(tx, tx) + wp.cw_mul(ty, ty) + wp.cw_mul(tz, tz)
    s = wp.max(d2, vec8f(1.0e-30))
    for c in range(8):
        s[c] = wp.sqrt(s[c])
    cos_t = wp.cw_div(tx * nl[0] + ty * nl[1] + tz * nl[2], s)
    for c in range(8):
        cos_t[c] = wp.where(d2[c] > near2, cos_t[c], 1.0)
    wrap = (cos_t + vec8f(1.0)) * 0.5
    return wp.cw_mul(wrap, wrap) + vec8f(0.2)


@wp.func
def crushed(shape: vec8f) -> vec8f:
    """DDGI's small-weight crush: floor 1e-6, then ``w < 0.2`` becomes ``w^3 / 0.04``."""
    sc = wp.max(shape, vec8f(1.0e-6))
    small = wp.cw_mul(wp.cw_mul(sc, sc), sc) * INV_CRUSH_SQUARED
    for c in range(8):
        sc[c] = wp.where(sc[c] < CRUSH_THRESHOLD, small[c], sc[c])
    return sc


@wp.func
def normalised(w: vec8f) -> vec8f:
    total = float(0.0)
    for c in range(8):
        total += w[c]
    if total > 0.0:
        return w * (1.0 / total)
    return w


@wp.func
def corner_weights(vol: VolumeData, p: wp.vec3, n: wp.vec3, wo: wp.vec3):
    """Indices and normalised weights ``(vec8i, vec8f)`` of the eight probes blended at ``p``.

    ``n`` unit surface normal, ``wo`` unit direction to the viewer (or zero). World frame.
    """
    return corner_weights_local(vol, p, vol.to_local * n, wo)


@wp.func
def corner_weights_local(vol: VolumeData, p: wp.vec3, nl: wp.vec3, wo: wp.vec3):
    """:func:`corner_weights` with the normal already in the volume's frame (``nl = R^T n``).

    The weights switched at run time by ``vol.use_*``, read from the per-probe arrays.
    """
    pl, pb, row, idx, w = locate_cell(vol, p, nl, wo)
    shaped = vol.use_backface != 0 or vol.use_visibility != 0
    if shaped:
        w = wp.max(w, vec8f(TRILINEAR_FLOOR))
    if vol.use_validity != 0:
        any_valid = int(0)
        valid = vec8f()
        for c in range(8):
            v = vol.probe_valid[idx[c]]
            any_valid = any_valid | v
            valid[c] = float(v)
        if any_valid != 0:
            w = wp.cw_mul(w, valid)
    if shaped:
        px = vec8f()
        py = vec8f()
        pz = vec8f()
        for c in range(8):
            x = vol.probe_local[idx[c]]
            px[c] = x[0]
            py[c] = x[1]
            pz[c] = x[2]
        shape = vec8f(1.0)
        if vol.use_backface != 0:
            shape = backface_lanes(px, py, pz, pl, nl, coincident_squared(vol))
        if vol.use_visibility != 0:
            if vol.map_size > 0:
                nearest = vec8f()
                for c in range(8):
                    nearest[c] = vol.map_nearest[idx[c]]
                shape = wp.cw_mul(shape, map_visibility_lanes(px, py, pz, pb, vol.visibility_map, idx, vol.map_size,
                                                               nearest))
            else:
                shape = wp.cw_mul(shape, sh_visibility_lanes(vol, idx, px, py, pz, pb))
        w = wp.cw_mul(w, crushed(shape))
    return idx, normalised(w)


@functools.lru_cache(maxsize=None)
def corner_weights_func(validity: bool, backface: bool, visibility: bool, octahedral: bool = False,
                        octree: bool = False):
    """``@wp.func (vol, cells, p, nl, wo) -> (vec8i, vec8f)``: :func:`corner_weights_local` with the
    switches fixed at build time and the corner data read from a ``cells`` table (``[cell_count *
    CELL_FIELDS] vec8f``, see :data:`CELL_FIELDS`; one cell per octree leaf); ``vol.use_*`` and
    ``vol.octree`` are not read. ``octahedral``: the visibility moments come from ``vol.visibility_map``
    (which must then have ``map_size > 0``) instead of the table's order-1 rows. ``octree``: the volume
    is an octree (the leaf is found through ``vol.leaf_of_cell``), else a uniform lattice."""
    validity, backface, visibility, octahedral = bool(validity), bool(backface), bool(visibility), bool(octahedral)
    octree = bool(octree)
    shaped = backface or visibility
    load_cell = row_loader(vec8f)
    CELL_QUADS = 2  # a cell row is read whole: 8 floats

    def weights(vol: VolumeData, cells: wp.array(dtype=vec8f), p: wp.vec3, nl: wp.vec3, wo: wp.vec3):
        pl, pb = biased_point(vol, p, nl, wo)
        if wp.static(octree):
            row, idx, a = octree_cell(vol, pb)
        else:
            row, idx, a = uniform_cell(vol, pb)
        w = trilinear_lanes(a)
        if wp.static(shaped):
            w = wp.max(w, vec8f(TRILINEAR_FLOOR))
        if wp.static(validity):
            w = wp.cw_mul(w, load_cell(cells, row + 3, CELL_QUADS))
        if wp.static(shaped):
            px = load_cell(cells, row, CELL_QUADS)
            py = load_cell(cells, row + 1, CELL_QUADS)
            pz = load_cell(cells, row + 2, CELL_QUADS)
            shape = vec8f(1.0)
            if wp.static(backface):
                shape = backface_lanes(px, py, pz, pl, nl, coincident_squared(vol))
            if wp.static(visibility and octahedral):
                shape = wp.cw_mul(shape, map_visibility_lanes(px, py, pz, pb, vol.visibility_map, idx, vol.map_size,
                                                               load_cell(cells, row + 4, CELL_QUADS)))
            if wp.static(visibility and not octahedral):
                vis = moment_visibility_lanes(px, py, pz, pb,
                                        load_cell(cells, row + 4, CELL_QUADS), load_cell(cells, row + 5, CELL_QUADS),
                                        load_cell(cells, row + 6, CELL_QUADS), load_cell(cells, row + 7, CELL_QUADS),
                                        load_cell(cells, row + 8, CELL_QUADS), load_cell(cells, row + 9, CELL_QUADS),
                                        load_cell(cells, row + 10, CELL_QUADS), load_cell(cells, row + 11, CELL_QUADS))
                shape = wp.cw_mul(shape, vis)
            w = wp.cw_mul(w, crushed(shape))
        if wp.static(validity or shaped):
            w = normalised(w)
        # else: plain trilinear weights, which sum to 1 up to rounding
        return idx, w

    return wp.func(weights, name=f"corner_weights_{weights_tag(validity, backface, visibility, octahedral, octree)}")


def weights_tag(validity: bool, backface: bool, visibility: bool, octahedral: bool = False,
                octree: bool = False) -> str:
    """The name suffix of a :func:`corner_weights_func` variant and of the kernels built on it: ``v1b1s1o0t0``."""
    return (f"v{int(bool(validity))}b{int(bool(backface))}s{int(bool(visibility))}o{int(bool(octahedral))}"
            f"t{int(bool(octree))}")
