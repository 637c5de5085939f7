"""Validation metrics on synthetic data with known errors, point sampling, noise propagation."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from shprobe import BlendOptions
from shprobe import conventions as cv
from shprobe.errors import InvalidArgumentError
from shprobe.grid import ProbeGrid
from shprobe.scene import Material, Scene
from shprobe.validation import (
    ValidateSettings,
    bake_irradiance_stderr,
    channel_stats,
    error_stats,
    luminance_stderr,
    nearest_surface_distance,
    query_points,
    relative_errors,
)
from shprobe.volume import ProbeState, ProbeVolume


# --------------------------------------------------------------------------- metrics on known errors


def test_ten_percent_too_bright_everywhere(rng):
    ref = rng.uniform(0.5, 2.0, size=(500, 3))
    se = np.full_like(ref, 1e-3)
    st = channel_stats(1.1 * ref, ref, se)
    for s in (st.luminance, st.r, st.g, st.b):
        assert s.count == 500
        for key in ("mean", "median", "p90", "p95", "max", "bias", "rms"):
            assert getattr(s, key) == pytest.approx(0.1, rel=1e-12), key


def test_ten_percent_too_dark_has_negative_bias(rng):
    ref = rng.uniform(0.5, 2.0, size=300)
    st = error_stats(0.9 * ref, ref)
    assert st.bias == pytest.approx(-0.1, rel=1e-12)
    assert st.median == pytest.approx(0.1, rel=1e-12)


def test_symmetric_errors_have_no_bias():
    ref = np.ones(1000)
    probe = np.where(np.arange(1000) % 2 == 0, 1.2, 0.8)
    st = error_stats(probe, ref)
    assert st.mean == pytest.approx(0.2)
    assert st.median == pytest.approx(0.2)
    assert st.rms == pytest.approx(0.2)
    assert st.bias == pytest.approx(0.0, abs=1e-12)


def test_percentiles_of_a_known_ramp():
    # errors 1%, 2%, ..., 100%: the 90th / 95th percentiles (linear interpolation) and the max
    ref = np.ones(100)
    probe = 1.0 + np.arange(1, 101) / 100.0
    st = error_stats(probe, ref)
    assert st.median == pytest.approx(0.505)
    assert st.p90 == pytest.approx(0.9010)
    assert st.p95 == pytest.approx(0.9505)
    assert st.max == pytest.approx(1.0)


def test_dark_points_divide_by_the_floor():
    ref = np.array([1.0, 1.0, 1.0, 0.0])  # mean 0.75, floor eps * mean
    probe = np.array([1.0, 1.0, 1.0, 0.075])
    signed, den = relative_errors(probe, ref, eps=0.1)
    assert den[3] == pytest.approx(0.075)
    assert signed[3] == pytest.approx(1.0)
    # a subset keeps the whole set's floor when given its mean
    signed_sub, _ = relative_errors(probe[3:], ref[3:], eps=0.1, mean_ref=0.75)
    assert signed_sub[0] == pytest.approx(1.0)


def test_noise_alone_explains_all_of_the_error(rng):
    # the "volume" is the truth plus the reference's own noise: share ~1, mean |error| ~ the half-normal mean
    n = 40000
    ref = rng.uniform(1.0, 3.0, size=n)
    se = 0.03 * ref
    z = rng.normal(size=n)
    st = error_stats(ref + se * z, ref, se)
    # mean(z^2) has standard deviation sqrt(2/n); mean|z| has sqrt((1 - 2/pi)/n)
    assert abs(st.noise_share - 1.0) < 4.0 * math.sqrt(2.0 / n)
    assert st.noise_mean_abs == pytest.approx(math.sqrt(2.0 / math.pi) * 0.03, rel=1e-12)
    assert abs(st.mean / 0.03 - math.sqrt(2.0 / math.pi)) < 4.0 * math.sqrt((1.0 - 2.0 / math.pi) / n)


def test_luminance_stderr_is_the_weighted_sum():
    se = np.array([[1.0, 0.0, 0.0], [0.0, 2.0, 0.0], [1.0, 1.0, 1.0]])
    np.testing.assert_allclose(luminance_stderr(se), [0.2126, 1.4304, 1.0])


def test_channel_stats_use_luminance_of_the_colours(rng):
    ref = rng.uniform(0.5, 1.5, size=(200, 3))
    probe = ref * np.array([1.2, 1.0, 1.0])  # only red is off
    st = channel_stats(probe, ref)
    assert st.r.mean == pytest.approx(0.2)
    assert st.g.mean == pytest.approx(0.0, abs=1e-12)
    expected = np.abs(cv.luminance(probe) - cv.luminance(ref)) / cv.luminance(ref)
    assert st.luminance.mean == pytest.approx(expected.mean())


def test_empty_set_gives_nan_stats():
    st = error_stats(np.zeros(0), np.zeros(0))
    assert st.count == 0 and math.isnan(st.median)


def test_mismatched_lengths_are_refused():
    with pytest.raises(InvalidArgumentError, match="probe"):
        relative_errors(np.ones(3), np.ones(4))


# --------------------------------------------------------------------------- settings


@pytest.mark.parametrize("field,value", [("points", 0), ("spp", -3), ("rays", 0), ("eps", 0.0), ("roughness", (0.0,)),
                                         ("free_fraction", 1.5), ("spacing", -1.0), ("encoding_order", 5)])
def test_bad_settings_name_the_field(field, value):
    with pytest.raises(InvalidArgumentError, match=field):
        ValidateSettings(**{field: value})


def test_quick_settings_are_smaller_and_serialisable():
    q, full = ValidateSettings.quick(), ValidateSettings()
    assert q.quick_sizes and not full.quick_sizes
    assert q.points < full.points and q.spp < full.spp
    json.dumps(q.to_dict(), allow_nan=False)


# --------------------------------------------------------------------------- point sampling


def _two_quads(area_a: float, area_b: float) -> Scene:
    """Two upward-facing squares far apart, of the given areas."""
    def quad(cx, side):
        h = side / 2
        return [[cx - h, 0, -h], [cx + h, 0, -h], [cx + h, 0, h], [cx - h, 0, h]]

    pos = np.array(quad(0.0, math.sqrt(area_a)) + quad(10.0, math.sqrt(area_b)), dtype=np.float32)
    # counter-clockwise seen from +y
    idx = np.array([[0, 2, 1], [0, 3, 2], [4, 6, 5], [4, 7, 6]])
    return Scene(pos, idx, np.zeros(4, np.int64), [Material()])


def test_surface_points_are_area_weighted():
    scene = _two_quads(1.0, 3.0)
    n = 4000
    q = query_points(scene, n, seed=3, free_fraction=0.0)
    on_b = int(np.count_nonzero(q.points[:, 0] > 5.0))
    # binomial with p = 3/4
    assert abs(on_b - 0.75 * n) < 4.0 * math.sqrt(n * 0.75 * 0.25)
    np.testing.assert_allclose(q.normals, np.tile([0.0, 1.0, 0.0], (n, 1)), atol=1e-6)
    diag = float(np.linalg.norm(np.subtract(*scene.bounds)))
    np.testing.assert_allclose(q.points[:, 1], 1e-3 * diag, rtol=1e-5)
    assert q.on_surface.all()


def test_points_are_seeded():
    from shprobe.scenes import load

    scene = load("cornell_box")
    a = query_points(scene, 200, seed=5)
    b = query_points(scene, 200, seed=5)
    c = query_points(scene, 200, seed=6)
    np.testing.assert_array_equal(a.points, b.points)
    np.testing.assert_array_equal(a.normals, b.normals)
    assert not np.allclose(a.points, c.points)


def _inside_convex_xz(points: np.ndarray, quad_mm) -> np.ndarray:
    """Whether points lie inside the convex x-z polygon of a block's top face (mm corners)."""
    poly = np.asarray(quad_mm, np.float64)[:, [0, 2]] * 1e-3
    p = points[:, [0, 2]]
    signs = []
    for k in range(len(poly)):
        a, b = poly[k], poly[(k + 1) % len(poly)]
        signs.append((b[0] - a[0]) * (p[:, 1] - a[1]) - (b[1] - a[1]) * (p[:, 0] - a[0]))
    s = np.stack(signs, axis=1)
    return np.all(s > 0, axis=1) | np.all(s < 0, axis=1)


