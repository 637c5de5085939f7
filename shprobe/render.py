"""Images of a scene lit by a probe volume: Warp primary rays and probe-volume shading.

:func:`render` traces one ray per pixel sample (:class:`~shprobe.camera.Camera` makes
them) against the scene's ``wp.Mesh`` and shades the first hit from the volume with the
triangle's material (:mod:`shprobe.kernels.render` lists the modes); emissive surfaces
show their emission and rays that leave the scene see the environment. The image is
linear radiance ``[H, W, 3]`` float32 (W/(sr m^2); irradiance W/m^2 in
``RenderMode.IRRADIANCE``).

The ``shprobe render SCENE VOLUME --mode ...`` command is built from
:func:`add_volume_arguments` and :func:`run_volume_render`.
"""

from __future__ import annotations

import argparse
import enum
import importlib.util
from typing import Any

import numpy as np
import warp as wp

from ._arrays import DeviceLike, as_enum, launch_split, resolve_device
from .blend import DEFAULT_BLEND, BlendOptions, add_blend_arguments, blend_from_args, blend_options
from .camera import Camera, default_camera
from .commands._progress import rgb_text
from .errors import InvalidArgumentError, VolumeFormatError
from .imageio import write_exr, write_png
from .launch import VolumeLike, as_volume, host_volume, upload
from .scene import Scene
from .kernels import render as krender
from .scenes import resolve
from .shade import GlossyModel, glossy_variant, shade_tables
from .volume import ProbeVolume, volume_scene_mismatch

__all__ = ["RenderMode", "render", "add_volume_arguments", "run_volume_render", "camera_from_args", "camera_text",
           "check_volume_scene", "check_exposure", "require_pillow", "TONEMAPS", "DEFAULT_SIZE"]

TONEMAPS = ("aces", "reinhard", "clamp")


class RenderMode(str, enum.Enum):
    """What :func:`render` draws."""

    FULL = "full"
    """Emission + diffuse + glossy."""
    DIFFUSE = "diffuse"
    """Emission + diffuse."""
    GLOSSY = "glossy"
    """Emission + the glossy split-sum term."""
    IRRADIANCE = "irradiance"
    """The blended irradiance at each surface, W/m^2."""
    VALIDITY = "validity"
    """Surfaces coloured by the states of the probes they blend (green valid, yellow relocated, red invalid)."""
    PROBES = "probes"
    """Each probe as a small sphere shaded by its own SH, over the full render."""


_MODE_INT = {
    RenderMode.FULL: krender.RENDER_FULL,
    RenderMode.DIFFUSE: krender.RENDER_DIFFUSE,
    RenderMode.GLOSSY: krender.RENDER_GLOSSY,
    RenderMode.IRRADIANCE: krender.RENDER_IRRADIANCE,
    RenderMode.VALIDITY: krender.RENDER_VALIDITY,
    RenderMode.PROBES: krender.RENDER_PROBES,
}

#: Default probe-sphere radius in RenderMode.PROBES, as a fraction of the smallest spacing.
PROBE_RADIUS_FRACTION = 0.12


def _materials(scene, dev) -> tuple[krender.MaterialData, list]:
    mats = scene.materials
    arrays = [
        wp.array(np.array([m.base_color for m in mats], np.float32), dtype=wp.vec3, device=dev),
        wp.array(np.array([m.roughness for m in mats], np.float32), dtype=wp.float32, device=dev),
        wp.array(np.array([m.metallic for m in mats], np.float32), dtype=wp.float32, device=dev),
        wp.array(np.array([m.emission for m in mats], np.float32), dtype=wp.vec3, device=dev),
    ]
    d = krender.MaterialData()
    d.base_color, d.roughness, d.metallic, d.emission = arrays
    return d, arrays


