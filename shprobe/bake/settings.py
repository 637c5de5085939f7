"""What a bake is given: :class:`BakeSettings` (everything its result depends on) and
:class:`BakeRuntime` (how it runs), and what it reports (:class:`BakeProgress`)."""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
import warp as wp

from .. import conventions as cv
from .._arrays import DeviceLike, as_enum
from ..scene.device import BvhConstructor
from ..distributed import check_client, device_names
from ..errors import InvalidArgumentError, ShprobeError

__all__ = ["BakeSettings", "BakeRuntime", "BakeProgress", "BakeInterrupted", "DarkSceneWarning"]

#: BVH leaf size of CPU bakes: 3 triangles per leaf traced 5-13 % faster than Warp's
#: default of 4 on box_field and about 35 % faster on the Cornell box (docs/performance.md).
CPU_BVH_LEAF_SIZE = 3

MAX_BAKE_ORDER = 8
#: Default texels per side of the octahedral visibility maps (docs/accuracy.md has the measurements).
DEFAULT_VISIBILITY_MAP_SIZE = 16
MAX_VISIBILITY_MAP_SIZE = 64
#: Texels of the visibility map take rays within this cosine lobe weight of their centre.
VISIBILITY_LOBE_CUTOFF = 1.0e-3
#: Most rays one probe may take (2**26): per-probe counters are int32, and more is never useful.
MAX_RAYS_PER_PROBE = 1 << 26


def check_int(owner: Any, name: str, lo: int, hi: int | None = None, *, optional: bool = False) -> None:
    """Check the integer field ``name`` of the frozen dataclass ``owner`` lies in ``[lo, hi]`` and store it as
    a plain ``int`` (None passes when ``optional``)."""
    v = getattr(owner, name)
    if optional and v is None:
        return
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
        raise InvalidArgumentError(name, f"must be an integer, got {v!r}")
    if hi is None and v < lo:
        raise InvalidArgumentError(name, f"must be at least {lo}, got {v}")
    if hi is not None and not lo <= v <= hi:
        raise InvalidArgumentError(name, f"must lie in [{lo}, {hi}], got {v}")
    object.__setattr__(owner, name, int(v))


