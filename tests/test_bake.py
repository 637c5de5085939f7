"""shprobe.bake end to end: analytic furnace and sky, agreement with the Embree reference,
inside-geometry probes, determinism, checkpoints and resume, stopping rules, the CLI."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import shprobe
from shprobe import ProbeGrid, ProbeVolume, reference, scenes, sh
from shprobe.scenes import skies
from shprobe import conventions as cv
from shprobe.bake import BakeInterrupted, BakeRuntime, BakeSettings, bake, sky_scene
from shprobe.scene.device import BvhConstructor
from shprobe.errors import InvalidArgumentError, VolumeFormatError
from shprobe.imageio import read_exr
from shprobe.scene import EnvironmentLight
from shprobe.volume import ProbeState

from conftest import z_limit

ARRAYS = ("coefficients", "standard_error", "sample_count", "state", "offsets", "backface_fraction", "visibility",
          "visibility_map")


def assert_identical(a: ProbeVolume, b: ProbeVolume):
    for name in ARRAYS:
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and x.shape == y.shape, name
        assert np.array_equal(x, y), f"{name} differs"


@pytest.fixture(scope="module")
def cornell():
    return scenes.load("cornell_box")


# -- analytic checks -----------------------------------------------------------------------


def test_furnace_is_le_over_one_minus_rho():
    scene = scenes.load("furnace", albedo=(0.5, 0.6, 0.3), emission=(1.0, 0.5, 2.0))
    rho = np.asarray(scene.metadata["albedo"])
    le = np.asarray(scene.metadata["emission"])
    radiance = le / (1.0 - rho)
    grid = ProbeGrid.fit(scene, resolution=(2, 2, 2), margin=-0.2)
    # 128 passes: the per-coefficient z-test is then close to normal (and 216 values are tested)
    vol = bake(scene, grid, BakeSettings(rays_per_probe=2048, rays_per_pass=16, bounces=48, order=2, seed=11))
    assert vol.valid.all() and (vol.state == ProbeState.VALID).all()
    expected = np.zeros((9, 3))
    expected[0] = np.sqrt(4 * np.pi) * radiance
    # (float32 rounding is part of the pass-to-pass spread, so the standard error covers it)
    tol = 4 * vol.standard_error
    err = np.abs(vol.coefficients - expected[None])
    assert np.all(err <= tol), f"worst {np.max(err / tol)} of the tolerance"
    # the estimate is not trivially exact: there is Monte Carlo noise to test against
    assert vol.standard_error[:, 0].min() > 0
    np.testing.assert_array_equal(vol.sample_count, 2048)
    # the visibility moments: every ray hits a wall of the 2 m box within the max distance
    assert vol.visibility_max_distance == pytest.approx(1.5 * grid.cell_diagonal)
    mean_d = vol.visibility[:, 0, 0] / np.sqrt(4 * np.pi)
    assert np.all(mean_d > 0.2) and np.all(mean_d < np.sqrt(3.0) * 1.6)


def _projection_as_sampled(env: EnvironmentLight, order: int, rotation: np.ndarray, supersample: int) -> np.ndarray:
    """``integral L(R d) Y(d) dd``: the map as the scene samples it (bilinear), in the frame R."""
    h, w = env.height * supersample, env.width * supersample
    local = cv.latlong_texel_directions(h, w).reshape(-1, 3)
    world = local @ rotation.T
    image = env.radiance(world).reshape(h, w, 3)
    return sh.project_latlong(image, order)


def _check_sky(env, grid, *, order, rays, rays_per_pass, seed, supersample=(8, 4)):
    vol = bake(env, grid,
               BakeSettings(rays_per_probe=rays, rays_per_pass=rays_per_pass, bounces=3, order=order, seed=seed))
    assert vol.metadata["sky_only"] and (vol.state == ProbeState.VALID).all()
    fine = _projection_as_sampled(env, order, grid.rotation, supersample[0])
    coarse = _projection_as_sampled(env, order, grid.rotation, supersample[1])
    quadrature = np.abs(fine - coarse)  # error estimate of the reference itself
    tol = 4 * vol.standard_error + quadrature[None]
    err = np.abs(vol.coefficients - fine[None])
    assert np.all(err <= tol), f"worst {np.max(err / tol)} of the tolerance"
    # and the test has teeth: the tolerance is small against the signal
    assert np.median(tol[:, 0]) < 0.1 * np.abs(fine[0]).max()
    # every ray escapes: the distance moments are those of the constant max distance
    np.testing.assert_allclose(vol.visibility[:, 0, 0], np.sqrt(4 * np.pi) * vol.visibility_max_distance, rtol=1e-5)
    return vol


def test_procedural_sky_in_a_rotated_volume():
    env = skies.procedural_sky(height=64, width=128, rotation=0.4)
    c, s = np.cos(0.6), np.sin(0.6)
    rot = np.array([[1, 0, 0], [0, c, -s], [0, s, c]]) @ np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    grid = ProbeGrid(origin=(0, 0, 0), spacing=1.0, resolution=(2, 1, 1), rotation=rot)
    _check_sky(env, grid, order=3, rays=4096, rays_per_pass=32, seed=3)


def test_hdri_sky(hdri_path):
    image = read_exr(hdri_path("forest"))
    env = EnvironmentLight(image, intensity=0.5, rotation=1.1, name="forest")
    grid = ProbeGrid(origin=(0, 1, 0), spacing=1.0, resolution=(1, 1, 2))
    # a 1024 x 512 map: 2x supersampling already resolves the bilinear reconstruction
    _check_sky(env, grid, order=2, rays=4096, rays_per_pass=32, seed=4, supersample=(2, 1))


def test_sky_with_separate_sun_disc():
    env, sun = skies.procedural_sky_and_sun(height=32, width=64)
    scene = sky_scene(env, sun)
    grid = ProbeGrid(origin=(0, 0, 0), spacing=1.0, resolution=(1, 1, 1))
    vol = bake(scene, grid, BakeSettings(rays_per_probe=4096, rays_per_pass=32, order=1, seed=2))
    sky = _projection_as_sampled(env, 1, np.eye(3), 8)
    # the disc projects as its power times Y at its direction (disc 3 degrees wide: the
    # spread of Y_1m over it is below 1e-3 relative)
    y = sh.eval_basis_f64(np.asarray(sun.direction)[None], 1)[0]
    expected = sky + np.outer(y, sun.radiance * sun.solid_angle)
    err = np.abs(vol.coefficients[0] - expected)
    tol = 4 * vol.standard_error[0] + 1e-3 * np.abs(expected) + np.abs(sky - _projection_as_sampled(env, 1, np.eye(3), 4))
    assert np.all(err <= tol), f"worst {np.max(err / tol)}"


# -- agreement with the independent Embree tracer ------------------------------------------


def test_cornell_box_matches_embree_reference(cornell):
    grid = ProbeGrid.fit(cornell, resolution=(3, 3, 3))
    # 128 passes, so that each standard error is itself known to ~6% and z is close to normal
    vol = bake(cornell, grid, BakeSettings(rays_per_probe=4096, rays_per_pass=32, bounces=5, order=2, seed=21))
    valid = np.nonzero(vol.state == ProbeState.VALID)[0]
    pick = valid[np.linspace(0, valid.size - 1, 6).round().astype(int)]
    ref = reference.probe_sh(cornell, vol.positions()[pick], order=2, spp=8192, seed=5,
                             paths=reference.PathOptions(max_depth=6))
    combined = np.sqrt(vol.standard_error[pick].astype(np.float64) ** 2 + ref.stderr**2)
    z = (vol.coefficients[pick] - ref.mean) / combined
    assert np.all(np.abs(z) < z_limit(z.size)), f"max |z| = {np.abs(z).max():.2f} of {z.size}"
    # the errors are honest as a whole, too: mean z^2 near 1 (162 values, loosely correlated)
    assert 0.3 < np.mean(z**2) < 2.0
    # and the comparison resolves the signal
    assert np.median(combined[:, 0] / np.abs(ref.mean[:, 0])) < 0.1


@pytest.mark.parametrize("name", ["courtyard", "two_rooms"])
def test_scene_with_sky_sun_or_leaks_matches_embree_reference(name):
    """Environment and sun next-event estimation behind geometry (courtyard), light through a doorway (two_rooms)."""
    scene = scenes.load(name)
    if name == "courtyard":
        grid = ProbeGrid(origin=(-4.0, 1.0, -4.0), spacing=(4.0, 1.5, 4.0), resolution=(3, 2, 3))
    else:
        grid = ProbeGrid.fit(scene, resolution=(4, 2, 2))
    vol = bake(scene, grid, BakeSettings(rays_per_probe=4096, rays_per_pass=32, bounces=4, order=2, seed=3))
    pick = np.nonzero(vol.state == ProbeState.VALID)[0][:6]
    assert pick.size == 6
    ref = reference.probe_sh(scene, vol.positions()[pick], order=2, spp=8192, seed=5,
                             paths=reference.PathOptions(max_depth=5))
    z = (vol.coefficients[pick] - ref.mean) / np.sqrt(vol.standard_error[pick].astype(np.float64) ** 2 + ref.stderr**2)
    limit = z_limit(z.size)  # 162 coefficients compared at once
    assert np.all(np.abs(z) < limit), f"max |z| = {np.abs(z).max():.2f} (limit {limit:.2f})"
    assert 0.3 < np.mean(z**2) < 2.0


def test_rotated_volume_with_geometry_matches_rotated_reference(cornell):
    """SH of an oriented volume live in its frame: equal to the reference's world SH turned by R^T."""
    c, s = np.cos(0.5), np.sin(0.5)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    grid = ProbeGrid.fit(cornell, resolution=(2, 2, 2), margin=-0.12, rotation=rot, layout="centres")
    vol = bake(cornell, grid, BakeSettings(rays_per_probe=4096, rays_per_pass=32, bounces=3, order=2, seed=6))
    pick = np.nonzero(vol.state == ProbeState.VALID)[0][:4]
    assert pick.size == 4
    ref = reference.probe_sh(cornell, vol.positions()[pick], order=2, spp=8192, seed=2,
                             paths=reference.PathOptions(max_depth=4))
    turned = np.asarray(sh.rotate(ref.mean, rot.T), dtype=np.float64)  # [P, 9, 3]
    # a rotation mixes coefficients within a band: bound each turned error by its band's RMS
    band_err = np.zeros_like(ref.stderr)
    for l in range(3):
        sl = slice(l * l, (l + 1) ** 2)
        band_err[:, sl] = np.sqrt((ref.stderr[:, sl] ** 2).sum(axis=1, keepdims=True))
    z = (vol.coefficients[pick] - turned) / np.sqrt(vol.standard_error[pick].astype(np.float64) ** 2 + band_err**2)
    assert np.all(np.abs(z) < z_limit(z.size)), f"max |z| = {np.abs(z).max():.2f} of {z.size}"
    # and the frame matters: unturned, the reference disagrees
    z_world = (vol.coefficients[pick] - ref.mean) / np.sqrt(vol.standard_error[pick].astype(np.float64) ** 2 + band_err**2)
    assert np.abs(z_world).max() > 10