def test_no_point_inside_the_cornell_blocks_or_near_a_probe():
    from shprobe.scenes.cornell_box import SHORT_BLOCK, TALL_BLOCK
    from shprobe.scenes import load

    scene = load("cornell_box")
    grid = ProbeGrid.fit(scene, resolution=(4, 4, 4))
    n = grid.probe_count
    k = 9
    vol = ProbeVolume(grid=grid, order=2, coefficients=np.zeros((n, k, 3)), standard_error=np.zeros((n, k, 3)),
                      sample_count=np.zeros(n, np.int64), state=np.zeros(n, np.uint8), offsets=np.zeros((n, 3)),
                      backface_fraction=np.zeros(n), visibility=np.zeros((n, 4, 2)), visibility_max_distance=1.0)
    q = query_points(scene, 3000, seed=1, free_fraction=0.3, volume=vol, probe_clearance=0.3)
    assert q.count == 3000 and int(q.on_surface.sum()) == 2100
    for block, height in ((SHORT_BLOCK, 0.165), (TALL_BLOCK, 0.330)):
        below = q.points[:, 1] < height - 1e-3
        inside = _inside_convex_xz(q.points, block[0]) & below
        assert not inside.any(), q.points[inside][:3]
    d = np.linalg.norm(q.points[:, None, :] - grid.positions()[None], axis=2).min(axis=1)
    assert d.min() >= 0.3 * grid.spacing.min()
    lo, hi = scene.bounds
    assert np.all(q.points >= lo - 1e-3) and np.all(q.points <= hi + 1e-3)
    np.testing.assert_allclose(np.linalg.norm(q.normals, axis=1), 1.0, rtol=1e-9)


