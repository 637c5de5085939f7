"""Bakes and reference estimates on a local Dask cluster (shprobe.distributed): the same bits as in
one process, also when a worker is killed mid-bake; checkpoints that resume across clusters;
devices given out per worker; the command line; one clear error where dask is missing."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

dd = pytest.importorskip("distributed")

from shprobe import (AdaptiveGrid, BakeRuntime, BakeSettings, Camera, PlacementOptions, ProbeGrid,  # noqa: E402
                     ProbeVolume, bake, cli, reference, scenes)
from shprobe import distributed as sd  # noqa: E402
from shprobe.bake import BakeInterrupted  # noqa: E402
from shprobe.errors import InvalidArgumentError  # noqa: E402

ARRAYS = ("coefficients", "standard_error", "sample_count", "state", "offsets", "backface_fraction", "visibility",
          "visibility_map")
#: Relocation, dilation and the early stop are all part of what must agree.
BAKE = BakeSettings(rays_per_probe=256, rays_per_pass=32, bounces=3, order=2, seed=7, target_error=0.02)
#: Most seconds a cluster call of the worker-kill test may take before the test fails instead of hanging.
CALL_LIMIT_S = 120


def assert_identical(a: ProbeVolume, b: ProbeVolume) -> None:
    for name in ARRAYS:
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and x.shape == y.shape, name
        assert np.array_equal(x, y), f"{name} differs"


@pytest.fixture(scope="module")
def client():
    """Two worker processes (each with a nanny, one task thread and one CPU thread), for the whole module."""
    cluster = sd.local_cluster(2, threads=1)
    c = dd.Client(cluster)
    yield c
    c.close()
    cluster.close()


@pytest.fixture(scope="module")
def cornell():
    return scenes.load("cornell_box")


@pytest.fixture(scope="module")
def grid(cornell):
    return ProbeGrid.fit(cornell, resolution=(4, 4, 4))


@pytest.fixture(scope="module")
def local_volume(cornell, grid):
    return bake(cornell, grid, BAKE, runtime=BakeRuntime(threads=1))


# -- the bake --------------------------------------------------------------------------------


def test_bake_on_two_workers_is_bitwise_identical(client, cornell, grid, local_volume):
    assert (local_volume.state != 0).any() and len(np.unique(local_volume.sample_count)) > 1
    default = bake(cornell, grid, BAKE, runtime=BakeRuntime(client=client))  # cluster-sized bricks: 16 of 4 probes
    small = bake(cornell, grid, BAKE, runtime=BakeRuntime(client=client, brick_size=5, threads=2))
    assert_identical(local_volume, default)
    assert_identical(local_volume, small)
    workers = set(client.nthreads())
    for volume, bricks in ((default, 16), (small, 13)):
        rows = volume.metadata["workers"]
        assert {r["address"] for r in rows} <= workers
        assert sum(r["tasks"] for r in rows) == bricks
        assert all(r["device"] == "cpu" and r["seconds"] > 0 for r in rows)
    assert default.metadata["rays_traced"] == local_volume.metadata["rays_traced"]
    assert default.metadata["segments_traced"] == local_volume.metadata["segments_traced"]


def test_adaptive_bake_on_the_cluster_is_bitwise_identical(client, cornell):
    grid = AdaptiveGrid.fit(cornell, PlacementOptions(max_spacing=0.3, probe_budget=150))
    opts = BakeSettings(rays_per_probe=128, rays_per_pass=32, bounces=2, order=1, seed=3)
    assert_identical(bake(cornell, grid, opts), bake(cornell, grid, opts, runtime=BakeRuntime(client=client)))


def test_checkpoints_resume_across_clusters(client, cornell, grid, local_volume, tmp_path):
    """Bricks written by a cluster bake resume in one process, and the other way round."""
    ck = tmp_path / "ck"
    with pytest.raises(BakeInterrupted):
        bake(cornell, grid, BAKE, runtime=BakeRuntime(client=client, checkpoint=ck, brick_size=6, stop_after_bricks=3))
    assert len(list(ck.glob("brick_*.npz"))) == 3
    resumed = bake(cornell, grid, BAKE, runtime=BakeRuntime(checkpoint=ck, resume=True, brick_size=7))
    assert resumed.metadata["resumed_probes"] == 18
    assert_identical(local_volume, resumed)

    with pytest.raises(BakeInterrupted):
        bake(cornell, grid, BAKE, runtime=BakeRuntime(checkpoint=ck, brick_size=9, stop_after_bricks=2))
    resumed = bake(cornell, grid, BAKE, runtime=BakeRuntime(client=client, checkpoint=ck, resume=True))
    assert resumed.metadata["resumed_probes"] == 18
    assert sum(r["tasks"] for r in resumed.metadata["workers"]) > 0
    assert_identical(local_volume, resumed)


def test_progress_is_reported_after_every_brick(client, cornell, grid):
    seen = []
    bake(cornell, grid, BAKE, runtime=BakeRuntime(client=client, brick_size=8, progress=seen.append))
    assert [p.bricks_done for p in seen] == list(range(1, 9))
    assert [p.probes_done for p in seen] == [8.0 * k for k in range(1, 9)]
    assert all(p.brick_count == 8 and p.probe_count == 64 for p in seen)
    assert np.all(np.diff([p.segments_traced for p in seen]) > 0)


# -- devices ---------------------------------------------------------------------------------


def test_devices_are_given_out_in_worker_name_order():
    assert sd.assign_devices(["1", "0", "10", "2"], ["cuda:0", "cuda:1"]) == {
        "0": "cuda:0", "1": "cuda:1", "2": "cuda:0", "10": "cuda:1"}
    assert sd.assign_devices(["b", "a"], ["cuda:3"]) == {"a": "cuda:3", "b": "cuda:3"}
    job = sd._Job(len, None, "f", ("cuda:0", "cuda:1"), {"0": "cuda:1"})
    assert job.device_for("0") == "cuda:1"
    assert job.device_for("joined-later") == job.device_for("joined-later") in ("cuda:0", "cuda:1")
    assert sd.device_names("cpu", None) == ["cpu"]
    assert sd.device_names("cpu", ["cuda:0", "cuda"]) == ["cuda:0", "cuda"]
    for bad in (["cpu", "cuda:1"], "cuda:0", [], ["gpu0"]):
        with pytest.raises(InvalidArgumentError, match="devices"):
            sd.device_names("cpu", bad)


def test_each_worker_gets_its_device(client, cornell):
    """The device path with CPU workers standing in for GPUs: each task sees its worker's device."""
    names = {a: n for a, (n, _) in sd._workers(client).items()}
    expected = sd.assign_devices(names.values(), ["cuda:0", "cuda:1"])
    assert sorted(expected.values()) == ["cuda:0", "cuda:1"]  # one worker per device
    seen = {}

    def on_result(i, value):
        seen[i] = value

    rows = sd.run_tasks(client, cornell, "test", lambda scene, worker, payload, i: (worker.name, worker.device),
                        None, [(i,) for i in range(8)], on_result, devices=["cuda:0", "cuda:1"])
    assert sorted(seen) == list(range(8))
    for name, device in seen.values():
        assert device == expected[name]
    assert all(r["device"] == expected[r["worker"]] for r in rows)


