"""``shprobe render``: images of a scene through a pinhole camera.

``--reference`` renders with the Embree path tracer (the ground truth); ``VOLUME --mode M``
shades Warp primary rays from a baked probe volume (:mod:`shprobe.render`). The two are
an exclusive group. Without ``--camera`` the scene's default view is used (the view
``shprobe validate`` renders; :func:`shprobe.render.camera_from_args`), at ``--size``
(default 256 x 256). Every file written is named on stdout.
"""

from __future__ import annotations

import argparse

import numpy as np

from .. import reference
from ..errors import InvalidArgumentError
from ..imageio import write_exr, write_png
from ..render import (add_volume_arguments, camera_from_args, camera_text, check_exposure, require_pillow,
                      run_volume_render)
from ..scenes import resolve
from ._progress import rgb_text
from .reference import add_transport_options, transport_kwargs


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "render", help="render an image through a pinhole camera",
        description="Render SCENE through a pinhole camera to a linear EXR (and optionally a tone-mapped PNG).",
    )
    parser.add_argument("scene", metavar="SCENE", help="a built-in scene name (see `shprobe scene list`) or a path")
    mode = parser.add_mutually_exclusive_group(required=True)
    mode.add_argument("--reference", action="store_true", help="the Embree reference path tracer (ground truth)")
    add_volume_arguments(parser, mode)
    parser.add_argument("--camera", type=float, nargs=7, default=None,
                        metavar=("EYE_X", "EYE_Y", "EYE_Z", "TARGET_X", "TARGET_Y", "TARGET_Z", "FOV"),
                        help="eye and target positions (metres) and vertical field of view (degrees); default: "
                        "the scene's default view (the one `shprobe validate` renders)")
    parser.add_argument("--up", type=float, nargs=3, default=(0.0, 1.0, 0.0), metavar=("X", "Y", "Z"),
                        help="camera up direction (default 0 1 0)")
    parser.add_argument("--size", type=int, nargs=2, default=None, metavar=("W", "H"),
                        help="image size, pixels (default 256 256)")
    parser.add_argument("-o", "--output", required=True, metavar="IMAGE.exr", help="linear RGB EXR")
    parser.add_argument("--png", metavar="IMAGE.png", help="also write a tone-mapped PNG preview")
    parser.add_argument("--exposure", type=float, default=0.0, help="PNG exposure, stops (default 0)")
    parser.add_argument("--stderr", metavar="STDERR.exr", help="also write the per-pixel standard error as an EXR")
    parser.add_argument("--allow-dark", action="store_true",
                        help="render a scene with no light (no emitter, environment or sun) instead of refusing it")
    add_transport_options(parser, spp_required=False)
    parser.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    if args.mode is not None:
        return run_volume_render(args)
    if args.spp is None:
        raise InvalidArgumentError("--spp", "--reference needs --spp (paths per pixel)")
    if args.volume is not None:
        raise InvalidArgumentError("VOLUME", "a probe volume is shaded with --mode, not --reference")
    if args.png:  # fail before a long render, not after it
        require_pillow()
        check_exposure(args.exposure)
    scene = resolve(args.scene)
    scene.require_light(args.scene, allow_dark=args.allow_dark)
    camera, default = camera_from_args(args, scene)
    est = reference.render(scene, camera, **transport_kwargs(args))
    image = est.mean.astype(np.float32)
    write_exr(args.output, image)
    print(f"wrote {args.output}: {camera.width}x{camera.height}, {est.spp} spp, "
          f"mean radiance {rgb_text(est.mean.reshape(-1, 3).mean(axis=0))} W/(sr m^2)")
    if args.stderr:
        write_exr(args.stderr, est.stderr.astype(np.float32))
        print(f"wrote {args.stderr}: per-pixel standard error of the mean")
    if args.png:
        operator = getattr(args, "tonemap", "aces")
        write_png(args.png, image, exposure=args.exposure, operator=operator)
        print(f"wrote {args.png}: tone-mapped ({operator}, exposure {args.exposure:g} stops)")
    if default:
        print(f"camera: the default view of {args.scene} (--camera {camera_text(camera)})")
    return 0
