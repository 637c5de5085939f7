"""``shprobe bake``: bake an SH probe volume of a scene with Warp and write it as ``.npz``.

Finished bricks go to ``OUT.partial/`` as the bake runs; ``--resume`` continues an
interrupted bake from there (the result is the same as an uninterrupted bake), and the
directory is removed when the volume is written. ``--fit`` fits the baked volume to light traced
at sample points (:func:`shprobe.fit.fit`, default options) before it is written; ``--encoding NAME``
then adds each probe's irradiance encoding (:func:`shprobe.volume.encode_volume`, default options).
``--workers N`` (a local cluster of N processes), ``--scheduler ADDRESS`` (a running one) and
``--devices`` (one device per worker) bake the bricks on a Dask cluster with the same result
and checkpoints (:mod:`shprobe.distributed`); the summary names the workers.
"""

from __future__ import annotations

import argparse
import shutil
import time
import warnings
from pathlib import Path

import numpy as np
from tqdm import tqdm

from .._arrays import resolve_device
from ..adaptive import AdaptiveGrid, PlacementOptions
from ..bake import BakeProgress, BakeRuntime, BakeSettings, DarkSceneWarning, bake
from ..distributed import device_names, workers_text
from ..encodings import EncodingKind
from ..errors import InvalidArgumentError
from ..fit import FitOptions
from ..grid import ProbeGrid, ProbeLayout
from ..scene import Scene
from ..scenes import resolve
from ..volume import ProbeVolume, encode_volume, encoding_min_order
from ._cluster import add_cluster_options, cluster_client
from ._progress import number_text
from .fit import fit_with_bar, summary

#: ``--layout`` choices: the adaptive octree (the default without --spacing/--resolution) or a uniform grid.
LAYOUTS = ["adaptive"] + [m.value for m in ProbeLayout]


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "bake",
        help="bake an SH probe volume (Warp path tracing) into OUT.npz",
        description="Bake spherical-harmonic light probes on a grid fitted to the scene's bounds.",
    )
    p.add_argument("scene", metavar="SCENE", help="a built-in scene name (see `shprobe scene list`) or a scene file")
    p.add_argument("-o", "--output", required=True, metavar="OUT.npz", help="the probe volume to write")
    grid = p.add_mutually_exclusive_group()
    grid.add_argument("--spacing", type=float, metavar="S", help="probe spacing, metres")
    grid.add_argument("--resolution", type=int, nargs=3, metavar=("X", "Y", "Z"), help="probe count per axis")
    p.add_argument("--margin", type=float, default=0.0, metavar="M",
                   help="grow (or, negative, shrink) the scene bounds by M metres before fitting (default 0)")
    p.add_argument("--layout", choices=LAYOUTS, default=None,
                   help="adaptive: an octree of probes, dense near geometry and sparse in open space (the default "
                   "without --spacing/--resolution); walls: a uniform grid with its outer probes just inside the "
                   "bounds (the default with them); centres: a uniform grid with probes at the cell centres")
    adaptive = p.add_argument_group("adaptive layout (defaults derived from the scene, printed with the summary)")
    adaptive.add_argument("--max-spacing", type=float, default=None, metavar="S",
                          help="probe spacing in open space, metres (default: 1/4 of the longest extent)")
    adaptive.add_argument("--min-spacing", type=float, default=None, metavar="S",
                          help="smallest probe spacing, near geometry, metres (default: max spacing / 8)")
    adaptive.add_argument("--probe-budget", type=int, default=None, metavar="N",
                          help="most probes (default: twice the uniform default grid's probe count)")
    adaptive.add_argument("--probe-density", type=float, default=None, metavar="D",
                          help="instead of --probe-budget: most probes per square metre of the scene's surface")
    adaptive.add_argument("--seams", action="store_true",
                          help="keep the probes on finer leaves' faces their own light instead of stitching them to "
                          "the coarser neighbour (a little more accurate, not continuous across levels)")
    p.add_argument("--rays", type=int, default=1024, metavar="N",
                   help="ray budget per probe (default 1024, what the accuracy targets are stated for)")
    p.add_argument("--rays-per-pass", type=int, default=None, metavar="N",
                   help="rays per probe per pass (default: --rays / 8, at most 64)")
    p.add_argument("--bounces", type=int, default=16, metavar="B", help="most diffuse bounces per path (default 16)")
    p.add_argument("--order", type=int, default=2, metavar="L", help="SH order (default 2: 9 coefficients)")
    p.add_argument("--device", default=None, metavar="cpu|cuda", help="Warp device (default cpu)")
    p.add_argument("--seed", type=int, default=0, metavar="K", help="random seed (default 0)")
    p.add_argument("--target-error", type=float, default=None, metavar="E",
                   help="stop a probe once every coefficient's standard error is at most E")
    p.add_argument("--visibility-map", type=int, default=None, metavar="N",
                   help="texels per side of each probe's octahedral distance map (default 16; 0: none, the "
                   "blend then uses order-1 SH distance moments)")
    p.add_argument("--resume", action="store_true", help="continue an interrupted bake from OUT.partial/")
    p.add_argument("--threads", type=int, default=None, metavar="T", help="CPU threads (default: every core)")
    p.add_argument("--brick-size", type=int, default=None, metavar="P", help="probes per checkpointed brick")
    p.add_argument("--fit", action="store_true",
                   help="fit the baked volume to light traced at sample points (`shprobe fit`, default options, "
                   "this --seed) before writing it")
    p.add_argument("--encoding", default=None, metavar="NAME", choices=[k.value for k in EncodingKind],
                   help="also store each probe's irradiance in this encoding, derived from its SH, which the irradiance "
                        f"query then reads ({', '.join(k.value for k in EncodingKind)}; l2+caps stores one cap light "
                        "and wants --order 4 or more: docs/encodings.md)")
    p.add_argument("--allow-dark", action="store_true",
                   help="bake a scene with no light (no emitter, environment or sun) to an all-zero volume "
                   "instead of refusing it")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_cluster_options(p, devices=True)
    p.set_defaults(func=run)


