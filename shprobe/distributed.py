"""Bakes and reference estimates on a Dask cluster (``dask.distributed``, the extra ``shprobe[dask]``).

:func:`shprobe.bake.bake` and the estimators of :mod:`shprobe.reference` take ``client=``, a
``distributed.Client``; :func:`connect` makes one for the command line (``--workers N``: a
local cluster of ``N`` worker processes; ``--scheduler ADDRESS``: a running cluster).

How work is spread
------------------
A bake's bricks, or a reference estimate's batches of sample chunks, become one task each
(:func:`run_tasks`). The scene and what every task shares (the grid and settings, or the query
points and options) are scattered to every worker: the scene once per client (kept for later
calls), the rest once per call. A worker builds what it traces with, a Warp BVH or an Embree
scene, once per scene and keeps it for later tasks and calls in a small cache keyed by the
scene's fingerprint (:class:`WorkerContext.cached`). Each task runs
the same per-brick or per-chunk code as a single-process call and keys its random numbers by
probe or sample index, and the client assembles results by index (a reference's chunks in
their fixed order), so the result does not depend on the number of workers, on which worker
ran what, or on a worker that died mid-task: the scheduler reruns its tasks elsewhere (a
local cluster's nanny restarts the process).

Devices
-------
``devices`` (``["cuda:0", "cuda:1"]``) gives each worker one device: the workers, in name
order, take the devices in turn, so a local cluster of one worker per device uses each once
(:func:`assign_devices`). CPU and CUDA devices are not mixed in one call: their BVHs differ.

Threads
-------
A task's CPU threads are ``threads`` when given, else ``$SHPROBE_THREADS`` on its worker,
else every core there; :func:`local_cluster` sets ``$SHPROBE_THREADS`` to the machine's cores
divided among its workers.
"""

from __future__ import annotations

import contextlib
import importlib
import logging
import os
import re
import threading
import time
import uuid
import zlib
from collections import OrderedDict
from dataclasses import dataclass
from types import ModuleType
from typing import Any, Callable, Iterator, Sequence

from ._arrays import DeviceLike
from .errors import InvalidArgumentError, ShprobeError

#: A ``dask.distributed.Client`` (the optional extra, so not imported for the annotation).
Client = Any

#: ``dask.distributed``, imported on first use: the optional extra, whose import costs about a
#: third of a second, so ``import shprobe`` does without it until a cluster is asked for.
_dd = None

__all__ = ["DistributedUnavailableError", "ClusterError", "WorkerContext", "connect", "local_cluster",
           "check_client", "device_names", "assign_devices", "task_target", "run_tasks", "workers_text"]

INSTALL_HINT = 'install the extra: pip install "shprobe[dask]"'
#: Tasks per worker thread (per CUDA worker: :data:`TASKS_PER_GPU_WORKER`) a job is cut into,
#: so that tasks of uneven cost still end together (the last one is a small share of the whole).
TASKS_PER_WORKER_THREAD = 8
TASKS_PER_GPU_WORKER = 4
#: Seconds to wait for a scheduler to answer, and for a cluster without workers to get one.
CONNECT_TIMEOUT_S = 20.0
WORKER_WAIT_S = 60.0
#: Scenes whose built BVHs a worker keeps (least recently used first out).
CACHED_SCENES = 2
_DEVICE_NAME = re.compile(r"cpu|cuda(:\d+)?")


class DistributedUnavailableError(ShprobeError):
    """A cluster was asked for, but ``dask.distributed`` is not installed."""


class ClusterError(ShprobeError):
    """The cluster cannot run the work: no scheduler at the address, no workers, a task that
    kept killing its workers, or bad input found on a worker."""


def require() -> ModuleType:
    """The ``distributed`` package, or :class:`DistributedUnavailableError` saying how to install it."""
    global _dd
    if _dd is None:
        try:
            importlib.import_module("dask")
            _dd = importlib.import_module("distributed")
        except ImportError:
            raise DistributedUnavailableError(
                f"running on a Dask cluster needs dask.distributed: {INSTALL_HINT}") from None
    return _dd


def check_client(client: Client) -> Client:
    """``client`` when it is a ``distributed.Client``; else :class:`InvalidArgumentError`."""
    dd = require()
    if not isinstance(client, dd.Client):
        raise InvalidArgumentError("client", f"must be a dask.distributed Client, got {type(client).__name__}")
    return client


