"""A probe volume on a device and the cell of it around a point.

:class:`VolumeData` carries one probe volume on a device (built by :func:`shprobe.launch.upload`).
:func:`locate_cell` finds, for a shading point, the biased lookup point (steps 1-2 of
:mod:`shprobe.kernels.interpolate`), the lattice cell around it (:func:`uniform_cell`) or, for an
adaptive volume, the octree leaf (:func:`octree_cell` through :func:`leaf_at`), its eight corner
probes and their trilinear weights as the lanes of a ``vec8f`` (:func:`trilinear_lanes`).
:func:`row_loader` reads the rows of the per-volume tables (16-byte loads on CUDA).
"""

import functools

import warp as wp

wp.set_module_options({"enable_backward": False})

__all__ = [
    "vec8i",
    "vec8f",
    "COINCIDENT_CELLS",
    "CELL_FIELDS",
    "row_loader",
    "VolumeData",
    "cell_index",
    "biased_point",
    "trilinear_lanes",
    "uniform_cell",
    "leaf_at",
    "octree_cell",
    "locate_cell",
    "coincident_squared",
]

#: Distance, in cells of the smallest spacing, under which a probe counts as at the shading point.
COINCIDENT_CELLS = wp.constant(1.0e-4)

vec8i = wp.types.vector(length=8, dtype=wp.int32)
vec8f = wp.types.vector(length=8, dtype=wp.float32)

#: ``vec8f`` rows per lattice cell in the ``cells`` table: corner x, y, z (volume frame,
#: relative to the origin), validity multiplier (the probe's 0/1 validity, or 1 for all
#: eight when none is valid), the four order-1 SH coefficients of the mean hit distance,
#: then the four of the mean squared hit distance. Lane ``c`` is corner ``c``. For a volume
#: with octahedral maps, row 4 holds instead each corner's smallest mean map distance
#: (``VolumeData.map_nearest``) and rows 5-11 are unused.
CELL_FIELDS = 12


@functools.lru_cache(maxsize=None)
def row_loader(row_type):
    """``@wp.func (table: wp.array(dtype=row_type), index: int, quads: int) -> row_type``: row
    ``index`` of a contiguous table of float32 vectors whose length is a multiple of 4, of
    which the caller reads the first ``4 * quads`` floats (pass a constant; on CUDA the rest
    of the row is left zero and unread).

    On CUDA it reads the row as 16-byte vector loads through the read-only cache. Warp's own
    ``table[index]`` copies a vector one 4-byte load per float, and when a warp of 32 threads
    gathers 32 scattered rows, each load instruction can touch 32 cache lines; this issues a
    quarter of the instructions. Tables from ``wp.array`` start 16-byte aligned and their
    rows are multiples of 16 bytes. On the CPU it is the plain copy.
    """
    length = int(row_type._length_)
    if row_type._wp_scalar_type_ is not wp.float32 or length % 4:
        raise ValueError(f"row_loader needs float32 rows of a multiple of 4 floats, got {row_type}")
    snippet = f"""
#if defined(__CUDA_ARCH__)
    const float4* src = reinterpret_cast<const float4*>(table.data + index);
    wp::vec_t<{length}, wp::float32> row;
    #pragma unroll
    for (int q = 0; q < {length // 4}; ++q) {{
        if (q < quads) {{
            const float4 v = __ldg(src + q);
            row.c[4 * q] = v.x;
            row.c[4 * q + 1] = v.y;
            row.c[4 * q + 2] = v.z;
            row.c[4 * q + 3] = v.w;
        }}
    }}
    return row;
#else
    return table.data[index];
#endif
"""

    # one overload per row type (Warp finds a native stub's return type only under this decorator)
    @wp.func_native(snippet)
    def load_row(table: wp.array(dtype=row_type), index: int, quads: int) -> row_type: ...

    return load_row


