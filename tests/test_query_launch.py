"""The device-volume and per-point launch layer (shprobe.launch) that query, shade and render share."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from shprobe import launch, query
from shprobe._arrays import resolve_device
from shprobe.blend import BlendOptions
from shprobe.errors import InvalidArgumentError
from shprobe.launch import RowKind

from _query_volumes import random_volume


def test_query_keeps_the_launch_names():
    for name in ("DeviceVolume", "upload", "as_volume", "check_points", "check_out", "prepare_points", "run_pointwise",
                 "DEFAULT_CHUNK_SIZE"):
        assert getattr(query, name) is getattr(launch, name)


def test_blend_data_resolves_the_default_biases(rng):
    vol = random_volume(rng)
    dv = launch.upload(vol)
    assert launch.upload(vol) is dv and launch.host_volume(dv) is vol
    spacing = float(np.min(vol.grid.spacing))
    data = dv.blend_data(BlendOptions(backface=False), has_view=False)
    assert np.isclose(data.normal_bias, 0.045 * spacing) and data.view_bias == 0.0
    assert (data.use_validity, data.use_backface, data.use_visibility) == (1, 0, 1)
    assert (data.normal_bias, data.view_bias) == pytest.approx(query.default_biases(vol, None, None, visibility=True,
                                                                                    has_view=False))


def test_launch_device_follows_warp_inputs():
    cpu = resolve_device("cpu")
    assert launch.launch_device(None, np.zeros((2, 3)), wp.zeros(2, dtype=wp.vec3, device=cpu)) == cpu
    assert launch.launch_device("cpu") == cpu


@pytest.mark.parametrize("inputs, name", [
    ({"points": (np.zeros((3, 3)), RowKind.POSITION), "normals": (np.ones((4, 3)), RowKind.DIRECTION)}, "normals"),
    ({"points": (np.zeros((3, 3)), RowKind.POSITION), "normals": (np.zeros((3, 3)), RowKind.DIRECTION)}, "normals"),
    ({"points": (np.zeros((3, 3)), RowKind.POSITION), "base_color": ([1.0, -0.5, 0.0], RowKind.COLOR)}, "base_color"),
    ({"points": (np.zeros((3, 3)), RowKind.POSITION), "roughness": (1.5, RowKind.FRACTION)}, "roughness"),
    ({"points": (np.zeros((3, 3)), RowKind.POSITION), "metallic": (np.zeros(4), RowKind.FRACTION)}, "metallic"),
])
def test_prepare_inputs_names_the_bad_input(inputs, name):
    with pytest.raises(InvalidArgumentError) as info:
        launch.prepare_inputs(resolve_device("cpu"), inputs)
    assert info.value.argument == name


def test_prepare_inputs_passes_device_arrays_through():
    cpu = resolve_device("cpu")
    points = wp.array(np.zeros((5, 3), np.float32), dtype=wp.vec3, device=cpu)
    rough = wp.array(np.full(5, 0.5, np.float32), dtype=wp.float32, device=cpu)
    count, arrays, warp_out = launch.prepare_inputs(cpu, {"points": (points, RowKind.POSITION),
                                                          "roughness": (rough, RowKind.FRACTION)})
    assert (count, warp_out) == (5, True) and arrays["points"][0] is points and arrays["roughness"][0] is rough
    count, arrays, warp_out = launch.prepare_inputs(cpu, {"points": (np.zeros((5, 3)), RowKind.POSITION),
                                                          "roughness": (0.25, RowKind.FRACTION)})
    assert (count, warp_out) == (5, False) and np.array_equal(arrays["roughness"][0], np.full(5, 0.25))