# --------------------------------------------------------------------------------------
# clusters


#: Dask's nanny starts workers with ``MALLOC_TRIM_THRESHOLD_=65536``, so that glibc hands freed
#: memory back at once; every large numpy temporary is then a fresh mapping, and the reference's
#: chunks took about 1.7x the CPU time in a worker that they took in the client (Cornell box, one thread each).
#: :func:`local_cluster`'s workers keep glibc's default.
_NANNY_TRIM = "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_"
#: What :func:`local_cluster`'s workers start with: glibc's own trim threshold (None: not set at all),
#: no statistical profiler (it samples every task thread's stack every 10 ms), and the event loop's
#: latency tick and the memory and system monitors at a second or more instead of 20, 100 and 500 ms:
#: on a machine with one core per worker, whatever a worker does beside its task is taken from a task.
_LOCAL_CONFIG = {_NANNY_TRIM: None, "distributed.worker.profile.enabled": False,
                 "distributed.admin.tick.interval": "1s", "distributed.worker.memory.monitor-interval": "1s",
                 "distributed.admin.system-monitor.interval": "2s"}


def local_cluster(workers: int, *, threads: int | None = None, quiet: bool = True) -> Any:
    """A ``distributed.LocalCluster`` of ``workers`` processes, each with a nanny (which restarts
    a worker that dies, in the same environment) and one task thread.

    Each worker's tasks use ``threads`` CPU threads (default: this machine's cores divided among
    the workers, at least 1), through ``$SHPROBE_THREADS``. ``quiet`` keeps Dask's log to errors.
    Workers added later by ``cluster.scale`` start with Dask's own environment (see
    :data:`_NANNY_TRIM`): make a new cluster instead.
    """
    dd = require()
    workers = _positive_int("workers", workers)
    per_worker = _positive_int("threads", threads) if threads is not None else max(1, (os.cpu_count() or 1) // workers)
    with importlib.import_module("dask.config").set(_LOCAL_CONFIG):
        return dd.LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                               silence_logs=logging.ERROR if quiet else logging.WARNING,
                               env={"SHPROBE_THREADS": str(per_worker)})


@contextlib.contextmanager
def connect(*, workers: int | None = None, scheduler: str | None = None,
            threads: int | None = None) -> Iterator[Client]:
    """A ``distributed.Client``, closed on exit: of the scheduler at ``scheduler`` (``tcp://host:8786``),
    or of a new :func:`local_cluster` of ``workers`` processes (shut down on exit)."""
    dd = require()
    if (workers is None) == (scheduler is None):
        raise InvalidArgumentError("workers", "give either a worker count or a scheduler address")
    cluster = None
    if scheduler is not None:
        try:
            client = dd.Client(scheduler, timeout=CONNECT_TIMEOUT_S)
        except (OSError, TimeoutError, ValueError) as exc:
            raise ClusterError(f"cannot reach a Dask scheduler at {scheduler} ({exc})") from None
    else:
        try:
            cluster = local_cluster(workers, threads=threads)
        except (OSError, RuntimeError, TimeoutError) as exc:
            raise ClusterError(f"cannot start a local Dask cluster of {workers} workers ({exc})") from None
        client = dd.Client(cluster)
    try:
        yield client
    finally:
        if cluster is not None:
            _quiet_workers(client)
        client.close()
        if cluster is not None:
            cluster.close()


def _quiet_workers(client: Client) -> None:
    """Before a local cluster of ours shuts down: its workers log nothing more. A worker's heartbeat
    that meets the closing scheduler logs a traceback (dask/distributed#7105), and nothing a worker
    says now is news to the caller."""
    with contextlib.suppress(Exception):
        client.run(_silence_dask_log)


def _silence_dask_log() -> None:
    logging.getLogger("distributed").setLevel(logging.CRITICAL + 1)