@wp.struct
class VolumeData:
    to_local: wp.mat33
    """R^T: world directions to the volume's frame."""
    origin: wp.vec3
    """World position of probe (0, 0, 0)'s lattice point."""
    inv_spacing: wp.vec3
    """1 / spacing along the local axes, 1/m."""
    resolution: wp.vec3i
    probe_positions: wp.array(dtype=wp.vec3)
    """[probe_count] baked world positions (lattice point + offset)."""
    probe_local: wp.array(dtype=wp.vec3)
    """[probe_count] the same in the volume's frame relative to ``origin``: R^T (x - origin)."""
    probe_valid: wp.array(dtype=wp.int32)
    """[probe_count] 1 when the probe was baked from its own rays, else 0."""
    coefficients: wp.array2d(dtype=wp.vec3)
    """[probe_count, coeff_count] radiance SH (RGB), volume frame."""
    visibility: wp.array2d(dtype=wp.vec2)
    """[probe_count, 4] order-1 SH of (d, d^2), volume frame."""
    visibility_map: wp.array(dtype=wp.vec2)
    """[probe_count * (map_size + 2)^2] bordered octahedral maps of (d, d^2), volume frame."""
    map_size: int
    """Texels per side of the maps without their border; 0: no maps, ``visibility`` is used."""
    map_nearest: wp.array(dtype=float)
    """[probe_count] the smallest mean distance of each probe's map (with ``map_size > 0``)."""
    normal_bias: float
    view_bias: float
    use_validity: int
    use_backface: int
    use_visibility: int
    octree: int
    """0: a uniform lattice (``resolution`` probes per axis); 1: an octree of leaves (:mod:`shprobe.adaptive`):
    ``inv_spacing`` is then that of the finest lattice, whose ``lookup_res`` cells each name their leaf."""
    lookup_res: wp.vec3i
    """Finest-lattice cells per axis (octree)."""
    leaf_of_cell: wp.array(dtype=wp.int32)
    """[lookup cells] leaf covering each finest cell, x fastest (octree; one entry otherwise)."""
    leaf_origin: wp.array(dtype=wp.vec3)
    """[leaf_count] low corner of each leaf, volume frame relative to ``origin``, metres (octree)."""
    leaf_inv_size: wp.array(dtype=wp.vec3)
    """[leaf_count] 1 / the leaf's size along each local axis, 1/m (octree)."""
    leaf_probes: wp.array(dtype=vec8i)
    """[leaf_count] the leaf's corner probes, corner ``c`` at offsets ``(c & 1, (c >> 1) & 1, (c >> 2) & 1)`` (octree)."""


@wp.func
def _axis_cell(g: float, n: int):
    """Clamped cell corner and fraction along one lattice axis of ``n`` probes."""
    gc = wp.clamp(g, 0.0, float(n - 1))
    b = wp.min(int(wp.floor(gc)), wp.max(n - 2, 0))
    return b, gc - float(b)


@wp.func
def cell_index(vol: VolumeData, bx: int, by: int, bz: int) -> int:
    """Row of cell ``(bx, by, bz)`` (its lowest corner) in a ``cells`` table: ``CELL_FIELDS`` rows per cell."""
    return (bx + wp.max(vol.resolution[0] - 1, 1) * (by + wp.max(vol.resolution[1] - 1, 1) * bz)) * CELL_FIELDS


@wp.func
def biased_point(vol: VolumeData, p: wp.vec3, nl: wp.vec3, wo: wp.vec3):
    """``(pl, pb)``: the point and the biased point in the volume's frame, relative to its origin."""
    # everything in the volume's frame: lengths and dot products are unchanged by the rotation
    pl = vol.to_local * (p - vol.origin)
    pb = pl + nl * vol.normal_bias
    if vol.view_bias != 0.0:
        pb = pb + (vol.to_local * wo) * vol.view_bias
    return pl, pb