# -- probes inside geometry ----------------------------------------------------------------


def _inside_blocks(points: np.ndarray) -> np.ndarray:
    from shprobe.scenes import cornell_box as cb

    inside = np.zeros(len(points), dtype=bool)
    for block in (cb.SHORT_BLOCK, cb.TALL_BLOCK):
        top = np.asarray(block[0]) * cb.MM
        height = top[0, 1]
        poly = top[:, [0, 2]]
        centre = poly.mean(0)
        ok = (points[:, 1] > 0) & (points[:, 1] < height)
        for k in range(4):
            a, b = poly[k], poly[(k + 1) % 4]
            edge = b - a
            side = lambda q: edge[0] * (q[..., 1] - a[1]) - edge[1] * (q[..., 0] - a[0])  # noqa: E731
            ok &= np.sign(side(points[:, [0, 2]])) == np.sign(side(centre))
        inside |= ok
    return inside


def test_probes_inside_blocks_are_relocated_or_dilated(cornell):
    grid = ProbeGrid.fit(cornell, resolution=(8, 8, 8))
    vol = bake(cornell, grid, BakeSettings(rays_per_probe=128, bounces=1, order=1, seed=1))
    lattice = grid.positions()
    inside = _inside_blocks(lattice)
    assert inside.sum() >= 10
    # every lattice point inside a block is handled
    assert np.all(vol.state[inside] != ProbeState.VALID)
    # relocated probes: baked outside the blocks, within 45% of a cell per axis, few back faces
    moved = vol.state == ProbeState.RELOCATED
    assert moved.any() and (vol.state == ProbeState.INVALID).any()
    assert not _inside_blocks(vol.positions()[moved]).any()
    local = np.abs(vol.offsets[moved] @ grid.rotation) / grid.spacing
    assert local.max() <= 0.45 + 1e-6
    assert np.all(vol.backface_fraction[moved] <= 0.25)
    np.testing.assert_array_equal(vol.offsets[vol.state == ProbeState.VALID], 0.0)
    # outside the blocks, lattice probes stay put
    assert np.all(vol.state[~inside] != ProbeState.INVALID)
    # invalid probes are not traced and are filled from valid neighbours (ring by ring)
    bad = np.nonzero(vol.state == ProbeState.INVALID)[0]
    assert np.all(vol.sample_count[bad] == 0) and np.all(vol.backface_fraction[bad] > 0.25)
    coords = grid.coords(np.arange(grid.probe_count))
    valid = vol.state != ProbeState.INVALID
    checked = 0
    for p in bad:
        near = np.all(np.abs(coords - coords[p]) <= 1, axis=1) & valid
        if near.any():
            np.testing.assert_allclose(vol.coefficients[p], vol.coefficients[near].astype(np.float64).mean(0), rtol=1e-5, atol=1e-7)
            checked += 1
        assert np.any(vol.coefficients[p] != 0)
    assert checked >= 1


