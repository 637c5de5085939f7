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

import enum

import numpy as np
import warp as wp

from . import query as q
from ._arrays import as_enum, launch_split, resolve_device
from .camera import Camera, default_camera
from .errors import InvalidArgumentError
from .kernels import render as krender
from .shade import GlossyModel, glossy_variant, shade_tables
from .volume import ProbeVolume, volume_scene_mismatch

__all__ = ["RenderMode", "render", "add_volume_arguments", "run_volume_render", "camera_from_args", "camera_text",
           "check_volume_scene", "TONEMAPS", "DEFAULT_SIZE"]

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
    scene,
    volume,
    camera: Camera,
    *,
    mode=RenderMode.FULL,
    glossy_model=GlossyModel.AUTO,
    supersample: int = 1,
    probe_radius: float | None = None,
    normal_bias: float | None = None,
    view_bias: float | None = None,
    validity: bool = True,
    backface: bool = True,
    visibility: bool = True,
    device=None,
    threads: int | None = None,
    warp_scene=None,
    probe_walk: bool | None = None,
) -> np.ndarray:
    """Render ``scene`` lit by ``volume`` through ``camera``: ``[height, width, 3]`` float32 linear.

    ``mode`` a :class:`RenderMode`; ``supersample`` k shoots k x k stratified rays per pixel
    (box filter); ``probe_radius`` (metres, RenderMode.PROBES) defaults to
    :data:`PROBE_RADIUS_FRACTION` of the smallest probe spacing. The blend options are those
    of :func:`shprobe.query.irradiance` (the VALIDITY mode blends with trilinear weights
    only, so every probe that touches a surface shows). ``warp_scene``: an already uploaded
    ``scene.to_warp(device)`` to reuse. A volume baked for another scene (its recorded scene
    fingerprint differs from ``scene.fingerprint()``) raises :class:`InvalidArgumentError`; one
    that records no fingerprint is taken to belong to ``scene``.
    """
    if not isinstance(camera, Camera):
        raise InvalidArgumentError("camera", f"must be a shprobe.Camera, got {type(camera).__name__}")
    volume = q.as_volume(volume)
    mode = as_enum(RenderMode, mode, "mode")
    glossy_model = as_enum(GlossyModel, glossy_model, "glossy_model")
    if isinstance(supersample, bool) or not isinstance(supersample, (int, np.integer)) or not 1 <= supersample <= 16:
        raise InvalidArgumentError("supersample", f"must be an integer in 1..16, got {supersample!r}")
    dev = resolve_device(device)
    host_vol = q._host_volume(volume)
    mismatch = volume_scene_mismatch(host_vol, scene)
    if mismatch is not None:
        raise InvalidArgumentError("volume", f"{mismatch}; render it in the scene it was baked from")
    spacing = float(np.min(host_vol.grid.spacing))
    if probe_radius is None:
        probe_radius = PROBE_RADIUS_FRACTION * spacing
    probe_radius = float(probe_radius)
    if not np.isfinite(probe_radius) or probe_radius <= 0:
        raise InvalidArgumentError("probe_radius", f"must be a positive number of metres, got {probe_radius}")
    if mode is RenderMode.VALIDITY:
        validity = backface = visibility = False
        normal_bias = view_bias = 0.0
    nb, vb = q.default_biases(host_vol, normal_bias, view_bias, visibility=visibility, has_view=True)
    dv = q.upload(volume, dev)
    data = dv.data(normal_bias=nb, view_bias=vb, validity=validity, backface=backface, visibility=visibility)
    tables = shade_tables(dv.order, model=glossy_model, device=dev)
    ws = warp_scene if warp_scene is not None else scene.to_warp(dev)
    mats, _keep = _materials(scene, dev)
    states = wp.array(host_vol.state.astype(np.int32), dtype=wp.int32, device=dev)

    w, h = int(camera.width), int(camera.height)
    k = int(supersample)
    offs = (np.arange(k) + 0.5) / k
    sub = np.stack(np.meshgrid(offs, offs, indexing="xy"), axis=-1).reshape(-1, 2)  # [k*k, 2]
    pixels = np.repeat(np.arange(w * h, dtype=np.int64), k * k)
    offsets = np.tile(sub, (w * h, 1))
    origins, dirs = camera.generate_rays(pixels, offsets)
    lo, hi = scene.bounds
    extent = float(np.linalg.norm(np.concatenate([hi - lo, np.asarray(camera.eye) - lo])))
    t_max = max(10.0 * extent, 1.0)
    o_w = wp.array(origins.astype(np.float32), dtype=wp.vec3, device=dev)
    d_w = wp.array(dirs.astype(np.float32), dtype=wp.vec3, device=dev)
    out = wp.empty(pixels.shape[0], dtype=wp.vec3, device=dev)
    split = {} if threads is None else {"threads": threads}
    # walking the lattice is exact while a sphere stays inside the cells around its lattice point
    reach = (probe_radius + np.abs(host_vol.offsets).max(initial=0.0)) / host_vol.grid.spacing
    walk = int(probe_walk if probe_walk is not None else bool(np.all(reach < 0.999)))
    launch_split(krender.render_kernel(dv.order, glossy_variant(glossy_model)), pixels.shape[0],
                 [ws.data, mats, data, tables, states, o_w, d_w, _MODE_INT[mode], probe_radius, walk, t_max], [out],
                 device=dev, min_chunk=256, **split)
    img = out.numpy().astype(np.float64).reshape(h, w, k * k, 3).mean(axis=2)
    return img.astype(np.float32)


