"""The reference's estimators: radiance, irradiance, glossy reflection, probe SH projections and
images, each a per-sample function of the tracer run by :mod:`.estimator`.

The per-sample functions are module-level (partials of them are picklable), so a cluster's tasks
can take them.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from .. import sampling as smp
from .._arrays import check_array, check_directions
from ..camera import Camera
from ..errors import InvalidArgumentError
from ..scene import Scene
from .basis import sh_basis
from .bsdf import _GGX, _Lambert, _Sphere
from .columns import _F32, _gather, _soa
from .estimator import _estimate
from .options import Estimate, PathOptions, _check_order, _check_pair, _options, _path_options
from .prepared import PreparedScene
from .rng import _SLOT_PIXEL, _uniforms
from .tracer import _Tracer

def _radiance_sampler(o3: np.ndarray, d3: np.ndarray, tracer: _Tracer):
    def sample(points, keys):
        return tracer.incident(keys, _gather(o3, points), _gather(d3, points), None, 1).T

    return sample


def _irradiance_sampler(x3: np.ndarray, n3: np.ndarray, tracer: _Tracer):
    def sample(pts, keys):
        # albedo 1 and a factor pi afterwards (in float64): f cos = n.w / pi, so E = pi * estimate
        bsdf = _Lambert(_gather(n3, pts), np.ones((3, pts.size), _F32))
        return np.pi * tracer.vertex_zero(keys, _gather(x3, pts), bsdf)

    return sample


def _glossy_sampler(x3: np.ndarray, n: np.ndarray, wo: np.ndarray, alpha: np.ndarray, f0: np.ndarray, tracer: _Tracer):
    def sample(pts, keys):
        out = np.zeros((pts.size, 3))
        front = np.nonzero(np.einsum("ij,ij->i", n[pts], wo[pts]) > 0.0)[0]
        if front.size:
            p = pts[front]
            bsdf = _GGX(n[p], wo[p], alpha[p], f0[p])
            out[front] = tracer.vertex_zero(keys[front], _gather(x3, p), bsdf)
        return out

    return sample


def _probe_sh_sampler(x3: np.ndarray, order: int, tracer: _Tracer):
    coeffs = (order + 1) ** 2

    def project(wi, value):
        return (sh_basis(wi, order)[:, :, None] * value[:, None, :]).reshape(wi.shape[0], coeffs * 3)

    def sample(pts, keys):
        return tracer.vertex_zero(keys, _gather(x3, pts), _Sphere(pts.size), project)

    return sample


def _render_sampler(camera: Camera, tracer: _Tracer):
    def sample(pixels, keys):
        o, d = camera.generate_rays(pixels, _uniforms(keys, 0, _SLOT_PIXEL, 2))
        return tracer.incident(keys, _soa(o), _soa(d), None, 1).T

    return sample


# --------------------------------------------------------------------------------------
# Public API


def radiance(scene: Scene | PreparedScene, origins: ArrayLike, dirs: ArrayLike, spp: int, seed: int = 0, *,
             paths: PathOptions | None = None, threads: int | None = None, progress: bool | None = None,
             client: Any = None, **deprecated: Any) -> Estimate:
    """Radiance arriving at ``origins [N, 3]`` from direction ``-dirs`` (along rays ``origins + t dirs``).

    ``dirs [N, 3]`` need not be unit. Origins are used as given (no offset): keep them off
    surfaces. Returns an :class:`Estimate` with ``mean, stderr [N, 3]``. The options of every
    estimator: ``paths`` (:class:`PathOptions`, default ``PathOptions()``); ``threads`` (default
    every core); ``progress`` (a progress bar; None: when stderr is a terminal); ``client`` (a
    ``dask.distributed.Client``: the chunks run on its cluster, :mod:`shprobe.distributed`).
    ``max_depth``, ``rr_depth``, ``strategy`` and ``chunk_size`` given alone are deprecated.
    """
    o, d = _rows_with_directions("origins", origins, "dirs", dirs)
    run = _options(scene, spp, seed, _path_options(paths, deprecated))
    sampler = functools.partial(_radiance_sampler, _soa(o), _soa(d))
    mean, err, rays = _estimate(scene, run, o.shape[0], 3, sampler, threads=threads, progress=progress,
                                desc="radiance", client=client)
    return Estimate(mean, err, run.spp, rays)


def irradiance(scene: Scene | PreparedScene, points: ArrayLike, normals: ArrayLike, spp: int, seed: int = 0, *,
               paths: PathOptions | None = None, threads: int | None = None, progress: bool | None = None,
               client: Any = None, **deprecated: Any) -> Estimate:
    """Irradiance ``E = integral L(w) max(0, n.w) dw`` at ``points [N, 3]`` facing ``normals [N, 3]``.

    Cosine-weighted hemisphere sampling and light sampling, combined by MIS. Rays leave
    ``points`` moved by the scene offset along the normal (so points may lie on surfaces;
    ``normals`` need not be unit). ``PathOptions(max_depth=1)`` gives direct light only. Returns
    ``mean, stderr [N, 3]`` in W/m^2. Options as :func:`radiance`'s.
    """
    x, n = _rows_with_directions("points", points, "normals", normals)
    run = _options(scene, spp, seed, _path_options(paths, deprecated))
    # [3, N] rows, gathered per chunk by column: far faster than rows of [N, 3]
    sampler = functools.partial(_irradiance_sampler, _soa(x), _soa(n))
    mean, err, rays = _estimate(scene, run, x.shape[0], 3, sampler, threads=threads, progress=progress,
                                desc="irradiance", client=client)
    return Estimate(mean, err, run.spp, rays)


def glossy(scene: Scene | PreparedScene, points: ArrayLike, normals: ArrayLike, view_dirs: ArrayLike,
           roughness: ArrayLike, f0: ArrayLike, spp: int, seed: int = 0, *, paths: PathOptions | None = None,
           threads: int | None = None, progress: bool | None = None, client: Any = None,
           **deprecated: Any) -> Estimate:
    """Radiance reflected towards ``view_dirs`` by a GGX specular BRDF at ``points`` facing ``normals``.

    ``L_o = integral f(wo, wi) L(wi) max(0, n.wi) dwi`` with ``f = D G2 F / (4 (n.wo)(n.wi))``
    (:mod:`shprobe.sampling`: GGX ``D``, height-correlated Smith ``G2``, Schlick ``F`` at
    ``wo.h``). ``roughness`` (scalar or ``[N]``, in (0, 1]) is **perceptual**:
    ``alpha = roughness**2``. ``f0`` ``[3]`` or ``[N, 3]`` in [0, 1] is the reflectance at
    normal incidence. ``view_dirs [N, 3]`` point from each point towards the viewer; where
    ``n.wo <= 0`` the result is 0. Visible-normal sampling (Heitz 2018) and light sampling,
    combined by MIS. Returns ``mean, stderr [N, 3]``. Options as :func:`radiance`'s.
    """
    x, n = _rows_with_directions("points", points, "normals", normals)
    wo = check_directions("view_dirs", view_dirs)
    _check_pair("points", x, "view_dirs", wo)
    alpha, f0a = _ggx_parameters(roughness, f0, x.shape[0])
    run = _options(scene, spp, seed, _path_options(paths, deprecated))
    sampler = functools.partial(_glossy_sampler, _soa(x), n, wo, alpha, f0a)
    mean, err, rays = _estimate(scene, run, x.shape[0], 3, sampler, threads=threads, progress=progress, desc="glossy",
                                client=client)
    return Estimate(mean, err, run.spp, rays)


def _rows_with_directions(name_x: str, x: ArrayLike, name_d: str, d: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Checked points ``[N, 3]`` and unit directions ``[N, 3]``, as many of each."""
    xa = check_array(name_x, x, shape=(None, 3), nonempty=True, bounded=True)
    da = check_directions(name_d, d)
    _check_pair(name_x, xa, name_d, da)
    return xa, da


