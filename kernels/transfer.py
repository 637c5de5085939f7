"""The SH transfer table of the GGX specular lobe as Warp kernels, and its lookup.

In the local frame of a shading point (``n = +z``, the view ``v`` in the x-z plane with
``v.x >= 0``) the glossy transfer function is ``T(l) = f(v, l) max(0, n.l)``, the GGX
specular BRDF (height-correlated Smith ``G2``, Schlick's Fresnel) times the cosine. With the
Fresnel split as in the DFG table, ``f = F0 f_1 + f_2`` (``f_1`` weighted by ``1 - (1 -
v.h)^5``, ``f_2`` by ``(1 - v.h)^5``), the table holds the SH projections of both parts:

    ``T_k,lm(n.v, roughness) = integral f_k(v, l) max(0, n.l) Y_lm(l) dl``,  k = 1, 2,

so that outgoing radiance is ``L_o = sum_lm L_lm (F0 T_1,lm + T_2,lm)`` once the rows are
turned into the frame of the lighting. ``T_k,00 Y_00`` is the DFG table's ``A`` / ``B``.
``T`` is even in ``y``, so the ``m < 0`` coefficients (odd in ``y``) vanish and are stored
as exact zeros.

Node ``(i, j)`` of a ``[size, size, 2, coeff_count]`` table sits at ``n.v = i / (size - 1)``,
roughness ``j / (size - 1)`` (as the DFG table; the same lattice estimator of
:mod:`shprobe.kernels.dfg`, each sample weighted by the basis at the reflected direction).
"""

import functools

import warp as wp

from .brdf import ONE, ZERO
from .dfg import reflection_sample, table_cell, table_position
from .sh import sh_basis_func, sh_vector_type

wp.set_module_options({"enable_backward": False})

__all__ = ["transfer_table_kernel", "transfer_rows_func"]


def _negative_m(order: int) -> list:
    """1 at the flat indices with ``m < 0``, 0 elsewhere."""
    return [1 if m < 0 else 0 for l in range(order + 1) for m in range(-l, l + 1)]


@functools.lru_cache(maxsize=None)
def transfer_table_kernel(order: int):
    """Kernel ``(base, size, sample_count, coeff_count) -> (table [size, size, 2, coeff_count])``, one thread
    per cell."""
    order = int(order)
    COUNT = (order + 1) ** 2
    basis = sh_basis_func(order)
    vec64_t = wp.types.vector(length=COUNT, dtype=wp.float64)
    odd = wp.constant(wp.types.vector(length=COUNT, dtype=wp.int32)(*_negative_m(order)))

    def transfer(base: int, size: int, sample_count: int, count: int, table: wp.array4d(dtype=float)):
        cell = base + wp.tid()
        n_v, alpha, v = table_cell(cell, size)
        t1 = vec64_t()
        t2 = vec64_t()
        for s in range(sample_count):
            l, g, fc = reflection_sample(alpha, v, n_v, s, sample_count, 1)
            if g > ZERO:
                y = basis(wp.vec3(l))
                w1 = (ONE - fc) * g
                w2 = fc * g
                for k in range(count):
                    yk = wp.float64(y[k])
                    t1[k] += w1 * yk
                    t2[k] += w2 * yk
        i = cell // size
        j = cell - i * size
        scale = wp.float64(1.0) / wp.float64(sample_count)
        for k in range(count):
            if odd[k] == 0:
                table[i, j, 0, k] = float(t1[k] * scale)
                table[i, j, 1, k] = float(t2[k] * scale)
            else:
                table[i, j, 0, k] = 0.0
                table[i, j, 1, k] = 0.0

    return wp.kernel(transfer, module="unique", enable_backward=False, name=f"transfer_table_o{order}")


@functools.lru_cache(maxsize=None)
def transfer_rows_func(order: int):
    """``@wp.func (table, size, n_v, rough) -> (vec, vec)``: both rows, bilinear between the nodes (clamped)."""
    vec_t = sh_vector_type(order)
    COUNT = (int(order) + 1) ** 2

    def transfer_rows(table: wp.array4d(dtype=float), size: int, n_v: float, rough: float, count: int):
        i0, j0, i1, j1, fx, fy = table_position(n_v, rough, size)
        w00 = (1.0 - fx) * (1.0 - fy)
        w01 = (1.0 - fx) * fy
        w10 = fx * (1.0 - fy)
        w11 = fx * fy
        t1 = vec_t()
        t2 = vec_t()
        for k in range(count):
            t1[k] = (w00 * table[i0, j0, 0, k] + w01 * table[i0, j1, 0, k]
                     + w10 * table[i1, j0, 0, k] + w11 * table[i1, j1, 0, k])
            t2[k] = (w00 * table[i0, j0, 1, k] + w01 * table[i0, j1, 1, k]
                     + w10 * table[i1, j0, 1, k] + w11 * table[i1, j1, 1, k])
        return t1, t2

    # the coefficient count reaches the loop as an argument so that codegen keeps it a loop
    inner = wp.func(transfer_rows, name=f"transfer_rows_n_o{order}")

    def rows_fixed(table: wp.array4d(dtype=float), size: int, n_v: float, rough: float):
        return inner(table, size, n_v, rough, COUNT)

    return wp.func(rows_fixed, name=f"transfer_rows_o{order}")