@wp.func
def trilinear_lanes(a: wp.vec3) -> vec8f:
    """The eight corners' trilinear weights at fractions ``a`` of a cell."""
    bx0 = 1.0 - a[0]
    by0 = 1.0 - a[1]
    bz0 = 1.0 - a[2]
    return vec8f(bx0 * by0 * bz0, a[0] * by0 * bz0, bx0 * a[1] * bz0, a[0] * a[1] * bz0,
                 bx0 * by0 * a[2], a[0] * by0 * a[2], bx0 * a[1] * a[2], a[0] * a[1] * a[2])


@wp.func
def uniform_cell(vol: VolumeData, pb: wp.vec3):
    """``(row, idx, alpha)`` of the lattice cell around ``pb``: its first ``cells`` table row, its corner
    probes and the point's fractions in it."""
    g = wp.cw_mul(pb, vol.inv_spacing)
    bx, ax = _axis_cell(g[0], vol.resolution[0])
    by, ay = _axis_cell(g[1], vol.resolution[1])
    bz, az = _axis_cell(g[2], vol.resolution[2])
    nx = vol.resolution[0]
    ny = vol.resolution[1]
    x1 = wp.min(bx + 1, nx - 1)
    y1 = wp.min(by + 1, ny - 1)
    z1 = wp.min(bz + 1, vol.resolution[2] - 1)
    r00 = nx * (by + ny * bz)
    r10 = nx * (y1 + ny * bz)
    r01 = nx * (by + ny * z1)
    r11 = nx * (y1 + ny * z1)
    # corner c has offsets (c & 1, (c >> 1) & 1, (c >> 2) & 1)
    idx = vec8i(bx + r00, x1 + r00, bx + r10, x1 + r10, bx + r01, x1 + r01, bx + r11, x1 + r11)
    return cell_index(vol, bx, by, bz), idx, wp.vec3(ax, ay, az)


@wp.func
def leaf_at(vol: VolumeData, pb: wp.vec3) -> int:
    """The octree leaf covering grid-frame point ``pb`` (outside the box: the nearest border leaf)."""
    g = wp.cw_mul(pb, vol.inv_spacing)
    res = vol.lookup_res
    # clamped as floats first: a far point's cell index would overflow int32
    cx = int(wp.floor(wp.clamp(g[0], 0.0, float(res[0] - 1))))
    cy = int(wp.floor(wp.clamp(g[1], 0.0, float(res[1] - 1))))
    cz = int(wp.floor(wp.clamp(g[2], 0.0, float(res[2] - 1))))
    return vol.leaf_of_cell[cx + res[0] * (cy + res[1] * cz)]


@wp.func
def octree_cell(vol: VolumeData, pb: wp.vec3):
    """:func:`uniform_cell` for an octree volume: the leaf around ``pb``, found through the indirection grid."""
    leaf = leaf_at(vol, pb)
    a = wp.cw_mul(pb - vol.leaf_origin[leaf], vol.leaf_inv_size[leaf])
    a = wp.vec3(wp.clamp(a[0], 0.0, 1.0), wp.clamp(a[1], 0.0, 1.0), wp.clamp(a[2], 0.0, 1.0))
    return leaf * CELL_FIELDS, vol.leaf_probes[leaf], a


@wp.func
def locate_cell(vol: VolumeData, p: wp.vec3, nl: wp.vec3, wo: wp.vec3):
    """``(pl, pb, row, idx, tri)``: the point and the biased point in the volume's frame, the cell's first
    ``cells`` table row, its eight probe indices and their trilinear weights (either layout, run-time switch)."""
    pl, pb = biased_point(vol, p, nl, wo)
    row = int(0)
    idx = vec8i()
    a = wp.vec3()
    if vol.octree != 0:
        row, idx, a = octree_cell(vol, pb)
    else:
        row, idx, a = uniform_cell(vol, pb)
    return pl, pb, row, idx, trilinear_lanes(a)


@wp.func
def coincident_squared(vol: VolumeData) -> float:
    near = COINCIDENT_CELLS / wp.max(wp.max(vol.inv_spacing[0], vol.inv_spacing[1]), vol.inv_spacing[2])
    return near * near