def test_nearest_surface_distance_of_a_plane():
    from shprobe.reference import prepare

    scene = _two_quads(400.0, 1.0)  # a 20 m square under the points
    d = np.array([0.05, 0.3, 1.0])
    pts = np.stack([np.zeros(3), d, np.zeros(3)], axis=1)
    est = nearest_surface_distance(prepare(scene), pts)
    # the shortest of 64 spread rays: never below the true distance, at most a few percent above
    assert np.all(est >= d * (1 - 1e-5))
    assert np.all(est <= d * 1.06)


# --------------------------------------------------------------------------- bake noise propagation


def test_bake_stderr_matches_perturbed_volumes(rng):
    """The propagated standard error equals the spread of irradiance over volumes drawn from it."""
    from shprobe.query import irradiance_f64

    grid = ProbeGrid(origin=(0, 0, 0), spacing=(1, 1, 1), resolution=(2, 2, 2))
    n, k = grid.probe_count, 9
    coeffs = rng.normal(size=(n, k, 3)).astype(np.float32)
    coeffs[:, 0] += 5.0
    se = rng.uniform(0.05, 0.3, size=(n, k, 3)).astype(np.float32)
    base = ProbeVolume(grid=grid, order=2, coefficients=coeffs, standard_error=se, sample_count=np.full(n, 64),
                       state=np.full(n, ProbeState.VALID, np.uint8), offsets=np.zeros((n, 3)),
                       backface_fraction=np.zeros(n), visibility=np.zeros((n, 4, 2)), visibility_max_distance=3.0)
    pts = rng.uniform(0.1, 0.9, size=(6, 3))
    nrm = rng.normal(size=(6, 3))
    options = dict(blend=BlendOptions(visibility=False, backface=False))
    predicted = bake_irradiance_stderr(base, pts, nrm, **options)
    draws = 1500
    samples = np.empty((draws, 6, 3))
    for d in range(draws):
        v = dataclasses.replace(base, coefficients=coeffs + se * rng.normal(size=se.shape))
        samples[d] = irradiance_f64(v, pts, nrm, **options)
    var = samples.var(axis=0, ddof=1)
    # the sample variance of normal draws has relative standard deviation sqrt(2 / (draws - 1))
    ratio = var / predicted**2
    assert np.all(np.abs(ratio - 1.0) < 4.0 * math.sqrt(2.0 / (draws - 1)))