# --------------------------------------------------------------------------- command line


def check_exposure(exposure) -> float:
    """``--exposure`` as stops in [-64, 64], checked before a render so a bad value loses no work."""
    try:
        value = float(exposure or 0.0)
    except (TypeError, ValueError):
        raise InvalidArgumentError("--exposure", f"must be a number of stops, got {exposure!r}") from None
    if not -64.0 <= value <= 64.0:  # also refuses NaN
        raise InvalidArgumentError("--exposure", f"must be a number of stops in [-64, 64], got {value}")
    return value


def _has_option(parser, option: str) -> bool:
    return option in getattr(parser, "_option_string_actions", {})


def add_volume_arguments(parser, mode_group=None) -> None:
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
    parser.add_argument("--normal-bias", type=float, default=None, metavar="M", help="normal bias, metres")
    parser.add_argument("--view-bias", type=float, default=None, metavar="M", help="view bias, metres")
    parser.add_argument("--no-validity", action="store_true", help="blend invalid probes too")
    parser.add_argument("--no-backface", action="store_true", help="no back-face weighting")
    parser.add_argument("--no-visibility", action="store_true", help="no Chebyshev visibility weighting")
    if not _has_option(parser, "--device"):
        parser.add_argument("--device", default="cpu", metavar="cpu|cuda", help="Warp device (default cpu)")
    if not _has_option(parser, "--tonemap"):
        parser.add_argument("--tonemap", choices=TONEMAPS, default="aces", help="PNG tone mapping (default aces)")


#: Image size of ``shprobe render`` without ``--size``, pixels.
DEFAULT_SIZE = (256, 256)


def camera_from_args(args, scene) -> tuple[Camera, bool]:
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


def check_volume_scene(volume: ProbeVolume, scene, volume_path, scene_name) -> None:
    """Refuse, naming the file, a volume baked for another scene than ``scene`` (as ``shprobe validate`` does)."""
    from .errors import VolumeFormatError
    if volume_scene_mismatch(volume, scene) is not None:
        raise VolumeFormatError(
            volume_path, f"was baked for another scene than {scene_name} (scene fingerprints differ); "
            "render it with the scene it was baked from")


def run_volume_render(args) -> int:
    """Run ``shprobe render SCENE VOLUME --mode ...`` from parsed ``args``; writes the EXR (and PNG)."""
    from .commands._progress import rgb_text
    from .imageio import write_exr, write_png
    from .scenes import resolve

    if getattr(args, "volume", None) is None:
        raise InvalidArgumentError("VOLUME", "--mode needs a probe volume file after SCENE")
    if getattr(args, "png", None):
        try:
            import PIL  # noqa: F401
        except ImportError:
            raise InvalidArgumentError("--png", "PNG output needs Pillow, which is not installed") from None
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
        scene, volume, camera, mode=mode, glossy_model=args.glossy_model,
        supersample=args.supersample, probe_radius=args.probe_radius, normal_bias=args.normal_bias,
        view_bias=args.view_bias, validity=not args.no_validity, backface=not args.no_backface,
        visibility=not args.no_visibility, device=getattr(args, "device", None) or "cpu",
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
