"""BlendOptions: its checks, its biases, the query layout, and the old blend keywords as deprecated aliases."""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest

import shprobe
from shprobe import query
from shprobe.blend import DEFAULT_NORMAL_BIAS, DEFAULT_VIEW_BIAS, BlendOptions
from shprobe.errors import InvalidArgumentError, ShprobeError
from shprobe.query import QueryLayout
from shprobe.render import render
from shprobe.shade import shade, shade_f64

from _query_volumes import random_volume
from test_render import CAMERA, ground_scene

OLD = dict(normal_bias=0.03, view_bias=0.05, validity=False, backface=True, visibility=False)


def _inputs(rng, vol, n=500):
    points = vol.grid.positions()[rng.integers(0, vol.probe_count, n)] + rng.normal(size=(n, 3)) * 0.3
    return points, rng.normal(size=(n, 3)), rng.normal(size=(n, 3))


def test_package_exports():
    assert shprobe.BlendOptions is BlendOptions and shprobe.QueryLayout is QueryLayout


def test_blend_options_are_frozen_and_typed():
    b = BlendOptions(normal_bias=1, validity=np.bool_(False))
    assert b.normal_bias == 1.0 and isinstance(b.normal_bias, float) and b.validity is False
    with pytest.raises(dataclasses.FrozenInstanceError):
        b.visibility = False
    assert BlendOptions().weighted and not BlendOptions.trilinear().weighted


@pytest.mark.parametrize("kwargs, name", [
    (dict(normal_bias=float("nan")), "normal_bias"),
    (dict(view_bias=float("inf")), "view_bias"),
    (dict(normal_bias="far"), "normal_bias"),
    (dict(view_bias=True), "view_bias"),
    (dict(validity="false"), "validity"),
    (dict(backface=2), "backface"),
    (dict(visibility=None), "visibility"),
])
def test_bad_blend_options_name_the_field(kwargs, name):
    with pytest.raises(InvalidArgumentError) as info:
        BlendOptions(**kwargs)
    assert info.value.argument == name and isinstance(info.value, ShprobeError)


def test_default_biases_scale_with_the_spacing():
    assert BlendOptions().biases(2.0, has_view=True) == (DEFAULT_NORMAL_BIAS * 2.0, DEFAULT_VIEW_BIAS * 2.0)
    assert BlendOptions().biases(2.0, has_view=False) == (DEFAULT_NORMAL_BIAS * 2.0, 0.0)
    assert BlendOptions(visibility=False).biases(2.0, has_view=True) == (0.0, 0.0)
    assert BlendOptions(normal_bias=0.5, view_bias=0.25).biases(2.0, has_view=True) == (0.5, 0.25)


def test_blend_must_be_blend_options(rng):
    vol = random_volume(rng)
    with pytest.raises(InvalidArgumentError) as info:
        query.irradiance(vol, np.zeros((2, 3)), np.ones((2, 3)), blend=dict(visibility=False))
    assert info.value.argument == "blend"
    with pytest.raises(InvalidArgumentError) as info:
        query.irradiance(vol, np.zeros((2, 3)), np.ones((2, 3)), blend=BlendOptions(), visibility=False)
    assert info.value.argument == "blend"
    with pytest.raises(TypeError, match="no_such_option"):
        query.irradiance(vol, np.zeros((2, 3)), np.ones((2, 3)), no_such_option=1)


@pytest.mark.parametrize("name, value", list(OLD.items()))
def test_each_old_query_keyword_warns_and_gives_the_same_bits(rng, name, value):
    vol = random_volume(rng, maps=True)
    points, normals, view = _inputs(rng, vol)
    with pytest.warns(DeprecationWarning, match=name):
        old = query.irradiance(vol, points, normals, view_dirs=view, **{name: value})
    new = query.irradiance(vol, points, normals, view_dirs=view, blend=BlendOptions(**{name: value}))
    assert old.tobytes() == new.tobytes()
    with pytest.warns(DeprecationWarning, match=name):
        old64 = query.irradiance_f64(vol, points, normals, view_dirs=view, **{name: value})
    assert old64.tobytes() == query.irradiance_f64(vol, points, normals, view_dirs=view,
                                                   blend=BlendOptions(**{name: value})).tobytes()


def test_old_shade_and_render_keywords_warn_and_give_the_same_bits(rng):
    vol = random_volume(rng)
    points, normals, view = _inputs(rng, vol)
    material = ((0.6, 0.5, 0.3), 0.4, 0.2)
    with pytest.warns(DeprecationWarning, match="shade"):
        old = shade(vol, points, normals, view, *material, **OLD)
    assert old.tobytes() == shade(vol, points, normals, view, *material, blend=BlendOptions(**OLD)).tobytes()
    with pytest.warns(DeprecationWarning, match="shade_f64"):
        old64 = shade_f64(vol, points, normals, view, *material, **OLD)
    assert old64.tobytes() == shade_f64(vol, points, normals, view, *material, blend=BlendOptions(**OLD)).tobytes()
    scene = ground_scene()
    ground = random_volume(rng, resolution=(3, 2, 3), spacing=(1.5, 0.6, 1.5), origin=(-1.5, 0.2, -1.5))
    with pytest.warns(DeprecationWarning, match="render"):
        old_img = render(scene, ground, CAMERA, **OLD)
    assert old_img.tobytes() == render(scene, ground, CAMERA, blend=BlendOptions(**OLD)).tobytes()


def test_new_calls_do_not_warn(rng):
    vol = random_volume(rng)
    points, normals, view = _inputs(rng, vol, 50)
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)
        query.irradiance(vol, points, normals, view_dirs=view, blend=BlendOptions(visibility=False), layout="probes")
        shade(vol, points, normals, view, (0.5, 0.5, 0.5), 0.5, 0.0, blend=BlendOptions(backface=False))


@pytest.mark.parametrize("layout", list(QueryLayout))
def test_layout_argument_replaces_the_module_global(rng, layout, monkeypatch):
    vol = random_volume(rng)
    points, normals, view = _inputs(rng, vol)
    new = query.irradiance(vol, points, normals, view_dirs=view, layout=layout)
    assert new.tobytes() == query.irradiance(vol, points, normals, view_dirs=view, layout=layout.value).tobytes()
    with pytest.warns(DeprecationWarning, match="LAYOUT"):
        assert query.LAYOUT is None
    with pytest.warns(DeprecationWarning, match="LAYOUT"):
        monkeypatch.setattr(query, "LAYOUT", layout.value)
    old = query.irradiance(vol, points, normals, view_dirs=view)
    assert old.tobytes() == new.tobytes()
    with pytest.warns(DeprecationWarning, match="LAYOUT"):
        monkeypatch.undo()
    with pytest.warns(DeprecationWarning, match="LAYOUT"):
        assert query.LAYOUT is None


def test_bad_layout_names_the_argument(rng):
    with pytest.raises(InvalidArgumentError) as info:
        query.irradiance(random_volume(rng), np.zeros((2, 3)), np.ones((2, 3)), layout="rows")
    assert info.value.argument == "layout"