@dataclass(frozen=True)
class BakeSettings:
    """Everything that decides a bake's result (how it runs is :class:`BakeRuntime`)."""

    rays_per_probe: int = 1024
    """Ray budget per probe; rounded up to whole passes."""
    rays_per_pass: int | None = None
    """Rays per probe per pass: one randomly rotated spherical Fibonacci set; None:
    ``rays_per_probe // 8`` clamped to [1, 64] (8 passes for budgets up to 512 rays)."""
    bounces: int = 16
    """Most diffuse reflections per path (0: only light seen directly from the probe)."""
    order: int = 2
    """SH order of the coefficients (``(order+1)**2`` per channel)."""
    seed: int = 0
    """Seed of the counter-based random numbers (0 .. 2**32-1)."""
    target_error: float | None = None
    """Stop a probe once every coefficient's standard error is at most this (coefficient
    units, W/(m^2) per the SH normalisation); None: always spend the full budget."""
    min_passes: int = 4
    """Passes before ``target_error`` is tested (the standard error needs a few)."""
    russian_roulette_start: int = 3
    """First bounce at which paths may be terminated by Russian roulette."""
    ray_epsilon: float | None = None
    """Ray-origin offset along the geometric normal, metres; None: 1e-4 x the size of the scene and grid."""
    backface_threshold: float = 0.25
    """A probe is inside geometry when more than this fraction of its first hits are back faces."""
    relocation_rays: int = 64
    """Rays per probe of each inside test."""
    relocation_iterations: int = 4
    """Most moves per probe before it is declared invalid."""
    max_offset: float = 0.45
    """Largest relocation per axis, as a fraction of the cell spacing."""
    relocation_clearance: float = 0.05
    """How far past the back face a probe is moved, as a fraction of the smallest spacing."""
    frontface_clearance: float = 0.0
    """A probe closer than this to a front face (as a fraction of the smallest spacing) is moved away from
    it, towards its farthest free direction (RTXGI's relocation); 0: probes outside geometry stay put."""
    visibility_max_distance: float | None = None
    """Distance recorded for misses and clamp of hit distances, metres; None: 1.5 x the cell diagonal."""
    visibility_map_size: int = DEFAULT_VISIBILITY_MAP_SIZE
    """Texels per side of each probe's octahedral map of hit-distance moments (stored with a
    one-texel border); 0: no map, the blend falls back to the order-1 SH moments."""
    visibility_sharpness: float = 50.0
    """Exponent of the cosine lobe that filters hit distances into the map's texels (DDGI's
    distance exponent; 50 is a lobe about 10 degrees wide at half weight)."""

    def __post_init__(self):
        check_int(self, "rays_per_probe", 1, MAX_RAYS_PER_PROBE)
        check_int(self, "rays_per_pass", 1, 1 << 20, optional=True)
        check_int(self, "bounces", 0, 1024)
        check_int(self, "order", 0, MAX_BAKE_ORDER)
        check_int(self, "seed", 0, 2**32 - 1)
        check_int(self, "min_passes", 2)
        check_int(self, "russian_roulette_start", 1)
        check_int(self, "relocation_rays", 1, 1 << 16)
        check_int(self, "relocation_iterations", 0, 64)
        check_int(self, "visibility_map_size", 0, MAX_VISIBILITY_MAP_SIZE)
        if self.visibility_map_size == 1:
            raise InvalidArgumentError("visibility_map_size", "must be 0 (no map) or at least 2 texels per side, got 1")
        for name, lo, hi in (
            ("backface_threshold", 0.0, 1.0),
            ("max_offset", 0.0, 0.5),
            ("relocation_clearance", 0.0, 0.5),
            ("frontface_clearance", 0.0, 0.5),
            ("visibility_sharpness", 1.0, 1.0e4),
        ):
            v = float(getattr(self, name))
            if not lo <= v <= hi:  # NaN fails too
                raise InvalidArgumentError(name, f"must lie in [{lo}, {hi}], got {v}")
            object.__setattr__(self, name, v)
        for name in ("target_error", "ray_epsilon", "visibility_max_distance"):
            v = getattr(self, name)
            if v is not None:
                v = float(v)
                if not math.isfinite(v) or v <= 0.0:
                    raise InvalidArgumentError(name, f"must be positive, got {v}")
                object.__setattr__(self, name, v)
        if self.pass_count < 2:
            raise InvalidArgumentError(
                "rays_per_probe",
                f"must allow at least 2 passes of {self.pass_rays} rays (for a standard error), got {self.rays_per_probe}",
            )

    @property
    def pass_rays(self) -> int:
        """Rays per probe per pass: ``rays_per_pass``, or its default for ``rays_per_probe``."""
        if self.rays_per_pass is not None:
            return int(self.rays_per_pass)
        return int(min(64, max(1, self.rays_per_probe // 8)))

    @property
    def pass_count(self) -> int:
        """Most passes per probe: ``ceil(rays_per_probe / pass_rays)``."""
        return -(-self.rays_per_probe // self.pass_rays)

    @property
    def coeff_count(self) -> int:
        return cv.coeff_count(self.order)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "BakeSettings":
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})


@dataclass(frozen=True)
class BakeProgress:
    """What a progress callback receives, after every pass of every brick."""

    probes_done: float
    """Probes finished, counting the current brick's share by passes done (fractional)."""
    probe_count: int
    bricks_done: int
    brick_count: int
    rays_traced: int
    """Probe rays traced so far in this call (not counting resumed bricks)."""
    segments_traced: int
    """Every ray segment traced so far in this call: probe rays, bounces and shadow rays."""
    elapsed_s: float
    """Seconds since the bake started."""
    kernel_load_s: float = 0.0
    """Seconds of ``elapsed_s`` spent loading the bake's kernels (compiling them, on a cold Warp cache)."""


@dataclass(frozen=True)
class BakeRuntime:
    """How a bake runs: where, in what pieces, with which checkpoints and reports. None of it changes
    the result's bits, except the BVH (``bvh_constructor``, ``leaf_size``: the BVH decides which of two
    triangles a ray grazing their shared edge hits, so another BVH may change a few rays' paths)."""

    device: DeviceLike = "cpu"
    """Warp device ("cpu", "cuda", "cuda:1" or a ``wp.context.Device``); with a ``client``, every
    worker's device unless ``devices`` gives each its own."""
    threads: int | None = None
    """CPU launch threads (None: ``$SHPROBE_THREADS``, else every core); with a ``client``, each task's
    threads on its worker."""
    brick_size: int | None = None
    """Probes per brick, the unit of checkpoints and cluster tasks (None: on the CPU a 16th of the volume
    within [``CPU_MIN_BRICK``, ``CPU_MAX_BRICK``], on CUDA a 16th and at least 65536, on a cluster
    several bricks per worker thread)."""
    checkpoint: Path | None = None
    """Directory where finished bricks are written as the bake runs (None: no checkpoint)."""
    resume: bool = False
    """Reuse the bricks found in ``checkpoint`` (written by any brick size) and bake only the rest."""
    keep_checkpoint: bool = False
    """Keep ``checkpoint`` when the bake completes (else it is removed)."""
    progress: Callable[[BakeProgress], None] | None = None
    """Called with a :class:`BakeProgress` after every pass (on a cluster, every brick); an exception
    raised there aborts the bake, finished bricks stay in the checkpoint."""
    stop_after_bricks: int | None = None
    """Raise :class:`BakeInterrupted` after baking this many bricks (None: bake them all)."""
    bvh_constructor: BvhConstructor | None = None
    """``wp.Mesh`` BVH builder (None: SAH on the CPU, LBVH on CUDA)."""
    leaf_size: int | None = None
    """Triangles per BVH leaf (None: ``CPU_BVH_LEAF_SIZE`` on the CPU, Warp's default on CUDA)."""
    passes_per_launch: int | None = None
    """Most passes one trace launch holds (None: as many as fit ``ProbeTracer.MAX_LAUNCH_RAYS``)."""
    client: Any = None
    """A ``dask.distributed.Client``: bake the bricks as tasks on its cluster (:mod:`shprobe.distributed`)."""
    devices: tuple[str, ...] | None = None
    """With a ``client``: one Warp device name per worker (``("cuda:0", "cuda:1")``)."""

    def __post_init__(self):
        if self.device is not None and not isinstance(self.device, (str, wp.Device)):
            raise InvalidArgumentError("device", f"must be a Warp device or its name, got {self.device!r}")
        check_int(self, "threads", 1, optional=True)
        check_int(self, "brick_size", 1, optional=True)
        check_int(self, "stop_after_bricks", 0, optional=True)
        check_int(self, "leaf_size", 1, optional=True)
        check_int(self, "passes_per_launch", 1, optional=True)
        if self.checkpoint is not None:
            if not isinstance(self.checkpoint, (str, os.PathLike)):
                raise InvalidArgumentError("checkpoint", f"must be a directory path, got {self.checkpoint!r}")
            object.__setattr__(self, "checkpoint", Path(self.checkpoint))
        elif self.resume:
            raise InvalidArgumentError("resume", "needs a checkpoint directory")
        if self.progress is not None and not callable(self.progress):
            raise InvalidArgumentError("progress", f"must be callable, got {type(self.progress).__name__}")
        if self.bvh_constructor is not None:
            object.__setattr__(self, "bvh_constructor",
                               as_enum(BvhConstructor, self.bvh_constructor, "bvh_constructor"))
        if self.client is None:
            if self.devices is not None:
                raise InvalidArgumentError("devices", "needs a client: the devices are its workers'")
            return
        check_client(self.client)
        names = device_names(self.device, self.devices)  # checked by form: the devices are the workers'
        if self.devices is not None:
            object.__setattr__(self, "devices", tuple(names))

    @property
    def target_devices(self) -> list[str]:
        """The device name of each worker of a cluster bake (``devices``, else ``device`` for all)."""
        return device_names(self.device, self.devices)


class DarkSceneWarning(UserWarning):
    """:func:`shprobe.bake.bake` was given a scene with no light (:attr:`shprobe.scene.Scene.is_dark`): the
    volume is zero."""


class BakeInterrupted(ShprobeError):
    """Raised by :func:`shprobe.bake.bake` when ``stop_after_bricks`` bricks are done (resume from the
    checkpoint)."""
