"""``shprobe fit``: least-squares fit of a baked probe volume to light traced at sample points.

Reads ``V.npz`` (baked for ``SCENE``), traces sample points of the scene with the bake's
kernels, solves for the coefficients whose blend matches them (:mod:`shprobe.fit`) and writes
the fitted volume, same format, to ``-o F.npz`` (atomically).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import warnings
from typing import Any

from tqdm import tqdm

from .._arrays import cpu_thread_count, resolve_device
from ..fit import FitOptions, FitProgress, fit
from ..scene import Scene
from ..scenes import resolve
from ..volume import ProbeVolume

#: Command-line flags and the :class:`~shprobe.fit.FitOptions` fields they set: ``(flag, type, metavar, help)``.
OPTION_FLAGS = {
    "samples_per_probe": ("--samples-per-probe", int, "N", "sample points per valid probe (default: as many as trace "
                          "--ray-fraction of the bake's rays)"),
    "ray_fraction": ("--ray-fraction", float, "F", "sample rays as a fraction of the bake's, without "
                     "--samples-per-probe"),
    "rays_per_sample": ("--rays-per-sample", int, "N", "rays traced from each sample point"),
    "free_fraction": ("--free-fraction", float, "F", "share of the samples in free space"),
    "prior_weight": ("--prior-weight", float, "W", "pull toward the baked coefficients, in units of a typical "
                     "probe's data"),
    "smooth_weight": ("--smooth-weight", float, "W", "pull toward equal relative corrections of neighbours, "
                      "same units"),
    "holdout_fraction": ("--holdout-fraction", float, "F", "share of the samples held out to choose the pull "
                         "toward the bake and to decline a fit that makes them worse (0: none)"),
    "max_iterations": ("--max-iterations", int, "N", "most conjugate-gradient iterations per solve"),
    "tolerance": ("--tolerance", float, "T", "relative residual at which a solve stops"),
}


def _default(name: str):
    return {f.name: f.default for f in dataclasses.fields(FitOptions)}[name]


def add_fit_options(p: argparse.ArgumentParser, *, seed: bool = True) -> None:
    """The :class:`~shprobe.fit.FitOptions` flags (``--seed`` unless the command has its own)."""
    for name, (flag, kind, metavar, text) in OPTION_FLAGS.items():
        default = _default(name)
        p.add_argument(flag, type=kind, default=None, metavar=metavar,
                       help=text if default is None else f"{text} (default {default:g})")
    if seed:
        p.add_argument("--seed", type=int, default=0, metavar="K",
                       help="seed of the sample points and rays (default 0)")


def fit_options(args: argparse.Namespace, seed: int) -> FitOptions:
    """The :class:`~shprobe.fit.FitOptions` of parsed ``args`` (unset flags keep the defaults)."""
    given = {name: getattr(args, name) for name in OPTION_FLAGS if getattr(args, name, None) is not None}
    return FitOptions(seed=seed, **given)


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "fit",
        help="least-squares fit of a baked volume to light traced at sample points (writes F.npz)",
        description="Fit the coefficients of a baked probe volume so that its blended irradiance matches light "
        "traced at sample points of SCENE (surfaces and free space), and write the fitted volume.",
    )
    p.add_argument("scene", metavar="SCENE", help="a built-in scene name (see `shprobe scene list`) or a scene file")
    p.add_argument("volume", metavar="V.npz", help="the baked probe volume (from `shprobe bake`)")
    p.add_argument("-o", "--output", required=True, metavar="F.npz", help="the fitted probe volume to write")
    add_fit_options(p)
    p.add_argument("--device", default="cpu", metavar="cpu|cuda", help="Warp device (default cpu)")
    p.add_argument("--threads", type=int, default=None, metavar="T", help="CPU threads (default: every core)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


class FitBar:
    """A tqdm bar over the fit's samples (opened with the first report, so refused input stays one line)."""

    def __init__(self, desc: str, enabled: bool = True):
        self.desc = desc
        self.enabled = enabled
        self.bar = None

    def __call__(self, p: FitProgress) -> None:
        if not self.enabled:
            return
        if self.bar is None:
            self.bar = tqdm(total=1, desc=self.desc, unit="sample", dynamic_ncols=True,
                            bar_format="{l_bar}{bar}| {n:.0f}/{total:.0f} samples [{elapsed}<{remaining}{postfix}]")
        if p.stage == "load":
            self.bar.set_postfix_str("loading Warp kernels (compiling on the first run only)", refresh=True)
        elif p.stage == "trace":
            self.bar.total = max(1.0, p.total)
            self.bar.n = min(p.done, p.total)
            self.bar.set_postfix_str("tracing", refresh=False)
            self.bar.refresh()
        elif p.stage.startswith("solve"):
            self.bar.n = self.bar.total
            self.bar.set_postfix_str(f"{p.stage}: iteration {p.done:.0f}", refresh=False)
            self.bar.refresh()
        else:
            self.bar.set_postfix_str(p.stage, refresh=True)

    def close(self, failed: bool = False) -> None:
        if self.bar is not None:
            if failed:
                self.bar.leave = False  # the error line replaces it
            self.bar.close()


def summary(volume: ProbeVolume) -> str:
    """One line on a fitted volume's ``metadata["fit"]``."""
    f = volume.metadata["fit"]
    s = f["samples"]
    before, after = f["sample_error"]["before"]["all"], f["sample_error"]["after"]["all"]
    load = f["kernel_load_seconds"]
    compiled = f", {load:.1f} s of it compiling Warp kernels (first run only)" if load >= 0.5 else ""
    h = f.get("holdout")
    if f.get("declined"):
        what = "fit declined (no prior weight tried was shown no worse on held-out samples; baked coefficients kept)"
    else:
        chosen = f" at prior weight {f['prior_weight']:g} (held-out choice)" if h else ""
        what = f"{f['unknown_probes']} probes fitted{chosen}"
    return (f"{what}, {s['total']} samples ({s['surface']} surface, {s['free']} free, "
            f"{s['rays_traced']} rays), relative error at the samples median {before['median']:.1%} -> "
            f"{after['median']:.1%}, rms {before['rms']:.1%} -> {after['rms']:.1%}, {f['iterations']} CG iterations; "
            f"{f['fit_seconds']:.1f} s{compiled}")


def fit_with_bar(scene: Scene, volume: ProbeVolume, options: FitOptions, *, device: Any, threads: int | None,
                 label: str, progress: bool) -> ProbeVolume:
    """:func:`shprobe.fit.fit` under a :class:`FitBar`, its warnings (a declined fit) printed as one line each."""
    bar = FitBar(f"fit {label}", enabled=progress)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            fitted = fit(scene, volume, options=options, device=device, threads=threads, progress=bar)
    except BaseException:
        bar.close(failed=True)
        raise
    bar.close()
    for w in caught:
        print(f"warning: {w.message}", file=sys.stderr)
    return fitted


def run(args: argparse.Namespace) -> int:
    device = resolve_device(args.device)  # a missing device fails before anything starts
    options = fit_options(args, args.seed)  # bad values fail before the progress bar
    cpu_thread_count(args.threads)
    volume = ProbeVolume.load(args.volume)  # a missing or foreign file fails here, naming it
    scene = resolve(args.scene)  # its loader's warnings print as one line each (shprobe.cli)
    fitted = fit_with_bar(scene, volume, options, device=device, threads=args.threads,
                          label=scene.name or args.scene, progress=not args.no_progress)
    path = fitted.save(args.output)
    print(f"wrote {path}: {summary(fitted)}")
    return 0
