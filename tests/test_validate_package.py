"""The validation package's layout: the deprecated shprobe.validate and shprobe.report aliases, the settings'
overrides, the reference's luminance helper and the blend options the studies share."""

from __future__ import annotations

import importlib
import subprocess
import sys
import warnings

import numpy as np
import pytest

from shprobe import BlendOptions
from shprobe import conventions as cv
from shprobe import validation
from shprobe.errors import InvalidArgumentError, ShprobeError
from shprobe.validation import ReferenceLuminance, ValidateSettings, error_stats, luminance_stderr
from shprobe.validation.studies import blend_keywords


@pytest.mark.parametrize("name,new", [("ValidateSettings", validation.ValidateSettings),
                                      ("validate", validation.validate),
                                      ("error_stats", validation.error_stats),
                                      ("sample_points", validation.query_points),
                                      ("default_grid", validation.default_grid),
                                      ("leak_study", validation.leak_study),
                                      ("full_run_figures", validation.full_run_figures)])
def test_old_validate_names_still_work_and_warn(name, new):
    old = importlib.import_module("shprobe.validate")  # `import ... as` would give the package's function

    with pytest.warns(DeprecationWarning, match=f"shprobe.validate.{name} is deprecated"):
        assert getattr(old, name) is new


def test_old_report_names_still_work_and_warn():
    from shprobe.validation import report

    old = importlib.import_module("shprobe.report")

    with pytest.warns(DeprecationWarning, match="shprobe.validation.report.write_report"):
        assert old.write_report is report.write_report
    with pytest.warns(DeprecationWarning):
        assert old.FIGURES == report.FIGURES
    with pytest.raises(AttributeError):
        old.no_such_name


def test_importing_shprobe_warns_of_nothing():
    code = "import warnings; warnings.simplefilter('error'); import shprobe, shprobe.cli; shprobe.cli.build_parser()"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr


def test_the_old_module_calls_through_to_validate(monkeypatch):
    """Importing shprobe.validate by name may replace the package attribute: it still validates when called."""
    old = importlib.import_module("shprobe.validate")
    seen = []
    monkeypatch.setattr(validation, "validate", lambda *a, **k: seen.append((a, k)) or "result")
    assert old("cornell_box", points=10) == "result"
    assert seen == [(("cornell_box",), {"points": 10})]


def test_unknown_overrides_are_refused():
    with pytest.raises(InvalidArgumentError, match="no_such_setting") as info:
        ValidateSettings.quick().with_overrides(no_such_setting=1)
    assert isinstance(info.value, ShprobeError)
    assert ValidateSettings.quick().with_overrides(points=50).points == 50
    with pytest.raises(InvalidArgumentError, match="bogus"):
        validation.validate("cornell_box", bogus=1)


@pytest.mark.parametrize("field,value", [("layout", "random"), ("placement", 3), ("image_size", (8,)),
                                         ("convergence_spacing", (2.0,)), ("order", -1)])
def test_more_bad_settings_name_the_field(field, value):
    with pytest.raises(InvalidArgumentError, match=field):
        ValidateSettings(**{field: value})


def test_reference_luminance_measures_subsets_against_the_whole_floor(rng):
    ref = rng.uniform(0.5, 2.0, size=(50, 3))
    se = rng.uniform(0.01, 0.05, size=(50, 3))
    probe = ref * rng.uniform(0.8, 1.2, size=(50, 1))
    on_surface = np.arange(50) % 3 != 0
    lum = ReferenceLuminance.of(ref, se, 0.05)
    kinds = lum.by_kind(probe, on_surface)
    assert list(kinds) == ["all", "surface", "free"]
    mean = float(cv.luminance(ref).mean())
    for kind, mask in (("all", np.ones(50, bool)), ("surface", on_surface), ("free", ~on_surface)):
        expected = error_stats(cv.luminance(probe)[mask], cv.luminance(ref)[mask], luminance_stderr(se)[mask],
                               eps=0.05, mean_ref=mean)
        assert kinds[kind] == expected
    assert lum.stats_rgb(probe) == kinds["all"]


def test_blend_keywords_are_chosen_in_one_place():
    assert blend_keywords("cpu") == {"device": "cpu", "blend": BlendOptions()}
    assert blend_keywords("cpu", exact=True) == {"device": "cpu", "blend": BlendOptions(
        normal_bias=0.0, view_bias=0.0, validity=False, backface=False, visibility=False)}


def test_no_module_of_the_package_imports_the_aliases():
    from pathlib import Path

    root = Path(validation.__file__).parent
    for path in root.rglob("*.py"):
        text = path.read_text()
        for old in ("shprobe.validate ", "shprobe.report ", "from ..validate", "from ..report", "from ...validate",
                    "from ...report", "from .. import validate", "from .. import report"):
            assert old not in text, (path, old)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for name in ("settings", "stats", "volumes", "result", "studies", "figures", "report", "run"):
            importlib.import_module(f"shprobe.validation.{name}")


def test_a_failing_study_is_reported_and_the_others_run(monkeypatch):
    from shprobe.validation import run

    def broken(ctx):
        raise RuntimeError("no glossy today\nsecond line")

    monkeypatch.setattr(run, "glossy_study", broken)
    s = ValidateSettings.quick(points=60, convergence=False, encodings=False, images=False, attribution=False,
                               compare_uniform=False, rays=64, free_fraction=0.0)
    stages = []
    r = validation.validate("cornell_box", settings=s, progress=stages.append)
    assert r.glossy is None and r.failures == [{"study": "glossy", "error": "RuntimeError: no glossy today"}]
    assert stages == ["bake", "points", "reference irradiance", "probe irradiance", "glossy"]
    assert list(r.timings) == ["bake", "points", "reference", "query", "glossy", "total"]
    assert r.points["total"] == 60 and r.data.e_probe.shape == (60, 3)


def test_the_old_storage_study_signature_still_measures(rng):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from _query_volumes import synthetic_volume
    from shprobe.grid import ProbeGrid

    grid = ProbeGrid(origin=(0, 0, 0), spacing=(1, 1, 1), resolution=(2, 2, 2))
    coeffs = rng.normal(size=(grid.probe_count, 4, 3)) * 0.1
    coeffs[:, 0] += 1.0
    volume = synthetic_volume(grid, coeffs)
    n = 20
    query = validation.QueryPoints(rng.uniform(0.1, 0.9, size=(n, 3)), np.tile([0.0, 1.0, 0.0], (n, 1)),
                                   np.ones(n, bool), np.full(n, 0.1))
    e_ref = rng.uniform(1.0, 2.0, size=(n, 3))
    old = importlib.import_module("shprobe.validate")
    with pytest.warns(DeprecationWarning, match="storage_study"):
        study = old.storage_study
    rows = study(volume, query, e_ref, np.full((n, 3), 0.01), ValidateSettings.quick(), "cpu")
    assert [r["name"] for r in rows] == ["L1"] and rows[0]["stats"].count == n
