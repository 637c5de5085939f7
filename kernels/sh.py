"""Real spherical harmonics as Warp functions and the kernels of :mod:`shprobe.sh`.

The basis is the one of :mod:`shprobe.conventions` (real, orthonormal, no Condon-Shortley
phase, polynomials in world x, y, z, flat index ``l*(l+1) + m``). Every function here
expects **unit** directions.

Building blocks for other kernels (all factories are cached; call them at import or
set-up time, before the first launch of a kernel that uses them):

``sh_vector_type(order)``
    ``wp.types.vector(length=(order+1)**2, dtype=wp.float32)``, the type every function
    below takes and returns.
``sh_basis_func(order)``
    ``@wp.func (d: wp.vec3) -> sh_vector_type(order)``: all basis values at ``d``.
    Orders 0..3 use hard-coded polynomials (P.-P. Sloan, "Stupid SH Tricks", A1);
    higher orders the normalised associated-Legendre recurrence in z with the
    ``(x + i y)**m`` recurrence for the azimuthal part (P.-P. Sloan, "Efficient
    Spherical Harmonic Evaluation", JCGT 2(2), 2013), so no trigonometry is evaluated.
    Warp vectors of every length needed (81 at order 8) work on CPU and CUDA, so the
    whole basis is one value; :data:`MAX_ORDER` bounds what the host API allows.
``sh_basis_recurrence_func(order)``
    The recurrence for any order (also below 4; used to cross-check the fast path).
``sh_irradiance_func(order)``
    ``@wp.func (coeffs: vec, n: wp.vec3) -> float``: irradiance
    ``E(n) = sum_lm A_l L_lm Y_lm(n)`` of one channel's radiance coefficients ``L_lm``
    (plain projections, not pre-scaled), with the clamped-cosine factors ``A_l``.
``sh_irradiance_rgb_func(order)``
    ``@wp.func (r: vec, g: vec, b: vec, n: wp.vec3) -> wp.vec3``: the same for three
    channels, evaluating the basis once.
``sh_load_func(order)``
    ``@wp.func (coeffs: wp.array3d(dtype=float), set_index: int, channel: int) -> vec``:
    one channel's coefficient vector from a ``[set_count, coeff_count, C]`` array.

Kernels launched by :mod:`shprobe.sh` (1-D, first argument ``base`` for
:func:`shprobe._arrays.launch_split`, thread index ``base + wp.tid()``):
``eval_basis_kernel``, ``project_samples_kernel`` and ``project_latlong_kernel`` (each
thread sums one block of ``block`` samples, :data:`PROJECTION_BLOCK` on the CPU and
:data:`PROJECTION_BLOCK_CUDA` on a GPU, sequentially into its own float64 partial-sum
slot; ``reduce_partials_kernel`` then adds groups of :data:`REDUCE_GROUP` slots in index
order, level after level, until one is left. No atomics: results are bit-identical run
to run and independent of the CPU thread split), ``irradiance_kernel`` (one thread per
normal) and ``rotate_kernel`` (one thread per output coefficient).
"""

import functools
import math

import warp as wp

from .latlong import latlong_to_direction

# No gradients are taken through these kernels; skipping the adjoints saves compile time.
wp.set_module_options({"enable_backward": False})

__all__ = [
    "MAX_ORDER",
    "FAST_PATH_MAX_ORDER",
    "PROJECTION_BLOCK",
    "PROJECTION_BLOCK_CUDA",
    "REDUCE_GROUP",
    "cosine_lobe_factor",
    "sh_vector_type",
    "sh_basis_func",
    "sh_basis_fast_func",
    "sh_basis_recurrence_func",
    "sh_irradiance_func",
    "sh_irradiance_rgb_func",
    "sh_load_func",
    "eval_basis_kernel",
    "project_samples_kernel",
    "project_latlong_kernel",
    "reduce_partials_kernel",
    "irradiance_kernel",
    "rotate_kernel",
]

#: Highest order the host API accepts (81 coefficients).
MAX_ORDER = 8
#: Highest order with a hard-coded polynomial basis.
FAST_PATH_MAX_ORDER = 3
#: Samples (or texels) summed by one CPU thread into one partial-sum slot.
PROJECTION_BLOCK = 256
#: The same on CUDA: smaller blocks give enough threads to fill a GPU.
PROJECTION_BLOCK_CUDA = 32
#: Partial sums added by one thread per level of the reduction.
REDUCE_GROUP = 256

