"""Command-line options that run a command on a Dask cluster (:mod:`shprobe.distributed`), shared by
``shprobe bake`` and ``shprobe reference``."""

from __future__ import annotations

import argparse
import contextlib
from typing import Iterator

from ..distributed import connect
from ..errors import InvalidArgumentError


def add_cluster_options(parser: argparse.ArgumentParser, *, devices: bool = False) -> None:
    """``--workers N`` / ``--scheduler ADDRESS`` (and, with ``devices``, ``--devices``): run on a Dask cluster
    (:mod:`shprobe.distributed`); :func:`cluster_client` opens it."""
    group = parser.add_argument_group("cluster", 'run on a Dask cluster (needs the extra: pip install "shprobe[dask]")')
    where = group.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, default=None, metavar="N",
                       help="a local cluster of N worker processes, the machine's cores divided among them")
    where.add_argument("--scheduler", default=None, metavar="ADDRESS",
                       help="the running cluster whose scheduler is at ADDRESS (tcp://host:8786)")
    if devices:
        group.add_argument("--devices", nargs="+", default=None, metavar="DEVICE",
                           help="one Warp device per worker, e.g. cuda:0 cuda:1 (without --workers or --scheduler: "
                           "a local cluster of one worker per device)")


@contextlib.contextmanager
def cluster_client(args: argparse.Namespace) -> Iterator:
    """The ``dask.distributed.Client`` that :func:`add_cluster_options`' arguments ask for, closed on exit
    (a local cluster shut down); None when they ask for none."""
    workers, devices = args.workers, getattr(args, "devices", None)
    if workers is not None and workers < 1:
        raise InvalidArgumentError("--workers", f"must be at least 1, got {workers}")
    if workers is None and args.scheduler is None and devices:
        workers = len(devices)
    if workers is None and args.scheduler is None:
        yield None
        return
    with connect(workers=workers, scheduler=args.scheduler, threads=getattr(args, "threads", None)) as client:
        yield client
