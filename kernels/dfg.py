"""The split-sum DFG table as a Warp kernel (Karis, "Real Shading in Unreal Engine 4", 2013).

For view cosine ``n.v`` and perceptual roughness ``r`` (``alpha = r^2``) the table holds
``(A, B)`` with ``integral f(v, l) cos dl = F0 A + B`` for Schlick's Fresnel, the GGX
distribution and the height-correlated Smith ``G2`` (:mod:`shprobe.kernels.brdf`):

* with the cosine (``include_cosine = 1``): ``A = E[(1 - w) G2 (v.h) / ((n.h)(n.v))]``,
  ``B = E[w G2 (v.h) / ((n.h)(n.v))]`` over half vectors drawn from ``D(h) (n.h)``, with
  ``w = (1 - v.h)^5`` and samples whose ``l = reflect(v, h)`` falls below the surface counted as 0;
* without it (``include_cosine = 0``): the same weights divided by ``n.l``, the integral of
  ``f`` alone.

Node ``(i, j)`` of a ``[size, size]`` table sits at ``n.v = i / (size - 1)`` (at least
:data:`MIN_N_DOT_V`) and ``r = j / (size - 1)``: the nodes include both ends, so the common
roughness 1 and the mirror are looked up, not extrapolated (``A`` falls by 3% between
roughness 0.984 and 1). Each thread integrates one node with ``sample_count`` points
``(q, u2)`` of the rank-1 lattice ``((k + 0.5) / S, frac(k / phi))`` (phi the golden
ratio). The sampling variable is ``1 - u1 = q^2`` (weight ``2 q``): the estimator's weight
grows like ``1 / (n.h)`` in GGX's tail (``u1 -> 1``), an integrable singularity that this
substitution removes, so the lattice converges quickly even at grazing ``n.v``. Samples and
sums are float64 (:mod:`shprobe.kernels.brdf` says why), so the CPU and CUDA tables agree to
float32 rounding.
"""

import warp as wp

from .brdf import ONE, ZERO, ggx_half_from_tail, schlick_weight, smith_g2, smith_g2_over_n_l

wp.set_module_options({"enable_backward": False})

INV_GOLDEN = wp.constant(wp.float64(0.61803398874989484820))
#: Smallest n.v the tables hold and the shading uses (views at or below the horizon shade as grazing).
MIN_N_DOT_V = wp.constant(1.0e-4)


@wp.func
def lattice_point(s: int, count: int) -> wp.vec2d:
    q = (wp.float64(s) + wp.float64(0.5)) / wp.float64(count)
    x = wp.float64(s) * INV_GOLDEN
    return wp.vec2d(q, x - wp.floor(x))


@wp.func
def reflection_sample(alpha: wp.float64, v: wp.vec3d, n_v: wp.float64, s: int, count: int, include_cosine: int):
    """Lattice sample ``s`` of ``count`` (float64): ``(l, g, fc)`` with ``E[(1 - fc) g] = A``, ``E[fc g] = B``.

    ``l`` the reflected direction (``n = +z``), ``g`` the estimator's weight (0 when ``l`` or
    ``h`` falls below the surface) and ``fc`` Schlick's ``(1 - v.h)^5``.
    """
    u = lattice_point(s, count)
    q = u[0]
    h = ggx_half_from_tail(alpha, q * q, (ONE - q) * (ONE + q), u[1])
    v_h = wp.dot(v, h)
    l = h * (wp.float64(2.0) * v_h) - v
    n_l = l[2]
    n_h = h[2]
    g = ZERO
    if n_l > ZERO and v_h > ZERO and n_h > ZERO:
        # without the cosine, G2 / n.l is formed directly: dividing a clamped G2 by a tiny n.l
        # blows single grazing samples up
        g_term = smith_g2(alpha, n_v, n_l)
        if include_cosine == 0:
            g_term = smith_g2_over_n_l(alpha, n_v, n_l)
        g = g_term * v_h / (n_h * n_v) * (wp.float64(2.0) * q)
    return l, g, schlick_weight(v_h)


@wp.func
def table_cell(cell: int, size: int):
    """``(n.v, alpha, v)`` (float64) at node ``cell`` of a ``[size, size]`` table: ``n.v = i / (size - 1)``
    (at least :data:`MIN_N_DOT_V`), roughness ``j / (size - 1)``, ``alpha = roughness^2``."""
    i = cell // size
    j = cell - i * size
    n_v = wp.max(wp.float64(i) / wp.float64(size - 1), wp.float64(MIN_N_DOT_V))
    rough = wp.float64(j) / wp.float64(size - 1)
    v = wp.vec3d(wp.sqrt(wp.max(ZERO, ONE - n_v * n_v)), ZERO, n_v)
    return n_v, rough * rough, v


@wp.func
def table_position(n_v: float, rough: float, size: int):
    """``(i0, j0, i1, j1, fx, fy)``: the nodes around ``(n.v, roughness)`` in a ``[size, size]`` table (nodes
    ``(i, j) / (size - 1)``) and the bilinear fractions, clamped at the ends."""
    x = wp.clamp(n_v * float(size - 1), 0.0, float(size - 1))
    y = wp.clamp(rough * float(size - 1), 0.0, float(size - 1))
    i0 = wp.min(int(x), size - 1)
    j0 = wp.min(int(y), size - 1)
    return i0, j0, wp.min(i0 + 1, size - 1), wp.min(j0 + 1, size - 1), x - float(i0), y - float(j0)


@wp.kernel
def dfg_kernel(
    base: int,
    size: int,
    sample_count: int,
    include_cosine: int,
    table: wp.array2d(dtype=wp.vec2),
):
    """``table[i, j] = (A, B)`` at ``n.v = i / (size - 1)``, roughness ``j / (size - 1)``."""
    cell = base + wp.tid()
    n_v, alpha, v = table_cell(cell, size)
    a = ZERO
    b = ZERO
    for s in range(sample_count):
        l, g, fc = reflection_sample(alpha, v, n_v, s, sample_count, include_cosine)
        a += (ONE - fc) * g
        b += fc * g
    count = wp.float64(sample_count)
    i = cell // size
    table[i, cell - i * size] = wp.vec2(float(a / count), float(b / count))