# -- determinism ---------------------------------------------------------------------------


def test_bitwise_identical_across_threads_and_bricks(cornell):
    grid = ProbeGrid.fit(cornell, resolution=(4, 4, 4))
    opts = dict(rays_per_probe=256, rays_per_pass=32, bounces=3, order=2, seed=7, target_error=0.02)
    a = bake(cornell, grid, BakeSettings(**opts), runtime=BakeRuntime(threads=1))
    b = bake(cornell, grid, BakeSettings(**opts), runtime=BakeRuntime(threads=2, brick_size=5))
    c = bake(cornell, grid, BakeSettings(**opts), runtime=BakeRuntime(threads=2, brick_size=64))
    assert (a.state != ProbeState.VALID).any()  # relocation and dilation are part of it
    assert len(np.unique(a.sample_count)) > 1  # and so is the early stop
    assert_identical(a, b)
    assert_identical(a, c)
    d = bake(cornell, grid, BakeSettings(**{**opts, "seed": 8}), runtime=BakeRuntime(threads=2))
    assert not np.array_equal(a.coefficients, d.coefficients)
    # passes traced one launch each, or several per launch (the default), give the same bits
    e = bake(cornell, grid, BakeSettings(**opts), runtime=BakeRuntime(threads=2, passes_per_launch=1))
    f = bake(cornell, grid, BakeSettings(**opts), runtime=BakeRuntime(threads=1, passes_per_launch=3))
    assert_identical(a, e)
    assert_identical(a, f)
    full = BakeSettings(**{**opts, "target_error": None})
    assert_identical(bake(cornell, grid, full, runtime=BakeRuntime(threads=2, passes_per_launch=1)),
                     bake(cornell, grid, full, runtime=BakeRuntime(threads=2)))
    with pytest.raises(InvalidArgumentError, match="passes_per_launch"):
        bake(cornell, grid, BakeSettings(**opts), runtime=BakeRuntime(passes_per_launch=0))


