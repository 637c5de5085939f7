"""Warp kernels of the least-squares probe fit (:mod:`shprobe.fit`).

The fit solves the normal equations ``H z = A^T e``, ``H = A^T A + R``, by conjugate gradients
preconditioned by ``H``'s ``K x K`` diagonal blocks (block Jacobi), matrix-free, in float64. The
unknowns ``z`` are ``[U * K]`` ``vec3d`` (unknown probe ``u``'s coefficient ``k`` at ``u * K + k``;
RGB in the three lanes: the channels share the matrix and are solved together). ``A`` is stored
by rows, each a linear functional of the blended coefficients at one sample and normal::

    (A z)_r = sum_{e in row r} W_e sum_k g_{r,k} z_{u_e, k}

with ``g_r`` the row's transfer vector (``A_l Y_lm`` at its normal) and ``W_e`` the entry's scaled
blend weight. The rows are a CSR list (``row_start``, ``entry_unknown``, ``entry_weight``) and
the transpose a second one over unknowns (``unknown_start``, ``tentry_row``, ``tentry_weight``),
both built once in numpy, so the adjoint is a gather too: every output sums its own entries in a
fixed order and no float atomics are used, which keeps results bitwise reproducible on CUDA as
on the CPU. ``R`` (:func:`regularise_kernel`) is a per-coefficient diagonal plus a weighted graph
Laplacian over lattice neighbours.

Kernels that depend on the SH order (``K = (order+1)^2`` unrolled) come from small cached
factories; every 1-D kernel takes ``base: int`` first and uses ``base + wp.tid()``
(:func:`shprobe._arrays.launch_split`). Dot products sum fixed blocks of :data:`DOT_BLOCK` values
per thread into float64 partials that the host adds in order.
"""

import functools

import warp as wp

from .blend_weights import corner_weights_local
from .lattice import VolumeData, vec8f, vec8i

wp.set_module_options({"enable_backward": False})

__all__ = [
    "DOT_BLOCK",
    "row_weights_kernel",
    "transfer_vector_type",
    "forward_kernel",
    "adjoint_kernel",
    "regularise_kernel",
    "dot_partials_kernel",
    "axpy_kernel",
    "block_jacobi_kernel",
    "normal_blocks_kernel",
]

#: Values of a dot product summed sequentially by one thread (fixed, so the sums do not depend on the launch).
DOT_BLOCK = wp.constant(256)


@wp.kernel
def row_weights_kernel(
    base: int,
    vol: VolumeData,
    points: wp.array(dtype=wp.vec3),
    normals: wp.array(dtype=wp.vec3),
    idx_out: wp.array(dtype=vec8i),
    w_out: wp.array(dtype=vec8f),
):
    """The blend's eight probe indices and normalised weights at each row's point and (world) normal.

    No view direction: the weights of a query without ``view_dirs``, with ``vol``'s biases and switches.
    """
    i = base + wp.tid()
    nl = vol.to_local * wp.normalize(normals[i])
    idx, w = corner_weights_local(vol, points[i], nl, wp.vec3(0.0))
    idx_out[i] = idx
    w_out[i] = w


@functools.lru_cache(maxsize=None)
def transfer_vector_type(order: int):
    """``vector(length=(order+1)**2, dtype=float64)``: one row's transfer ``A_l Y_lm(n)``."""
    return wp.types.vector(length=(int(order) + 1) ** 2, dtype=wp.float64)


@functools.lru_cache(maxsize=None)
def forward_kernel(order: int):
    """Kernel ``(base, row_start [R+1], entry_unknown [E], entry_weight [E], transfer [R], z [U*K] vec3d)
    -> (out [R] vec3d)``: ``out_r = sum_e W_e g_r . z_{u_e}``."""
    K = (int(order) + 1) ** 2
    vec_t = transfer_vector_type(order)

    def fit_forward(
        base: int,
        row_start: wp.array(dtype=wp.int32),
        entry_unknown: wp.array(dtype=wp.int32),
        entry_weight: wp.array(dtype=wp.float64),
        transfer: wp.array(dtype=vec_t),
        z: wp.array(dtype=wp.vec3d),
        out: wp.array(dtype=wp.vec3d),
    ):
        r = base + wp.tid()
        g = transfer[r]
        acc = wp.vec3d()
        for e in range(row_start[r], row_start[r + 1]):
            first = entry_unknown[e] * K
            value = wp.vec3d()
            for k in range(wp.static(K)):
                value += z[first + k] * g[k]
            acc += value * entry_weight[e]
        out[r] = acc

    return wp.kernel(fit_forward, module="unique", enable_backward=False, name=f"fit_forward_o{order}")


@functools.lru_cache(maxsize=None)
def adjoint_kernel(order: int):
    """Kernel ``(base, unknown_start [U+1], tentry_row [E], tentry_weight [E], transfer [R], y [R] vec3d)
    -> (out [U*K] vec3d)``: ``A^T y``, each unknown gathering its entries in row order."""
    K = (int(order) + 1) ** 2
    vec_t = transfer_vector_type(order)

    def fit_adjoint(
        base: int,
        unknown_start: wp.array(dtype=wp.int32),
        tentry_row: wp.array(dtype=wp.int32),
        tentry_weight: wp.array(dtype=wp.float64),
        transfer: wp.array(dtype=vec_t),
        y: wp.array(dtype=wp.vec3d),
        out: wp.array(dtype=wp.vec3d),
    ):
        u = base + wp.tid()
        # one K-vector per channel, so each entry reads its row's transfer once
        acc_r = vec_t()
        acc_g = vec_t()
        acc_b = vec_t()
        for e in range(unknown_start[u], unknown_start[u + 1]):
            r = tentry_row[e]
            g = transfer[r] * tentry_weight[e]
            v = y[r]
            acc_r += g * v[0]
            acc_g += g * v[1]
            acc_b += g * v[2]
        for k in range(wp.static(K)):
            out[u * K + k] = wp.vec3d(acc_r[k], acc_g[k], acc_b[k])

    return wp.kernel(fit_adjoint, module="unique", enable_backward=False, name=f"fit_adjoint_o{order}")