INV_SQRT_4PI = wp.constant(0.28209479177387814)
SQRT2 = wp.constant(1.4142135623730951)
PI = wp.constant(3.14159265358979323846)


def cosine_lobe_factor(l: int) -> float:
    """``A_l``: the clamped-cosine convolution factor of band ``l`` (Ramamoorthi & Hanrahan eq. 8-9).

    ``A_0 = pi``, ``A_1 = 2 pi / 3``, zero for odd ``l > 1`` and, for even ``l``,
    ``2 pi (-1)**(l/2 - 1) / ((l + 2)(l - 1)) * l! / (2**l ((l/2)!)**2)``.
    """
    l = int(l)
    if l == 0:
        return math.pi
    if l == 1:
        return 2.0 * math.pi / 3.0
    if l % 2:
        return 0.0
    h = l // 2
    sign = 1.0 if h % 2 else -1.0  # (-1)**(h - 1)
    return 2.0 * math.pi * sign / ((l + 2) * (l - 1)) * math.comb(l, h) / 2.0**l


@functools.lru_cache(maxsize=None)
def sh_vector_type(order: int):
    """The Warp vector type of ``(order+1)**2`` float32 coefficients."""
    return wp.types.vector(length=(int(order) + 1) ** 2, dtype=wp.float32)


@functools.lru_cache(maxsize=None)
def sh_basis_fast_func(order: int):
    """Hard-coded basis ``@wp.func (d: wp.vec3) -> vec`` for ``order`` 0..3."""
    order = int(order)
    if not 0 <= order <= FAST_PATH_MAX_ORDER:
        raise ValueError(f"the hard-coded basis covers orders 0..{FAST_PATH_MAX_ORDER}, got {order}")
    vec_t = sh_vector_type(order)
    ORDER = order

    def basis(d: wp.vec3) -> vec_t:
        y = vec_t()
        y[0] = 0.28209479177387814
        if wp.static(ORDER >= 1):
            y[1] = 0.48860251190291992 * d[1]
            y[2] = 0.48860251190291992 * d[2]
            y[3] = 0.48860251190291992 * d[0]
        if wp.static(ORDER >= 2):
            xx = d[0] * d[0]
            yy = d[1] * d[1]
            zz = d[2] * d[2]
            y[4] = 1.0925484305920792 * d[0] * d[1]
            y[5] = 1.0925484305920792 * d[1] * d[2]
            y[6] = 0.31539156525252005 * (3.0 * zz - 1.0)
            y[7] = 1.0925484305920792 * d[0] * d[2]
            y[8] = 0.54627421529603959 * (xx - yy)
            if wp.static(ORDER >= 3):
                y[9] = 0.59004358992664352 * d[1] * (3.0 * xx - yy)
                y[10] = 2.8906114426405538 * d[0] * d[1] * d[2]
                y[11] = 0.45704579946446572 * d[1] * (5.0 * zz - 1.0)
                y[12] = 0.37317633259011546 * d[2] * (5.0 * zz - 3.0)
                y[13] = 0.45704579946446572 * d[0] * (5.0 * zz - 1.0)
                y[14] = 1.4453057213202769 * d[2] * (xx - yy)
                y[15] = 0.59004358992664352 * d[0] * (xx - 3.0 * yy)
        return y

    return wp.func(basis, module="unique", name=f"sh_basis_fast_o{order}")


@functools.lru_cache(maxsize=None)
def _recurrence_tables(order: int):
    """Constants of the recurrence as vectors: per (l, m) ``a``, ``b`` at ``l*(l+1)+m``; per m the diagonal step."""
    count = (order + 1) ** 2
    a = [0.0] * count
    b = [0.0] * count
    for m in range(order + 1):
        for l in range(m + 2, order + 1):
            a[l * (l + 1) + m] = math.sqrt((4 * l * l - 1) / (l * l - m * m))
            b[l * (l + 1) + m] = math.sqrt(((l - 1) ** 2 - m * m) / (4 * (l - 1) ** 2 - 1))
    diag_t = wp.types.vector(length=order + 1, dtype=wp.float32)
    # N_m^m = diag[m] N_{m-1}^{m-1} (diag[0] = N_0^0), N_{m+1}^m = sub[m] z N_m^m
    diag = [1.0 / math.sqrt(4.0 * math.pi)] + [math.sqrt((2 * m + 1) / (2 * m)) for m in range(1, order + 1)]
    sub = [math.sqrt(2 * m + 3) for m in range(order + 1)]
    vec_t = sh_vector_type(order)
    return vec_t(*a), vec_t(*b), diag_t(*diag), diag_t(*sub)


