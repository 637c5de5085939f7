"""Counter-based random numbers of the reference, and Walker's alias table for discrete choices.

Each random number is a splitmix64 hash of the seed, the sample's global index
``point * spp + sample``, the segment and the dimension (one 64-bit hash per dimension slot):
a 53-bit uniform for discrete choices and Russian roulette, or two 24-bit float32 uniforms for
directions and points. A fixed seed gives the same samples whatever the thread count or chunk size.
"""

from __future__ import annotations

import numpy as np

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX2 = np.uint64(0x94D049BB133111EB)
_S11, _S27, _S30, _S31, _S40 = (np.uint64(s) for s in (11, 27, 30, 31, 40))
_F24 = np.float32(2.0**-24)
#: Random dimensions reserved per path vertex.
_DIMS = 16
# Dimension slots within a vertex (one 64-bit hash each): emitter pick, emitter point (two
# 24-bit uniforms), environment texel, environment azimuth, sun cone (two), BSDF sample (two,
# or slots 7-8 at 53 bits each for the GGX and sphere samplers), Russian roulette, pixel (two).
_SLOT_EMITTER, _SLOT_ENV, _SLOT_SUN, _SLOT_BSDF, _SLOT_RR, _SLOT_PIXEL = 0, 3, 5, 7, 9, 10


def _mix64(x: np.ndarray) -> np.ndarray:
    """The splitmix64 finaliser (S. Vigna), elementwise on uint64 arrays (wrapping arithmetic); a new array."""
    x = x ^ (x >> _S30)
    x *= _MIX1
    x ^= x >> _S27
    x *= _MIX2
    x ^= x >> _S31
    return x


def _path_keys(seed: int, sample_ids: np.ndarray) -> np.ndarray:
    seed_key = _mix64(np.array([seed], dtype=np.uint64) + _GOLDEN)
    return _mix64(_mix64(sample_ids.astype(np.uint64) + seed_key))


def _hash(keys: np.ndarray, vertex: int, slot: int) -> np.ndarray:
    """``[len(keys)]`` uint64 hashes of dimension ``vertex * _DIMS + slot`` of each path."""
    return _mix64(keys + np.uint64(((vertex * _DIMS + slot + 1) * 0x9E3779B97F4A7C15) & 0xFFFFFFFFFFFFFFFF))


def _unit64(bits: np.ndarray) -> np.ndarray:
    """float64 uniforms in [0, 1) from the top 53 bits of hashes."""
    return (bits >> _S11).astype(np.float64) * (1.0 / 9007199254740992.0)


def _pair24(bits: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two integers in [0, 2**24) as float32 (exact) from one hash: bits 40-63 and 8-31."""
    return (bits >> _S40).astype(np.float32), (bits.astype(np.uint32) >> np.uint32(8)).astype(np.float32)


def _pair32(bits: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two float32 uniforms in [0, 1) from one hash: :func:`_pair24` / 2**24 (exact: never 1)."""
    hi, lo = _pair24(bits)
    hi *= _F24
    lo *= _F24
    return hi, lo


def _uniforms(keys: np.ndarray, vertex: int, slot: int, count: int) -> np.ndarray:
    """``[len(keys), count]`` float64 uniforms in [0, 1) of dimensions ``vertex * _DIMS + slot + j``."""
    return np.stack([_unit64(_hash(keys, vertex, slot + j)) for j in range(count)], axis=1)



class _Alias:
    """Walker's alias table for drawing index ``k`` with probability ``weights[k] / sum(weights)`` in O(1).

    Built without a Python loop by the sweeping construction of Huebschle-Schneider and
    Sanders ("Parallel Weighted Random Sampling", 2019): light items (weight below the
    mean) are filled by heavy items in order, which two prefix sums and searches decide.
    """

    def __init__(self, weights: np.ndarray):
        w = np.asarray(weights, dtype=np.float64).reshape(-1)
        k = w.shape[0]
        w = w * (k / w.sum())
        light = np.flatnonzero(w < 1.0)
        heavy = np.flatnonzero(w >= 1.0)
        if heavy.size == 0:  # rounding: every weight a hair below the mean
            heavy = np.array([int(np.argmax(w))])
            light = np.setdiff1d(np.arange(k), heavy)
        prob = w.copy()
        alias = np.arange(k)
        if light.size:
            deficit = np.concatenate([[0.0], np.cumsum(1.0 - w[light])])  # before each light, then the total
            excess = np.cumsum(w[heavy] - 1.0)
            # A light item is filled by the heavy item active when the sweep reaches it.
            j = np.minimum(np.searchsorted(excess, deficit[:-1], side="right"), heavy.size - 1)
            alias[light] = heavy[j]
            # A heavy item keeps what its lights leave: 1 minus the overshoot past its excess, and
            # lends the rest of its bucket to the next heavy item.
            q = np.searchsorted(deficit, excess, side="left")
            over = np.where(q < deficit.size, deficit[np.minimum(q, deficit.size - 1)] - excess, 0.0)
            prob[heavy] = np.clip(1.0 - over, 0.0, 1.0)
            alias[heavy[:-1]] = heavy[1:]
        prob[heavy[-1:]] = 1.0
        alias[heavy[-1:]] = heavy[-1:]
        self.size = k
        self.prob = prob
        self.alias = alias

    def sample(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Indices ``[N]`` for float64 uniforms ``u``, and ``u``'s remainder ``[N]`` in [0, 1) (a fresh uniform)."""
        x = u * self.size
        m = x.astype(np.intp)
        np.minimum(m, self.size - 1, out=m)
        f = x - m
        p = self.prob[m]
        other = f >= p
        k = np.where(other, self.alias[m], m)
        r = np.where(other, (f - p) / np.where(other, 1.0 - p, 1.0), f / np.where(other, 1.0, p))
        return k, np.minimum(r, 1.0 - 2.0**-53)