@functools.lru_cache(maxsize=None)
def regularise_kernel(order: int):
    """Kernel ``(base, z [U*K], aty [U*K], prior [K], smooth [K], neighbour_start [U+1], neighbour [N],
    neighbour_weight [N]) -> (out [U*K] vec3d)``:
    ``out = aty + prior_k z_uk + smooth_k sum_v n_uv (z_uk - z_vk)`` (``H z`` when ``aty = A^T A z``)."""
    K = (int(order) + 1) ** 2

    def fit_regularise(
        base: int,
        z: wp.array(dtype=wp.vec3d),
        aty: wp.array(dtype=wp.vec3d),
        prior: wp.array(dtype=wp.float64),
        smooth: wp.array(dtype=wp.float64),
        neighbour_start: wp.array(dtype=wp.int32),
        neighbour: wp.array(dtype=wp.int32),
        neighbour_weight: wp.array(dtype=wp.float64),
        out: wp.array(dtype=wp.vec3d),
    ):
        u = base + wp.tid()
        lo = neighbour_start[u]
        hi = neighbour_start[u + 1]
        for k in range(wp.static(K)):
            i = u * K + k
            zi = z[i]
            diff = wp.vec3d()
            for e in range(lo, hi):
                diff += (zi - z[neighbour[e] * K + k]) * neighbour_weight[e]
            out[i] = aty[i] + zi * prior[k] + diff * smooth[k]

    return wp.kernel(fit_regularise, module="unique", enable_backward=False, name=f"fit_regularise_o{order}")


@wp.kernel
def dot_partials_kernel(
    base: int,
    a: wp.array(dtype=wp.vec3d),
    b: wp.array(dtype=wp.vec3d),
    count: int,
    out: wp.array(dtype=wp.vec3d),
):
    """``out_t = sum_{i in block t} a_i * b_i`` per channel, blocks of :data:`DOT_BLOCK` values in order."""
    t = base + wp.tid()
    lo = t * DOT_BLOCK
    hi = wp.min(lo + DOT_BLOCK, count)
    acc = wp.vec3d()
    for i in range(lo, hi):
        acc += wp.cw_mul(a[i], b[i])
    out[t] = acc


@wp.kernel
def axpy_kernel(
    base: int,
    x: wp.array(dtype=wp.vec3d),
    y: wp.array(dtype=wp.vec3d),
    scale: wp.vec3d,
    out: wp.array(dtype=wp.vec3d),
):
    """``out = x + scale * y`` per channel (``out`` may be ``x``)."""
    i = base + wp.tid()
    out[i] = x[i] + wp.cw_mul(scale, y[i])


@functools.lru_cache(maxsize=None)
def block_jacobi_kernel(order: int):
    """Kernel ``(base, r [U*K] vec3d, blocks [U*K*K] float64) -> (out [U*K] vec3d)``: ``out_u = M_u r_u``
    with ``M_u`` the inverse of unknown ``u``'s ``K x K`` diagonal block of the normal matrix (row-major),
    the same for the three channels (block-Jacobi preconditioner)."""
    K = (int(order) + 1) ** 2

    def fit_block_jacobi(
        base: int,
        r: wp.array(dtype=wp.vec3d),
        blocks: wp.array(dtype=wp.float64),
        out: wp.array(dtype=wp.vec3d),
    ):
        u = base + wp.tid()
        first = u * K
        for i in range(wp.static(K)):
            acc = wp.vec3d()
            row = (first + i) * K
            for j in range(wp.static(K)):
                acc += r[first + j] * blocks[row + j]
            out[first + i] = acc

    return wp.kernel(fit_block_jacobi, module="unique", enable_backward=False, name=f"fit_block_jacobi_o{order}")


@functools.lru_cache(maxsize=None)
def normal_blocks_kernel(order: int):
    """Kernel ``(base, unknown_start [U+1], tentry_row [E], tentry_weight [E], transfer [R], regulariser [U*K])
    -> (out [U*K*K] float64)``: unknown ``u``'s ``K x K`` diagonal block of the normal matrix, row-major:
    ``sum_e W_e^2 g_r g_r^T`` over its entries plus ``diag(regulariser_u)``."""
    K = (int(order) + 1) ** 2
    vec_t = transfer_vector_type(order)

    def fit_normal_blocks(
        base: int,
        unknown_start: wp.array(dtype=wp.int32),
        tentry_row: wp.array(dtype=wp.int32),
        tentry_weight: wp.array(dtype=wp.float64),
        transfer: wp.array(dtype=vec_t),
        regulariser: wp.array(dtype=wp.float64),
        out: wp.array(dtype=wp.float64),
    ):
        u = base + wp.tid()
        lo = unknown_start[u]
        hi = unknown_start[u + 1]
        for i in range(wp.static(K)):
            row = vec_t()
            for e in range(lo, hi):
                g = transfer[tentry_row[e]]
                w = tentry_weight[e]
                row += g * (w * w * g[i])
            row[i] = row[i] + regulariser[u * K + i]
            for j in range(wp.static(K)):
                out[(u * K + i) * K + j] = row[j]

    return wp.kernel(fit_normal_blocks, module="unique", enable_backward=False, name=f"fit_normal_blocks_o{order}")