@functools.lru_cache(maxsize=None)
def sh_basis_recurrence_func(order: int):
    """Basis ``@wp.func (d: wp.vec3) -> vec`` by recurrence, any ``order`` >= 0.

    With ``N_l^m`` the normalised associated Legendre function divided by
    ``sin(theta)**m`` (a polynomial in z):
    ``N_0^0 = 1/sqrt(4 pi)``, ``N_m^m = sqrt((2m+1)/(2m)) N_{m-1}^{m-1}``,
    ``N_{m+1}^m = sqrt(2m+3) z N_m^m`` and
    ``N_l^m = a (z N_{l-1}^m - b N_{l-2}^m)`` with ``a = sqrt((4l^2-1)/(l^2-m^2))``,
    ``b = sqrt(((l-1)^2-m^2)/(4(l-1)^2-1))``; then
    ``Y_l,+-m = sqrt(2) N_l^m {C_m, S_m}`` with ``C_m + i S_m = (x + i y)**m``.
    The square roots are tabulated at build time and both loops are unrolled (their
    bounds are ``wp.static``), so every index is a constant and the body is multiply-adds.
    """
    order = int(order)
    vec_t = sh_vector_type(order)
    ORDER = order
    a_table, b_table, diag_table, sub_table = _recurrence_tables(order)

    def basis(d: wp.vec3) -> vec_t:
        at = wp.static(a_table)
        bt = wp.static(b_table)
        diag = wp.static(diag_table)
        sub = wp.static(sub_table)
        y = vec_t()
        x = d[0]
        yv = d[1]
        z = d[2]
        pmm = float(1.0)
        cm = float(1.0)
        sm = float(0.0)
        for m in range(wp.static(ORDER + 1)):
            pmm = pmm * diag[m]
            if m > 0:
                c_next = x * cm - yv * sm
                sm = x * sm + yv * cm
                cm = c_next
            p2 = float(0.0)
            p1 = pmm
            for l in range(m, wp.static(ORDER + 1)):
                centre = l * (l + 1)
                p = pmm
                if l == m + 1:
                    p = sub[m] * z * pmm
                elif l > m + 1:
                    p = at[centre + m] * (z * p1 - bt[centre + m] * p2)
                if l > m:
                    p2 = p1
                    p1 = p
                if m == 0:
                    y[centre] = p
                else:
                    y[centre + m] = SQRT2 * p * cm
                    y[centre - m] = SQRT2 * p * sm
        return y

    return wp.func(basis, module="unique", name=f"sh_basis_rec_o{order}")


def sh_basis_func(order: int):
    """The basis ``@wp.func (d: wp.vec3) -> vec`` of ``order``: hard-coded up to 3, recurrence above."""
    order = int(order)
    if order < 0:
        raise ValueError(f"order must be >= 0, got {order}")
    if order <= FAST_PATH_MAX_ORDER:
        return sh_basis_fast_func(order)
    return sh_basis_recurrence_func(order)


@functools.lru_cache(maxsize=None)
def _cosine_lobe_vector(order: int):
    """``A_l`` repeated over each band, as a ``vec`` constant."""
    values = []
    for l in range(order + 1):
        values += [cosine_lobe_factor(l)] * (2 * l + 1)
    return sh_vector_type(order)(*values)


@functools.lru_cache(maxsize=None)
def sh_irradiance_func(order: int):
    """``@wp.func (coeffs: vec, n: wp.vec3) -> float``: ``sum_lm A_l L_lm Y_lm(n)``, unit ``n``."""
    order = int(order)
    vec_t = sh_vector_type(order)
    basis = sh_basis_func(order)
    lobe = _cosine_lobe_vector(order)

    def irradiance(coeffs: vec_t, n: wp.vec3) -> float:
        return wp.dot(wp.cw_mul(coeffs, wp.static(lobe)), basis(n))

    return wp.func(irradiance, module="unique", name=f"sh_irradiance_o{order}")