def test_wall_layout_puts_the_outer_probes_just_inside_the_bounds():
    from shprobe.scenes import load
    from shprobe.grid import WALL_INSET
    from shprobe.validation import default_grid

    scene = load("cornell_box")
    lo, hi = scene.bounds
    s = float(np.max(hi - lo)) / 8.0
    walls = default_grid(scene, spacing_fraction=1.0 / 8.0, layout="walls")
    centres = default_grid(scene, spacing_fraction=1.0 / 8.0, layout="centres")
    assert default_grid(scene, spacing_fraction=1.0 / 8.0) == walls  # the default
    assert walls.resolution == centres.resolution == (8, 8, 8)
    pos = walls.positions()
    np.testing.assert_allclose(pos.min(axis=0), lo + WALL_INSET * s, rtol=1e-12)
    np.testing.assert_allclose(pos.max(axis=0), hi - WALL_INSET * s, rtol=1e-12)
    # cell centres sit about half a cell in, farther than the wall layout's inset
    assert np.all(centres.positions().min(axis=0) - lo > 2.0 * WALL_INSET * s)
    with pytest.raises(InvalidArgumentError, match="layout"):
        default_grid(scene, layout="random")


def test_free_points_keep_clear_of_the_walls():
    """In the furnace (a closed box from -1 to 1) no free point sits where the reference's ray offset
    would carry it through the wall it faces."""
    from shprobe.scenes import load

    scene = load("furnace")
    q = query_points(scene, 600, seed=2, free_fraction=1.0)
    assert not q.on_surface.any()
    wall_distance = np.min(1.0 - np.abs(q.points), axis=1)
    diag = float(np.linalg.norm(np.subtract(*scene.bounds)))
    assert wall_distance.min() >= 0.97e-3 * diag  # the 64-ray distance estimate is within 3% of the truth
    # and the estimate the study bins by agrees with the exact distance
    np.testing.assert_array_less(wall_distance - 1e-9, q.surface_distance)
    assert np.all(q.surface_distance <= wall_distance * 1.06 + 1e-9)


def test_leak_study_over_several_wall_pairs():
    """Each dark point's excess is over its own lit room's mean; pairs without points in both rooms drop out."""
    from shprobe.validation import leak_study

    box = lambda lo, hi: (np.asarray(lo, float), np.asarray(hi, float))  # noqa: E731
    pairs = [(box([0, 0, 0], [1, 1, 1]), box([1, 0, 0], [2, 1, 1])),
             (box([0, 0, 5], [1, 1, 6]), box([1, 0, 5], [2, 1, 6])),
             (box([9, 9, 9], [10, 10, 10]), box([8, 8, 8], [8.5, 8.5, 8.5]))]  # no points: left out
    points = np.array([[0.5, 0.5, 0.5], [0.2, 0.2, 0.2], [1.5, 0.5, 0.5], [0.5, 0.5, 5.5], [1.5, 0.5, 5.5]])
    ref = np.array([10.0, 6.0, 1.0, 4.0, 0.5])
    probe = np.array([10.0, 6.0, 3.0, 4.0, 1.5])
    se = np.full(5, 0.1)
    out = leak_study(points, probe, ref, se, pairs, lambda mask: int(mask.sum()))
    # pair 1: lit mean 8, excess 2 / 8; pair 2: lit mean 4, excess 1 / 4
    assert out["leak"] == pytest.approx(np.mean([2 / 8, 1 / 4]))
    assert out["dark_points"] == 2 and out["lit_points"] == 3 and len(out["pairs"]) == 2
    assert out["leak_stderr"] == pytest.approx(np.sqrt((0.1 / 8) ** 2 + (0.1 / 4) ** 2) / 2)
    assert out["dark_stats"] == 2 and out["lit_stats"] == 3
    assert leak_study(points, probe, ref, se, pairs[2:], lambda m: 0) is None