def checkpoint_dir(output: str | Path) -> Path:
    """Where the bake of ``output`` keeps its finished bricks: ``OUT.partial/``."""
    out = Path(output)
    return out.with_name(out.name + ".partial")


def placed_grid(scene: Scene, args: argparse.Namespace) -> ProbeGrid | AdaptiveGrid:
    """The grid ``--layout`` and its options ask for (see :data:`LAYOUTS`)."""
    uniform_args = args.spacing is not None or args.resolution is not None
    layout = args.layout or (ProbeLayout.WALLS.value if uniform_args else "adaptive")
    adaptive_args = [f"--{k.replace('_', '-')}" for k in ("max_spacing", "min_spacing", "probe_budget",
                                                           "probe_density") if getattr(args, k) is not None]
    if layout == "adaptive":
        if uniform_args:
            raise InvalidArgumentError("--layout", "adaptive places its own probes: give --max-spacing, "
                                       "--min-spacing or --probe-budget instead of --spacing/--resolution")
        return AdaptiveGrid.fit(scene, PlacementOptions(max_spacing=args.max_spacing, min_spacing=args.min_spacing,
                                                        probe_budget=args.probe_budget,
                                                        probe_density=args.probe_density, margin=args.margin,
                                                        seamless=not args.seams))
    if adaptive_args or args.seams:
        raise InvalidArgumentError((adaptive_args or ["--seams"])[0], f"applies to --layout adaptive, not {layout}")
    resolution = None if args.resolution is None else tuple(args.resolution)
    # neither spacing nor resolution: the longest extent / 8
    return ProbeGrid.fit(scene, spacing=args.spacing, resolution=resolution, margin=args.margin, layout=layout)


def _check_devices(args: argparse.Namespace):
    """The Warp device of this process (the fit's; every worker's without ``--devices``); the devices of a local
    cluster's workers checked here too, a remote cluster's left to its workers."""
    if args.devices is not None and args.device is not None:
        raise InvalidArgumentError("--devices", "gives each worker its device: drop --device")
    try:
        device_names(args.device or "cpu", args.devices)
    except InvalidArgumentError as exc:
        raise InvalidArgumentError(f"--{exc.argument}", exc.problem) from None
    if args.scheduler is not None:
        return args.device or "cpu"
    for name in args.devices or []:
        resolve_device(name)
    return resolve_device(args.device or (args.devices or ["cpu"])[0])


def bake_settings(args: argparse.Namespace) -> BakeSettings:
    """The :class:`BakeSettings` of the flags (checked before the progress bar starts, so an error stays one line)."""
    maps = {} if args.visibility_map is None else {"visibility_map_size": args.visibility_map}
    return BakeSettings(rays_per_probe=args.rays, rays_per_pass=args.rays_per_pass, bounces=args.bounces,
                        order=args.order, seed=args.seed, target_error=args.target_error, **maps)


def _print_placement(grid: ProbeGrid | AdaptiveGrid, args: argparse.Namespace) -> None:
    """The grid, and for an adaptive one where each of its placement numbers came from."""
    print(f"grid: {grid.describe()}")
    placement = getattr(grid, "placement", None)
    if placement is None:
        return
    given = {"max_spacing": args.max_spacing, "min_spacing": args.min_spacing,
             "probe_budget": args.probe_budget if args.probe_density is None else args.probe_density}

    def how(k: str) -> str:
        if k == "probe_budget" and args.probe_density is not None:
            return f"{number_text(args.probe_density)} per m^2 of surface"
        return "given" if given[k] is not None else "from the scene"

    print(f"placement: max spacing {number_text(placement.max_spacing)} m ({how('max_spacing')}), min spacing "
          f"{number_text(placement.min_spacing)} m ({how('min_spacing')}), probe budget {placement.probe_budget} "
          f"({how('probe_budget')})")


