"""Input checks of device-resident arrays: the counts a host check would make, without a copy.

Each thread tests one row and adds to integer counters (``wp.atomic_add`` on integers is
exact, so the counts do not depend on thread order): ``counts[0]`` rows with a NaN or
infinite component, ``counts[1]`` rows shorter than ``sqrt(min_length_squared)``,
``counts[2]`` rows with a component outside ``[lo, hi]``.
"""

import warp as wp

wp.set_module_options({"enable_backward": False})


@wp.func
def _finite(x: float) -> bool:
    return x == x and wp.abs(x) <= 3.4028234663852886e38


@wp.kernel
def count_invalid_vec3(
    values: wp.array(dtype=wp.vec3),
    min_length_squared: float,
    lo: float,
    hi: float,
    counts: wp.array(dtype=wp.int32),
):
    v = values[wp.tid()]
    if not (_finite(v[0]) and _finite(v[1]) and _finite(v[2])):
        wp.atomic_add(counts, 0, 1)
        return
    if wp.dot(v, v) < min_length_squared:
        wp.atomic_add(counts, 1, 1)
    if wp.min(wp.min(v[0], v[1]), v[2]) < lo or wp.max(wp.max(v[0], v[1]), v[2]) > hi:
        wp.atomic_add(counts, 2, 1)


@wp.kernel
def count_invalid_scalar(
    values: wp.array(dtype=wp.float32),
    lo: float,
    hi: float,
    counts: wp.array(dtype=wp.int32),
):
    x = values[wp.tid()]
    if not _finite(x):
        wp.atomic_add(counts, 0, 1)
        return
    if x < lo or x > hi:
        wp.atomic_add(counts, 2, 1)
