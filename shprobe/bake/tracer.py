"""The bake on one Warp device: :class:`ProbeTracer` holds the scene there and the kernels of
:mod:`shprobe.kernels.bake`, and bakes one brick of probes at a time (relocation, passes,
accumulation, per-probe statistics)."""

from __future__ import annotations

import time
from typing import Callable

import numpy as np
import warp as wp

from .. import conventions as cv
from .._arrays import cpu_thread_count, launch_split
from ..adaptive import AdaptiveGrid
from ..scene.device import BvhConstructor, WarpScene, upload_scene
from ..grid import ProbeGrid
from ..kernels import bake as kb
from ..scene import Scene
from ..sh import eval_basis_f64
from ..volume import VISIBILITY_ORDER, ProbeState
from .settings import VISIBILITY_LOBE_CUTOFF, BakeSettings
from .sky import has_geometry

__all__ = ["ProbeTracer", "ray_scales"]


def ray_scales(scene: Scene, grid: ProbeGrid | AdaptiveGrid, settings: BakeSettings) -> tuple[float, float]:
    """``(ray_epsilon, visibility max distance)`` of a bake, metres (:class:`BakeSettings`' defaults)."""
    positions = grid.positions()
    glo, ghi = positions.min(0), positions.max(0)
    lo, hi = scene.bounds if has_geometry(scene) else (glo, ghi)
    size = float(np.linalg.norm(np.maximum(hi, ghi) - np.minimum(lo, glo)))
    ray_epsilon = settings.ray_epsilon or 1e-4 * max(size, grid.cell_diagonal, 1e-3)
    return ray_epsilon, settings.visibility_max_distance or 1.5 * grid.cell_diagonal


class _RayBuffers:
    """The per-ray outputs of :func:`shprobe.kernels.bake.trace_kernel`, grown as a brick needs more rays."""

    def __init__(self, device: wp.Device):
        self.device = device
        self.capacity = 0

    def reserve(self, rays: int) -> None:
        if rays <= self.capacity:
            return
        self.capacity = rays
        dev = self.device
        self.directions = wp.empty(rays, dtype=wp.vec3, device=dev)
        self.radiance = wp.empty(rays, dtype=wp.vec3, device=dev)
        self.distance = wp.empty(rays, dtype=float, device=dev)
        self.backface = wp.empty(rays, dtype=wp.int32, device=dev)
        self.segments = wp.empty(rays, dtype=wp.int32, device=dev)
        self.light_directions = wp.empty(3 * rays, dtype=wp.vec3, device=dev)
        self.light_values = wp.empty(3 * rays, dtype=wp.vec3, device=dev)

    def trace_outputs(self) -> list:
        return [self.directions, self.radiance, self.distance, self.backface, self.segments, self.light_directions,
                self.light_values]


class _BrickSums:
    """A brick's float64 sums over passes ``[n, ...]`` on the device (``accumulate_kernel``'s in-out arrays)."""

    def __init__(self, n: int, coeff_count: int, map_size: int, device: wp.Device):
        self.coeff_sum = wp.zeros((n, coeff_count, 3), dtype=wp.float64, device=device)
        self.coeff_sq = wp.zeros((n, coeff_count, 3), dtype=wp.float64, device=device)
        self.visibility = wp.zeros((n, cv.coeff_count(VISIBILITY_ORDER), 2), dtype=wp.float64, device=device)
        self.maps = wp.zeros((n, map_size * map_size, 3), dtype=wp.float64, device=device) if map_size else None
        self.backfaces = wp.zeros(n, dtype=wp.int32, device=device)
        self.passes = wp.zeros(n, dtype=wp.int32, device=device)
        self.segments = wp.zeros(n, dtype=wp.int64, device=device)

    def accumulate_outputs(self) -> list:
        return [self.coeff_sum, self.coeff_sq, self.visibility, self.backfaces, self.passes, self.segments]