def test_bake_with_one_device_per_worker(client, cornell, grid, device):
    """Each worker bakes on the device given to it, with the bits of a bake in this process there."""
    here = bake(cornell, grid, BAKE, runtime=BakeRuntime(device=device))
    there = bake(cornell, grid, BAKE, runtime=BakeRuntime(client=client, devices=[device, device]))
    assert_identical(here, there)
    assert there.metadata["device"] == device
    assert all(r["device"] == device for r in there.metadata["workers"])


# -- the reference ---------------------------------------------------------------------------


def test_reference_estimators_on_the_cluster_are_bitwise_identical(client, cornell):
    rng = np.random.default_rng(5)
    prepared = reference.prepare(cornell)
    x = rng.uniform([0.05, 0.05, 0.05], [0.5, 0.5, 0.5], (24, 3))
    n = rng.normal(size=(24, 3))
    view = rng.normal(size=(24, 3))
    camera = Camera(eye=(0.278, 0.273, -0.8), target=(0.278, 0.273, 0.0), fov_y=39.0, width=12, height=10)
    opts = dict(spp=48, seed=4, paths=reference.PathOptions(chunk_size=300), progress=False)
    calls = {
        "irradiance": lambda s, **k: reference.irradiance(s, x, n, **opts, **k),
        "radiance": lambda s, **k: reference.radiance(s, x, view, **opts, **k),
        "glossy": lambda s, **k: reference.glossy(s, x, n, view, 0.4, [0.9, 0.6, 0.3], **opts, **k),
        "probe_sh": lambda s, **k: reference.probe_sh(s, x, 2, **opts, **k),
        "render": lambda s, **k: reference.render(s, camera, **opts, **k),
    }
    for name, call in calls.items():
        here = call(prepared, threads=2)
        there = call(cornell, client=client)
        assert np.array_equal(here.mean, there.mean), name
        assert np.array_equal(here.stderr, there.stderr), name
        assert here.rays == there.rays > 0 and here.spp == there.spp, name
        assert np.any(here.mean != 0), name