class BakeBar:
    """A tqdm bar over the bake's probes (opened with the first report, so refused input stays one line)."""

    def __init__(self, desc: str, total: int, enabled: bool = True):
        self.desc, self.total, self.enabled = desc, total, enabled
        self.bar = None

    def __call__(self, p: BakeProgress) -> None:
        if not self.enabled:
            return
        if self.bar is None:
            self.bar = tqdm(total=self.total, unit="probe", desc=self.desc, dynamic_ncols=True,
                            bar_format="{l_bar}{bar}| {n:.0f}/{total} probes [{elapsed}<{remaining}{postfix}]")
        self.bar.n = min(float(p.probes_done), float(p.probe_count))
        tracing_s = p.elapsed_s - p.kernel_load_s  # compile time on a cold cache is not tracing
        rate = p.segments_traced / tracing_s if tracing_s > 0 else 0.0
        self.bar.set_postfix_str(f"{number_text(rate / 1e6)} M rays/s", refresh=False)
        self.bar.refresh()

    def close(self, failed: bool = False) -> None:
        if self.bar is not None:
            if failed:
                self.bar.leave = False  # the error line replaces it
            self.bar.close()


def _baked(scene: Scene, grid, settings: BakeSettings, args: argparse.Namespace, device, ckpt: Path) -> ProbeVolume:
    """The bake the flags ask for, under a progress bar, on a cluster when they name one."""
    bar = BakeBar(f"bake {scene.name or args.scene}", grid.probe_count, enabled=not args.no_progress)
    try:
        with warnings.catch_warnings(), cluster_client(args) as client:
            warnings.simplefilter("ignore", DarkSceneWarning)  # refused earlier unless --allow-dark asked for it
            if client is not None:
                bar.desc += f" on {len(client.nthreads())} workers"
            runtime = BakeRuntime(device=device, threads=args.threads, brick_size=args.brick_size, checkpoint=ckpt,
                                  resume=args.resume, keep_checkpoint=True, progress=bar, client=client,
                                  devices=args.devices)
            volume = bake(scene, grid, settings, runtime=runtime)
    except BaseException:
        bar.close(failed=True)
        raise
    bar.close()
    return volume


def _print_summary(path, volume: ProbeVolume, seconds: float) -> None:
    states = np.bincount(volume.state, minlength=3)
    meta = volume.metadata
    load_s = meta["kernel_load_seconds"]
    tracing_s = max(meta["bake_seconds_this_run"] - load_s, 1e-9)
    this_run = meta["segments_traced_this_run"]  # a resumed bake's earlier bricks took no time now
    compiled = f" ({load_s:.1f} s of it compiling kernels)" if load_s >= 0.5 else ""  # a warm cache loads in ms
    print(
        f"wrote {path}: {volume.probe_count} probes, order {volume.order}, "
        f"{int(volume.sample_count.max())} rays/probe, {states[1]} relocated, {states[2]} invalid (dilated); "
        f"{number_text(this_run / tracing_s / 1e6)} M rays/s, {seconds:.1f} s{compiled}"
    )
    if "workers" in meta:
        print(workers_text(meta["workers"], "brick"))


def run(args: argparse.Namespace) -> int:
    device = _check_devices(args)  # a missing device fails before anything starts
    scene = resolve(args.scene)  # its loader's warnings print as one line each (shprobe.cli)
    scene.require_light(args.scene, allow_dark=args.allow_dark)
    grid = placed_grid(scene, args)
    _print_placement(grid, args)
    settings = bake_settings(args)
    BakeRuntime(threads=args.threads, brick_size=args.brick_size)  # checked up front too
    if args.encoding is not None and args.order < encoding_min_order(args.encoding):
        raise InvalidArgumentError("--encoding", f"{args.encoding} needs --order {encoding_min_order(args.encoding)} "
                                                 f"or more, got {args.order}")
    fit_options = FitOptions(seed=args.seed) if args.fit else None
    ckpt = checkpoint_dir(args.output)
    if args.resume and not (ckpt / "manifest.json").is_file():
        raise InvalidArgumentError("--resume", f"no interrupted bake to resume at {ckpt}")

    t0 = time.perf_counter()
    volume = _baked(scene, grid, settings, args, device, ckpt)
    fitted = None
    if fit_options is not None:
        fitted = fit_with_bar(scene, volume, fit_options, device=device, threads=args.threads,
                              label=scene.name or args.scene, progress=not args.no_progress)
    final = fitted if fitted is not None else volume
    if args.encoding is not None:
        t_enc = time.perf_counter()
        final = encode_volume(final, args.encoding)
        print(f"encoded: {args.encoding}, {final.encoded.shape[1]} floats per probe, "
              f"{time.perf_counter() - t_enc:.1f} s")
    path = final.save(args.output)
    shutil.rmtree(ckpt, ignore_errors=True)
    _print_summary(path, volume, time.perf_counter() - t0)
    if fitted is not None:
        print(f"fitted: {summary(fitted)}")
    return 0