def _positive_int(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise InvalidArgumentError(name, f"must be a positive integer, got {value!r}")
    return int(value)


def _workers(client: Client) -> dict[str, tuple[str, int]]:
    """``{address: (name, task threads)}`` of the cluster's workers (one question to the scheduler),
    waiting a while for one to join."""
    workers = client.scheduler_info(n_workers=-1).get("workers", {})
    if not workers:
        try:
            client.wait_for_workers(1, timeout=WORKER_WAIT_S)
        except (TimeoutError, OSError):
            raise ClusterError(f"no worker joined the Dask cluster within {WORKER_WAIT_S:.0f} s") from None
        workers = client.scheduler_info(n_workers=-1).get("workers", {})
    return {a: (str(w.get("name", a)), int(w.get("nthreads", 1))) for a, w in workers.items()}


def task_target(client: Client, *, cuda: bool = False) -> int:
    """How many tasks to cut a job into on ``client``'s cluster: :data:`TASKS_PER_WORKER_THREAD` per
    worker thread (CPU), :data:`TASKS_PER_GPU_WORKER` per worker (``cuda``)."""
    workers = _workers(check_client(client))
    if cuda:
        return TASKS_PER_GPU_WORKER * len(workers)
    return TASKS_PER_WORKER_THREAD * sum(n for _, n in workers.values())


# --------------------------------------------------------------------------------------
# devices


def device_names(device: DeviceLike, devices: Sequence[DeviceLike] | None) -> list[str]:
    """The Warp device names of a cluster call: ``devices`` (one per worker, see :func:`assign_devices`)
    or, when None, ``device`` for every worker. Checked by form only (the devices are the workers')."""
    given = devices is not None
    if given and (isinstance(devices, str) or not hasattr(devices, "__len__") or len(devices) == 0):
        raise InvalidArgumentError("devices", f"must be a non-empty list of device names such as ['cuda:0', "
                                   f"'cuda:1'], got {devices!r}")
    names = [str(getattr(d, "alias", d)) for d in (devices if given else [device])]
    for name in names:
        if not _DEVICE_NAME.fullmatch(name):
            raise InvalidArgumentError("devices" if given else "device",
                                       f"{name!r} is not a Warp device name (cpu, cuda or cuda:N)")
    if len({name.startswith("cuda") for name in names}) > 1:
        raise InvalidArgumentError("devices", "mixes CPU and CUDA devices, whose BVHs differ (bricks baked on "
                                   "one would not match the other's): give one kind")
    return names


def _name_order(name: str) -> tuple:
    return (0, int(name), "") if name.isdigit() else (1, 0, name)


def assign_devices(worker_names: Sequence[str], devices: Sequence[str]) -> dict[str, str]:
    """Worker name -> device: the workers in name order (numeric names by value) take ``devices`` in
    turn, so ``len(devices)`` workers use each device once."""
    ordered = sorted({str(n) for n in worker_names}, key=_name_order)
    return {name: devices[k % len(devices)] for k, name in enumerate(ordered)}


# --------------------------------------------------------------------------------------
# the worker side


class _SceneCache:
    """Per worker process: what tasks built for a scene (its BVH), by the scene's fingerprint."""

    def __init__(self, capacity: int):
        self.capacity = capacity
        self.scenes: OrderedDict[str, dict] = OrderedDict()
        self.lock = threading.Lock()

    def get(self, fingerprint: str, key: tuple, build: Callable[[], Any]) -> Any:
        with self.lock:  # builds run one at a time: a second task waits for the first's BVH
            entries = self.scenes.setdefault(fingerprint, {})
            self.scenes.move_to_end(fingerprint)
            while len(self.scenes) > self.capacity:
                self.scenes.popitem(last=False)
            if key not in entries:
                entries[key] = build()
            return entries[key]


_CACHE = _SceneCache(CACHED_SCENES)


@dataclass(frozen=True)
class WorkerContext:
    """Where a task runs: its worker's name and address, the Warp device it was given, and the cache
    of what was built for the scene there."""

    name: str
    address: str
    device: str
    fingerprint: str

    def cached(self, key: tuple, build: Callable[[], Any]) -> Any:
        """``build()`` once per worker process for this scene and ``key`` (e.g. a BVH on one device)."""
        return _CACHE.get(self.fingerprint, key, build)


@dataclass(frozen=True)
class _Job:
    """What every task of one call shares, scattered to each worker once with the scene."""

    work: Callable
    """``work(scene, context, payload, *args)``: a module-level function (pickled by name)."""
    payload: Any
    fingerprint: str
    devices: tuple[str, ...]
    assigned: dict
    """Worker name -> device, for the workers present when the call started."""

    def device_for(self, name: str) -> str:
        if name in self.assigned:
            return self.assigned[name]
        # a worker that joined later: a fixed choice from its name
        return self.devices[zlib.crc32(name.encode()) % len(self.devices)]


def _run_task(scene, job: _Job, *args) -> tuple[Any, dict]:
    """One task on a worker: ``job.work``'s value, and where and how long it ran."""
    worker = require().get_worker()
    name = str(worker.name)
    context = WorkerContext(name, worker.address, job.device_for(name), job.fingerprint)
    t0 = time.perf_counter()
    try:
        value = job.work(scene, context, job.payload, *args)
    except ShprobeError as exc:  # its own type may not survive pickling: one plain line for the client
        raise ClusterError(f"worker {name}: {exc}") from None
    return value, {"worker": name, "address": worker.address, "device": context.device,
                   "seconds": time.perf_counter() - t0}


# --------------------------------------------------------------------------------------
# the client side


#: Per client: the scenes scattered to its workers, by fingerprint (most recently used last). Not a
#: weak mapping: each future holds its client, so a weak key would never die; closed clients are
#: dropped instead.
_SCATTERED: dict[Any, OrderedDict[str, Any]] = {}


def _scattered_scene(client: Client, scene: Any, fingerprint: str) -> Any:
    """The future of ``scene`` on every worker of ``client``'s cluster, scattered once per scene and kept
    for later calls (the last :data:`CACHED_SCENES`), so a call sends only what it does not share with
    the last ones. A future the cluster lost (every worker holding it died) is scattered again."""
    for closed in [c for c in _SCATTERED if c.status in ("closing", "closed")]:
        del _SCATTERED[closed]
    scenes = _SCATTERED.setdefault(client, OrderedDict())
    future = scenes.get(fingerprint)
    if future is None or future.status != "finished":
        future = client.scatter(scene, broadcast=True, hash=False)
        scenes[fingerprint] = future
    scenes.move_to_end(fingerprint)
    while len(scenes) > CACHED_SCENES:
        scenes.popitem(last=False)  # dropping the future lets the cluster forget the scene
    return future


def run_tasks(client: Client, scene: Any, fingerprint: str, work: Callable, payload: Any, task_args: Sequence[tuple],
              on_result: Callable[[int, Any], None], *, devices: Sequence[str]) -> list[dict]:
    """Run ``work(scene, context, payload, *task_args[i])`` for every ``i`` on ``client``'s cluster.

    ``on_result(i, value)`` is called on the client as each task finishes (in completion order,
    so callers place results by ``i``); an exception raised there, or by a task, cancels the
    tasks left and propagates. ``devices`` are given out by :func:`assign_devices`. Returns one
    row per worker that finished tasks, in name order: ``{"worker", "address", "device",
    "tasks", "seconds"}`` (``seconds``: time spent in its tasks).
    """
    dd = require()
    check_client(client)
    workers = _workers(client)
    job = _Job(work, payload, fingerprint, tuple(devices), assign_devices([n for n, _ in workers.values()], devices))
    scene_future = _scattered_scene(client, scene, fingerprint)
    job_future = client.scatter(job, broadcast=True, hash=False)
    label = re.sub(r"\W+", "", getattr(work, "__name__", "")) or "task"
    token = uuid.uuid4().hex[:12]
    futures = [client.submit(_run_task, scene_future, job_future, *args, key=f"shprobe-{label}-{token}-{i}")
               for i, args in enumerate(task_args)]
    index = {f.key: i for i, f in enumerate(futures)}
    rows: dict[str, dict] = {}
    try:
        for future, (value, info) in dd.as_completed(futures, with_results=True):
            row = rows.setdefault(info["address"], {"worker": info["worker"], "address": info["address"],
                                                    "device": info["device"], "tasks": 0, "seconds": 0.0})
            row["tasks"] += 1
            row["seconds"] += info["seconds"]
            on_result(index[future.key], value)
    except dd.KilledWorker as exc:
        client.cancel(futures)
        raise ClusterError(f"a task kept killing the workers that ran it ({exc}); see the workers' logs") from None
    except BaseException:
        client.cancel(futures)
        raise
    return sorted(rows.values(), key=lambda r: (_name_order(r["worker"]), r["address"]))


def workers_text(rows: Sequence[dict], unit: str) -> str:
    """One line naming each worker, its device and its share: ``0 (tcp://...:4242, cpu): 6 bricks``."""
    parts = [f"{r['worker']} ({r['address']}, {r['device']}): {r['tasks']} {unit}{'' if r['tasks'] == 1 else 's'}"
             for r in rows]
    return f"{len(rows)} worker{'' if len(rows) == 1 else 's'}: " + "; ".join(parts)