@functools.lru_cache(maxsize=None)
def sh_irradiance_rgb_func(order: int):
    """``@wp.func (r: vec, g: vec, b: vec, n: wp.vec3) -> wp.vec3``: RGB irradiance at unit ``n``."""
    order = int(order)
    vec_t = sh_vector_type(order)
    basis = sh_basis_func(order)
    lobe = _cosine_lobe_vector(order)

    def irradiance_rgb(r: vec_t, g: vec_t, b: vec_t, n: wp.vec3) -> wp.vec3:
        yl = wp.cw_mul(basis(n), wp.static(lobe))
        return wp.vec3(wp.dot(r, yl), wp.dot(g, yl), wp.dot(b, yl))

    return wp.func(irradiance_rgb, module="unique", name=f"sh_irradiance_rgb_o{order}")


@functools.lru_cache(maxsize=None)
def sh_load_func(order: int):
    """``@wp.func (coeffs: array3d, set_index: int, channel: int) -> vec`` from ``[set_count, coeff_count, C]``."""
    order = int(order)
    vec_t = sh_vector_type(order)
    COUNT = (order + 1) ** 2

    def load(coeffs: wp.array3d(dtype=wp.float32), set_index: int, channel: int) -> vec_t:
        v = vec_t()
        for k in range(COUNT):
            v[k] = coeffs[set_index, k, channel]
        return v

    return wp.func(load, module="unique", name=f"sh_load_o{order}")


# --------------------------------------------------------------------------- kernels


@functools.lru_cache(maxsize=None)
def eval_basis_kernel(order: int, method: str = "auto"):
    """Kernel ``(base, dirs [N] vec3) -> (out [N, coeff_count])``."""
    if method == "fast":
        basis = sh_basis_fast_func(order)
    elif method == "recurrence":
        basis = sh_basis_recurrence_func(order)
    else:
        basis = sh_basis_func(order)
    COUNT = (int(order) + 1) ** 2

    def eval_basis(base: int, dirs: wp.array(dtype=wp.vec3), out: wp.array2d(dtype=wp.float32)):
        i = base + wp.tid()
        y = basis(dirs[i])
        for k in range(COUNT):
            out[i, k] = y[k]

    return wp.kernel(eval_basis, module="unique", enable_backward=False, name=f"sh_eval_basis_o{order}_{method}")


@functools.lru_cache(maxsize=None)
def project_samples_kernel(order: int, channels: int):
    """Kernel ``(base, dirs [N] vec3, values [N, C], weights [N], sample_count, block) -> (partials [B, coeff_count, C])``.

    Thread ``b`` sums samples ``b*block .. (b+1)*block - 1`` sequentially: ``sum w v Y(d)``.
    """
    chan_t = wp.types.vector(length=int(channels), dtype=wp.float32)
    acc_t = wp.types.matrix(shape=((int(order) + 1) ** 2, int(channels)), dtype=wp.float32)
    basis = sh_basis_func(order)
    COUNT = (int(order) + 1) ** 2
    C = int(channels)

    def project_samples(
        base: int,
        dirs: wp.array(dtype=wp.vec3),
        values: wp.array2d(dtype=wp.float32),
        weights: wp.array(dtype=wp.float32),
        sample_count: int,
        block: int,
        partials: wp.array3d(dtype=wp.float64),
    ):
        b = base + wp.tid()
        acc = acc_t()
        start = b * block
        end = wp.min(start + block, sample_count)
        for s in range(start, end):
            v = chan_t()
            w = weights[s]
            for c in range(wp.static(C)):
                v[c] = values[s, c] * w
            y = basis(dirs[s])
            for k in range(wp.static(COUNT)):
                for c in range(wp.static(C)):
                    acc[k, c] = acc[k, c] + y[k] * v[c]
        for k in range(COUNT):
            for c in range(C):
                partials[b, k, c] = wp.float64(acc[k, c])

    return wp.kernel(project_samples, module="unique", enable_backward=False, name=f"sh_project_samples_o{order}_c{channels}")


