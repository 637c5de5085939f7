"""``shprobe validate``: measure a probe volume against the Embree reference in its scene.

Without ``--volume`` the volume is baked first (``--spacing``, ``--rays``, ``--order``,
``--bounces``, ``--seed``, ``--device``); the convergence and encoding studies bake further
volumes like it. ``--report DIR`` writes ``report.md``, ``metrics.json`` and figures;
``--quick`` uses small sizes (seconds, noisy figures); ``--fit`` also fits the volume and reports
unfitted and fitted side by side at the same points.
"""

from __future__ import annotations

import argparse
import shlex
import sys
import time

from shprobe._arrays import resolve_device
from shprobe.adaptive import PlacementOptions
from shprobe.errors import InvalidArgumentError, VolumeFormatError
from shprobe.scene import Scene
from shprobe.scenes import resolve
from shprobe.validation import ValidateSettings, ValidationResult, full_run_figures, validate, write_report
from shprobe.validation.settings import LAYOUTS
from shprobe.volume import ProbeVolume

#: Flags that set the bake, which ``--volume`` replaces (as parsed-argument names).
BAKE_ARGS = ("spacing", "rays", "order", "bounces", "layout", "probe_budget", "probe_density", "max_spacing",
             "min_spacing", "seams")
#: Flags of the adaptive layout's placement, as parsed-argument names (``--seams`` aside).
PLACEMENT_ARGS = ("probe_budget", "probe_density", "max_spacing", "min_spacing")


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "validate",
        help="validate a probe volume against the Embree reference (metrics, report)",
        description="Compare a probe volume's irradiance (and glossy shading) with the Embree path tracer at "
        "seeded points of SCENE; optionally write a report with figures.",
    )
    p.add_argument("scene", metavar="SCENE", help="a built-in scene name (see `shprobe scene list`) or a scene file")
    p.add_argument("--volume", metavar="V.npz", help="the probe volume to validate (default: bake one)")
    bake = p.add_argument_group("bake options (without --volume)")
    bake.add_argument("--spacing", type=float, metavar="S",
                      help="probe spacing, metres (default: 1/8 of the scene's longest extent)")
    bake.add_argument("--rays", type=int, metavar="N", help="rays per probe (default 1024)")
    bake.add_argument("--order", type=int, metavar="L", help="SH order (default 2)")
    bake.add_argument("--bounces", type=int, metavar="B", help="diffuse bounces of the bakes (default 16)")
    bake.add_argument("--layout", choices=LAYOUTS, default=None,
                      help="adaptive octree (the default without --spacing, as `shprobe bake`; the uniform default "
                      "grid is baked beside it for comparison), or a uniform grid: walls (the default with "
                      "--spacing) or centres")
    bake.add_argument("--probe-budget", type=int, metavar="N",
                      help="adaptive layout: most probes (default: twice the uniform default grid's)")
    bake.add_argument("--probe-density", type=float, metavar="D",
                      help="adaptive layout: instead of --probe-budget, most probes per square metre of surface")
    bake.add_argument("--max-spacing", type=float, metavar="S",
                      help="adaptive layout: probe spacing in open space, metres (default: 1/4 of the longest extent)")
    bake.add_argument("--min-spacing", type=float, metavar="S",
                      help="adaptive layout: smallest probe spacing, metres (default: max spacing / 8)")
    bake.add_argument("--seams", action="store_true", default=None,
                      help="adaptive layout: do not stitch the probes on finer leaves' faces (see `shprobe bake`)")
    p.add_argument("--seed", type=int, default=0, metavar="K", help="seed of points, reference and bakes (default 0)")
    p.add_argument("--device", default="cpu", metavar="cpu|cuda", help="Warp device of bakes and queries (default cpu)")
    p.add_argument("--points", type=int, metavar="N", help="query points (default 4000; --quick 400)")
    p.add_argument("--spp", type=int, metavar="S", help="reference paths per point (default 1024; --quick 64)")
    p.add_argument("--report", metavar="DIR", help="write report.md, metrics.json and PNG figures into DIR")
    p.add_argument("--quick", action="store_true", help="small sizes: the whole run in seconds (noisy figures)")
    p.add_argument("--fit", action="store_true",
                   help="also fit the volume (`shprobe fit`, default options, this --seed) and report unfitted and "
                   "fitted at the same points (the fit's samples come from their own seed streams)")
    p.add_argument("--strict", action="store_true",
                   help="exit with status 1 when any accuracy check misses its limit (for CI gates)")
    p.add_argument("--no-progress", action="store_true", help="print no stage names")
    p.set_defaults(func=run)


def _positive(name: str, value: int | None) -> None:
    if value is not None and value < 1:
        raise InvalidArgumentError(name, f"must be a positive integer, got {value}")


def _check_args(args: argparse.Namespace) -> None:
    """Refuse bad sizes and bake flags given with ``--volume``, before any work."""
    _positive("--points", args.points)
    _positive("--spp", args.spp)
    _positive("--rays", args.rays)
    if args.spacing is not None and not args.spacing > 0.0:
        raise InvalidArgumentError("--spacing", f"must be a positive number of metres, got {args.spacing}")
    if args.order is not None and args.order < 0:
        raise InvalidArgumentError("--order", f"must be a non-negative integer, got {args.order}")
    if args.bounces is not None and args.bounces < 0:
        raise InvalidArgumentError("--bounces", f"must be a non-negative integer, got {args.bounces}")
    if args.volume is not None:
        given = [f"--{k.replace('_', '-')}" for k in BAKE_ARGS if getattr(args, k) is not None]
        if given:
            raise InvalidArgumentError(given[0], "sets the bake, which --volume replaces; give one or the other")