def render(
    scene: Scene,
    volume: VolumeLike,
    camera: Camera,
    *,
    mode: RenderMode | str = RenderMode.FULL,
    glossy_model: GlossyModel | str = GlossyModel.AUTO,
    supersample: int = 1,
    probe_radius: float | None = None,
    blend: BlendOptions = DEFAULT_BLEND,
    device: DeviceLike = None,
    threads: int | None = None,
    warp_scene: Any = None,
    probe_walk: bool | None = None,
    **deprecated: Any,
) -> np.ndarray:
    """Render ``scene`` lit by ``volume`` through ``camera``: ``[height, width, 3]`` float32 linear.

    ``mode`` a :class:`RenderMode`; ``supersample`` k shoots k x k stratified rays per pixel
    (box filter); ``probe_radius`` (metres, RenderMode.PROBES) defaults to
    :data:`PROBE_RADIUS_FRACTION` of the smallest probe spacing. ``blend``: the
    :class:`~shprobe.blend.BlendOptions` of :func:`shprobe.query.irradiance` (its old keywords
    work, deprecated; the VALIDITY mode blends with trilinear weights only, so every probe that
    touches a surface shows). ``probe_walk``: find probe spheres by walking the lattice (default:
    where that is exact) rather than testing every probe. ``warp_scene``: an already uploaded
    ``scene.to_warp(device)`` to reuse. A volume baked for another scene (its recorded scene
    fingerprint differs from ``scene.fingerprint()``) raises :class:`InvalidArgumentError`; one
    that records no fingerprint is taken to belong to ``scene``.
    """
    if not isinstance(camera, Camera):
        raise InvalidArgumentError("camera", f"must be a shprobe.Camera, got {type(camera).__name__}")
    volume = as_volume(volume)
    blend = blend_options(blend, deprecated, "render")
    mode = as_enum(RenderMode, mode, "mode")
    glossy_model = as_enum(GlossyModel, glossy_model, "glossy_model")
    if isinstance(supersample, bool) or not isinstance(supersample, (int, np.integer)) or not 1 <= supersample <= 16:
        raise InvalidArgumentError("supersample", f"must be an integer in 1..16, got {supersample!r}")
    dev = resolve_device(device)
    host_vol = host_volume(volume)
    mismatch = volume_scene_mismatch(host_vol, scene)
    if mismatch is not None:
        raise InvalidArgumentError("volume", f"{mismatch}; render it in the scene it was baked from")
    probe_radius = _probe_radius(probe_radius, host_vol)
    if mode is RenderMode.VALIDITY:
        blend = BlendOptions.trilinear()
    dv = upload(volume, dev)
    data = dv.blend_data(blend, has_view=True)
    tables = shade_tables(dv.order, model=glossy_model, device=dev)
    ws = warp_scene if warp_scene is not None else scene.to_warp(dev)
    mats, _keep = _materials(scene, dev)
    states = wp.array(host_vol.state.astype(np.int32), dtype=wp.int32, device=dev)
    k = int(supersample)
    origins, dirs = _pixel_rays(camera, k, dev)
    lo, hi = scene.bounds
    t_max = max(10.0 * float(np.linalg.norm(np.concatenate([hi - lo, np.asarray(camera.eye) - lo]))), 1.0)
    out = wp.empty(origins.shape[0], dtype=wp.vec3, device=dev)
    split = {} if threads is None else {"threads": threads}
    walk = int(probe_walk if probe_walk is not None else _walk_is_exact(probe_radius, host_vol))
    launch_split(krender.render_kernel(dv.order, glossy_variant(glossy_model)), origins.shape[0],
                 [ws.data, mats, data, tables, states, origins, dirs, _MODE_INT[mode], probe_radius, walk, t_max],
                 [out], device=dev, min_chunk=256, **split)
    img = out.numpy().astype(np.float64).reshape(int(camera.height), int(camera.width), k * k, 3).mean(axis=2)
    return img.astype(np.float32)


def _probe_radius(probe_radius: float | None, volume: ProbeVolume) -> float:
    """The probe spheres' radius, metres: the given one checked, else :data:`PROBE_RADIUS_FRACTION` of the spacing."""
    if probe_radius is None:
        probe_radius = PROBE_RADIUS_FRACTION * float(np.min(volume.grid.spacing))
    probe_radius = float(probe_radius)
    if not np.isfinite(probe_radius) or probe_radius <= 0:
        raise InvalidArgumentError("probe_radius", f"must be a positive number of metres, got {probe_radius}")
    return probe_radius


