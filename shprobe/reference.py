"""Ground truth: a numpy wavefront path tracer on Embree (embreex), independent of the Warp kernels.

It shares only the scene model (:mod:`shprobe.scene`: geometry, materials and the light
samplers) and the conventions (:mod:`shprobe.conventions`) with the Warp bake, so when
the two agree it means something.

Transport (as :mod:`shprobe.scene` defines it)
-----------------------------------------------
* Two-sided Lambertian surfaces of albedo ``base_color * (1 - metallic)`` (geometric
  normals, no interpolation), two-sided emissive triangles, a lat-long environment, a sun
  disc of uniform radiance.
* At every surface vertex: next-event estimation of **each** light type present (one
  sample each of the emitter list, the environment and the sun), and one cosine-weighted
  BSDF sample whose hits on emitters, the environment or the sun cone are weighted against
  the corresponding light sampling by the power heuristic (Veach 1997). The sun is not a
  special case: BSDF-sampled rays that land in its cone count, with MIS weights (which are
  ~0 for the 0.53 degree sun, since its light pdf is ~1.5e4 / sr).
* ``strategy`` ``"light"`` keeps only light sampling for direct light (BSDF-sampled hits
  on lights count 0), ``"bsdf"`` only BSDF sampling (no next-event estimation); both are
  unbiased and exist to check MIS.
* Russian roulette from segment ``rr_depth`` on, surviving with probability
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
``point * spp + sample``, the segment and the dimension), so a fixed seed gives the same
samples whatever the thread count or chunk size; per-point statistics are combined over
fixed chunk boundaries in a fixed order, so the result is bit-identical across thread
counts (and equal to rounding across chunk sizes).

Chunks of ``chunk_size`` paths run on a thread pool of ``threads`` workers (every core by
default; Embree and numpy's array loops release the GIL). Each call builds the Embree BVH
of the scene it is given; :func:`prepare` builds it once for many calls.

Roughness in :func:`glossy` is perceptual: ``alpha = roughness**2``.
"""

from __future__ import annotations

import enum
import sys
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Callable

import numpy as np

from . import sampling as smp
from ._arrays import check_array, check_directions, cpu_thread_count
from .camera import Camera
from .errors import InvalidArgumentError
from .scene import Scene

__all__ = [
    "Estimate",
    "Strategy",
    "PreparedScene",
    "prepare",
    "radiance",
    "irradiance",
    "glossy",
    "probe_sh",
    "render",
    "sh_basis",
    "MAX_SH_ORDER",
    "DEFAULT_MAX_DEPTH",
    "DEFAULT_CHUNK_SIZE",
]

DEFAULT_MAX_DEPTH = 64
DEFAULT_RR_DEPTH = 4
DEFAULT_CHUNK_SIZE = 1 << 15
#: Most paths per point (2**30): sample indices are hashed as 64-bit point x spp + sample.
MAX_SPP = 1 << 30
#: Highest SH band of :func:`sh_basis` (Sloan's polynomial forms through band 4).
MAX_SH_ORDER = 4
#: Ray-origin offset as a fraction of the scene size.
OFFSET_SCALE = 1e-4
#: When a list, every Embree query appends ``(kind, origins, dirs, tmax)`` to it
#: (``kind`` "intersect" or "occluded"): benchmarks replay them through raw Embree.
_ray_log: list | None = None


class Strategy(str, enum.Enum):
    """How direct light is sampled at each vertex."""

    MIS = "mis"
    """Light sampling and BSDF sampling, combined by the power heuristic."""
    LIGHT = "light"
    """Light sampling only (next-event estimation)."""
    BSDF = "bsdf"
    """BSDF sampling only."""


@dataclass
class Estimate:
    """A Monte Carlo estimate: ``mean`` and its standard error ``stderr`` (same shape)."""

    mean: np.ndarray
    stderr: np.ndarray
    spp: int
    """Independent samples per point."""
    rays: int = 0
    """Embree queries cast (closest-hit and shadow rays together)."""

    def zscore(self, expected) -> np.ndarray:
        """``(mean - expected) / stderr`` (elementwise)."""
        return (self.mean - np.asarray(expected, dtype=np.float64)) / self.stderr


# --------------------------------------------------------------------------------------
# Counter-based random numbers

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX2 = np.uint64(0x94D049BB133111EB)
#: Random dimensions reserved per path vertex.
_DIMS = 16
# Dimension slots within a vertex.
_SLOT_EMITTER, _SLOT_ENV, _SLOT_SUN, _SLOT_BSDF, _SLOT_RR, _SLOT_PIXEL = 0, 3, 5, 7, 9, 10


def _mix64(x: np.ndarray) -> np.ndarray:
    """The splitmix64 finaliser (S. Vigna), elementwise on uint64 arrays (wrapping arithmetic)."""
    x = x ^ (x >> np.uint64(30))
    x = x * _MIX1
    x = x ^ (x >> np.uint64(27))
    x = x * _MIX2
    return x ^ (x >> np.uint64(31))


def _path_keys(seed: int, sample_ids: np.ndarray) -> np.ndarray:
    seed_key = _mix64(np.array([seed], dtype=np.uint64) + _GOLDEN)
    return _mix64(_mix64(sample_ids.astype(np.uint64) + seed_key))