def test_target_error_stops_probes_early(cornell):
    grid = ProbeGrid.fit(cornell, resolution=(3, 3, 3))
    full = bake(cornell, grid, BakeSettings(rays_per_probe=1024, rays_per_pass=32, bounces=2, order=1, seed=3))
    target = float(np.median(full.standard_error.reshape(27, -1).max(1))) * 2.0
    early = bake(cornell, grid,
                 BakeSettings(rays_per_probe=1024, rays_per_pass=32, bounces=2, order=1, seed=3, target_error=target))
    stopped = early.sample_count < 1024
    assert stopped.any() and early.sample_count.min() >= 4 * 32
    per_probe = early.standard_error.reshape(27, -1).max(1)
    assert np.all(per_probe[stopped & early.valid] <= target)
    assert early.sample_count.sum() < full.sample_count.sum()


def test_bake_on_device_agrees_with_cpu(cornell, device):
    """The same kernels on ``device`` agree with an independent CPU bake (another seed)."""
    grid = ProbeGrid.fit(cornell, resolution=(2, 2, 2))
    opts = dict(rays_per_probe=2048, rays_per_pass=16, bounces=3, order=1)
    a = bake(cornell, grid, BakeSettings(seed=1, **opts), runtime=BakeRuntime(device=device))
    b = bake(cornell, grid, BakeSettings(seed=2, **opts), runtime=BakeRuntime(device="cpu"))
    both = a.valid & b.valid & (a.state == b.state)
    assert both.sum() >= 6
    z = (a.coefficients[both] - b.coefficients[both]) / np.sqrt(
        a.standard_error[both].astype(np.float64) ** 2 + b.standard_error[both].astype(np.float64) ** 2)
    assert np.all(np.abs(z) < z_limit(z.size)), f"max |z| = {np.abs(z).max():.2f} of {z.size}"


# -- checkpoints and resume ----------------------------------------------------------------


def test_resume_after_stop_is_bitwise_identical(cornell, tmp_path):
    grid = ProbeGrid.fit(cornell, resolution=(4, 3, 3))
    opts = dict(rays_per_probe=128, rays_per_pass=32, bounces=2, order=2, seed=5)
    whole = bake(cornell, grid, BakeSettings(**opts))
    ck = tmp_path / "ck"
    with pytest.raises(BakeInterrupted):
        bake(cornell, grid,
             BakeSettings(**opts),
             runtime=BakeRuntime(checkpoint=ck, brick_size=7, stop_after_bricks=2))
    assert len(list(ck.glob("brick_*.npz"))) == 2
    resumed = bake(cornell, grid, BakeSettings(**opts), runtime=BakeRuntime(checkpoint=ck, resume=True, brick_size=5))
    assert resumed.metadata["resumed_probes"] == 14
    assert_identical(whole, resumed)
    assert not ck.exists()  # removed once complete


def test_progress_is_reported_after_every_launch(cornell):
    grid = ProbeGrid.fit(cornell, resolution=(3, 3, 3))
    seen = []
    bake(cornell, grid,
         BakeSettings(rays_per_probe=256, rays_per_pass=32, bounces=1),
         runtime=BakeRuntime(passes_per_launch=2, progress=seen.append))
    done = [p.probes_done for p in seen]
    assert len(seen) >= 8 // 2 and done == sorted(done)  # 8 passes, two per launch
    assert 0 < done[0] < grid.probe_count and done[-1] == grid.probe_count
    assert seen[-1].rays_traced == grid.probe_count * 256


def test_kernel_load_time_is_reported_apart_from_tracing(cornell, monkeypatch):
    import warp as wp

    events = []
    real_load = wp.load_module
    monkeypatch.setattr(wp, "load_module",
                        lambda module, device=None: events.append(module.name) or real_load(module, device=device))
    grid = ProbeGrid.fit(cornell, resolution=(2, 2, 2))
    seen = []
    vol = bake(cornell, grid,
               BakeSettings(rays_per_probe=64, rays_per_pass=32, bounces=1),
               runtime=BakeRuntime(progress=lambda p: (seen.append(p), events.append("progress"))))
    load_s = vol.metadata["kernel_load_seconds"]
    assert 0.0 <= load_s <= vol.metadata["bake_seconds_this_run"]
    assert {p.kernel_load_s for p in seen} == {load_s} and all(p.kernel_load_s <= p.elapsed_s for p in seen)
    # the trace, accumulate and relocation modules are all loaded before the first report
    before = events[:events.index("progress")]
    assert any("bake_trace" in n for n in before) and any("bake_accumulate" in n for n in before)
    assert any(n.endswith("kernels.bake") for n in before), before


def test_resume_after_exception_in_progress_callback(cornell, tmp_path):
    grid = ProbeGrid.fit(cornell, resolution=(3, 3, 3))
    opts = dict(rays_per_probe=128, rays_per_pass=32, bounces=2, order=1, seed=9)
    whole = bake(cornell, grid, BakeSettings(**opts))
    ck = tmp_path / "ck"
    calls = []

    class Stop(Exception):
        pass

    def progress(p):
        calls.append(p)
        if p.bricks_done >= 1 and p.probes_done > 12:
            raise Stop

    with pytest.raises(Stop):
        bake(cornell, grid, BakeSettings(**opts), runtime=BakeRuntime(checkpoint=ck, brick_size=9, progress=progress))
    assert all(0 <= c.probes_done <= 27 for c in calls)
    assert calls[-1].rays_traced > 0 and calls[-1].segments_traced > 0
    resumed = bake(cornell, grid, BakeSettings(**opts), runtime=BakeRuntime(checkpoint=ck, resume=True, brick_size=9))
    assert resumed.metadata["resumed_probes"] == 9
    assert_identical(whole, resumed)


