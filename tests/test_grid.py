"""ProbeGrid: layout, index order, fitting, rotation, serialisation and argument checks."""

from __future__ import annotations

import numpy as np
import pytest

from shprobe import InvalidArgumentError, ProbeGrid
from shprobe.scene import Material, Scene


def _rotation(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def test_index_order_is_x_fastest():
    g = ProbeGrid(origin=(1.0, 2.0, 3.0), spacing=(0.5, 0.25, 2.0), resolution=(3, 4, 2))
    assert g.probe_count == 24
    p = g.positions()
    assert p.shape == (24, 3)
    # explicit triple loop, x innermost
    expected = [[1.0 + 0.5 * i, 2.0 + 0.25 * j, 3.0 + 2.0 * k] for k in range(2) for j in range(4) for i in range(3)]
    np.testing.assert_array_equal(p, expected)
    for idx in (0, 1, 3, 12, 23):
        i, j, k = g.coords(idx)
        assert g.index(i, j, k) == idx
    np.testing.assert_allclose(g.world_to_grid(p), g.coords(np.arange(24)), atol=1e-12)


def test_fit_spacing_and_resolution_put_probes_at_cell_centres():
    bounds = (np.array([0.0, 0.0, 0.0]), np.array([1.0, 2.0, 3.0]))
    g = ProbeGrid.fit(bounds, resolution=(2, 4, 6), layout="centres")
    np.testing.assert_allclose(g.spacing, 0.5)
    p = g.positions()
    np.testing.assert_allclose(p.min(0), [0.25, 0.25, 0.25])
    np.testing.assert_allclose(p.max(0), [0.75, 1.75, 2.75])
    g2 = ProbeGrid.fit(bounds, spacing=0.5, layout="centres")
    assert g2 == g
    # spacing that does not divide the extent: lattice centred in the box
    g3 = ProbeGrid.fit(bounds, spacing=0.4, layout="centres")
    assert g3.resolution == (3, 5, 8)
    q = g3.positions()
    np.testing.assert_allclose(0.5 * (q.min(0) + q.max(0)), [0.5, 1.0, 1.5], atol=1e-12)
    # margin grows the box
    g4 = ProbeGrid.fit(bounds, resolution=(1, 1, 1), margin=0.5)
    np.testing.assert_allclose(g4.positions(), [[0.5, 1.0, 1.5]])
    np.testing.assert_allclose(g4.spacing, [2.0, 3.0, 4.0])


def test_fit_scene_and_single_probe():
    scene = Scene(np.array([[0, 0, 0], [2, 0, 0], [0, 1, 4]], np.float32), np.array([[0, 1, 2]]), np.array([0]),
                  [Material()])
    g = ProbeGrid.fit(scene, resolution=(1, 1, 1))
    assert g.probe_count == 1
    np.testing.assert_allclose(g.positions(), [[1.0, 0.5, 2.0]])


def test_rotated_grid_positions_and_local_frame():
    r = _rotation((1.0, 2.0, 0.5), 0.7)
    g = ProbeGrid(origin=(0.0, 1.0, 0.0), spacing=(1.0, 2.0, 3.0), resolution=(2, 2, 2), rotation=r)
    assert g.is_rotated
    p = g.positions()
    np.testing.assert_allclose(p[1] - p[0], r[:, 0] * 1.0, atol=1e-12)
    np.testing.assert_allclose(p[2] - p[0], r[:, 1] * 2.0, atol=1e-12)
    np.testing.assert_allclose(p[4] - p[0], r[:, 2] * 3.0, atol=1e-12)
    d = np.array([[0.3, -0.2, 0.9]])
    np.testing.assert_allclose(g.directions_to_local(d), (r.T @ d[0])[None], atol=1e-12)
    # fitting a rotated grid encloses the turned vertices
    bounds = (np.zeros(3), np.ones(3))
    f = ProbeGrid.fit(bounds, resolution=(3, 3, 3), rotation=r)
    corners = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    local = f.world_to_grid(corners)
    assert np.all(local >= -0.5 - 1e-9) and np.all(local <= 2.5 + 1e-9)


def test_round_trip_dict():
    r = _rotation((0.0, 1.0, 0.0), 0.3)
    g = ProbeGrid(origin=(0.1, 0.2, 0.3), spacing=0.7, resolution=(5, 1, 2), rotation=r)
    assert ProbeGrid.from_dict(g.to_dict()) == g
    assert ProbeGrid.from_dict(g.to_dict()).to_dict() == g.to_dict()


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(origin=(0, 0), spacing=1.0, resolution=(1, 1, 1)), "origin"),
        (dict(origin=(0, 0, 0), spacing=-1.0, resolution=(1, 1, 1)), "spacing"),
        (dict(origin=(0, 0, 0), spacing=(1.0, np.nan, 1.0), resolution=(1, 1, 1)), "spacing"),
        (dict(origin=(0, 0, 0), spacing=1.0, resolution=(0, 1, 1)), "resolution"),
        (dict(origin=(0, 0, 0), spacing=1.0, resolution=(1.5, 1, 1)), "resolution"),
        (dict(origin=(0, 0, 0), spacing=1.0, resolution=(1, 1, 1), rotation=np.diag([1.0, 1.0, -1.0])), "rotation"),
        (dict(origin=(0, 0, 0), spacing=1.0, resolution=(1, 1, 1), rotation=np.ones((3, 3))), "rotation"),
    ],
)
def test_bad_arguments(kwargs, name):
    with pytest.raises(InvalidArgumentError) as e:
        ProbeGrid(**kwargs)
    assert e.value.argument == name