def test_a_scene_is_scattered_once_per_client(client, cornell, monkeypatch):
    """Later calls on the same scene reuse its scattered copy; a scene the cluster lost is sent again."""
    x = np.array([[0.2, 0.1, 0.2], [0.3, 0.3, 0.3]])
    n = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    first = reference.irradiance(cornell, x, n, spp=16, seed=2, progress=False, client=client)
    sent = []
    scatter = client.scatter
    monkeypatch.setattr(client, "scatter", lambda data, **kw: sent.append(type(data).__name__) or scatter(data, **kw))
    again = reference.irradiance(cornell, x, n, spp=16, seed=2, progress=False, client=client)
    assert np.array_equal(first.mean, again.mean)
    assert "Scene" not in sent and len(sent) == 1, sent  # only the call's own job
    sd._SCATTERED[client][cornell.fingerprint()].release()  # as if every worker holding it had died
    sent.clear()
    lost = reference.irradiance(cornell, x, n, spp=16, seed=2, progress=False, client=client)
    assert np.array_equal(first.mean, lost.mean) and sent.count("Scene") == 1, sent


def test_a_closed_clients_scenes_are_let_go(client, cornell):
    x, n = np.array([[0.2, 0.1, 0.2]]), np.array([[0.0, 1.0, 0.0]])
    other = dd.Client(client.scheduler.address)
    reference.irradiance(cornell, x, n, spp=8, progress=False, client=other)
    assert other in sd._SCATTERED
    other.close()
    reference.irradiance(cornell, x, n, spp=8, progress=False, client=client)
    assert other not in sd._SCATTERED and client in sd._SCATTERED


# -- the command line ------------------------------------------------------------------------


def test_cli_bake_on_a_scheduler_names_the_workers(client, tmp_path, capsys):
    args = ["bake", "cornell_box", "--resolution", "3", "3", "3", "--rays", "64", "--no-progress"]
    assert cli.main([*args, "-o", str(tmp_path / "here.npz")]) == 0
    capsys.readouterr()
    assert cli.main([*args, "-o", str(tmp_path / "there.npz"), "--scheduler", client.scheduler.address]) == 0
    out = capsys.readouterr().out
    assert_identical(ProbeVolume.load(tmp_path / "here.npz"), ProbeVolume.load(tmp_path / "there.npz"))
    line = [ln for ln in out.splitlines() if ln.startswith("2 workers: ")]
    assert len(line) == 1 and all(a in line[0] for a in client.nthreads())
    assert not (tmp_path / "there.npz.partial").exists()


def test_cli_reference_on_a_local_cluster(cornell, tmp_path, capsys):
    rng = np.random.default_rng(2)
    points = rng.uniform(0.05, 0.5, (16, 3))
    normals = np.tile([0.0, 1.0, 0.0], (16, 1))
    np.save(tmp_path / "p.npy", points)
    np.save(tmp_path / "n.npy", normals)
    rc = cli.main(["reference", "cornell_box", "--points", str(tmp_path / "p.npy"), "--normals",
                   str(tmp_path / "n.npy"), "-o", str(tmp_path / "e.npz"), "--spp", "64", "--seed", "3",
                   "--workers", "1", "--no-progress"])
    assert rc == 0 and "wrote" in capsys.readouterr().out
    got = np.load(tmp_path / "e.npz")
    want = reference.irradiance(cornell, points, normals, spp=64, seed=3, progress=False)
    assert np.array_equal(got["mean"], want.mean) and np.array_equal(got["stderr"], want.stderr)


# -- bad input -------------------------------------------------------------------------------


def test_bad_cluster_arguments(cornell, grid):
    with pytest.raises(InvalidArgumentError, match="client"):
        bake(cornell, grid, BAKE, runtime=BakeRuntime(client="tcp://127.0.0.1:8786"))
    with pytest.raises(InvalidArgumentError, match="devices"):
        bake(cornell, grid, BAKE, runtime=BakeRuntime(devices=["cpu"]))
    with pytest.raises(InvalidArgumentError, match="client"):
        reference.irradiance(cornell, [[0.2, 0.2, 0.2]], [[0.0, 1.0, 0.0]], spp=4, client=object())


