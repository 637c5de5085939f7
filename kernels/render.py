"""Primary-ray images of a scene shaded from a probe volume (Warp kernels).

One thread per camera ray: ``wp.mesh_query_ray`` against the scene's ``wp.Mesh``
(:class:`shprobe.kernels.scene.SceneData`), then, at the first hit (the geometric normal
turned towards the camera, since surfaces are two-sided):

* ``RENDER_FULL`` / ``RENDER_DIFFUSE`` / ``RENDER_GLOSSY``: the surface's emission plus
  :func:`shprobe.kernels.shade.shade_point_func` with its material;
* ``RENDER_IRRADIANCE``: the blended irradiance ``E(n)``, W/m^2;
* ``RENDER_VALIDITY``: the blend weights of the eight surrounding probes colouring the
  surface by probe state (valid green, relocated yellow, invalid red), times
  ``0.25 + 0.75 |n.wo|`` so the geometry stays readable;
* ``RENDER_PROBES``: every probe as a sphere of ``probe_radius`` around its baked
  position (exact ray-sphere tests, over the probes of the lattice cells the ray crosses,
  or over all probes when the spheres may reach past those cells), shaded as a white Lambertian sphere
  lit by its own SH (``E_probe(n) / pi``); pixels that miss the spheres show ``RENDER_FULL``.

Rays that miss the scene see the environment (and the sun disc).
"""

import functools

import warp as wp

from .blend_weights import corner_weights
from .interpolate import lobe_vector
from .lattice import VolumeData
from .scene import SceneData, env_radiance, sun_radiance, texture_at, triangle_normal
from .shade import GLOSSY_ZONAL, MODE_DIFFUSE, MODE_FULL, MODE_GLOSSY, MODE_IRRADIANCE, ShadeTables, shade_point_func
from .sh import sh_basis_func

wp.set_module_options({"enable_backward": False})

RENDER_FULL = 0
RENDER_DIFFUSE = 1
RENDER_GLOSSY = 2
RENDER_IRRADIANCE = 3
RENDER_VALIDITY = 4
RENDER_PROBES = 5

INV_PI = wp.constant(0.31830988618379067)


@wp.struct
class MaterialData:
    base_color: wp.array(dtype=wp.vec3)
    """[material_count] linear RGB."""
    roughness: wp.array(dtype=float)
    metallic: wp.array(dtype=float)
    emission: wp.array(dtype=wp.vec3)
    """[material_count] emitted radiance, W/(sr m^2)."""


@wp.func
def state_colour(state: int) -> wp.vec3:
    if state == 0:
        return wp.vec3(0.1, 0.8, 0.1)
    if state == 1:
        return wp.vec3(0.9, 0.8, 0.1)
    return wp.vec3(0.9, 0.1, 0.1)


@wp.func
def nearest_probe(vol: VolumeData, o: wp.vec3, d: wp.vec3, radius: float, t_max: float):
    """Index and distance of the first probe sphere along the ray (-1 when none is nearer than ``t_max``)."""
    best = int(-1)
    best_t = t_max
    r2 = radius * radius
    for i in range(vol.probe_positions.shape[0]):
        oc = o - vol.probe_positions[i]
        b = wp.dot(oc, d)
        c = wp.dot(oc, oc) - r2
        disc = b * b - c
        if disc > 0.0:
            t = -b - wp.sqrt(disc)
            if t > 0.0 and t < best_t:
                best_t = t
                best = i
    return best, best_t


@wp.func
def _sphere_t(o: wp.vec3, d: wp.vec3, centre: wp.vec3, r2: float) -> float:
    """Distance to the first intersection of the unit ray with the sphere (or -1)."""
    oc = o - centre
    b = wp.dot(oc, d)
    disc = b * b - (wp.dot(oc, oc) - r2)
    t = float(-1.0)
    if disc > 0.0:
        t = -b - wp.sqrt(disc)
    return t


