"""Small numpy helpers of the reference. Vectors are structure-of-arrays ``[3, N]`` float32 (rows
contiguous): numpy's fast paths are 1-D loops, and row-wise fancy indexing of ``[N, 3]`` arrays is slow."""

from __future__ import annotations

import numpy as np

_F32 = np.float32
_INV_PI = 1.0 / np.pi


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Column-wise dot products ``[N]`` of ``[3, N]`` arrays."""
    return np.einsum("ij,ij->j", a, b)


def _gather(table: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """Columns ``idx`` (in range) of a ``[R, T]`` table, ``[R, len(idx)]``."""
    return np.take(table, idx, axis=1, mode="wrap")  # no bounds checks: a fifth faster than "raise"


def _aos(parts) -> np.ndarray:
    """The ``[N, 3]`` C-contiguous float32 rows Embree reads, from ``[3, K]`` parts laid end to end."""
    if len(parts) == 1:
        p = parts[0]
        return np.stack((p[0], p[1], p[2]), axis=1)
    out = np.empty((sum(p.shape[1] for p in parts), 3), _F32)
    s = 0
    for p in parts:
        e = s + p.shape[1]
        for c in range(3):
            out[s:e, c] = p[c]
        s = e
    return out


def _soa(a: np.ndarray) -> np.ndarray:
    """``[N, 3]`` rows as ``[3, N]`` float32."""
    return np.ascontiguousarray(np.asarray(a).T, dtype=_F32)


def _add(acc: np.ndarray, rows: np.ndarray, value: np.ndarray) -> None:
    """``acc[:, rows] += value`` for distinct ``rows`` (``acc [3, n]`` float64, ``value [3, K]``)."""
    for c in range(3):  # 1-D fancy indexing: far faster than a 2-D ``acc[:, rows]``
        a = acc[c]
        a[rows] += value[c]