@pytest.mark.parametrize("extra, words", [
    (["--workers", "0"], ["--workers", "at least 1"]),
    (["--devices", "cpu", "cuda:1"], ["--devices", "mixes"]),
    (["--devices", "cpu", "--device", "cpu"], ["--devices", "--device"]),
    (["--scheduler", "tcp://127.0.0.1:9"], ["scheduler", "127.0.0.1:9"]),
])
def test_cli_cluster_errors_are_one_line(extra, words, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(sd, "CONNECT_TIMEOUT_S", 1.0)
    rc = cli.main(["bake", "cornell_box", "--resolution", "2", "2", "2", "--rays", "16", "--no-progress",
                   "-o", str(tmp_path / "v.npz"), *extra])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and err[0].startswith("shprobe bake: error:"), err
    assert all(w in err[0] for w in words), err
    assert not (tmp_path / "v.npz").exists()


def test_without_dask_a_cluster_asks_for_the_extra(cornell, grid, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(sd, "_dd", None)
    monkeypatch.setitem(sys.modules, "distributed", None)  # its import now fails
    with pytest.raises(sd.DistributedUnavailableError, match=r"shprobe\[dask\]"):
        bake(cornell, grid, BAKE, runtime=BakeRuntime(client=object()))
    rc = cli.main(["bake", "cornell_box", "--resolution", "2", "2", "2", "--rays", "16", "--no-progress",
                   "-o", str(tmp_path / "v.npz"), "--workers", "2"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "shprobe[dask]" in err[0]


def test_shprobe_imports_and_bakes_without_dask():
    code = ("import sys; sys.modules['distributed'] = None; sys.modules['dask'] = None\n"
            "import shprobe, shprobe.distributed as sd\n"
            "from shprobe import scenes, ProbeGrid\n"
            "s = scenes.load('cornell_box')\n"
            "v = shprobe.bake(s, ProbeGrid.fit(s, resolution=(2, 2, 2)), shprobe.BakeSettings(rays_per_probe=16))\n"
            "try:\n    sd.require()\nexcept sd.DistributedUnavailableError as e:\n    print('ok', v.probe_count, e)\n")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    assert run.stdout.startswith("ok 8 ") and "shprobe[dask]" in run.stdout


# -- a worker dies -----------------------------------------------------------------------------


def _bounded(call):
    """``call()``, or a failure after :data:`CALL_LIMIT_S` seconds instead of a hang."""
    pool = ThreadPoolExecutor(max_workers=1)
    try:
        return pool.submit(call).result(timeout=CALL_LIMIT_S)
    finally:
        pool.shutdown(wait=False)


def test_a_worker_killed_mid_bake_changes_nothing(client, cornell):
    """After the first brick, the process of a worker that is running a brick is killed: its bricks
    run elsewhere, the nanny restarts it, and the volume is the same bits."""
    grid = ProbeGrid.fit(cornell, resolution=(5, 5, 4))
    opts = BakeSettings(rays_per_probe=2048, rays_per_pass=64, bounces=4, order=2, seed=11)
    expected = bake(cornell, grid, opts, runtime=BakeRuntime(threads=1))
    client.wait_for_workers(2, timeout=CALL_LIMIT_S)
    pids = client.run(os.getpid)
    killed = []

    def progress(p) -> None:
        if not killed:
            busy = sorted(a for a, keys in client.processing().items() if keys and a in pids)
            victim = busy[0] if busy else sorted(pids)[0]
            os.kill(pids[victim], signal.SIGKILL)
            killed.append((victim, bool(busy)))

    runtime = BakeRuntime(client=client, brick_size=4, progress=progress)
    volume = _bounded(lambda: bake(cornell, grid, opts, runtime=runtime))
    assert len(killed) == 1 and killed[0][1], "the worker killed was running a brick"
    assert_identical(expected, volume)
    assert sum(r["tasks"] for r in volume.metadata["workers"]) == 25
    client.wait_for_workers(2, timeout=CALL_LIMIT_S)  # the nanny restarted it
    now = client.run(os.getpid)
    assert len(now) == 2 and pids[killed[0][0]] not in now.values()