def _check_volume_scene(args: argparse.Namespace, volume: ProbeVolume, scene: Scene) -> None:
    """Refuse, naming the file, a ``--volume`` baked for another scene."""
    if volume.scene_fingerprint and volume.scene_fingerprint != scene.fingerprint():
        raise VolumeFormatError(
            args.volume, f"was baked for another scene than {args.scene} (scene fingerprints differ); "
            "validate it in the scene it was baked from")


def _settings(args: argparse.Namespace) -> ValidateSettings:
    """The :class:`ValidateSettings` of the flags (``--quick``: its small sizes)."""
    overrides = {"seed": args.seed, "fit": bool(args.fit)}
    for key in ("points", "spp", "spacing", "rays", "order", "bounces", "layout"):
        if getattr(args, key) is not None:
            overrides[key] = getattr(args, key)
    placement = {k: getattr(args, k) for k in PLACEMENT_ARGS if getattr(args, k) is not None}
    if args.seams:
        placement["seamless"] = False
    if placement:
        if args.layout not in (None, "adaptive") or args.spacing is not None:
            name = next(iter(placement)).replace("_", "-").replace("seamless", "seams")
            raise InvalidArgumentError(f"--{name}", "applies to the adaptive layout")
        overrides["placement"] = PlacementOptions(**placement)
    return ValidateSettings.quick(**overrides) if args.quick else ValidateSettings(**overrides)


def _print_fit(f: dict) -> None:
    """Unfitted against fitted, by kind of point (``--fit``)."""
    print(f"fitted volume (the same points; the fit's own {f['samples']['total']} samples, {f['fit_seconds']:.1f} s):")
    if f.get("declined"):
        print(f"  the fit was declined, the volume is the bake: {f['declined_reason']}")
    for kind in ("all", "surface", "free"):
        u, g = f["unfitted"][kind], f["fitted"][kind]
        print(f"  {kind:7s} median {u.median:.1%} -> {g.median:.1%}, p95 {u.p95:.1%} -> {g.p95:.1%}, "
              f"mean {u.mean:.1%} -> {g.mean:.1%} ({u.count} points)")


def _print_smoke(result: ValidationResult, scene: str) -> None:
    """A ``--quick`` run's verdict: it shows that every stage runs; the figures to expect come from a full run."""
    pts = result.points
    print(f"smoke run (--quick: {pts['total']} points, {pts['spp']} paths each, small bakes): every stage ran; its "
          "figures carry the noise shown above and are not checked against the targets")
    full = full_run_figures(result.scene)
    if full is not None:
        print(f"a full run of the defaults measured on {result.scene}: median {full['median']:.1%}, p95 "
              f"{full['p95']:.1%} ({full['layout']}; docs/accuracy.md)")
    print(f"for figures to quote: shprobe validate {scene} --report DIR (full sizes, minutes on a CPU)")


def _print_baseline(result: ValidationResult) -> None:
    """The adaptive volume against the uniform default grid at the same points."""
    b = result.baseline
    r = b["median_ratio"]
    ratio = "" if r is None else (f": {r:.2f}x lower" if r >= 1.0 else f": {1.0 / r:.2f}x higher")
    print(f"against the uniform default grid ({b['probe_count']} probes): median {b['uniform']['all'].median:.1%}, "
          f"this volume ({result.volume['probe_count']} probes, {b['probe_ratio']:.2f}x) "
          f"{b['volume']['all'].median:.1%}{ratio}")
    if "leak" in b["uniform"]:
        print(f"  leak into the dark rooms: uniform {b['uniform']['leak']:.2%}, this volume {b['volume']['leak']:.2%}")


def _print_summary(result: ValidationResult, args: argparse.Namespace) -> None:
    lum = result.irradiance.luminance
    print(f"{result.scene}: {result.points['total']} points, irradiance relative error median {lum.median:.1%}, "
          f"p95 {lum.p95:.1%}, mean {lum.mean:.1%}, bias {lum.bias:+.1%} "
          f"(reference noise alone {lum.noise_mean_abs:.1%})")
    if result.leak is not None:
        print(f"leak into the dark room: {result.leak['leak']:.2%} of the lit room's irradiance")
    if result.baseline is not None:
        _print_baseline(result)
    if result.fit is not None:
        _print_fit(result.fit)
    if args.quick:
        _print_smoke(result, args.scene)
    else:
        for c in result.checks:
            status = "pass" if c.passed else f"MISS by {100.0 * (c.value - c.limit):.1f} points"
            print(f"  {c.name}: {c.value:.1%} (limit {c.limit:.0%}) {status}")
    if args.report:
        print(f"report: {args.report}/report.md")


def run(args: argparse.Namespace) -> int:
    _check_args(args)
    device = resolve_device(args.device)
    # a missing or foreign volume file fails here, naming it
    volume = None if args.volume is None else ProbeVolume.load(args.volume)
    scene = resolve(args.scene)
    if volume is not None:
        _check_volume_scene(args, volume, scene)
    settings = _settings(args)

    t0 = time.perf_counter()

    def progress(stage: str) -> None:
        if not args.no_progress:
            print(f"[{time.perf_counter() - t0:6.1f} s] {stage}", file=sys.stderr, flush=True)

    result = validate(scene, volume=volume, settings=settings, device=device, progress=progress)
    if args.report:
        progress("report")
        command = "shprobe " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv[1:2] == ["validate"] else None
        write_report(result, args.report, command=command)
    _print_summary(result, args)
    for f in result.failures:
        print(f"shprobe validate: error: the {f['study']} study failed: {f['error']}", file=sys.stderr)
    if result.failures:
        return 1
    if args.strict and any(not c.passed for c in result.checks):
        print("shprobe validate: accuracy checks missed (--strict)", file=sys.stderr)
        return 1
    return 0
