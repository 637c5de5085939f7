"""Ground truth: a numpy wavefront path tracer on Embree (embreex), independent of the Warp kernels.

It shares only the scene model (:mod:`shprobe.scene`: geometry, materials and the lights'
definitions, including their sampling pdfs: the environment's texel pdf table, the emitter
list's CDF and area pdfs, the sun's cone) and the conventions (:mod:`shprobe.conventions`)
with the Warp bake, so when the two agree it means something. It draws its light samples
itself, from those tables.

Transport (as :mod:`shprobe.scene` defines it)
-----------------------------------------------
* Two-sided Lambertian surfaces of albedo ``base_color * texture(uv) * (1 - metallic)``
  (geometric normals, no interpolation; textures sampled at the hit's ``uv`` by
  :meth:`shprobe.scene.Texture.sample`, bilinear with REPEAT wrapping, the bake's rule),
  two-sided emissive triangles, a lat-long environment, a sun disc of uniform radiance.
* At every surface vertex: next-event estimation of **each** light type present (one
  sample each of the emitter list, the environment and the sun), and one cosine-weighted
  BSDF sample whose hits on emitters, the environment or the sun cone are weighted against
  the corresponding light sampling by the power heuristic (Veach 1997). The sun is not a
  special case: BSDF-sampled rays that land in its cone count, with MIS weights (which are
  ~0 for the 0.53 degree sun, since its light pdf is ~1.5e4 / sr).
* :attr:`PathOptions.strategy` ``"light"`` keeps only light sampling for direct light (BSDF-sampled hits
  on lights count 0), ``"bsdf"`` only BSDF sampling (no next-event estimation); both are
  unbiased and exist to check MIS.
* Russian roulette from segment ``rr_depth`` (:class:`PathOptions`) on, surviving with probability
  ``min(1, max_channel(throughput))``; at most ``max_depth`` segments (rays) per path
  counted from the query (1 = light arriving directly; the default 64 leaves a truncation
  bias below ``albedo**64``).
* Ray origins move ``offset = 1e-4 * scene size`` along the geometric normal, to the side
  the new ray leaves from; shadow rays are Embree occlusion queries ending ``offset``
  before the light sample.

Statistics
----------
Each query point gets ``spp`` independent samples (paths); a result holds their mean and
its standard error ``sqrt(sample variance / spp)`` (NaN for ``spp = 1``). Random numbers
are counter-based (a splitmix64 hash of the seed, the sample's global index
``point * spp + sample``, the segment and the dimension: one 64-bit hash per dimension slot,
giving a 53-bit uniform for discrete choices and Russian roulette, or two 24-bit float32
uniforms for directions and points), so a fixed seed gives the same samples whatever the
thread count or chunk size; per-point statistics are combined over fixed chunk boundaries
in a fixed order, so the result is bit-identical across thread counts (and equal to
rounding across chunk sizes).

Numerics: path state is float32 structure-of-arrays (``[3, N]`` rows; Embree traces float32
rays anyway), per-path radiance is summed and the statistics are kept in float64, and so
are the pdfs of the first (query) vertex of :func:`probe_sh`. Environment texels and long
emitter lists are drawn from Walker alias tables built from the scene's own probabilities;
cosine-weighted directions are ``normalize(n + s)`` with ``s`` uniform on the sphere.

Options: :class:`PathOptions` (``max_depth``, ``rr_depth``, ``strategy``, ``chunk_size``)
decide the result with ``spp`` and ``seed``; ``threads``, ``progress`` and ``client`` only say
where it runs. Chunks of ``chunk_size`` paths run on a thread pool of ``threads`` workers (every
core by default; Embree and numpy's array loops release the GIL). Each call builds the Embree BVH
of the scene it is given; :func:`prepare` builds it once for many calls.

Every estimator takes ``client``, a ``dask.distributed.Client`` (:mod:`shprobe.distributed`):
batches of chunks then run as tasks on its cluster's workers, each with ``threads`` threads
(default ``$SHPROBE_THREADS`` there, else every core), and are merged in chunk order, so the
result is the same bits as in one process whatever the workers; each worker builds the
scene's BVH once and keeps it for later calls.

Roughness in :func:`glossy` is perceptual: ``alpha = roughness**2``.

Modules: :mod:`.prepared` (the scene on Embree), :mod:`.rng` (random numbers, alias tables),
:mod:`.bsdf`, :mod:`.lights` (light sampling), :mod:`.tracer` (the path loop),
:mod:`.estimator` (chunks, moments, the cluster), :mod:`.estimators` (the public estimators) and
:mod:`.basis` (:func:`sh_basis`), with the options and result types in :mod:`.options`.
"""

from __future__ import annotations

import sys
import types
import warnings

from . import estimator as _estimator
from . import rng as _rng
from . import tracer as _tracer_module
from .basis import sh_basis
from .estimators import glossy, irradiance, probe_sh, radiance, render
from .options import (DEFAULT_CHUNK_SIZE, DEFAULT_MAX_DEPTH, DEFAULT_RR_DEPTH, MAX_SH_ORDER, MAX_SPP, Estimate,
                      PathOptions, Strategy)
from .prepared import OFFSET_SCALE, PreparedScene, prepare
from .tracer import ray_log

__all__ = [
    "Estimate",
    "Strategy",
    "PathOptions",
    "PreparedScene",
    "prepare",
    "radiance",
    "irradiance",
    "glossy",
    "probe_sh",
    "render",
    "sh_basis",
    "ray_log",
    "MAX_SH_ORDER",
    "MAX_SPP",
    "DEFAULT_MAX_DEPTH",
    "DEFAULT_RR_DEPTH",
    "DEFAULT_CHUNK_SIZE",
    "OFFSET_SCALE",
]

# Kept under their old names: the alias table (its tests) and the cluster task (pickled by name).
_Alias = _rng._Alias
_chunks_on_worker = _estimator._chunks_on_worker


class _Package(types.ModuleType):
    """``shprobe.reference._ray_log`` (deprecated: use :func:`ray_log`) reads and sets the tracer's log."""

    @property
    def _ray_log(self) -> list | None:
        return _tracer_module._ray_log

    @_ray_log.setter
    def _ray_log(self, value: list | None) -> None:
        warnings.warn("shprobe.reference._ray_log is deprecated; use `with shprobe.reference.ray_log() as log:`",
                      DeprecationWarning, stacklevel=2)
        _tracer_module._ray_log = value


sys.modules[__name__].__class__ = _Package