@functools.lru_cache(maxsize=None)
def project_latlong_kernel(order: int, channels: int):
    """Kernel ``(base, image [H, W, C], block) -> (partials [B, coeff_count, C])``.

    Texels are taken in row-major order, ``block`` per thread, each weighted
    by its exact solid angle ``(2 pi / W)(cos(pi j/H) - cos(pi (j+1)/H))``, evaluated as
    ``(4 pi / W) sin(pi (j + 1/2) / H) sin(pi / (2H))`` (no cancellation near the poles).
    """
    chan_t = wp.types.vector(length=int(channels), dtype=wp.float32)
    acc_t = wp.types.matrix(shape=((int(order) + 1) ** 2, int(channels)), dtype=wp.float32)
    basis = sh_basis_func(order)
    COUNT = (int(order) + 1) ** 2
    C = int(channels)

    def project_latlong(
        base: int,
        image: wp.array3d(dtype=wp.float32),
        block: int,
        partials: wp.array3d(dtype=wp.float64),
    ):
        b = base + wp.tid()
        height = image.shape[0]
        width = image.shape[1]
        fh = float(height)
        fw = float(width)
        row_scale = 4.0 * PI / fw * wp.sin(PI / (2.0 * fh))
        acc = acc_t()
        start = b * block
        end = wp.min(start + block, height * width)
        for t in range(start, end):
            j = t // width
            i = t - j * width
            v_coord = (float(j) + 0.5) / fh
            d = latlong_to_direction((float(i) + 0.5) / fw, v_coord)
            w = row_scale * wp.sin(PI * v_coord)
            v = chan_t()
            for c in range(wp.static(C)):
                v[c] = image[j, i, c] * w
            y = basis(d)
            for k in range(wp.static(COUNT)):
                for c in range(wp.static(C)):
                    acc[k, c] = acc[k, c] + y[k] * v[c]
        for k in range(COUNT):
            for c in range(C):
                partials[b, k, c] = wp.float64(acc[k, c])

    return wp.kernel(project_latlong, module="unique", enable_backward=False, name=f"sh_project_latlong_o{order}_c{channels}")


@wp.kernel
def reduce_partials_kernel(
    base: int,
    partials: wp.array3d(dtype=wp.float64),
    group: int,
    out: wp.array3d(dtype=wp.float64),
    out32: wp.array3d(dtype=wp.float32),
):
    """One level: ``out[g, k, c] = sum of partials[g*group + i, k, c]`` for increasing ``i``.

    One thread per output ``(g, k, c)``; the order of every addition is fixed, so the
    result is deterministic. ``out32`` is a float32 copy (the last level's is the result).
    """
    idx = base + wp.tid()
    count = partials.shape[1]
    channels = partials.shape[2]
    g = idx // (count * channels)
    rem = idx - g * count * channels
    k = rem // channels
    c = rem - k * channels
    start = g * group
    end = wp.min(start + group, partials.shape[0])
    total = wp.float64(0.0)
    for b in range(start, end):
        total += partials[b, k, c]
    out[g, k, c] = total
    out32[g, k, c] = wp.float32(total)


@functools.lru_cache(maxsize=None)
def irradiance_kernel(order: int):
    """Kernel ``(base, scaled [coeff_count, C], normals [N] vec3) -> (out [N, C])``.

    ``scaled`` holds ``A_l L_lm`` (the host applies the cosine-lobe factors once).
    """
    basis = sh_basis_func(order)
    COUNT = (int(order) + 1) ** 2

    def irradiance(
        base: int,
        scaled: wp.array2d(dtype=wp.float32),
        normals: wp.array(dtype=wp.vec3),
        out: wp.array2d(dtype=wp.float32),
    ):
        i = base + wp.tid()
        y = basis(normals[i])
        for c in range(scaled.shape[1]):
            e = float(0.0)
            for k in range(COUNT):
                e += scaled[k, c] * y[k]
            out[i, c] = e

    return wp.kernel(irradiance, module="unique", enable_backward=False, name=f"sh_irradiance_o{order}")


@wp.kernel
def rotate_kernel(
    base: int,
    matrix: wp.array2d(dtype=wp.float32),
    coeffs: wp.array3d(dtype=wp.float32),
    out: wp.array3d(dtype=wp.float32),
):
    """``out[s, k, c] = sum_j matrix[k, j] coeffs[s, j, c]`` over ``j`` in the band of ``k``.

    ``matrix`` is the block-diagonal ``[coeff_count, coeff_count]`` band rotation; one
    thread per output coefficient of ``[set_count, coeff_count, C]``.
    """
    idx = base + wp.tid()
    count = coeffs.shape[1]
    channels = coeffs.shape[2]
    s = idx // (count * channels)
    rem = idx - s * count * channels
    k = rem // channels
    c = rem - k * channels
    l = int(wp.sqrt(float(k)))
    # guard float rounding of the square root at band edges
    if (l + 1) * (l + 1) <= k:
        l = l + 1
    if l * l > k:
        l = l - 1
    total = float(0.0)
    for j in range(l * l, (l + 1) * (l + 1)):
        total += matrix[k, j] * coeffs[s, j, c]
    out[s, k, c] = total
