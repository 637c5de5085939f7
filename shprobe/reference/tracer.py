"""The reference's path-tracing loop over a prepared scene (see :mod:`shprobe.reference` for the transport).

At every surface vertex: next-event estimation of each light type present and one
cosine-weighted BSDF sample, whose hits on lights are weighted against light sampling by the
power heuristic (Veach 1997); Russian roulette from segment ``rr_depth`` on.
"""

from __future__ import annotations

import contextlib
import threading
from typing import Callable, Iterator

import numpy as np

from .bsdf import BSDF, _cosine_directions, _Lambert
from .columns import _F32, _add, _aos, _dot, _gather
from .lights import env_radiance, env_texel, env_uv, light_samplers
from .options import Strategy
from .prepared import PreparedScene
from .rng import _SLOT_BSDF, _SLOT_RR, _hash, _unit64

#: When a list, every Embree query appends ``(kind, origins, dirs, tmax)`` to it
#: (``kind`` "intersect" or "occluded"): benchmarks replay them through raw Embree (:func:`ray_log`).
_ray_log: list | None = None


@contextlib.contextmanager
def ray_log() -> Iterator[list]:
    """A list that collects ``(kind, origins [N, 3], dirs [N, 3], tmax [N] or None)`` of every Embree
    query cast inside the ``with`` block (``kind`` "intersect" or "occluded")."""
    global _ray_log
    log: list = []
    _ray_log = log
    try:
        yield log
    finally:
        _ray_log = None


def power_weight(pdf_bsdf: np.ndarray, pdf_light: np.ndarray) -> np.ndarray:
    """Power-heuristic MIS weight ``[K]`` of light reached by a BSDF-sampled ray (``pdf_bsdf > 0``)."""
    r = pdf_light / pdf_bsdf
    r *= r
    r += 1.0
    return np.reciprocal(r, out=r)