def _uniforms(keys: np.ndarray, vertex: int, slot: int, count: int) -> np.ndarray:
    """``[len(keys), count]`` uniforms in [0, 1) of dimensions ``vertex * _DIMS + slot + j``."""
    out = np.empty((keys.shape[0], count))
    for j in range(count):
        offset = np.uint64(((vertex * _DIMS + slot + j + 1) * 0x9E3779B97F4A7C15) & 0xFFFFFFFFFFFFFFFF)
        x = _mix64(keys + offset)
        out[:, j] = (x >> np.uint64(11)).astype(np.float64) * (1.0 / 9007199254740992.0)
    return out


# --------------------------------------------------------------------------------------
# BSDFs at a set of vertices (numpy arrays of one row per vertex)


class _Lambert:
    """``f = albedo / pi`` about unit normals (``albedo = pi`` turns it into the irradiance integrand)."""

    def __init__(self, normal: np.ndarray, albedo: np.ndarray):
        self.normal = normal
        self.albedo = albedo

    def eval(self, rows: np.ndarray, wi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        c = np.maximum(0.0, np.einsum("ij,ij->i", self.normal[rows], wi))
        return self.albedo[rows] * (c / np.pi)[:, None], c / np.pi

    def sample(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        local, pdf = smp.sample_cosine_hemisphere(u)
        t, b = smp.orthonormal_basis(self.normal)
        return smp.to_world(local, t, b, self.normal), self.albedo.copy(), pdf


class _GGX:
    """GGX specular reflection seen from ``wo`` (unit, towards the viewer), visible-normal sampled."""

    def __init__(self, normal: np.ndarray, wo: np.ndarray, alpha: np.ndarray, f0: np.ndarray):
        self.normal = normal
        self.t, self.b = smp.orthonormal_basis(normal)
        self.wo_local = smp.to_local(wo, self.t, self.b, normal)
        self.alpha = alpha
        self.f0 = f0

    def eval(self, rows: np.ndarray, wi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        wi_l = smp.to_local(wi, self.t[rows], self.b[rows], self.normal[rows])
        wo_l, a = self.wo_local[rows], self.alpha[rows]
        return smp.ggx_brdf_cos(wo_l, wi_l, a, self.f0[rows]), smp.ggx_reflection_pdf(wo_l, wi_l, a)

    def sample(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        h = smp.sample_ggx_vndf(self.wo_local, self.alpha, u)
        wi_l = smp.reflect(self.wo_local, h)
        f_cos = smp.ggx_brdf_cos(self.wo_local, wi_l, self.alpha, self.f0)
        pdf = smp.ggx_reflection_pdf(self.wo_local, wi_l, self.alpha)
        ok = pdf > 0.0
        weight = np.where(ok[:, None], f_cos / np.where(ok, pdf, 1.0)[:, None], 0.0)
        return smp.to_world(wi_l, self.t, self.b, self.normal), weight, pdf


class _Sphere:
    """The whole sphere of directions at free points, uniformly sampled (``f cos = 1``)."""

    normal = None

    def __init__(self, count: int):
        self.count = count

    def eval(self, rows: np.ndarray, wi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return np.ones((rows.shape[0], 3)), np.full(rows.shape[0], smp.UNIFORM_SPHERE_PDF)

    def sample(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        d, pdf = smp.sample_uniform_sphere(u)
        return d, np.full((u.shape[0], 3), 1.0 / smp.UNIFORM_SPHERE_PDF), pdf


# --------------------------------------------------------------------------------------
# The scene on Embree


class PreparedScene:
    """A scene on Embree (its BVH built once) with the per-triangle tables and lights the tracer reads.

    Every function of this module accepts a :class:`~shprobe.scene.Scene` (prepared on each
    call) or one of these (prepared once with :func:`prepare`, for many queries).
    """

    def __init__(self, scene: Scene):
        if not isinstance(scene, Scene):
            raise InvalidArgumentError("scene", f"must be a shprobe.scene.Scene, got {type(scene).__name__}")
        self.scene = scene
        pos = np.asarray(scene.positions, dtype=np.float64)
        idx = np.asarray(scene.indices, dtype=np.int64).reshape(-1, 3)
        self.triangle_count = int(idx.shape[0])
        lo, hi = (pos.min(axis=0), pos.max(axis=0)) if pos.size else (np.zeros(3), np.zeros(3))
        size = max(float(np.linalg.norm(hi - lo)), float(np.abs(np.concatenate([lo, hi])).max()), 1e-3)
        #: Ray-origin offset along the geometric normal, metres.
        self.offset = OFFSET_SCALE * size
        self.embree = None
        self.emitters = None
        if self.triangle_count:
            from embreex import rtcore_scene as rtcs
            from embreex.mesh_construction import TriangleMesh

            self.v0 = pos[idx[:, 0]]
            self.e1 = pos[idx[:, 1]] - self.v0
            self.e2 = pos[idx[:, 2]] - self.v0
            ng = np.cross(self.e1, self.e2)
            length = np.linalg.norm(ng, axis=1, keepdims=True)
            self.normal = np.where(length > 0.0, ng / np.where(length > 0.0, length, 1.0), 0.0)
            mids = np.asarray(scene.material_ids, dtype=np.int64)
            self.albedo = np.array([m.diffuse_albedo for m in scene.materials], dtype=np.float64)[mids]
            self.emission = np.array([m.emission for m in scene.materials], dtype=np.float64).reshape(-1, 3)[mids]
            self.embree = rtcs.EmbreeScene()
            TriangleMesh(self.embree, np.ascontiguousarray(pos, dtype=np.float32), np.ascontiguousarray(idx, dtype=np.int32))
            # The first query commits (builds the BVH); do it here, not racing in the pool.
            self.embree.run(np.zeros((1, 3), np.float32), np.array([[0.0, 1.0, 0.0]], np.float32))
            if np.any(self.emission > 0.0):
                em = scene.emitters
                if len(em.triangles):
                    self.emitters = em
        self.env = scene.environment
        self.sun = scene.sun
        if self.sun is not None:
            self.sun_radiance = np.asarray(self.sun.radiance, dtype=np.float64).reshape(3)


def prepare(scene: Scene) -> PreparedScene:
    """Build the Embree BVH of ``scene`` once, for many queries (pass the result as ``scene``)."""
    return scene if isinstance(scene, PreparedScene) else PreparedScene(scene)


class _Tracer:
    """The path-tracing loop over a prepared scene, with one set of options."""

    def __init__(self, scene: Scene | PreparedScene, *, max_depth: int, rr_depth: int, strategy: Strategy):
        # Share the prepared arrays and lights (no copies); the options and counters are ours.
        self.__dict__.update(vars(prepare(scene)))
        self.max_depth = max_depth
        self.rr_depth = rr_depth
        self.strategy = strategy
        self.rays = 0
        self._lock = threading.Lock()

    # -- Embree queries ------------------------------------------------------------------

    def intersect(self, o: np.ndarray, d: np.ndarray):
        """``(triangle [N] (-1 on a miss), t [N], b1 [N], b2 [N])`` of the closest hits."""
        n = o.shape[0]
        if self.embree is None or n == 0:
            return np.full(n, -1, np.int64), np.full(n, np.inf), np.zeros(n), np.zeros(n)
        o32, d32 = np.ascontiguousarray(o, np.float32), np.ascontiguousarray(d, np.float32)
        self._count("intersect", o32, d32, None)
        r = self.embree.run(o32, d32, output=1)
        tri = r["primID"].astype(np.int64)
        tri[r["geomID"] < 0] = -1
        return tri, r["tfar"].astype(np.float64), r["u"].astype(np.float64), r["v"].astype(np.float64)

    def occluded(self, o: np.ndarray, d: np.ndarray, tmax: np.ndarray | None) -> np.ndarray:
        """Whether anything lies along each ray before ``tmax`` (infinity when None) ``[N]`` bool."""
        n = o.shape[0]
        if self.embree is None or n == 0:
            return np.zeros(n, bool)
        kw = {} if tmax is None else {"dists": np.ascontiguousarray(tmax, np.float32)}
        o32, d32 = np.ascontiguousarray(o, np.float32), np.ascontiguousarray(d, np.float32)
        self._count("occluded", o32, d32, kw.get("dists"))
        hit = self.embree.run(o32, d32, query="OCCLUDED", **kw)
        return np.asarray(hit) != -1

    def _count(self, kind: str, o32: np.ndarray, d32: np.ndarray, tmax) -> None:
        with self._lock:
            self.rays += o32.shape[0]
            if _ray_log is not None:
                _ray_log.append((kind, o32, d32, tmax))

    def origin(self, x: np.ndarray, normal: np.ndarray | None, d: np.ndarray) -> np.ndarray:
        """Ray origins: ``x`` moved along ``normal`` to the side of ``d`` (unchanged without a normal)."""
        if normal is None:
            return x
        side = np.where(np.einsum("ij,ij->i", normal, d) >= 0.0, self.offset, -self.offset)
        return x + normal * side[:, None]

    # -- MIS weights -----------------------------------------------------------------------

    def light_weight(self, pdf_light: np.ndarray, pdf_bsdf: np.ndarray) -> np.ndarray:
        if self.strategy is Strategy.LIGHT:
            return np.ones_like(pdf_light)
        return smp.power_heuristic(pdf_light, pdf_bsdf)

    def hit_weight(self, pdf_bsdf: np.ndarray | None, pdf_light: np.ndarray) -> np.ndarray:
        """Weight of light reached by a BSDF-sampled ray (``pdf_bsdf`` None: a primary ray, weight 1)."""
        if pdf_bsdf is None or self.strategy is Strategy.BSDF:
            return np.ones_like(pdf_light)
        if self.strategy is Strategy.LIGHT:
            return np.zeros_like(pdf_light)
        return smp.power_heuristic(pdf_bsdf, pdf_light)

    # -- next-event estimation ---------------------------------------------------------------

    def direct(self, keys: np.ndarray, vertex: int, x: np.ndarray, normal, bsdf) -> list:
        """Light-sampled direct light at vertices ``x [M, 3]``: a list of ``(rows, wi, value)``.

        ``value [K, 3]`` is ``f cos L / pdf_light`` times its MIS weight, unoccluded, for the
        vertex rows ``rows [K]`` sampled towards ``wi [K, 3]``.
        """
        out = []
        if self.strategy is Strategy.BSDF or x.shape[0] == 0:
            return out
        m = x.shape[0]
        if self.emitters is not None:
            u = _uniforms(keys, vertex, _SLOT_EMITTER, 3)
            p, nl, tri, pdf_area = self.emitters.sample(u)
            wi = p - x
            dist = np.linalg.norm(wi, axis=1)
            wi = wi / np.where(dist > 0.0, dist, 1.0)[:, None]
            cos_l = np.abs(np.einsum("ij,ij->i", nl, wi))
            ok = (pdf_area > 0.0) & (cos_l > 1e-12) & (dist > 2.0 * self.offset)
            rows = np.nonzero(ok)[0]
            self._add_direct(out, rows, x, normal, bsdf, wi[rows], pdf_area[rows] * dist[rows] ** 2 / cos_l[rows],
                             self.emission[tri[rows]], target=p[rows])
        if self.env is not None:
            u = _uniforms(keys, vertex, _SLOT_ENV, 2)
            wi, pdf = self.env.sample(u)
            rows = np.nonzero(pdf > 0.0)[0]
            self._add_direct(out, rows, x, normal, bsdf, wi[rows], pdf[rows], self.env.radiance(wi[rows]))
        if self.sun is not None:
            u = _uniforms(keys, vertex, _SLOT_SUN, 2)
            wi, pdf = self.sun.sample(u)
            rows = np.arange(m)
            self._add_direct(out, rows, x, normal, bsdf, wi, pdf, np.broadcast_to(self.sun_radiance, (m, 3)))
        return out

    def _add_direct(self, out, rows, x, normal, bsdf, wi, pdf_light, le, target=None):
        if rows.size == 0:
            return
        f_cos, pdf_bsdf = bsdf.eval(rows, wi)
        contrib = f_cos * le * (self.light_weight(pdf_light, pdf_bsdf) / pdf_light)[:, None]
        keep = np.nonzero(np.any(contrib > 0.0, axis=1))[0]
        if keep.size == 0:
            return
        rows, wi, contrib = rows[keep], wi[keep], contrib[keep]
        o = self.origin(x[rows], None if normal is None else normal[rows], wi)
        if target is None:
            blocked = self.occluded(o, wi, None)
        else:
            seg = target[keep] - o
            length = np.linalg.norm(seg, axis=1)
            blocked = self.occluded(o, seg / length[:, None], np.maximum(length - self.offset, 0.0))
        vis = ~blocked
        out.append((rows[vis], wi[vis], contrib[vis]))

    # -- the path loop ------------------------------------------------------------------------

    def escaped(self, d: np.ndarray, pdf_bsdf: np.ndarray | None) -> np.ndarray:
        """Radiance ``[N, 3]`` of the environment and sun along escaping rays, MIS-weighted."""
        le = np.zeros((d.shape[0], 3))
        if self.env is not None:
            le += self.env.radiance(d) * self.hit_weight(pdf_bsdf, self.env.pdf(d))[:, None]
        if self.sun is not None:
            pdf_sun = self.sun.pdf(d)  # 1 / solid angle inside the cone, else 0
            inside = pdf_sun > 0.0
            if np.any(inside):
                w = self.hit_weight(None if pdf_bsdf is None else pdf_bsdf[inside], pdf_sun[inside])
                le[inside] += self.sun_radiance * w[:, None]
        return le

    def incident(self, keys: np.ndarray, o: np.ndarray, d: np.ndarray, pdf_bsdf: np.ndarray | None, segment: int) -> np.ndarray:
        """Radiance ``[N, 3]`` arriving at ``o`` from direction ``-d``, estimated by one path each.

        ``segment`` is the index (from 1) of the rays ``(o, d)`` in their paths; ``pdf_bsdf``
        the solid-angle pdf they were sampled with (None for primary rays, which see
        light at full weight).
        """
        n = o.shape[0]
        radiance = np.zeros((n, 3))
        # Path state, compacted to the live paths: rows (into radiance), throughput, keys.
        rows = np.arange(n)
        beta = np.ones((n, 3))
        pdf_prev = pdf_bsdf
        at_infinity = self.env is not None or self.sun is not None
        while rows.size:
            tri, t, b1, b2 = self.intersect(o, d)
            miss = tri < 0
            if at_infinity and np.any(miss):
                le = self.escaped(d[miss], None if pdf_prev is None else pdf_prev[miss])
                radiance[rows[miss]] += beta[miss] * le
            hit = np.nonzero(~miss)[0]
            if hit.size == 0:
                break
            if hit.size < rows.size:
                rows, beta, keys, d = rows[hit], beta[hit], keys[hit], d[hit]
                tri, t, b1, b2 = tri[hit], t[hit], b1[hit], b2[hit]
                pdf_prev = None if pdf_prev is None else pdf_prev[hit]
            if self.emitters is not None:
                le = self.emission[tri]
                lit = np.nonzero(np.any(le > 0.0, axis=1))[0]
                if lit.size:
                    if pdf_prev is None or self.strategy is not Strategy.MIS:
                        w = self.hit_weight(pdf_prev, np.zeros(lit.size))
                    else:
                        cos_l = np.abs(np.einsum("ij,ij->i", self.normal[tri[lit]], d[lit]))
                        pdf_l = self.emitters.pdf_area(tri[lit]) * t[lit] ** 2 / np.maximum(cos_l, 1e-300)
                        w = self.hit_weight(pdf_prev[lit], pdf_l)
                    radiance[rows[lit]] += beta[lit] * le[lit] * w[:, None]
            if segment + 1 > self.max_depth:
                break
            # A Lambertian vertex, its normal turned towards the arriving ray.
            albedo = self.albedo[tri]
            live = np.nonzero(np.any(albedo > 0.0, axis=1))[0]
            if live.size < rows.size:
                rows, beta, keys, d, albedo = rows[live], beta[live], keys[live], d[live], albedo[live]
                tri, b1, b2 = tri[live], b1[live], b2[live]
            x = self.v0[tri] + b1[:, None] * self.e1[tri] + b2[:, None] * self.e2[tri]
            ng = self.normal[tri]
            ng *= np.where(np.einsum("ij,ij->i", ng, d) > 0.0, -1.0, 1.0)[:, None]
            bsdf = _Lambert(ng, albedo)
            for r, _wi, value in self.direct(keys, segment, x, ng, bsdf):
                radiance[rows[r]] += beta[r] * value
            if segment >= self.rr_depth:
                q = np.minimum(1.0, beta.max(axis=1))
                survive = np.nonzero(_uniforms(keys, segment, _SLOT_RR, 1)[:, 0] < q)[0]
                rows, keys, x, ng, albedo = rows[survive], keys[survive], x[survive], ng[survive], albedo[survive]
                beta = beta[survive] / q[survive][:, None]
                bsdf = _Lambert(ng, albedo)
            wi, weight, pdf = bsdf.sample(_uniforms(keys, segment, _SLOT_BSDF, 2))
            beta = beta * weight
            o, d, pdf_prev = self.origin(x, ng, wi), wi, pdf
            segment += 1
        return radiance

    def vertex_zero(self, keys: np.ndarray, x: np.ndarray, normal, bsdf, project: Callable | None = None) -> np.ndarray:
        """One-sample estimates at query vertices ``x [M, 3]`` of ``integral f cos L dw``.

        Without ``project`` the result is ``[M, 3]``; with it, ``project(wi [K, 3],
        value [K, 3]) -> [K, C]`` maps each light-carrying direction to what is
        accumulated (e.g. its SH projection), and the result is ``[M, C]``.
        """
        m = x.shape[0]
        proj = project if project is not None else (lambda wi, v: v)
        out = None

        def add(rows, wi, value):
            nonlocal out
            p = proj(wi, value)
            if out is None:
                out = np.zeros((m, p.shape[1]))
            out[rows] += p  # rows are distinct within one strategy

        for rows, wi, value in self.direct(keys, 0, x, normal, bsdf):
            add(rows, wi, value)
        wi, weight, pdf = bsdf.sample(_uniforms(keys, 0, _SLOT_BSDF, 2))
        rows = np.nonzero(np.any(weight > 0.0, axis=1))[0]
        o = self.origin(x[rows], None if normal is None else normal[rows], wi[rows])
        lin = self.incident(keys[rows], o, wi[rows], pdf[rows], 1)
        add(rows, wi[rows], weight[rows] * lin)
        return out


# --------------------------------------------------------------------------------------
# The estimator: chunks of samples on a thread pool, per-point mean and variance


def _progress_bar(progress: bool | None, total: int, desc: str):
    from tqdm import tqdm

    enabled = sys.stderr.isatty() if progress is None else bool(progress)
    return tqdm(total=total, desc=desc, unit="path", unit_scale=True, disable=not enabled, leave=False)


def _estimate(point_count: int, spp: int, width: int, sample_fn, *, seed: int, threads: int | None,
              chunk_size: int, progress: bool | None, desc: str) -> tuple[np.ndarray, np.ndarray]:
    """Mean and standard error ``[point_count, width]`` of ``sample_fn(points, keys) -> [M, width]``.

    Sample ``s`` of point ``p`` has global index ``p * spp + s``; chunks are fixed ranges of
    ``chunk_size`` global indices, each estimated independently and combined in order
    (Chan et al.'s pairwise update), so thread count never changes the result.
    """
    total = point_count * spp
    n_chunks = -(-total // chunk_size)
    count = np.zeros(point_count)
    mean = np.zeros((point_count, width))
    m2 = np.zeros((point_count, width))

    def work(c: int):
        lo, hi = c * chunk_size, min(total, (c + 1) * chunk_size)
        ids = np.arange(lo, hi, dtype=np.int64)
        points = ids // spp
        values = np.asarray(sample_fn(points, _path_keys(seed, ids)), dtype=np.float64)
        starts = np.concatenate([[0], np.nonzero(np.diff(points))[0] + 1])
        n = np.diff(np.concatenate([starts, [ids.size]])).astype(np.float64)
        mu = np.add.reduceat(values, starts, axis=0) / n[:, None]
        local = np.repeat(np.arange(starts.size), n.astype(np.int64))
        dev = np.add.reduceat((values - mu[local]) ** 2, starts, axis=0)
        return points[starts], n, mu, dev

    n_threads = min(cpu_thread_count(threads), n_chunks)
    with _progress_bar(progress, total, desc) as bar:
        pool = ThreadPoolExecutor(max_workers=n_threads) if n_threads > 1 else None
        try:
            results = pool.map(work, range(n_chunks)) if pool else map(work, range(n_chunks))
            for c, (pts, n_b, mu_b, m2_b) in enumerate(results):
                n_a = count[pts]
                n_ab = n_a + n_b
                delta = mu_b - mean[pts]
                mean[pts] += delta * (n_b / n_ab)[:, None]
                m2[pts] += m2_b + delta**2 * (n_a * n_b / n_ab)[:, None]
                count[pts] = n_ab
                bar.update(min(total, (c + 1) * chunk_size) - c * chunk_size)
        finally:
            if pool:
                pool.shutdown(wait=True, cancel_futures=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        stderr = np.sqrt(np.maximum(m2, 0.0) / ((count - 1.0) * count)[:, None]) if spp > 1 else np.full_like(mean, np.nan)
    return mean, stderr


# --------------------------------------------------------------------------------------
# Argument checking


def _check_int(name: str, value, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise InvalidArgumentError(name, f"must be an integer, got {value!r}")
    if value < minimum:
        raise InvalidArgumentError(name, f"must be at least {minimum}, got {value}")
    return int(value)


def _options(scene, spp, seed, max_depth, rr_depth, strategy, chunk_size) -> tuple[_Tracer, int, int, int]:
    spp = _check_int("spp", spp, 1)
    if spp > MAX_SPP:
        raise InvalidArgumentError("spp", f"must be at most {MAX_SPP}, got {spp}")
    seed = _check_int("seed", seed, 0)
    if seed >= 2**63:
        raise InvalidArgumentError("seed", f"must be below 2**63, got {seed}")
    max_depth = _check_int("max_depth", max_depth, 1)
    rr_depth = _check_int("rr_depth", rr_depth, 1)
    chunk_size = _check_int("chunk_size", chunk_size, 1)
    try:
        strategy = Strategy(strategy)
    except ValueError:
        raise InvalidArgumentError("strategy", f"must be one of {[s.value for s in Strategy]}, got {strategy!r}") from None
    return _Tracer(scene, max_depth=max_depth, rr_depth=rr_depth, strategy=strategy), spp, seed, chunk_size


def _check_pair(name_a: str, a: np.ndarray, name_b: str, b: np.ndarray) -> None:
    if a.shape[0] != b.shape[0]:
        raise InvalidArgumentError(name_b, f"has {b.shape[0]} rows but {name_a} has {a.shape[0]}")


# --------------------------------------------------------------------------------------
# Public API


def radiance(scene: Scene | PreparedScene, origins, dirs, *, spp: int, seed: int = 0, max_depth: int = DEFAULT_MAX_DEPTH,
             rr_depth: int = DEFAULT_RR_DEPTH, strategy: str | Strategy = "mis", threads: int | None = None,
             chunk_size: int = DEFAULT_CHUNK_SIZE, progress: bool | None = None) -> Estimate:
    """Radiance arriving at ``origins [N, 3]`` from direction ``-dirs`` (along rays ``origins + t dirs``).

    ``dirs [N, 3]`` need not be unit. Origins are used as given (no offset): keep them off
    surfaces. Returns an :class:`Estimate` with ``mean, stderr [N, 3]``.
    """
    o = check_array("origins", origins, shape=(None, 3), nonempty=True)
    d = check_directions("dirs", dirs)
    _check_pair("origins", o, "dirs", d)
    tracer, spp, seed, chunk_size = _options(scene, spp, seed, max_depth, rr_depth, strategy, chunk_size)

    def sample(points, keys):
        return tracer.incident(keys, o[points], d[points], None, 1)

    mean, err = _estimate(o.shape[0], spp, 3, sample, seed=seed, threads=threads, chunk_size=chunk_size,
                          progress=progress, desc="radiance")
    return Estimate(mean, err, spp, tracer.rays)


def irradiance(scene: Scene | PreparedScene, points, normals, *, spp: int, seed: int = 0, max_depth: int = DEFAULT_MAX_DEPTH,
               rr_depth: int = DEFAULT_RR_DEPTH, strategy: str | Strategy = "mis", threads: int | None = None,
               chunk_size: int = DEFAULT_CHUNK_SIZE, progress: bool | None = None) -> Estimate:
    """Irradiance ``E = integral L(w) max(0, n.w) dw`` at ``points [N, 3]`` facing ``normals [N, 3]``.

    Cosine-weighted hemisphere sampling and light sampling, combined by MIS. Rays leave
    ``points`` moved by the scene offset along the normal (so points may lie on surfaces;
    ``normals`` need not be unit). ``max_depth=1`` gives direct light only. Returns
    ``mean, stderr [N, 3]`` in W/m^2.
    """
    x = check_array("points", points, shape=(None, 3), nonempty=True)
    n = check_directions("normals", normals)
    _check_pair("points", x, "normals", n)
    tracer, spp, seed, chunk_size = _options(scene, spp, seed, max_depth, rr_depth, strategy, chunk_size)

    def sample(pts, keys):
        nn = n[pts]
        return tracer.vertex_zero(keys, x[pts], nn, _Lambert(nn, np.full((pts.size, 3), np.pi)))

    mean, err = _estimate(x.shape[0], spp, 3, sample, seed=seed, threads=threads, chunk_size=chunk_size,
                          progress=progress, desc="irradiance")
    return Estimate(mean, err, spp, tracer.rays)


def glossy(scene: Scene | PreparedScene, points, normals, view_dirs, *, roughness, f0, spp: int, seed: int = 0,
           max_depth: int = DEFAULT_MAX_DEPTH, rr_depth: int = DEFAULT_RR_DEPTH, strategy: str | Strategy = "mis",
           threads: int | None = None, chunk_size: int = DEFAULT_CHUNK_SIZE, progress: bool | None = None) -> Estimate:
    """Radiance reflected towards ``view_dirs`` by a GGX specular BRDF at ``points`` facing ``normals``.

    ``L_o = integral f(wo, wi) L(wi) max(0, n.wi) dwi`` with ``f = D G2 F / (4 (n.wo)(n.wi))``
    (:mod:`shprobe.sampling`: GGX ``D``, height-correlated Smith ``G2``, Schlick ``F`` at
    ``wo.h``). ``roughness`` (scalar or ``[N]``, in (0, 1]) is **perceptual**:
    ``alpha = roughness**2``. ``f0`` ``[3]`` or ``[N, 3]`` in [0, 1] is the reflectance at
    normal incidence. ``view_dirs [N, 3]`` point from each point towards the viewer; where
    ``n.wo <= 0`` the result is 0. Visible-normal sampling (Heitz 2018) and light sampling,
    combined by MIS. Returns ``mean, stderr [N, 3]``.
    """
    x = check_array("points", points, shape=(None, 3), nonempty=True)
    n = check_directions("normals", normals)
    wo = check_directions("view_dirs", view_dirs)
    _check_pair("points", x, "normals", n)
    _check_pair("points", x, "view_dirs", wo)
    rough = check_array("roughness", roughness, dtype=np.float64)
    if rough.ndim > 1 or (rough.ndim == 1 and rough.shape[0] != x.shape[0]):
        raise InvalidArgumentError("roughness", f"must be a scalar or [{x.shape[0]}], got shape {list(rough.shape)}")
    if np.any(rough <= 0.0) or np.any(rough > 1.0):
        raise InvalidArgumentError("roughness", "must lie in (0, 1]")
    alpha = np.broadcast_to(smp.roughness_to_alpha(rough), (x.shape[0],))
    f0a = check_array("f0", f0, dtype=np.float64)
    if f0a.shape not in ((3,), (x.shape[0], 3)):
        raise InvalidArgumentError("f0", f"must have shape [3] or [{x.shape[0]}, 3], got {list(f0a.shape)}")
    if np.any(f0a < 0.0) or np.any(f0a > 1.0):
        raise InvalidArgumentError("f0", "must lie in [0, 1]")
    f0a = np.broadcast_to(f0a, (x.shape[0], 3))
    tracer, spp, seed, chunk_size = _options(scene, spp, seed, max_depth, rr_depth, strategy, chunk_size)

    def sample(pts, keys):
        out = np.zeros((pts.size, 3))
        front = np.nonzero(np.einsum("ij,ij->i", n[pts], wo[pts]) > 0.0)[0]
        if front.size:
            p = pts[front]
            bsdf = _GGX(n[p], wo[p], alpha[p], f0a[p])
            out[front] = tracer.vertex_zero(keys[front], x[p], n[p], bsdf)
        return out

    mean, err = _estimate(x.shape[0], spp, 3, sample, seed=seed, threads=threads, chunk_size=chunk_size,
                          progress=progress, desc="glossy")
    return Estimate(mean, err, spp, tracer.rays)


def sh_basis(dirs, order: int) -> np.ndarray:
    """Real orthonormal SH ``[N, (order+1)**2]`` float64 of unit ``dirs [N, 3]`` (``order <= 4``).

    The basis of :mod:`shprobe.conventions` (no Condon-Shortley phase, polar axis z, index
    ``l*(l+1)+m``), in the polynomial forms of Sloan's "Stupid SH Tricks", appendix A1.
    Kept separate from :mod:`shprobe.sh` so the reference depends on no Warp code.
    """
    order = _check_int("order", order, 0)
    if order > MAX_SH_ORDER:
        raise InvalidArgumentError("order", f"must be at most {MAX_SH_ORDER}, got {order}")
    d = np.asarray(dirs, dtype=np.float64)
    x, y, z = d[:, 0], d[:, 1], d[:, 2]
    pi = np.pi
    cols = [np.full_like(x, 0.5 * np.sqrt(1.0 / pi))]
    if order >= 1:
        c1 = np.sqrt(3.0 / (4.0 * pi))
        cols += [c1 * y, c1 * z, c1 * x]
    if order >= 2:
        c2 = 0.5 * np.sqrt(15.0 / pi)
        cols += [c2 * x * y, c2 * y * z, 0.25 * np.sqrt(5.0 / pi) * (3.0 * z * z - 1.0), c2 * x * z,
                 0.25 * np.sqrt(15.0 / pi) * (x * x - y * y)]
    if order >= 3:
        a = 0.25 * np.sqrt(35.0 / (2.0 * pi))
        b = 0.5 * np.sqrt(105.0 / pi)
        c = 0.25 * np.sqrt(21.0 / (2.0 * pi))
        e = 0.25 * np.sqrt(7.0 / pi)
        cols += [a * y * (3.0 * x * x - y * y), b * x * y * z, c * y * (5.0 * z * z - 1.0),
                 e * z * (5.0 * z * z - 3.0), c * x * (5.0 * z * z - 1.0), 0.5 * b * z * (x * x - y * y),
                 a * x * (x * x - 3.0 * y * y)]
    if order >= 4:
        a = 0.75 * np.sqrt(35.0 / pi)
        b = 0.75 * np.sqrt(35.0 / (2.0 * pi))
        c = 0.75 * np.sqrt(5.0 / pi)
        e = 0.75 * np.sqrt(5.0 / (2.0 * pi))
        g = 3.0 / 16.0 * np.sqrt(1.0 / pi)
        x2, y2, z2 = x * x, y * y, z * z
        cols += [a * x * y * (x2 - y2), b * y * z * (3.0 * x2 - y2), c * x * y * (7.0 * z2 - 1.0),
                 e * y * z * (7.0 * z2 - 3.0), g * (35.0 * z2 * z2 - 30.0 * z2 + 3.0),
                 e * x * z * (7.0 * z2 - 3.0), 0.5 * c * (x2 - y2) * (7.0 * z2 - 1.0),
                 b * x * z * (x2 - 3.0 * y2), 0.25 * a * (x2 * (x2 - 3.0 * y2) - y2 * (3.0 * x2 - y2))]
    return np.stack(cols, axis=1)


def probe_sh(scene: Scene | PreparedScene, positions, *, order: int, spp: int, seed: int = 0, max_depth: int = DEFAULT_MAX_DEPTH,
             rr_depth: int = DEFAULT_RR_DEPTH, strategy: str | Strategy = "mis", threads: int | None = None,
             chunk_size: int = DEFAULT_CHUNK_SIZE, progress: bool | None = None) -> Estimate:
    """SH projection ``L_lm = integral L(w) Y_lm(w) dw`` of incident radiance at ``positions [P, 3]``.

    Uniform sphere sampling combined with light sampling by MIS (each light-carrying
    direction adds ``value * Y(w)``). Returns ``mean, stderr [P, (order+1)**2, 3]``
    (``order <= 4``), with the basis of :func:`sh_basis`.
    """
    x = check_array("positions", positions, shape=(None, 3), nonempty=True)
    order = _check_int("order", order, 0)
    if order > MAX_SH_ORDER:
        raise InvalidArgumentError("order", f"must be at most {MAX_SH_ORDER}, got {order}")
    coeffs = (order + 1) ** 2
    tracer, spp, seed, chunk_size = _options(scene, spp, seed, max_depth, rr_depth, strategy, chunk_size)

    def project(wi, value):
        return (sh_basis(wi, order)[:, :, None] * value[:, None, :]).reshape(wi.shape[0], coeffs * 3)

    def sample(pts, keys):
        return tracer.vertex_zero(keys, x[pts], None, _Sphere(pts.size), project)

    mean, err = _estimate(x.shape[0], spp, coeffs * 3, sample, seed=seed, threads=threads, chunk_size=chunk_size,
                          progress=progress, desc="probe_sh")
    return Estimate(mean.reshape(-1, coeffs, 3), err.reshape(-1, coeffs, 3), spp, tracer.rays)


def render(scene: Scene | PreparedScene, camera: Camera, *, spp: int, seed: int = 0, max_depth: int = DEFAULT_MAX_DEPTH,
           rr_depth: int = DEFAULT_RR_DEPTH, strategy: str | Strategy = "mis", threads: int | None = None,
           chunk_size: int = DEFAULT_CHUNK_SIZE, progress: bool | None = None) -> Estimate:
    """An image ``mean, stderr [height, width, 3]`` of radiance through a pinhole camera.

    Each sample is a ray through a uniformly jittered position in its pixel (a box filter).
    """
    if not isinstance(camera, Camera):
        raise InvalidArgumentError("camera", f"must be a shprobe.Camera, got {type(camera).__name__}")
    tracer, spp, seed, chunk_size = _options(scene, spp, seed, max_depth, rr_depth, strategy, chunk_size)

    def sample(pixels, keys):
        o, d = camera.generate_rays(pixels, _uniforms(keys, 0, _SLOT_PIXEL, 2))
        return tracer.incident(keys, o, d, None, 1)

    mean, err = _estimate(camera.pixel_count, spp, 3, sample, seed=seed, threads=threads, chunk_size=chunk_size,
                          progress=progress, desc="render")
    shape = (int(camera.height), int(camera.width), 3)
    return Estimate(mean.reshape(shape), err.reshape(shape), spp, tracer.rays)