def test_resume_refuses_another_bake(cornell, tmp_path):
    grid = ProbeGrid.fit(cornell, resolution=(2, 2, 2))
    ck = tmp_path / "ck"
    with pytest.raises(BakeInterrupted):
        bake(cornell, grid,
             BakeSettings(rays_per_probe=64, rays_per_pass=32),
             runtime=BakeRuntime(checkpoint=ck, brick_size=4, stop_after_bricks=1))
    with pytest.raises(VolumeFormatError, match="seed differs|settings differs"):
        bake(cornell, grid,
             BakeSettings(rays_per_probe=64, rays_per_pass=32, seed=3),
             runtime=BakeRuntime(checkpoint=ck, resume=True))
    other = scenes.load("cornell_box", light_scale=2.0)
    with pytest.raises(VolumeFormatError, match="scene_fingerprint differs"):
        bake(other, grid,
             BakeSettings(rays_per_probe=64, rays_per_pass=32),
             runtime=BakeRuntime(checkpoint=ck, resume=True))


def test_volume_round_trip_of_a_bake(cornell, tmp_path):
    grid = ProbeGrid.fit(cornell, resolution=(2, 2, 2))
    vol = bake(cornell, grid, BakeSettings(rays_per_probe=64, rays_per_pass=32, bounces=1, order=3))
    back = ProbeVolume.load(vol.save(tmp_path / "v.npz"))
    assert_identical(vol, back)
    assert back.settings == vol.settings == BakeSettings(rays_per_probe=64, rays_per_pass=32, bounces=1, order=3).to_dict()
    assert back.scene_fingerprint == cornell.fingerprint()


# -- arguments -----------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(rays_per_probe=0), "rays_per_probe"),
        (dict(rays_per_probe=32, rays_per_pass=32), "rays_per_probe"),
        (dict(order=-1), "order"),
        (dict(order=9), "order"),
        (dict(bounces=-1), "bounces"),
        (dict(seed=-1), "seed"),
        (dict(target_error=0.0), "target_error"),
        (dict(brick_size=0), "brick_size"),
        (dict(backface_threshold=1.5), "backface_threshold"),
        (dict(no_such_option=1), "no_such_option"),
    ],
)
@pytest.mark.filterwarnings("ignore::DeprecationWarning")  # the former keywords are checked too
def test_bad_arguments(cornell, kwargs, name):
    grid = ProbeGrid.fit(cornell, resolution=(1, 1, 1))
    with pytest.raises(InvalidArgumentError) as e:
        bake(cornell, grid, **kwargs)
    assert e.value.argument == name


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_bad_scene_grid_device(cornell):
    grid = ProbeGrid.fit(cornell, resolution=(1, 1, 1))
    with pytest.raises(InvalidArgumentError):
        bake("cornell_box", grid)
    with pytest.raises(InvalidArgumentError):
        bake(cornell, np.zeros((3, 3)))
    with pytest.raises(shprobe.DeviceError):
        bake(cornell, grid, runtime=BakeRuntime(device="cuda:17"))
    with pytest.raises(InvalidArgumentError):
        bake(cornell, grid, resume=True)


def test_grid_beyond_memory_is_refused_before_anything_is_written(cornell, tmp_path):
    huge = ProbeGrid(origin=(0, 0, 0), spacing=1e-4, resolution=(50_000, 50_000, 50_000))
    with pytest.raises(InvalidArgumentError, match="GiB") as info:
        bake(cornell, huge, runtime=BakeRuntime(checkpoint=tmp_path / "ckpt"))
    assert info.value.argument == "grid" and not (tmp_path / "ckpt").exists()


# -- CLI -----------------------------------------------------------------------------------


