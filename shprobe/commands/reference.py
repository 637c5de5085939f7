"""``shprobe reference``: ground-truth irradiance at points from the Embree path tracer.

Reads ``[N, 3]`` points and normals from ``.npy`` files and writes an ``.npz`` with
``mean [N, 3]`` and ``stderr [N, 3]`` (W/m^2), plus ``spp`` and ``seed``, atomically.
``--workers N`` (a local cluster) or ``--scheduler ADDRESS`` traces on a Dask cluster, with the
same result (:mod:`shprobe.distributed`, options from :mod:`shprobe.commands._cluster`).
"""

from __future__ import annotations

import argparse

import numpy as np

from .. import reference
from .._io import atomic_path
from ..errors import ShprobeFileError
from ..reference import DEFAULT_MAX_DEPTH, PathOptions, Strategy
from ..scenes import resolve
from ._cluster import add_cluster_options, cluster_client
from ._progress import percent_text, rgb_text

__all__ = ["add_transport_options", "transport_kwargs", "add_cluster_options", "cluster_client", "load_npy",
           "register"]


def add_transport_options(parser: argparse.ArgumentParser, *, spp_required: bool = True) -> None:
    """Options every reference estimate takes (shared with ``shprobe render --reference``)."""
    parser.add_argument("--spp", type=int, required=spp_required, default=None,
                        help="independent samples (paths) per point or pixel")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--max-depth", type=int, default=DEFAULT_MAX_DEPTH,
                        help=f"most rays per path, 1 = direct light only (default {DEFAULT_MAX_DEPTH})")
    parser.add_argument("--strategy", choices=[s.value for s in Strategy], default="mis",
                        help="direct-light sampling: mis (default), light or bsdf")
    parser.add_argument("--threads", type=int, default=None, help="worker threads (default: every core)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def transport_kwargs(args: argparse.Namespace) -> dict:
    """The keywords of a reference estimate from :func:`add_transport_options`' arguments."""
    return dict(spp=args.spp, seed=args.seed, paths=PathOptions(max_depth=args.max_depth, strategy=args.strategy),
                threads=args.threads, progress=False if args.no_progress else None)


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "reference", help="ground-truth irradiance at points (Embree path tracer)",
        description="Irradiance at points facing normals, with standard errors, from the Embree "
        "reference path tracer; writes an .npz with mean and stderr [N, 3].",
    )
    parser.add_argument("scene", metavar="SCENE", help="a built-in scene name (see `shprobe scene list`) or a path")
    parser.add_argument("--points", required=True, metavar="P.npy", help="[N, 3] query points, metres")
    parser.add_argument("--normals", required=True, metavar="N.npy", help="[N, 3] normals (need not be unit)")
    parser.add_argument("-o", "--output", required=True, metavar="E.npz", help="output .npz (mean, stderr, spp, seed)")
    add_transport_options(parser)
    add_cluster_options(parser)
    parser.set_defaults(func=_run)


def load_npy(path: str) -> np.ndarray:
    """The array in the ``.npy`` file ``path``, or one :class:`~shprobe.errors.ShprobeFileError`."""
    try:
        return np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise ShprobeFileError(path, "no such file") from None
    except (OSError, ValueError) as exc:
        raise ShprobeFileError(path, f"not a readable .npy array ({exc})") from None


def _run(args: argparse.Namespace) -> int:
    scene = resolve(args.scene)
    points = load_npy(args.points)
    normals = load_npy(args.normals)
    with cluster_client(args) as client:
        est = reference.irradiance(scene, points, normals, client=client, **transport_kwargs(args))
    with atomic_path(args.output, suffix=".npz") as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, mean=est.mean, stderr=est.stderr, spp=est.spp, seed=args.seed)
    print(f"wrote {args.output}: irradiance at {est.mean.shape[0]} points, {est.spp} spp, "
          f"mean {rgb_text(est.mean.mean(axis=0))} W/m^2, {_noise_text(est)}")
    return 0


def _noise_text(est: reference.Estimate) -> str:
    """The largest relative standard error over the points and channels that receive light."""
    if est.spp < 2:
        return "no standard error from 1 sample per point"
    lit = est.mean > 0.0
    if not lit.any():
        return "no point receives light"
    rel = float(np.max(est.stderr[lit] / est.mean[lit]))
    return f"largest relative standard error {percent_text(rel)}"