def _walk_is_exact(probe_radius: float, volume: ProbeVolume) -> bool:
    """Whether walking the lattice finds every probe sphere: each stays inside the cells around its lattice point."""
    reach = (probe_radius + np.abs(volume.offsets).max(initial=0.0)) / volume.grid.spacing
    return bool(np.all(reach < 0.999))


def _pixel_rays(camera: Camera, k: int, dev) -> tuple[wp.array, wp.array]:
    """Origins and directions ``[width * height * k * k]`` vec3 of ``k x k`` stratified rays per pixel, pixel-major."""
    w, h = int(camera.width), int(camera.height)
    offs = (np.arange(k) + 0.5) / k
    sub = np.stack(np.meshgrid(offs, offs, indexing="xy"), axis=-1).reshape(-1, 2)  # [k*k, 2]
    pixels = np.repeat(np.arange(w * h, dtype=np.int64), k * k)
    origins, dirs = camera.generate_rays(pixels, np.tile(sub, (w * h, 1)))
    return (wp.array(origins.astype(np.float32), dtype=wp.vec3, device=dev),
            wp.array(dirs.astype(np.float32), dtype=wp.vec3, device=dev))


# --------------------------------------------------------------------------- command line


def check_exposure(exposure: Any) -> float:
    """``--exposure`` as stops in [-64, 64], checked before a render so a bad value loses no work."""
    try:
        value = float(exposure or 0.0)
    except (TypeError, ValueError):
        raise InvalidArgumentError("--exposure", f"must be a number of stops, got {exposure!r}") from None
    if not -64.0 <= value <= 64.0:  # also refuses NaN
        raise InvalidArgumentError("--exposure", f"must be a number of stops in [-64, 64], got {value}")
    return value


def require_pillow() -> None:
    """Refuse ``--png`` before any work where Pillow, which writes PNGs, is not installed."""
    if importlib.util.find_spec("PIL") is None:
        raise InvalidArgumentError("--png", "PNG output needs Pillow, which is not installed")


def _has_option(parser, option: str) -> bool:
    return option in getattr(parser, "_option_string_actions", {})


def add_volume_arguments(parser: argparse.ArgumentParser, mode_group: Any = None) -> None:
    """Add the probe-volume rendering options to a ``shprobe render`` parser.

    Adds the optional positional ``VOLUME`` and ``--mode`` (into ``mode_group``, the
    command's mutually exclusive renderer group, when given), ``--glossy-model``,
    ``--supersample``, ``--probe-radius``, ``--normal-bias``, ``--view-bias``,
    ``--no-validity``, ``--no-backface``, ``--no-visibility``, ``--device`` and
    ``--tonemap`` (each only if the parser lacks it).
    """
    parser.add_argument("volume", metavar="VOLUME", nargs="?", default=None,
                        help="a baked probe volume (.npz) to shade from (with --mode)")
    target = mode_group if mode_group is not None else parser
    target.add_argument("--mode", choices=[m.value for m in RenderMode], default=None,
                        help="shade from VOLUME: full, diffuse, glossy, irradiance, validity or probes")
    parser.add_argument("--glossy-model", choices=[m.value for m in GlossyModel], default=GlossyModel.AUTO.value,
                        help="glossy model (shprobe.GlossyModel; default auto: the SH transfer where the volume's "
                        "order holds the lobe, the split sum below)")
    parser.add_argument("--supersample", type=int, default=1, metavar="K", help="K x K rays per pixel (default 1)")
    parser.add_argument("--probe-radius", type=float, default=None, metavar="M",
                        help="probe sphere radius in --mode probes, metres (default 0.12 x spacing)")
    add_blend_arguments(parser)
    if not _has_option(parser, "--device"):
        parser.add_argument("--device", default="cpu", metavar="cpu|cuda", help="Warp device (default cpu)")
    if not _has_option(parser, "--tonemap"):
        parser.add_argument("--tonemap", choices=TONEMAPS, default="aces", help="PNG tone mapping (default aces)")