class ProbeTracer:
    """One bake's device state: the scene on the device, the kernels and the brick loop.

    ``warp_scene``: the scene already on ``device`` with these BVH options (a cluster worker keeps
    one per scene); None: uploaded here. ``passes_per_launch``: most passes one trace launch holds
    (None: as many as fit :attr:`MAX_LAUNCH_RAYS`; never changes the result).
    """

    #: Most rays one trace launch holds (about 108 bytes of buffers each): passes are launched
    #: together up to this, so the device is not drained at the end of every pass. On the CPU
    #: 2**18 rays (a fraction of a second) already make the join negligible and keep the
    #: progress bar moving; a GPU wants millions in flight.
    MAX_LAUNCH_RAYS = {"cpu": 1 << 18, "cuda": 1 << 22}

    def __init__(self, scene: Scene, grid: ProbeGrid | AdaptiveGrid, settings: BakeSettings, device: wp.Device, *,
                 threads: int | None = None, bvh_constructor: BvhConstructor | str = BvhConstructor.SAH,
                 leaf_size: int | None = None, passes_per_launch: int | None = None,
                 warp_scene: WarpScene | None = None):
        self.scene = scene
        self.grid = grid
        self.s = settings
        self.device = device
        self.threads = None if device.is_cuda else cpu_thread_count(threads)
        self.has_geometry = has_geometry(scene)
        if warp_scene is None:
            warp_scene = upload_scene(scene, device, bvh_constructor=bvh_constructor, leaf_size=leaf_size)
        self.warp_scene = warp_scene
        self.max_passes_per_launch = passes_per_launch
        self.trace = kb.trace_kernel(self.has_geometry)
        self.accumulate = kb.accumulate_kernel(settings.order)
        self.kernel_load_s = self._load_kernels()
        self.ray_epsilon, self.max_distance = ray_scales(scene, grid, settings)
        self.rotation = wp.mat33(*grid.rotation.astype(np.float32).reshape(-1))
        self.rays_traced = 0
        self.segments_traced = 0
        self.segments_live = 0
        self.live_stats = False

    def _load_kernels(self) -> float:
        """Load (on a cold cache: compile) every kernel up front, so that compile time is reported apart
        from tracing time and never lands inside a brick: the seconds it took."""
        t_load = time.perf_counter()
        modules = [self.trace.module, self.accumulate.module]
        if self.has_geometry or self.s.visibility_map_size:
            modules.append(kb.relocate_kernel.module)  # classify, relocate and visibility_map_kernel
        for module in modules:
            wp.load_module(module, device=self.device)
        return time.perf_counter() - t_load

    def _launch(self, kernel, dim: int, inputs: list, outputs: list, min_chunk: int) -> None:
        """Launch a ``base``-first 1-D kernel, on the CPU split over the bake's threads."""
        launch_split(kernel, dim, inputs, outputs, device=self.device, threads=self.threads, min_chunk=min_chunk)

    def close(self) -> None:
        """Let go of the scene on the device (a cluster worker keeps its own copy for later bricks)."""
        self.warp_scene = None

    def _arr(self, a, dtype):
        return wp.array(np.ascontiguousarray(a), dtype=dtype, device=self.device)

    def _relocate(self, start: int, lattice: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Offsets ``[n, 3]``, states ``[n]`` and classification back-face fractions ``[n]`` of one brick."""
        s = self.s
        n = lattice.shape[0]
        offsets = np.zeros((n, 3), dtype=np.float32)
        states = np.full(n, ProbeState.VALID, dtype=np.uint8)
        if not self.has_geometry:
            return offsets, states, np.zeros(n, dtype=np.float32)
        offsets_d = self._arr(offsets, wp.vec3)
        inside_d = wp.zeros(n, dtype=wp.int32, device=self.device)
        fraction_d = wp.zeros(n, dtype=float, device=self.device)
        active = np.arange(n, dtype=np.int32)
        still_inside = np.zeros(n, dtype=bool)
        for it in range(s.relocation_iterations + 1):
            # the last round only tests: a negative max offset forbids moves
            self._relocation_round(start, lattice, active, it, it == s.relocation_iterations,
                                   [offsets_d, inside_d, fraction_d])
            inside = inside_d.numpy()[active].astype(bool)
            still_inside[active] = inside
            active = active[inside]
            if active.size == 0:
                break
        offsets = offsets_d.numpy()
        moved = np.any(offsets != 0.0, axis=1)
        states[moved] = ProbeState.RELOCATED  # moved out of geometry, or away from a front face
        states[still_inside] = ProbeState.INVALID
        offsets[still_inside] = 0.0  # filled by dilation at its lattice point
        return offsets, states, fraction_d.numpy()

    def _relocation_round(self, start: int, lattice: np.ndarray, active: np.ndarray, iteration: int, last: bool,
                          outputs: list) -> None:
        """One inside test of the ``active`` probes and the moves it asks for, into ``outputs`` (offsets
        ``[n]`` vec3, inside ``[n]``, back-face fraction ``[n]``, by brick-local probe)."""
        s, spacing = self.s, self.grid.spacing
        rays = s.relocation_rays
        a = active.size
        offsets_d = outputs[0]
        positions = self._arr((lattice + offsets_d.numpy()).astype(np.float32), wp.vec3)
        slots = self._arr(active, wp.int32)
        dirs = wp.empty(a * rays, dtype=wp.vec3, device=self.device)
        dist = wp.empty(a * rays, dtype=float, device=self.device)
        back = wp.empty(a * rays, dtype=wp.int32, device=self.device)
        self._launch(kb.classify_kernel, a * rays,
                     [self.warp_scene.data, positions, slots, start, s.seed, kb.CLASSIFY_PASS_BASE + iteration, rays,
                      self.rotation],
                     [dirs, dist, back], min_chunk=256)
        limit = wp.vec3(-1.0, -1.0, -1.0) if last else wp.vec3(*(s.max_offset * spacing).astype(np.float32))
        clearance = s.relocation_clearance * float(spacing.min())
        front = s.frontface_clearance * float(spacing.min())
        self._launch(kb.relocate_kernel, a,
                     [slots, rays, dirs, dist, back, float(s.backface_threshold), float(clearance), float(front),
                      limit, self.rotation],
                     outputs, min_chunk=64)

    def _pass_group(self, first: int, rays_per_pass: int) -> int:
        """How many passes from ``first`` one launch traces: all that fit :attr:`MAX_LAUNCH_RAYS`,
        never past the next pass after which ``target_error`` is tested."""
        s = self.s
        last = s.pass_count
        if s.target_error is not None:
            last = max(first + 1, min(last, s.min_passes)) if first < s.min_passes else first + 1
        fit = self.MAX_LAUNCH_RAYS["cuda" if self.device.is_cuda else "cpu"] // max(1, rays_per_pass)
        if self.max_passes_per_launch is not None:
            fit = min(fit, self.max_passes_per_launch)
        return int(max(1, min(last - first, fit)))

    def _start_points(self, start: int, stop: int, points: np.ndarray | None):
        """Lattice points ``[n, 3]`` (float64), offsets, states and classification fractions of a brick."""
        n = stop - start
        if points is None:
            lattice = self.grid.positions(np.arange(start, stop)).astype(np.float64)
            return (lattice, *self._relocate(start, lattice))
        lattice = np.asarray(points, dtype=np.float64).reshape(n, 3)
        return (lattice, np.zeros((n, 3), dtype=np.float32), np.full(n, ProbeState.VALID, dtype=np.uint8),
                np.zeros(n, dtype=np.float32))

    def brick(self, start: int, stop: int, report: Callable[[float], None], points: np.ndarray | None = None) -> dict:
        """Bake probes ``start .. stop-1``: the per-probe result arrays of the brick.

        ``points`` ``[stop - start, 3]`` (world, metres): bake there instead of at the grid's
        lattice points, as given (no inside test or relocation); random keys still use the
        indices ``start .. stop-1``.
        """
        lattice, offsets, states, class_fraction = self._start_points(start, stop, points)
        positions = self._arr((lattice + offsets).astype(np.float32), wp.vec3)
        sums = _BrickSums(stop - start, self.s.coeff_count, self.s.visibility_map_size, self.device)
        active = np.nonzero(states != ProbeState.INVALID)[0].astype(np.int32)
        self._trace_passes(start, positions, active, sums, report)
        return self._results(sums, states, offsets, class_fraction)

    def _trace_passes(self, start: int, positions, active: np.ndarray, sums: _BrickSums,
                      report: Callable[[float], None]) -> None:
        """Trace and accumulate passes until every ``active`` probe has its budget or its ``target_error``."""
        s = self.s
        rays = s.pass_rays
        buffers = _RayBuffers(self.device)
        k = 0
        while k < s.pass_count and active.size:
            a = active.size
            group = self._pass_group(k, a * rays)
            need = group * a * rays
            buffers.reserve(need)
            slots = self._arr(active, wp.int32)
            self._launch(self.trace, need,
                         [self.warp_scene.data, positions, slots, start, self.rotation, s.seed, k, rays, s.bounces,
                          s.russian_roulette_start, float(self.ray_epsilon), float(self.max_distance)],
                         buffers.trace_outputs(), min_chunk=64)
            for g in range(group):  # in pass order, so the float64 sums see the same sequence
                self._accumulate(slots, g * a * rays, buffers, sums)
            self.rays_traced += need
            k += group
            if self.live_stats:
                self.segments_live = self.segments_traced + int(sums.segments.numpy().sum())
            if s.target_error is not None and k >= s.min_passes and k < s.pass_count:
                err = pass_stderr(sums.coeff_sum.numpy()[active], sums.coeff_sq.numpy()[active], k)
                active = active[err.reshape(a, -1).max(axis=1) > s.target_error]
            report(k / s.pass_count)

    def _accumulate(self, slots, ray_base: int, buffers: _RayBuffers, sums: _BrickSums) -> None:
        """Add one pass (its rays from ``ray_base``) to the brick's sums and visibility maps."""
        s = self.s
        a, rays = slots.shape[0], s.pass_rays
        b = buffers
        self._launch(self.accumulate, a,
                     [slots, rays, ray_base, float(4.0 * np.pi / rays), 1.0 / rays, b.directions, b.radiance,
                      b.distance, b.backface, b.segments, b.light_directions, b.light_values],
                     sums.accumulate_outputs(), min_chunk=8)
        if sums.maps is not None:
            size = s.visibility_map_size
            min_cosine = float(VISIBILITY_LOBE_CUTOFF ** (1.0 / s.visibility_sharpness))
            groups = -(-size * size // kb.MAP_LANES)
            self._launch(kb.visibility_map_kernel, a * groups,
                         [slots, rays, ray_base, size, float(s.visibility_sharpness), min_cosine, b.directions,
                          b.distance], [sums.maps], min_chunk=32)

    def _results(self, sums: _BrickSums, states: np.ndarray, offsets: np.ndarray,
                 class_fraction: np.ndarray) -> dict:
        """The brick's per-probe result arrays (:func:`shprobe.bake.checkpoint.result_layout`) from its sums."""
        passes = sums.passes.numpy().astype(np.int64)
        csum, csq = sums.coeff_sum.numpy(), sums.coeff_sq.numpy()
        safe = np.maximum(passes, 1)[:, None, None]
        mean = csum / safe
        stderr = np.zeros_like(mean)
        baked = passes > 0
        if baked.any():
            stderr[baked] = pass_stderr(csum[baked], csq[baked], passes[baked][:, None, None])
        visibility = sums.visibility.numpy() / safe
        size = self.s.visibility_map_size
        maps = {} if not size else {"visibility_map": finish_visibility_maps(sums.maps.numpy(), visibility, size)}
        ray_count = passes * self.s.pass_rays
        backface = np.where(baked, sums.backfaces.numpy() / np.maximum(ray_count, 1), class_fraction)
        segments = sums.segments.numpy()
        self.segments_traced += int(segments.sum())
        self.segments_live = self.segments_traced
        return {
            "coefficients": mean.astype(np.float32),
            "standard_error": stderr.astype(np.float32),
            "sample_count": ray_count.astype(np.int64),
            "state": states,
            "offsets": offsets.astype(np.float32),
            "backface_fraction": backface.astype(np.float32),
            "visibility": visibility.astype(np.float32),
            **maps,
            "segments": segments.astype(np.int64),
            "passes": passes.astype(np.int32),
        }


def finish_visibility_maps(sums: np.ndarray, moments_sh: np.ndarray, size: int) -> np.ndarray:
    """Bordered maps ``[n, size + 2, size + 2, 2]`` float32 of mean and mean squared hit distance.

    ``sums`` ``[n, size * size, 3]``: the texels' filtered ``(w, w d, w d^2)``; a texel that no
    ray reached (or an unbaked probe) takes the order-1 SH moments ``moments_sh [n, 4, 2]``
    along its centre.
    """
    n = sums.shape[0]
    weight = sums[..., 0:1]
    reached = weight > 0.0
    filtered = sums[..., 1:3] / np.where(reached, weight, 1.0)
    if not reached.all():
        y1 = eval_basis_f64(cv.octahedral_texel_directions(size).reshape(-1, 3), VISIBILITY_ORDER)  # [T, 4]
        fallback = np.einsum("tk,nkm->ntm", y1, moments_sh)
        filtered = np.where(reached, filtered, fallback)
    return cv.octahedral_add_border(filtered.reshape(n, size, size, 2)).astype(np.float32)


def pass_stderr(csum: np.ndarray, csq: np.ndarray, passes: int | np.ndarray) -> np.ndarray:
    """Standard error of the mean of ``passes`` pass estimates from their sum and sum of squares."""
    n = np.asarray(passes, dtype=np.float64)
    mean = csum / n
    var = np.maximum(csq - n * mean * mean, 0.0) / np.maximum(n - 1.0, 1.0)
    return np.sqrt(var / n)