def _ggx_parameters(roughness: ArrayLike, f0: ArrayLike, count: int) -> tuple[np.ndarray, np.ndarray]:
    """GGX ``alpha [count]`` from perceptual ``roughness`` (scalar or ``[count]``, in (0, 1]) and ``f0
    [count, 3]`` from ``[3]`` or ``[count, 3]`` in [0, 1]."""
    rough = check_array("roughness", roughness, dtype=np.float64)
    if rough.ndim > 1 or (rough.ndim == 1 and rough.shape[0] != count):
        raise InvalidArgumentError("roughness", f"must be a scalar or [{count}], got shape {list(rough.shape)}")
    if np.any(rough <= 0.0) or np.any(rough > 1.0):
        raise InvalidArgumentError("roughness", "must lie in (0, 1]")
    alpha = np.broadcast_to(smp.roughness_to_alpha(rough), (count,))
    f0a = check_array("f0", f0, dtype=np.float64)
    if f0a.shape not in ((3,), (count, 3)):
        raise InvalidArgumentError("f0", f"must have shape [3] or [{count}, 3], got {list(f0a.shape)}")
    if np.any(f0a < 0.0) or np.any(f0a > 1.0):
        raise InvalidArgumentError("f0", "must lie in [0, 1]")
    return alpha, np.broadcast_to(f0a, (count, 3))