#: Image size of ``shprobe render`` without ``--size``, pixels.
DEFAULT_SIZE = (256, 256)


def camera_from_args(args: argparse.Namespace, scene: Scene) -> tuple[Camera, bool]:
    """The camera of a ``shprobe render`` command and whether it is the default one.

    ``--camera EYE TARGET FOV`` (with ``--up``) when given, else the scene's default view
    (:func:`shprobe.camera.default_camera`: the measured Cornell box view, the dark room of
    two rooms, else a view from outside the bounds). ``--size`` defaults to :data:`DEFAULT_SIZE`.
    """
    size = tuple(getattr(args, "size", None) or DEFAULT_SIZE)
    c = getattr(args, "camera", None)
    if c is None:
        return default_camera(scene, size), True
    return Camera(eye=tuple(c[0:3]), target=tuple(c[3:6]), up=tuple(getattr(args, "up", (0.0, 1.0, 0.0))),
                  fov_y=c[6], width=size[0], height=size[1]), False


def camera_text(camera: Camera) -> str:
    """``--camera`` arguments that give ``camera`` back (4 significant digits)."""
    nums = [*camera.eye, *camera.target, camera.fov_y]
    return " ".join(f"{float(v):.4g}" for v in nums)


def check_volume_scene(volume: ProbeVolume, scene: Scene, volume_path: Any, scene_name: str) -> None:
    """Refuse, naming the file, a volume baked for another scene than ``scene`` (as ``shprobe validate`` does)."""
    if volume_scene_mismatch(volume, scene) is not None:
        raise VolumeFormatError(
            volume_path, f"was baked for another scene than {scene_name} (scene fingerprints differ); "
            "render it with the scene it was baked from")


def run_volume_render(args: argparse.Namespace) -> int:
    """Run ``shprobe render SCENE VOLUME --mode ...`` from parsed ``args``; writes the EXR (and PNG)."""
    if getattr(args, "volume", None) is None:
        raise InvalidArgumentError("VOLUME", "--mode needs a probe volume file after SCENE")
    if getattr(args, "png", None):
        require_pillow()
        check_exposure(getattr(args, "exposure", 0.0))
    tonemap = getattr(args, "tonemap", "aces") or "aces"
    if tonemap not in TONEMAPS:
        raise InvalidArgumentError("--tonemap", f"must be one of {', '.join(TONEMAPS)}, got {tonemap!r}")
    volume = ProbeVolume.load(args.volume)
    scene = resolve(args.scene)
    scene.require_light(args.scene, allow_dark=getattr(args, "allow_dark", False))
    check_volume_scene(volume, scene, args.volume, args.scene)
    camera, default = camera_from_args(args, scene)
    mode = args.mode or RenderMode.FULL.value
    image = render(
        scene, volume, camera, mode=mode, glossy_model=args.glossy_model, supersample=args.supersample,
        probe_radius=args.probe_radius, blend=blend_from_args(args), device=getattr(args, "device", None) or "cpu",
        threads=getattr(args, "threads", None),
    )
    write_exr(args.output, image)
    unit = "W/m^2" if mode == RenderMode.IRRADIANCE.value else "W/(sr m^2)"
    quantity = "irradiance" if mode == RenderMode.IRRADIANCE.value else "radiance"
    print(f"wrote {args.output}: {camera.width}x{camera.height}, mode {mode}, "
          f"mean {quantity} {rgb_text(image.reshape(-1, 3).mean(axis=0, dtype=np.float64))} {unit}")
    if getattr(args, "png", None):
        exposure = float(getattr(args, "exposure", 0.0) or 0.0)
        write_png(args.png, image, exposure=exposure, operator=tonemap)
        print(f"wrote {args.png}: tone-mapped ({tonemap}, exposure {exposure:g} stops)")
    if default:
        print(f"camera: the default view of {args.scene} (--camera {camera_text(camera)})")
    return 0
