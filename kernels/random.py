"""A counter-based random number generator as Warp functions.

Every random number is a pure function of a key, never of a running state shared
between threads, so a bake gives the same numbers whatever the thread count, launch
split or brick size. A key is built by chaining the PCG hash (M. Jarzynski and M. Olano,
"Hash Functions for GPU Rendering", JCGT 9(3), 2020: ``pcg``) over the integers
(seed, probe, pass, ray, bounce); the ``dim``-th uniform of a key is the hash of the key
advanced by ``dim`` Weyl steps (the golden-ratio increment ``0x9E3779B9``).

:func:`random_key` and :func:`random_uniform` are mirrored in numpy (uint32 wrap-around)
by the tests.
"""

from __future__ import annotations

import warp as wp

#: ``2**-24``: uniforms use the top 24 bits so that every value is exact in float32 and < 1.
_INV_2_24 = wp.constant(5.9604644775390625e-08)
_PCG_MUL = wp.constant(wp.uint32(747796405))
_PCG_INC = wp.constant(wp.uint32(2891336453))
_PCG_OUT = wp.constant(wp.uint32(277803737))
#: The golden-ratio Weyl increment, ``floor(2**32 / phi)``.
GOLDEN_U32 = wp.constant(wp.uint32(2654435769))


@wp.func
def pcg_hash(x: wp.uint32) -> wp.uint32:
    """One round of the PCG-RXS-M-XS permutation of a 32-bit word."""
    state = x * _PCG_MUL + _PCG_INC
    word = ((state >> ((state >> wp.uint32(28)) + wp.uint32(4))) ^ state) * _PCG_OUT
    return (word >> wp.uint32(22)) ^ word


@wp.func
def random_key(seed: int, probe: int, pass_index: int, ray: int, bounce: int) -> wp.uint32:
    """The key of one path vertex: the hash chain of (seed, probe, pass, ray, bounce)."""
    h = pcg_hash(wp.uint32(seed))
    h = pcg_hash(h ^ wp.uint32(probe))
    h = pcg_hash(h ^ wp.uint32(pass_index))
    h = pcg_hash(h ^ wp.uint32(ray))
    h = pcg_hash(h ^ wp.uint32(bounce))
    return h


@wp.func
def random_bits(key: wp.uint32, dim: int) -> wp.uint32:
    """32 random bits of dimension ``dim`` of ``key``."""
    return pcg_hash(key + wp.uint32(dim) * GOLDEN_U32)


@wp.func
def random_uniform(key: wp.uint32, dim: int) -> float:
    """A uniform in [0, 1) (a multiple of ``2**-24``) of dimension ``dim`` of ``key``."""
    return float(random_bits(key, dim) >> wp.uint32(8)) * _INV_2_24


@wp.func
def random_uniform2(key: wp.uint32, dim: int) -> wp.vec2:
    """Uniforms of dimensions ``dim`` and ``dim + 1``."""
    return wp.vec2(random_uniform(key, dim), random_uniform(key, dim + 1))


@wp.func
def random_uniform3(key: wp.uint32, dim: int) -> wp.vec3:
    """Uniforms of dimensions ``dim`` to ``dim + 2``."""
    return wp.vec3(random_uniform(key, dim), random_uniform(key, dim + 1), random_uniform(key, dim + 2))


@wp.kernel
def random_uniforms_kernel(
    seed: int,
    pass_index: int,
    bounce: int,
    dim_count: int,
    out: wp.array2d(dtype=float),
):
    """``out[i, j]``: uniform ``j`` of key (seed, probe=i // 4, pass, ray=i % 4, bounce), for tests."""
    i, j = wp.tid()
    key = random_key(seed, i // 4, pass_index, i % 4, bounce)
    out[i, j] = random_uniform(key, j)
