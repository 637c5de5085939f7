"""The fit's solver: block-Jacobi preconditioned conjugate gradients on a Warp device, and the
fitted volume it gives."""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np
import warp as wp

from .._arrays import DeviceLike, cpu_thread_count, launch_split, resolve_device
from ..bake import dilate
from ..adaptive import AdaptiveGrid
from ..kernels import fit as kfit
from ..volume import ProbeVolume, encode_volume
from .options import SOLVER_CHUNK
from .problem import FitProblem
from .rows import FitRows


class _DeviceProblem:
    """A :class:`FitProblem` on a Warp device with the operators of :mod:`shprobe.kernels.fit`."""

    def __init__(self, problem: FitProblem, device, threads: int | None):
        self.p = problem
        self.device = device
        self.threads = cpu_thread_count(threads)  # once, not at every launch
        self.n = problem.unknown_count * problem.coeff_count
        dev = device
        order = problem.order
        vec_t = kfit.transfer_vector_type(order)

        def arr(a, dtype):
            return wp.array(np.ascontiguousarray(a), dtype=dtype, device=dev)

        self.row_start = arr(problem.row_start, wp.int32)
        self.entry_unknown = arr(problem.entry_unknown, wp.int32)
        self.entry_weight = arr(problem.entry_weight, wp.float64)
        self.transfer = arr(problem.transfer, vec_t)
        start, trow, tweight = problem.transposed()
        self.unknown_start = arr(start, wp.int32)
        self.tentry_row = arr(trow, wp.int32)
        self.tentry_weight = arr(tweight, wp.float64)
        self.prior = arr(problem.prior, wp.float64)
        self.smooth = arr(problem.smooth, wp.float64)
        self.neighbour_start = arr(problem.neighbour_start, wp.int32)
        self.neighbour = arr(problem.neighbour if problem.neighbour.size else np.zeros(1, np.int32), wp.int32)
        self.neighbour_weight = arr(problem.neighbour_weight if problem.neighbour.size else np.zeros(1), wp.float64)
        self.block_jacobi_k = kfit.block_jacobi_kernel(order)
        self.blocks = self._inverse_blocks()
        self.forward_k = kfit.forward_kernel(order)
        self.adjoint_k = kfit.adjoint_kernel(order)
        self.regularise_k = kfit.regularise_kernel(order)
        self.rows_tmp = wp.zeros(problem.row_count, dtype=wp.vec3d, device=dev)
        self.aty_tmp = wp.zeros(self.n, dtype=wp.vec3d, device=dev)
        self.partials = wp.zeros(max(1, -(-self.n // kfit.DOT_BLOCK)), dtype=wp.vec3d, device=dev)

    def _inverse_blocks(self) -> wp.array:
        """The inverted diagonal blocks ``[U*K*K]`` of the block-Jacobi preconditioner (built by a
        Warp gather, inverted in numpy)."""
        p, k = self.p, self.p.coeff_count
        blocks = wp.zeros(p.unknown_count * k * k, dtype=wp.float64, device=self.device)
        reg = wp.array(np.ascontiguousarray(p.regulariser_diagonal().reshape(-1)), dtype=wp.float64, device=self.device)
        self._launch(kfit.normal_blocks_kernel(p.order), p.unknown_count,
                     [self.unknown_start, self.tentry_row, self.tentry_weight, self.transfer, reg], [blocks])
        inverse = np.linalg.inv(blocks.numpy().reshape(p.unknown_count, k, k))
        return wp.array(np.ascontiguousarray(inverse.reshape(-1)), dtype=wp.float64, device=self.device)

    def zeros(self, count: int | None = None) -> wp.array:
        return wp.zeros(self.n if count is None else count, dtype=wp.vec3d, device=self.device)

    def _launch(self, kernel, dim: int, inputs: list, outputs: list, min_chunk: int = SOLVER_CHUNK) -> None:
        launch_split(kernel, dim, inputs, outputs, device=self.device, threads=self.threads, min_chunk=min_chunk)

    def forward(self, z: wp.array, out: wp.array) -> None:
        """``out [R] = A z``."""
        self._launch(self.forward_k, self.p.row_count,
                     [self.row_start, self.entry_unknown, self.entry_weight, self.transfer, z], [out])

    def adjoint(self, y: wp.array, out: wp.array) -> None:
        """``out [U*K] = A^T y``."""
        self._launch(self.adjoint_k, self.p.unknown_count,
                     [self.unknown_start, self.tentry_row, self.tentry_weight, self.transfer, y], [out])

    def normal(self, z: wp.array, out: wp.array) -> None:
        """``out = (A^T A + regularisers) z``."""
        self.forward(z, self.rows_tmp)
        self.adjoint(self.rows_tmp, self.aty_tmp)
        self._launch(self.regularise_k, self.p.unknown_count,
                     [z, self.aty_tmp, self.prior, self.smooth, self.neighbour_start, self.neighbour,
                      self.neighbour_weight], [out])

    def dot(self, a: wp.array, b: wp.array) -> np.ndarray:
        """Per-channel ``<a, b>`` ``[3]`` float64, summed in fixed blocks (deterministic)."""
        count = a.shape[0]
        blocks = max(1, -(-count // kfit.DOT_BLOCK))
        partials = self.partials if blocks == self.partials.shape[0] else wp.zeros(blocks, dtype=wp.vec3d,
                                                                                   device=self.device)
        self._launch(kfit.dot_partials_kernel, blocks, [a, b, count], [partials], SOLVER_CHUNK // kfit.DOT_BLOCK)
        return partials.numpy().reshape(blocks, 3).sum(axis=0)

    def axpy(self, x: wp.array, y: wp.array, scale: np.ndarray, out: wp.array) -> None:
        """``out = x + scale * y`` per channel."""
        self._launch(kfit.axpy_kernel, x.shape[0], [x, y, wp.vec3d(*(float(s) for s in scale))], [out])

    def precondition(self, r: wp.array, out: wp.array) -> None:
        """``out = M^-1 r``, ``M`` the block diagonal of the normal matrix (block Jacobi)."""
        self._launch(self.block_jacobi_k, self.p.unknown_count, [r, self.blocks], [out])


@dataclass
class SolveInfo:
    iterations: int
    converged: bool
    residual: list
    """Per channel: the final normal-equation residual norm over the right-hand side's."""
    forward: np.ndarray | None = None
    """``[R, 3]`` ``A z`` at the solution (the forward kernel's), so ``A z - e`` needs no numpy product."""


def solve(problem: FitProblem, *, device: DeviceLike = "cpu", threads: int | None = None,
          max_iterations: int = 400, tolerance: float = 1e-6,
          report: Callable[[int], None] | None = None, start: np.ndarray | None = None) -> tuple[np.ndarray, SolveInfo]:
    """Solve the normal equations of ``problem`` by Jacobi-preconditioned conjugate gradients in Warp.

    Returns ``z`` ``[U, K, 3]`` float64 and a :class:`SolveInfo`. The three channels run as three
    independent CG recurrences on the same matrix (per-channel step sizes). ``start`` ``[U, K, 3]``: a
    warm start, the first iterate being its best multiple per channel (minimising the quadratic along it;
    default 0). The stopping test is relative to the right-hand side ``A^T e`` whatever the start.
    """
    dev = resolve_device(device)
    dp = _DeviceProblem(problem, dev, threads)
    b = dp.zeros()
    rhs = wp.array(np.ascontiguousarray(problem.rhs), dtype=wp.vec3d, device=dev)
    dp.adjoint(rhs, b)
    x, r, z, p, q = dp.zeros(), wp.clone(b), dp.zeros(), dp.zeros(), dp.zeros()
    if start is not None:  # the best multiple of ``start`` (per channel, in the energy norm), and its residual
        x = wp.array(np.ascontiguousarray(np.asarray(start, np.float64).reshape(-1, 3)), dtype=wp.vec3d, device=dev)
        dp.normal(x, q)
        xhx = dp.dot(x, q)
        scale = np.where(xhx > 0.0, dp.dot(b, x) / np.where(xhx > 0.0, xhx, 1.0), 0.0)
        dp.axpy(z, x, scale, x)  # z is still 0
        dp.axpy(b, q, -scale, r)  # r = b - H x
    b_norm = np.sqrt(dp.dot(b, b))
    dp.precondition(r, z)
    wp.copy(p, z)
    rz = dp.dot(r, z)
    iterations = 0
    rel = np.zeros(3)
    for iterations in range(max_iterations + 1):
        r_norm = np.sqrt(dp.dot(r, r))
        rel = np.where(b_norm > 0.0, r_norm / np.where(b_norm > 0.0, b_norm, 1.0), 0.0)
        if np.all(rel <= tolerance) or iterations == max_iterations:
            break
        dp.normal(p, q)
        pq = dp.dot(p, q)
        alpha = np.where(pq > 0.0, rz / np.where(pq > 0.0, pq, 1.0), 0.0)
        dp.axpy(x, p, alpha, x)
        dp.axpy(r, q, -alpha, r)
        dp.precondition(r, z)
        rz_new = dp.dot(r, z)
        beta = np.where(rz > 0.0, rz_new / np.where(rz > 0.0, rz, 1.0), 0.0)
        dp.axpy(z, p, beta, p)
        rz = rz_new
        if report is not None:
            report(iterations + 1)
    solution = x.numpy().reshape(problem.unknown_count, problem.coeff_count, 3)
    dp.forward(x, dp.rows_tmp)
    return solution, SolveInfo(iterations=int(iterations), converged=bool(np.all(rel <= tolerance)),
                               residual=[float(v) for v in rel], forward=dp.rows_tmp.numpy().reshape(-1, 3))


def data_residual(problem: FitProblem, z: np.ndarray) -> np.ndarray:
    """``A z - e`` ``[R, 3]`` in float64 numpy (the scaled data residual)."""
    rows = problem.entry_rows()
    contrib = problem.entry_weight[:, None] * np.einsum("ek,ekm->em", problem.transfer[rows], z[problem.entry_unknown])
    # every problem row has an entry, so the CSR offsets are the segments' starts
    return np.add.reduceat(contrib, problem.row_start[:-1].astype(np.int64), axis=0) - problem.rhs


def fitted_rows(problem: FitProblem, rows: FitRows, z: np.ndarray, residual: np.ndarray | None = None) -> np.ndarray:
    """The fitted blend's irradiance ``[R_all, 3]`` at every row of ``rows`` (``u_r + (A z)_r / row_scale_r``;
    rows without unknowns keep the unfitted value). ``residual``: :func:`data_residual` if already computed."""
    residual = data_residual(problem, z) if residual is None else residual
    out = rows.unfitted.copy()
    out[problem.row_of] += (residual + problem.rhs) / problem.row_scale[:, None]
    return out


def fitted_coefficients(volume: ProbeVolume, problem: FitProblem, z: np.ndarray) -> np.ndarray:
    """``[P, K, 3]`` float32: ``b_c + s_c z_c`` at the unknowns, the invalid probes re-dilated (as stored)."""
    coeffs = volume.coefficients.astype(np.float64)
    coeffs[problem.unknown_probe] += problem.probe_scale[:, None, None] * z
    coeffs = coeffs.astype(np.float32)
    valid = volume.valid
    if not valid.all():
        dilate(volume.grid, valid, {"coefficients": coeffs})
    if isinstance(volume.grid, AdaptiveGrid):  # the hanging probes follow their sources, as the problem models
        coeffs = volume.grid.stitch(coeffs)
    return coeffs


def _with_coefficients(volume: ProbeVolume, coefficients: np.ndarray, metadata: dict) -> ProbeVolume:
    """``volume`` with fitted ``coefficients``; a stored irradiance encoding is derived again from them."""
    meta = dict(volume.metadata)
    meta["fit"] = metadata
    fitted = dataclasses.replace(volume, coefficients=coefficients, metadata=meta, encoding=None, encoded=None)
    return fitted if volume.encoding is None else encode_volume(fitted, volume.encoding)


def fitted_volume(volume: ProbeVolume, problem: FitProblem, z: np.ndarray, metadata: dict) -> ProbeVolume:
    """``volume`` with coefficients ``b_c + s_c z_c`` at the unknowns and invalid probes re-dilated."""
    return _with_coefficients(volume, fitted_coefficients(volume, problem, z), metadata)


def load_kernels(order: int, device: wp.Device) -> float:
    """Load (on a cold Warp cache: compile) the fit's kernels for ``order``; returns the seconds it took."""
    t0 = time.perf_counter()
    kernels = [kfit.row_weights_kernel, kfit.dot_partials_kernel, kfit.axpy_kernel, kfit.forward_kernel(order),
               kfit.adjoint_kernel(order), kfit.regularise_kernel(order), kfit.block_jacobi_kernel(order),
               kfit.normal_blocks_kernel(order)]
    for module in {id(k.module): k.module for k in kernels}.values():
        wp.load_module(module, device=device)
    return time.perf_counter() - t0