@wp.func
def nearest_probe_grid(vol: VolumeData, o: wp.vec3, d: wp.vec3, radius: float, t_max: float):
    """:func:`nearest_probe` by walking the lattice cells the ray crosses (Amanatides & Woo).

    Valid while ``radius`` plus the largest offset stays under one cell per axis: every
    sphere then lies in the eight cells around its lattice point, so testing the corners
    of each visited cell, nearest cell first, finds the first hit. Cells run from -1 to
    ``resolution`` so the spheres of border probes are reached from outside.
    """
    best = int(-1)
    best_t = t_max
    r2 = radius * radius
    # the ray in lattice units (an affine map of world t, so t is shared)
    ol = wp.cw_mul(vol.to_local * (o - vol.origin), vol.inv_spacing)
    dl = wp.cw_mul(vol.to_local * d, vol.inv_spacing)
    res = vol.resolution
    lo = wp.vec3(-1.0)
    hi = wp.vec3(float(res[0]), float(res[1]), float(res[2]))
    # clip to the padded lattice box
    t0 = float(0.0)
    t1 = t_max
    for a in range(3):
        if wp.abs(dl[a]) < 1.0e-12:
            if ol[a] < lo[a] or ol[a] > hi[a]:
                t1 = -1.0
        else:
            ta = (lo[a] - ol[a]) / dl[a]
            tb = (hi[a] - ol[a]) / dl[a]
            t0 = wp.max(t0, wp.min(ta, tb))
            t1 = wp.min(t1, wp.max(ta, tb))
    if t1 < t0:
        return best, best_t
    start = ol + dl * (t0 + 1.0e-6 * (t1 - t0))
    cell = wp.vec3i(int(wp.floor(start[0])), int(wp.floor(start[1])), int(wp.floor(start[2])))
    step = wp.vec3i(0, 0, 0)
    t_next = wp.vec3(1.0e30)
    t_delta = wp.vec3(1.0e30)
    for a in range(3):
        cell[a] = wp.clamp(cell[a], -1, res[a] - 1)
        if dl[a] > 1.0e-12:
            step[a] = 1
            t_next[a] = (float(cell[a] + 1) - ol[a]) / dl[a]
            t_delta[a] = 1.0 / dl[a]
        elif dl[a] < -1.0e-12:
            step[a] = -1
            t_next[a] = (float(cell[a]) - ol[a]) / dl[a]
            t_delta[a] = -1.0 / dl[a]
    t_entry = t0
    steps = int(0)
    max_steps = res[0] + res[1] + res[2] + 8
    while t_entry < best_t and steps < max_steps:
        for c in range(8):
            i = cell[0] + (c & 1)
            j = cell[1] + ((c >> 1) & 1)
            k = cell[2] + ((c >> 2) & 1)
            if i >= 0 and j >= 0 and k >= 0 and i < res[0] and j < res[1] and k < res[2]:
                probe = i + res[0] * (j + res[1] * k)
                t = _sphere_t(o, d, vol.probe_positions[probe], r2)
                if t > 0.0 and t < best_t:
                    best_t = t
                    best = probe
        # step to the neighbouring cell with the nearest boundary
        a = int(0)
        if t_next[1] < t_next[a]:
            a = 1
        if t_next[2] < t_next[a]:
            a = 2
        t_entry = t_next[a]
        if t_entry > t1:
            break
        cell[a] = cell[a] + step[a]
        t_next[a] = t_next[a] + t_delta[a]
        steps += 1
    return best, best_t


@functools.lru_cache(maxsize=None)
def render_kernel(order: int, variant: int = GLOSSY_ZONAL):
    """Kernel ``(base, scene, materials, vol, tables, probe_state [P] int32, origins, dirs [N] vec3, mode,
    probe_radius, probe_walk, t_max) -> (out [N] vec3)``; ``probe_walk`` 1 finds probe spheres with
    :func:`nearest_probe_grid` (uniform volumes), 0 (and every octree volume) by testing every probe."""
    shade_point = shade_point_func(order, variant)
    basis = sh_basis_func(order)
    lobe = lobe_vector(order)
    COUNT = (int(order) + 1) ** 2

    def render(
        base: int,
        scene: SceneData,
        materials: MaterialData,
        vol: VolumeData,
        tables: ShadeTables,
        probe_state: wp.array(dtype=wp.int32),
        origins: wp.array(dtype=wp.vec3),
        dirs: wp.array(dtype=wp.vec3),
        mode: int,
        probe_radius: float,
        probe_walk: int,
        t_max: float,
        out: wp.array(dtype=wp.vec3),
    ):
        i = base + wp.tid()
        o = origins[i]
        d = wp.normalize(dirs[i])
        q = wp.mesh_query_ray(scene.mesh, o, d, t_max)
        t_hit = t_max
        if q.result:
            t_hit = q.t
        if mode == RENDER_PROBES:
            probe = int(-1)
            t_probe = t_hit
            if probe_walk != 0 and vol.octree == 0:  # the walk needs a uniform lattice
                probe, t_probe = nearest_probe_grid(vol, o, d, probe_radius, t_hit)
            else:
                probe, t_probe = nearest_probe(vol, o, d, probe_radius, t_hit)
            if probe >= 0:
                x = o + d * t_probe
                n = wp.normalize(x - vol.probe_positions[probe])
                y = wp.cw_mul(basis(vol.to_local * n), wp.static(lobe))
                e = wp.vec3(0.0)
                for k in range(COUNT):
                    e += vol.coefficients[probe, k] * y[k]
                out[i] = e * INV_PI
                return
        if not q.result:
            out[i] = env_radiance(scene, d) + sun_radiance(scene, d)
            return
        p = o + d * q.t
        n = triangle_normal(scene, q.face)
        if wp.dot(n, d) > 0.0:
            n = -n
        wo = -d
        if mode == RENDER_VALIDITY:
            idx, w = corner_weights(vol, p, n, wo)
            c = wp.vec3(0.0)
            for k in range(8):
                c += state_colour(probe_state[idx[k]]) * w[k]
            out[i] = c * (0.25 + 0.75 * wp.abs(wp.dot(n, wo)))
            return
        mat = scene.material_ids[q.face]
        shade_mode = int(MODE_FULL)
        if mode == RENDER_DIFFUSE:
            shade_mode = MODE_DIFFUSE
        elif mode == RENDER_GLOSSY:
            shade_mode = MODE_GLOSSY
        elif mode == RENDER_IRRADIANCE:
            shade_mode = MODE_IRRADIANCE
        base_color = wp.cw_mul(materials.base_color[mat], texture_at(scene, q.face, q.u, q.v))
        colour = shade_point(vol, tables, p, n, wo, base_color, materials.roughness[mat], materials.metallic[mat],
                             shade_mode)
        if mode != RENDER_IRRADIANCE:
            colour += materials.emission[mat]
        out[i] = colour

    return wp.kernel(render, module="unique", enable_backward=False, name=f"render_volume_v{variant}_o{order}")