def probe_sh(scene: Scene | PreparedScene, positions: ArrayLike, order: int, spp: int, seed: int = 0, *,
             paths: PathOptions | None = None, threads: int | None = None, progress: bool | None = None,
             client: Any = None, **deprecated: Any) -> Estimate:
    """SH projection ``L_lm = integral L(w) Y_lm(w) dw`` of incident radiance at ``positions [P, 3]``.

    Uniform sphere sampling combined with light sampling by MIS (each light-carrying
    direction adds ``value * Y(w)``). Returns ``mean, stderr [P, (order+1)**2, 3]``
    (``order <= 8``), with the basis of :func:`sh_basis`. Options as :func:`radiance`'s.
    """
    x = check_array("positions", positions, shape=(None, 3), nonempty=True, bounded=True)
    order = _check_order(order)
    coeffs = (order + 1) ** 2
    run = _options(scene, spp, seed, _path_options(paths, deprecated))
    sampler = functools.partial(_probe_sh_sampler, _soa(x), order)
    mean, err, rays = _estimate(scene, run, x.shape[0], coeffs * 3, sampler, threads=threads, progress=progress,
                                desc="probe_sh", client=client)
    return Estimate(mean.reshape(-1, coeffs, 3), err.reshape(-1, coeffs, 3), run.spp, rays)


def render(scene: Scene | PreparedScene, camera: Camera, spp: int, seed: int = 0, *, paths: PathOptions | None = None,
           threads: int | None = None, progress: bool | None = None, client: Any = None,
           **deprecated: Any) -> Estimate:
    """An image ``mean, stderr [height, width, 3]`` of radiance through a pinhole camera.

    Each sample is a ray through a uniformly jittered position in its pixel (a box filter).
    Options as :func:`radiance`'s.
    """
    if not isinstance(camera, Camera):
        raise InvalidArgumentError("camera", f"must be a shprobe.Camera, got {type(camera).__name__}")
    run = _options(scene, spp, seed, _path_options(paths, deprecated))
    mean, err, rays = _estimate(scene, run, camera.pixel_count, 3, functools.partial(_render_sampler, camera),
                                threads=threads, progress=progress, desc="render", client=client)
    shape = (int(camera.height), int(camera.width), 3)
    return Estimate(mean.reshape(shape), err.reshape(shape), run.spp, rays)