def test_fit_takes_at_most_one_of_spacing_resolution():
    bounds = (np.zeros(3), np.ones(3))
    with pytest.raises(InvalidArgumentError):
        ProbeGrid.fit(bounds, spacing=0.1, resolution=(2, 2, 2))
    with pytest.raises(InvalidArgumentError) as e:
        ProbeGrid.fit(bounds, spacing=0.1, margin=-0.6)
    assert e.value.argument == "margin"


def test_million_probe_grid_is_cheap():
    g = ProbeGrid.fit((np.zeros(3), np.ones(3) * 10), resolution=(100, 100, 100), layout="centres")
    assert g.probe_count == 1_000_000
    p = g.positions(np.array([0, 999_999]))
    np.testing.assert_allclose(p, [[0.05, 0.05, 0.05], [9.95, 9.95, 9.95]])


def test_fit_walls_layout_insets_the_outer_probes():
    from shprobe.grid import WALL_INSET, ProbeLayout

    lo, hi = np.array([-1.0, 0.0, 2.0]), np.array([3.0, 1.0, 2.5])
    g = ProbeGrid.fit((lo, hi), spacing=0.5, layout=ProbeLayout.WALLS)
    assert g.resolution == (8, 2, 2)  # ceil(extent / spacing), at least 2
    pos = g.positions()
    inset = np.minimum(WALL_INSET * 0.5, 0.25 * (hi - lo))
    np.testing.assert_allclose(pos.min(axis=0), lo + inset, rtol=0, atol=1e-12)
    np.testing.assert_allclose(pos.max(axis=0), hi - inset, rtol=0, atol=1e-12)
    # evenly spaced between the insets; "walls" by value works the same
    np.testing.assert_allclose(g.spacing, (hi - lo - 2 * inset) / (np.array(g.resolution) - 1), rtol=1e-12)
    assert ProbeGrid.fit((lo, hi), spacing=0.5, layout="walls").to_dict() == g.to_dict()
    assert ProbeGrid.fit((lo, hi), spacing=0.5).to_dict() == g.to_dict()  # the default layout
    # an axis thinner than the spacing gets one probe, at its centre
    slab = ProbeGrid.fit((np.zeros(3), np.array([4.0, 0.01, 4.0])), spacing=0.5)
    assert slab.resolution == (8, 1, 8)
    np.testing.assert_allclose(slab.positions()[:, 1], 0.005, atol=1e-12)
    # with a resolution, one probe on an axis sits at the centre
    one = ProbeGrid.fit((lo, hi), resolution=(1, 3, 2), layout="walls")
    p = one.positions()
    np.testing.assert_allclose(p[:, 0], 1.0, atol=1e-12)
    np.testing.assert_allclose([p[:, 1].min(), p[:, 1].max()], [WALL_INSET / 3, 1 - WALL_INSET / 3], atol=1e-12)
    # a rotated grid insets along its own axes
    rot = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    r = ProbeGrid.fit((lo, hi), spacing=0.5, layout="walls", rotation=rot)
    local = r.positions() @ rot
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]) @ rot
    llo, lhi = corners.min(axis=0), corners.max(axis=0)
    linset = np.minimum(WALL_INSET * 0.5, 0.25 * (lhi - llo))
    np.testing.assert_allclose(local.min(axis=0), llo + linset, atol=1e-12)
    np.testing.assert_allclose(local.max(axis=0), lhi - linset, atol=1e-12)
    with pytest.raises(InvalidArgumentError, match="layout"):
        ProbeGrid.fit((lo, hi), spacing=0.5, layout="corners")


def test_fit_without_spacing_is_the_uniform_default():
    """Neither spacing nor resolution: 1/8 of the longest extent, as ``shprobe bake --layout walls`` uses."""
    from shprobe.grid import DEFAULT_PROBES_LONGEST_AXIS

    bounds = ((0.0, 0.0, 0.0), (16.0, 4.0, 8.0))
    assert ProbeGrid.fit(bounds) == ProbeGrid.fit(bounds, spacing=16.0 / DEFAULT_PROBES_LONGEST_AXIS)
    assert ProbeGrid.fit(bounds).resolution == (8, 2, 4)
    with pytest.raises(InvalidArgumentError, match="not both"):
        ProbeGrid.fit(bounds, spacing=1.0, resolution=(2, 2, 2))


def test_fit_thickens_a_flat_scene():
    """A ground plane's box gets 1/8 of its longest extent in height, so probes sit on both sides of it."""
    from types import SimpleNamespace

    quad = SimpleNamespace(positions=np.array([[0.0, 0.0, 0.0], [8.0, 0.0, 0.0], [8.0, 0.0, 4.0], [0.0, 0.0, 4.0]]))
    g = ProbeGrid.fit(quad, spacing=1.0)
    y = np.unique(g.positions()[:, 1])
    assert y.min() < 0.0 < y.max() and np.isclose(y.max() - y.min(), 1.0 - 2 * 0.15 * 1.0)  # walls inset of 1 m