def test_cli_bake_and_resume(tmp_path, capsys):
    from shprobe.cli import main

    out = tmp_path / "cb.npz"
    args = ["bake", "cornell_box", "--resolution", "3", "2", "2", "--rays", "128", "--bounces", "2", "--order", "1",
            "--seed", "4", "--threads", "2", "-o", str(out)]
    assert main(args) == 0
    assert "wrote" in capsys.readouterr().out
    vol = ProbeVolume.load(out)
    assert vol.grid.resolution == (3, 2, 2) and vol.order == 1 and vol.settings["seed"] == 4
    assert vol.metadata["pass_rays"] == 16 and vol.metadata["pass_count"] == 8  # defaults: 128 rays in 8 passes
    assert not (tmp_path / "cb.npz.partial").exists()
    # --resume without an interrupted bake is a one-line error
    assert main(args + ["--resume"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no interrupted bake" in err[0]
    # bad values are one-line errors, no traceback
    assert main(["bake", "cornell_box", "--rays", "0", "-o", str(tmp_path / "x.npz"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "rays_per_probe" in err[0]
    assert not (tmp_path / "x.npz").exists()


def test_cli_visibility_map_size(tmp_path, capsys):
    from shprobe.cli import main

    base = ["bake", "cornell_box", "--resolution", "2", "2", "2", "--rays", "64", "--bounces", "1", "--no-progress"]
    assert main(base + ["--visibility-map", "6", "-o", str(tmp_path / "m6.npz")]) == 0
    assert ProbeVolume.load(tmp_path / "m6.npz").visibility_map.shape == (8, 8, 8, 2)
    assert main(base + ["--visibility-map", "0", "-o", str(tmp_path / "m0.npz")]) == 0
    assert ProbeVolume.load(tmp_path / "m0.npz").visibility_map is None
    capsys.readouterr()
    assert main(base + ["--visibility-map", "1", "-o", str(tmp_path / "m1.npz")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "visibility_map_size" in err[0]
    assert not (tmp_path / "m1.npz").exists()


def test_cli_resume_continues_an_interrupted_bake(tmp_path, capsys, cornell):
    from shprobe.cli import main

    out = tmp_path / "cb.npz"
    grid = ProbeGrid.fit(cornell, resolution=(3, 2, 2))
    opts = dict(rays_per_probe=128, bounces=2, order=1, seed=4)  # the CLI's default rays per pass
    # an interrupted CLI bake leaves exactly this checkpoint behind
    with pytest.raises(BakeInterrupted):
        bake(cornell, grid,
             BakeSettings(**opts),
             runtime=BakeRuntime(checkpoint=tmp_path / "cb.npz.partial", brick_size=5, stop_after_bricks=1))
    args = ["bake", "cornell_box", "--resolution", "3", "2", "2", "--rays", "128", "--bounces", "2", "--order", "1",
            "--seed", "4", "--no-progress", "-o", str(out), "--resume"]
    assert main(args) == 0
    placed, summary = capsys.readouterr().out.strip().splitlines()
    assert placed == "grid: uniform: 12 probes (3 x 2 x 2) " + placed.split(") ", 1)[1]
    assert summary.startswith(f"wrote {out}: 12 probes") and " M rays/s, " in summary
    assert_identical(ProbeVolume.load(out), bake(cornell, grid, BakeSettings(**opts)))


def test_bitwise_identical_with_environment_and_sun():
    scene = scenes.load("courtyard")
    grid = ProbeGrid(origin=(-4.0, 1.0, -4.0), spacing=(8.0, 1.0, 8.0), resolution=(2, 1, 2))
    opts = dict(rays_per_probe=128, rays_per_pass=64, bounces=2, order=2, seed=2)
    a = bake(scene, grid, BakeSettings(**opts), runtime=BakeRuntime(threads=1))
    b = bake(scene, grid, BakeSettings(**opts), runtime=BakeRuntime(threads=2, brick_size=3))
    assert_identical(a, b)


# -- slow: larger workloads ----------------------------------------------------------------


@pytest.mark.slow
def test_cornell_box_order4_many_probes_matches_reference(cornell):
    grid = ProbeGrid.fit(cornell, resolution=(4, 4, 4))
    vol = bake(cornell, grid, BakeSettings(rays_per_probe=8192, rays_per_pass=64, bounces=6, order=4, seed=31))
    valid = np.nonzero(vol.state == ProbeState.VALID)[0]
    pick = valid[np.linspace(0, valid.size - 1, 12).round().astype(int)]
    ref = reference.probe_sh(cornell, vol.positions()[pick], order=4, spp=32768, seed=8,
                             paths=reference.PathOptions(max_depth=7))
    z = (vol.coefficients[pick] - ref.mean) / np.sqrt(vol.standard_error[pick].astype(np.float64) ** 2 + ref.stderr**2)
    assert np.all(np.abs(z) < z_limit(z.size)), f"max |z| = {np.abs(z).max():.2f} of {z.size}"
    assert 0.5 < np.mean(z**2) < 1.6


@pytest.mark.slow
def test_box_field_probes_match_reference():
    scene = scenes.load("box_field")
    grid = ProbeGrid(origin=(-10.0, 1.5, -10.0), spacing=(10.0, 3.0, 10.0), resolution=(3, 1, 3))
    vol = bake(scene, grid, BakeSettings(rays_per_probe=2048, rays_per_pass=32, bounces=3, order=2, seed=4))
    pick = np.nonzero(vol.state == ProbeState.VALID)[0][:4]
    assert pick.size >= 3
    ref = reference.probe_sh(scene, vol.positions()[pick], order=2, spp=8192, seed=3,
                             paths=reference.PathOptions(max_depth=4))
    z = (vol.coefficients[pick] - ref.mean) / np.sqrt(vol.standard_error[pick].astype(np.float64) ** 2 + ref.stderr**2)
    assert np.all(np.abs(z) < z_limit(z.size)), f"max |z| = {np.abs(z).max():.2f} of {z.size}"


@pytest.mark.slow
def test_quarter_million_probe_sky_bake():
    env = skies.procedural_sky(height=32, width=64)
    grid = ProbeGrid(origin=(0, 0, 0), spacing=0.1, resolution=(64, 64, 64))
    vol = bake(env, grid, BakeSettings(rays_per_probe=64, rays_per_pass=32, order=1, seed=1))
    assert vol.probe_count == 262144 and np.isfinite(vol.coefficients).all()
    expected = _projection_as_sampled(env, 1, np.eye(3), 8)
    pick = np.random.default_rng(0).choice(vol.probe_count, 200, replace=False)
    # two passes each: the standard error is itself very rough (1 dof), so compare the
    # average over many probes (independent keys) against its own standard error
    mean = vol.coefficients[pick].astype(np.float64).mean(0)
    err = vol.coefficients[pick].astype(np.float64).std(0, ddof=1) / np.sqrt(pick.size)
    assert np.all(np.abs(mean - expected) < 4 * err + 1e-6)


def test_checkpoint_never_deletes_foreign_files(cornell, tmp_path):
    grid = ProbeGrid.fit(cornell, resolution=(1, 1, 1))
    precious = tmp_path / "notes.txt"
    precious.write_text("keep me")
    with pytest.raises(InvalidArgumentError) as e:
        bake(cornell, grid,
             BakeSettings(rays_per_probe=64, rays_per_pass=32),
             runtime=BakeRuntime(checkpoint=tmp_path))
    assert e.value.argument == "checkpoint"
    assert precious.read_text() == "keep me"


def test_dilation_matches_a_loop_reference(rng):
    from shprobe.bake import dilate

    grid = ProbeGrid(origin=(0, 0, 0), spacing=1.0, resolution=(5, 4, 3))
    n = grid.probe_count
    filled = rng.uniform(size=n) < 0.2
    filled[0] = True
    values = rng.normal(size=(n, 2, 3)).astype(np.float32)
    values[~filled] = 0.0
    expected = values.astype(np.float64).copy()
    done = filled.copy()
    coords = grid.coords(np.arange(n))
    while not done.all():
        new = done.copy()
        for p in np.nonzero(~done)[0]:
            nb = np.nonzero(np.all(np.abs(coords - coords[p]) <= 1, axis=1) & done)[0]
            nb = nb[nb != p]
            if nb.size:
                expected[p] = expected[nb].mean(0)
                new[p] = True
        done = new
    out = dilate(grid, filled, {"v": values})
    assert out.all()
    np.testing.assert_allclose(values, expected, rtol=1e-5, atol=1e-6)


def _trilinear_weights(grid: ProbeGrid, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(probe indices [N, 8], weights [N, 8])`` of points strictly inside an axis-aligned grid."""
    g = (points - grid.origin) / grid.spacing
    base = np.floor(g).astype(int)
    frac = g - base
    nx, ny, _ = grid.resolution
    idx, w = [], []
    for c in range(8):
        o = np.array([c & 1, (c >> 1) & 1, (c >> 2) & 1])
        ijk = base + o
        idx.append(ijk[:, 0] + nx * (ijk[:, 1] + ny * ijk[:, 2]))
        w.append(np.prod(np.where(o == 1, frac, 1.0 - frac), axis=1))
    return np.stack(idx, axis=1), np.stack(w, axis=1)


def test_rotated_scene_and_volume_give_the_rotated_irradiance(cornell):
    """Bake the Cornell box and the box turned by R (with its grid turned by R): the turned pair's
    irradiance at (R p, R n) is the original pair's at (p, n), within the bakes' own errors.

    The two bakes draw their probe rays alike in their volume frames but their paths part after
    the first bounce, so they agree statistically, not bit for bit. The error bound holds whatever
    the correlations: sd(sum_k a_k L_k) <= sum_k |a_k| se_k within a probe, the eight probes'
    estimates are independent, and sd(A - B) <= sd(A) + sd(B) between the bakes.
    """
    from shprobe import query
    from shprobe.scene import Scene

    R = sh.rotation_from_quaternion([0.9, 0.3, -0.2, 0.25])
    turned_scene = Scene(cornell.positions.astype(np.float64) @ R.T, cornell.indices, cornell.material_ids,
                         cornell.materials, name="cornell turned")
    grid = ProbeGrid.fit(cornell, resolution=(3, 3, 3), margin=-0.1, layout="centres")
    turned_grid = ProbeGrid(origin=R @ grid.origin, spacing=grid.spacing, resolution=grid.resolution, rotation=R)
    options = dict(rays_per_probe=2048, rays_per_pass=64, bounces=3, order=2, seed=11)
    vol = bake(cornell, grid, BakeSettings(**options))
    vol_turned = bake(turned_scene, turned_grid, BakeSettings(**options))
    np.testing.assert_array_equal(vol_turned.state, vol.state)
    # coefficients: the turned volume stores them in its own frame, where they equal the original's
    se = vol.standard_error.astype(np.float64) + vol_turned.standard_error
    z = (vol_turned.coefficients.astype(np.float64) - vol.coefficients) / se
    assert np.all(np.abs(z) < z_limit(z.size)), f"max |z| = {np.abs(z).max():.2f} of {z.size}"
    # irradiance at points inside the lattice, trilinear blending (linear in the coefficients)
    rng = np.random.default_rng(5)
    n = 400
    lo, hi = grid.origin, grid.origin + grid.spacing * (np.array(grid.resolution) - 1)
    points = lo + (hi - lo) * rng.uniform(0.02, 0.98, size=(n, 3))
    normals = rng.normal(size=(n, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    trilinear = shprobe.BlendOptions(validity=False, backface=False, visibility=False)
    e = query.irradiance(vol, points, normals, blend=trilinear)
    e_turned = query.irradiance(vol_turned, points @ R.T, normals @ R.T, blend=trilinear)
    idx, w = _trilinear_weights(grid, points)
    band = np.floor(np.sqrt(np.arange(9))).astype(int)  # l of flat index k = l(l+1)+m
    lobe = np.abs(sh.cosine_lobe_factors(2)[band][None, :] * sh.eval_basis_f64(normals, 2))  # [N, 9]: |A_l Y_lm(n)|
    sd = np.zeros((n, 3))
    for v in (vol, vol_turned):
        per_probe = np.einsum("nk,nckj->ncj", lobe, v.standard_error.astype(np.float64)[idx])  # [N, 8, 3]
        sd += np.sqrt(np.einsum("nc,ncj->nj", w**2, per_probe**2))
    z_e = (e_turned - e) / sd
    assert np.all(np.abs(z_e) < z_limit(z_e.size)), f"max |z| = {np.abs(z_e).max():.2f} of {z_e.size}"
    # and the check has teeth: the unturned normals in the turned volume disagree
    wrong = query.irradiance(vol_turned, points @ R.T, normals, blend=trilinear)
    assert np.abs((wrong - e) / sd).max() > 10


def test_a_scene_without_light_is_refused_or_warned(tmp_path, capsys):
    """No emitter, environment or sun: the CLI refuses (unless --allow-dark) naming the manifest sections;
    the API bakes the all-zero volume with a DarkSceneWarning."""
    from shprobe.bake import DarkSceneWarning
    from shprobe.cli import main
    from shprobe.scene import load_scene

    mesh = tmp_path / "dark.obj"
    mesh.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\n")
    out = tmp_path / "v.npz"
    assert main(["bake", str(mesh), "-o", str(out), "--rays", "16", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "has no light" in err and "[environment]" in err and "[sun]" in err and "--allow-dark" in err
    assert not out.exists()
    assert main(["bake", str(mesh), "-o", str(out), "--rays", "16", "--no-progress", "--allow-dark"]) == 0
    assert not np.any(ProbeVolume.load(out).coefficients)
    scene = load_scene(mesh)
    with pytest.warns(DarkSceneWarning, match="has no light"):
        bake(scene, ProbeGrid.fit(scene, resolution=(2, 2, 2)), BakeSettings(rays_per_probe=16))
    # render refuses it too, from a volume and with the reference, unless --allow-dark
    for how in ([str(out), "--mode", "irradiance"], ["--reference", "--spp", "1"]):
        argv = ["render", str(mesh), *how, "--size", "8", "8", "-o", str(tmp_path / "i.exr")]
        assert main(argv) == 2
        assert "has no light" in capsys.readouterr().err
        assert main(argv + ["--allow-dark"]) == 0
        capsys.readouterr()


def test_resumed_cli_bake_reports_this_runs_rate(tmp_path, capsys):
    """The summary's rays/s count only the segments traced in this run, not the resumed bricks'."""
    from shprobe.cli import main

    out = tmp_path / "v.npz"
    cornell = scenes.load("cornell_box")
    grid = ProbeGrid.fit(cornell, resolution=(3, 3, 3))
    opts = dict(rays_per_probe=64, bounces=2, order=1, seed=1)
    with pytest.raises(BakeInterrupted):
        bake(cornell, grid,
             BakeSettings(**opts),
             runtime=BakeRuntime(checkpoint=tmp_path / "v.npz.partial", brick_size=9, stop_after_bricks=2))
    args = ["bake", "cornell_box", "--resolution", "3", "3", "3", "--rays", "64", "--bounces", "2", "--order", "1",
            "--seed", "1", "--no-progress", "-o", str(out), "--resume"]
    assert main(args) == 0
    capsys.readouterr()
    meta = ProbeVolume.load(out).metadata
    assert 0 < meta["segments_traced_this_run"] < meta["segments_traced"]
    assert meta["resumed_probes"] == 18


# -- options -------------------------------------------------------------------------------


def test_former_keywords_warn_and_give_the_same_bits(cornell, tmp_path):
    """The keyword options of earlier releases still work, warn, and bake the same volume."""
    grid = ProbeGrid.fit(cornell, resolution=(3, 2, 2))
    settings = BakeSettings(rays_per_probe=64, rays_per_pass=16, bounces=2, order=1, seed=4, visibility_map_size=4)
    runtime = BakeRuntime(threads=2, brick_size=5, passes_per_launch=2)
    new = bake(cornell, grid, settings, runtime=runtime)
    named = dict(rays_per_probe=64, bounces=2, order=1, seed=4, target_error=None)
    overrides = dict(rays_per_pass=16, visibility_map_size=4)
    run = dict(threads=2, brick_size=5, passes_per_launch=2)
    for old in (dict(settings=settings, **run), dict(runtime=runtime, **named, **overrides),
                dict(**named, **overrides, **run),
                dict(settings=BakeSettings(order=3), runtime=runtime, **named, **overrides)):
        with pytest.warns(DeprecationWarning, match="BakeSettings"):
            assert_identical(new, bake(cornell, grid, **old))
    # checkpoint keywords too: an interrupted bake resumed through them
    with pytest.warns(DeprecationWarning), pytest.raises(BakeInterrupted):
        bake(cornell, grid, settings, checkpoint=tmp_path / "ck", brick_size=5, stop_after_bricks=1)
    with pytest.warns(DeprecationWarning):
        assert_identical(new, bake(cornell, grid, settings, checkpoint=tmp_path / "ck", resume=True, threads=2))
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)
        bake(cornell, grid, settings, runtime=runtime)  # the options objects alone do not warn


@pytest.mark.parametrize("field, value", [
    ("threads", 0), ("threads", 1.5), ("brick_size", 0), ("brick_size", True), ("stop_after_bricks", -1),
    ("leaf_size", 0), ("passes_per_launch", 0), ("checkpoint", 3), ("resume", True), ("progress", "bar"),
    ("bvh_constructor", "octree"), ("devices", ["cpu"]), ("device", 0),
])
def test_runtime_refuses_bad_values(field, value):
    with pytest.raises(InvalidArgumentError) as e:
        BakeRuntime(**{field: value})
    assert e.value.argument == field


def test_runtime_normalises_its_values(tmp_path):
    r = BakeRuntime(checkpoint=str(tmp_path / "ck"), bvh_constructor="LBVH", threads=np.int64(2))
    assert r.checkpoint == tmp_path / "ck" and r.bvh_constructor is BvhConstructor.LBVH and type(r.threads) is int
    with pytest.raises(InvalidArgumentError) as e:
        bake(scenes.load("cornell_box"), ProbeGrid.fit(scenes.load("cornell_box"), resolution=(1, 1, 1)),
             runtime=BakeSettings())
    assert e.value.argument == "runtime"