class _Tracer:
    """The path-tracing loop over a prepared scene, with one set of options."""

    def __init__(self, scene: PreparedScene, *, max_depth: int, rr_depth: int, strategy: Strategy):
        self.scene = scene  # shared arrays and lights (no copies); the options and counters are ours
        self.max_depth = max_depth
        self.rr_depth = rr_depth
        self.strategy = strategy
        self.samplers = light_samplers(scene)
        self.rays = 0
        self._lock = threading.Lock()

    # -- Embree queries ------------------------------------------------------------------

    def intersect(self, o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(triangle [N] (-1 on a miss), miss [N] bool, t [N] float32, bary [2, N] float32)`` of the
        closest hits of ``[3, N]`` rays; ``bary`` is Embree's ``(u, v)``, the weights of corners 1 and 2."""
        n = o.shape[1]
        embree = self.scene.embree
        if embree is None or n == 0:
            return np.full(n, -1, np.intp), np.ones(n, bool), np.full(n, np.inf, _F32), np.zeros((2, n), _F32)
        o32, d32 = _aos([o]), _aos([d])
        self._count("intersect", o32, d32, None)
        r = embree.run(o32, d32, output=1)
        tri = r["primID"].astype(np.intp)
        miss = r["geomID"] < 0
        np.copyto(tri, -1, where=miss)
        return tri, miss, r["tfar"], np.stack([r["u"], r["v"]])

    def occluded(self, o32: np.ndarray, d32: np.ndarray, tmax: np.ndarray | None) -> np.ndarray:
        """Whether anything lies along each ``[N, 3]`` float32 ray before ``tmax`` (infinity when None) ``[N]`` bool."""
        n = o32.shape[0]
        embree = self.scene.embree
        if embree is None or n == 0:
            return np.zeros(n, bool)
        self._count("occluded", o32, d32, tmax)
        if tmax is None:
            hit = embree.run(o32, d32, query="OCCLUDED")
        else:
            hit = embree.run(o32, d32, dists=tmax, query="OCCLUDED")
        return np.asarray(hit) != -1

    def _count(self, kind: str, o32: np.ndarray, d32: np.ndarray, tmax) -> None:
        with self._lock:
            self.rays += o32.shape[0]
            if _ray_log is not None:
                _ray_log.append((kind, o32, d32, tmax))

    # -- light -----------------------------------------------------------------------------

    def _light_value(self, f_cos: np.ndarray, le: np.ndarray, pdf_light: np.ndarray, pdf_bsdf: np.ndarray) -> np.ndarray:
        """``f cos L / pdf_light`` times the light sample's MIS weight ``[3, K]`` (``pdf_light > 0``)."""
        if self.strategy is Strategy.LIGHT:
            s = 1.0 / pdf_light
        else:  # power heuristic: w / pdf_light = pdf_light / (pdf_light^2 + pdf_bsdf^2)
            s = pdf_bsdf * pdf_bsdf
            s /= pdf_light
            s += pdf_light
            np.reciprocal(s, out=s)
        v = f_cos * le
        v *= s
        return v

    def escaped(self, d: np.ndarray, pdf_bsdf: np.ndarray | None) -> np.ndarray | None:
        """Radiance ``[3, K]`` of the environment and sun along escaping rays ``[3, K]``, MIS-weighted (None: nothing)."""
        weighted = pdf_bsdf is not None and self.strategy is not Strategy.BSDF
        if weighted and self.strategy is Strategy.LIGHT:
            return None
        scene = self.scene
        le = None
        if scene.env is not None:
            u, v = env_uv(scene, d)
            le = env_radiance(scene, u, v)
            if weighted:
                le *= power_weight(pdf_bsdf, scene.env_pdf[env_texel(scene, u, v)])
        if scene.sun is not None:
            sd = scene.sun_direction
            inside = np.flatnonzero(sd[0] * d[0] + sd[1] * d[1] + sd[2] * d[2] >= scene.sun_cos_half)
            if inside.size:
                if le is None:
                    le = np.zeros(d.shape, _F32)
                w = power_weight(pdf_bsdf[inside], np.full(inside.size, scene.sun_pdf)) if weighted else 1.0
                le[:, inside] += scene.sun_radiance.astype(_F32)[:, None] * w
        return le

    def direct(self, keys: np.ndarray, vertex: int, x: np.ndarray, origin: np.ndarray, bsdf: BSDF) -> list:
        """Light-sampled direct light at vertices ``x [3, M]``: a list of ``(rows, wi, value, visible)``.

        One sample of each light type (:mod:`.lights`); ``value [3, K]`` is ``f cos L / pdf_light``
        times its MIS weight for the vertex rows ``rows [K]`` sampled towards ``wi [3, K]`` (only
        rows with some value), ``visible [K]`` whether the shadow ray from ``origin [3, M]``
        reached the light. The shadow rays of all light types go to Embree in one query.
        """
        if self.strategy is Strategy.BSDF or x.shape[1] == 0:
            return []
        out = []  # (rows, wi, value, shadow-ray target or None)
        for sampler in self.samplers:
            sample = sampler(self.scene, keys, vertex, x, bsdf)
            if sample is not None:
                self._push(out, bsdf, *sample)
        if not out:
            return []
        blocked = self._shadowed(out, origin)
        result, s = [], 0
        for rows, wi, value, _target in out:
            e = s + rows.size
            result.append((rows, wi, value, ~blocked[s:e]))
            s = e
        return result

    def _push(self, out: list, bsdf: BSDF, rows, wi, cos, pdf_light, le, target) -> None:
        """Append a light sample's ``(rows, wi, value, target)`` for the rows with some value."""
        f_cos, pdf_bsdf = bsdf.value(rows, wi, None if cos is None else cos[rows])
        value = self._light_value(f_cos, le, pdf_light, pdf_bsdf)
        keep = value.max(axis=0) > 0.0
        if not keep.all():
            keep = np.flatnonzero(keep)
            if keep.size == 0:
                return
            rows, wi, value = rows[keep], _gather(wi, keep), _gather(value, keep)
            target = None if target is None else _gather(target, keep)
        out.append((rows, wi, value, target))

    def _shadowed(self, out: list, origin: np.ndarray) -> np.ndarray:
        """Whether the shadow ray of each light sample in ``out`` is blocked ``[sum K]``: one Embree query."""
        origins, dirs, tmax = [], [], []
        finite = any(target is not None for *_, target in out)
        for rows, wi, _value, target in out:
            o = _gather(origin, rows)
            origins.append(o)
            if target is None:
                dirs.append(wi)
                if finite:
                    tmax.append(np.full(rows.size, 1e37, _F32))
            else:
                seg = target - o
                length = np.sqrt(_dot(seg, seg))
                seg /= length
                dirs.append(seg)
                length -= self.scene.offset
                tmax.append(np.maximum(length, 0.0))
        return self.occluded(_aos(origins), _aos(dirs), np.concatenate(tmax) if finite else None)

    # -- the path loop ------------------------------------------------------------------------

    def _hit_emitters(self, radiance, rows, lit, beta, tri, mat, t, d, pdf_prev) -> None:
        """Emission seen by the rays ``lit`` (rows into the current state) that hit emissive triangles."""
        weighted = pdf_prev is not None and self.strategy is not Strategy.BSDF
        if weighted and self.strategy is Strategy.LIGHT:
            return
        scene = self.scene
        le = _gather(scene.material_emission, mat[lit])
        le *= _gather(beta, lit)
        if weighted:
            tl = tri[lit]
            cos_l = np.abs(_dot(_gather(scene.normals, tl), _gather(d, lit)))
            tt = t[lit]
            pdf_l = scene.triangle_pdf_area[tl] * (tt * tt)
            pdf_l /= np.maximum(cos_l, 1e-30)
            le *= power_weight(pdf_prev[lit], pdf_l)
        _add(radiance, rows[lit], le)

    def _surface_vertex(self, tri, mat, bary, t, o, d, beta) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The Lambertian vertices at hits ``[K]``: points ``x``, normals turned towards the arriving
        rays, throughput times albedo (and texture) and the origins of the rays leaving (all ``[3, K]``)."""
        scene = self.scene
        x = d * t
        x += o
        ng = _gather(scene.normals, tri)
        flip = np.copysign(_F32(1.0), _dot(ng, d))  # turned towards the arriving ray
        np.negative(flip, out=flip)
        ng *= flip
        weight = _gather(scene.material_albedo, mat)
        if scene.textured:  # the texture at each hit (:meth:`shprobe.scene.Scene.texture_at`)
            weight *= scene.scene.texture_at(tri, bary.T).T.astype(_F32)
        weight *= beta  # throughput times albedo
        origin = ng * _F32(scene.offset)
        origin += x  # every ray leaving a Lambertian vertex leaves on the normal's side
        return x, ng, weight, origin

    def incident(self, keys: np.ndarray, o: np.ndarray, d: np.ndarray, pdf_bsdf: np.ndarray | None, segment: int) -> np.ndarray:
        """Radiance ``[3, N]`` (float64) arriving at ``o [3, N]`` from direction ``-d [3, N]``, one path each.

        ``segment`` is the index (from 1) of the rays ``(o, d)`` in their paths; ``pdf_bsdf``
        the solid-angle pdf they were sampled with (None for primary rays, which see
        light at full weight).
        """
        scene = self.scene
        n = keys.shape[0]
        radiance = np.zeros((3, n))
        # Path state, compacted to the live paths: rows (into radiance), throughput, keys, rays.
        rows = np.arange(n)
        beta = np.ones((3, n), _F32)
        pdf_prev = pdf_bsdf
        at_infinity = scene.env is not None or scene.sun is not None
        while rows.size:
            tri, miss, t, bary = self.intersect(o, d)
            if at_infinity:
                gone = np.flatnonzero(miss)
                if gone.size:
                    le = self.escaped(_gather(d, gone), None if pdf_prev is None else pdf_prev[gone])
                    if le is not None:
                        le *= _gather(beta, gone)
                        _add(radiance, rows[gone], le)
            if scene.embree is None:
                break
            mat = scene.triangle_material[tri]
            if scene.emitters is not None:
                lit = np.flatnonzero(scene.material_emits[mat])
                if lit.size:
                    self._hit_emitters(radiance, rows, lit, beta, tri, mat, t, d, pdf_prev)
            if segment + 1 > self.max_depth:
                break
            # Lambertian vertices at the hits that scatter.
            live = np.flatnonzero(scene.material_scatters[mat])
            if live.size == 0:
                break
            if live.size < rows.size:
                rows, keys, tri, mat, t = rows[live], keys[live], tri[live], mat[live], t[live]
                beta, o, d = _gather(beta, live), _gather(o, live), _gather(d, live)
                if scene.textured:
                    bary = _gather(bary, live)
            x, ng, weight, origin = self._surface_vertex(tri, mat, bary, t, o, d, beta)
            for r, _wi, value, visible in self.direct(keys, segment, x, origin, _Lambert(ng, weight)):
                value *= visible
                _add(radiance, rows[r], value)
            if segment >= self.rr_depth:
                q = beta.max(axis=0)
                np.minimum(q, 1.0, out=q)
                survive = np.flatnonzero(_unit64(_hash(keys, segment, _SLOT_RR)) < q)
                if survive.size < rows.size:
                    rows, keys, q = rows[survive], keys[survive], q[survive]
                    ng, weight, origin = _gather(ng, survive), _gather(weight, survive), _gather(origin, survive)
                weight /= q
            d, pdf_prev = _cosine_directions(ng, _hash(keys, segment, _SLOT_BSDF))
            beta, o = weight, origin
            segment += 1
        return radiance

    def vertex_zero(self, keys: np.ndarray, x3: np.ndarray, bsdf: BSDF, project: Callable | None = None) -> np.ndarray:
        """One-sample estimates at query vertices ``x3 [3, M]`` (float32) of ``integral f cos L dw``.

        ``bsdf.normal [3, M]`` (None at free points) offsets the rays' origins. Without
        ``project`` the result is ``[M, 3]``; with it, ``project(wi [K, 3], value [K, 3]) ->
        [K, C]`` maps each light-carrying direction to what is accumulated (e.g. its SH
        projection), and the result is ``[M, C]``.
        """
        m = x3.shape[1]
        n3 = bsdf.normal
        out = np.zeros((3, m)) if project is None else None  # [3, M] without a projection, else [M, C]

        def add(rows, wi, value):
            nonlocal out
            if project is None:
                _add(out, rows, value)
                return
            p = project(wi.T.astype(np.float64), value.T.astype(np.float64))
            if out is None:
                out = np.zeros((m, p.shape[1]))
            out[rows] += p  # rows are distinct within one strategy

        if self.strategy is not Strategy.BSDF:
            o_light = x3 if n3 is None else x3 + n3 * _F32(self.scene.offset)  # light samples have n.wi > 0
            for rows, wi, value, visible in self.direct(keys, 0, x3, o_light, bsdf):
                vis = np.flatnonzero(visible)
                add(rows[vis], _gather(wi, vis), _gather(value, vis))
        wi, weight, pdf = bsdf.sample(keys, 0)
        rows = np.flatnonzero(weight.max(axis=0) > 0.0)
        wi = _gather(wi, rows)
        o = _gather(x3, rows)
        if n3 is not None:  # to the side of the normal the ray leaves on
            off = _gather(n3, rows)
            off *= np.where(_dot(off, wi) >= 0.0, _F32(self.scene.offset), _F32(-self.scene.offset))
            o += off
        lin = self.incident(keys[rows], o, wi, pdf[rows], 1)
        add(rows, wi, _gather(weight, rows) * lin)
        return out.T if project is None else out

